"""The manifest's one schema (core.dataset.ManifestSchema): every field checked on read and before a
write, errors naming the file and the field; a received dataset cannot point outside its folder."""

import numpy as np
import pytest
import yaml

from har_utils.core.dataset import DatasetError, frame_table, read_dataset, validate_manifest, write_dataset
from har_utils.core.features import pose2d_columns


def _dataset(tmp_path, n=10):
    cols = pose2d_columns()
    tables = {
        rid: frame_table(
            rid, "op1", np.arange(n), 10, {c: np.full(n, 3.0) for c in cols}, labels=["a"] * 5 + ["b"] * (n - 5)
        )
        for rid in ("r1", "r2")
    }
    write_dataset(
        tmp_path / "ds",
        task="t",
        classes=["a", "b"],
        fps=10,
        groups={"pose2d": cols},
        tables=tables,
        image_size=[640, 480],
    )
    return tmp_path / "ds"


def _edit(path, **changes):
    m = yaml.safe_load((path / "manifest.yaml").read_text())
    for k, v in changes.items():
        if v is _DROP:
            m.pop(k)
        elif callable(v):
            v(m)
        else:
            m[k] = v
    (path / "manifest.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
    return path


_DROP = object()


def _rec(field, value):
    def edit(m):
        m["recordings"][0][field] = value

    return edit


# (change, field named in the error, what it says): every silent wrong and traceback of issue 11
BAD = [
    ({"fps": "fast"}, "fps", "valid number"),
    ({"fps": -13}, "fps", "greater than 0"),
    ({"fps": 0}, "fps", "greater than 0"),
    ({"fps": float("inf")}, "fps", "finite"),
    ({"fps": float("nan")}, "fps", "finite"),
    ({"fps": True}, "fps", "valid number"),
    ({"image_size": "big"}, "image_size", "valid list"),
    ({"image_size": [640]}, "image_size", "at least 2"),
    ({"image_size": [640, -480]}, "image_size[1]", "greater than 0"),
    ({"image_size": [640.5, 480]}, "image_size[0]", "valid integer"),
    ({"image_size": [10**12, 480]}, "image_size[0]", "less than or equal"),
    ({"simulated": "no"}, "simulated", "valid boolean"),
    ({"simulated": 0}, "simulated", "valid boolean"),
    ({"classes": "a b"}, "classes", "valid list"),
    ({"classes": ["a", "a", "b"]}, "classes", "listed twice"),
    ({"classes": ["a", ""]}, "classes[1]", "at least 1 character"),
    ({"groups": ["pose2d"]}, "groups", "valid dictionary"),
    ({"groups": {"pose2d": "x"}}, "groups.pose2d", "valid list"),
    ({"groups": {"pose2d": ["depth.nose"]}}, "groups.pose2d", "named 'pose2d.<name>'"),
    ({"groups": {}}, "groups", "at least 1"),
    ({"task": "../../etc"}, "task", "not a safe name"),
    ({"task": "a/b"}, "task", "not a safe name"),
    ({"task": ""}, "task", "not a safe name"),
    ({"task": 7}, "task", "valid string"),
    ({"splits": {"tas:1": ["r1"]}}, "splits.tas:1", "valid dictionary"),
    ({"splits": {"tas:1": {"train": "r1"}}}, "splits.tas:1.train", "valid list"),
    ({"splits": {"tas:1": {"train": ["r1"], "test": ["r9"]}}}, "(top level)", "'r9' is not in 'recordings'"),
    ({"splits": {"tas:1": {"train": ["r1"], "test": ["r1"]}}}, "(top level)", "in both 'train' and 'test'"),
    ({"background": ["zzz"]}, "background", "'zzz' is not one of the classes"),
    ({"background": "a"}, "background", "valid list"),
    ({"recordings": _rec("id", "../../x")}, "recordings[0].id", "not a safe name"),
    ({"recordings": _rec("file", "/etc/passwd.parquet")}, "recordings[0].file", "relative path inside"),
    ({"recordings": _rec("file", "../other/r1.parquet")}, "recordings[0].file", "relative path inside"),
    ({"recordings": _rec("file", "recordings/r1.csv")}, "recordings[0].file", ".parquet"),
    ({"recordings": _rec("frames", "10")}, "recordings[0].frames", "valid integer"),
    ({"recordings": _rec("frames", 0)}, "recordings[0].frames", "greater than or equal to 1"),
    ({"recordings": _rec("evil", 1)}, "recordings[0].evil", "Extra inputs"),
    ({"recordings": {"id": "r1"}}, "recordings", "valid list"),
    ({"recordings": []}, "recordings", "at least 1"),
    ({"fps": _DROP}, "fps", "Field required"),
    ({"surprise": 1}, "surprise", "Extra inputs"),
]


@pytest.mark.parametrize("change, field, says", BAD, ids=[f"{i}-{b[1]}" for i, b in enumerate(BAD)])
def test_bad_manifest_is_a_clear_error_naming_file_and_field(tmp_path, change, field, says):
    path = _edit(_dataset(tmp_path), **change)
    with pytest.raises(DatasetError) as e:
        read_dataset(path)
    msg = str(e.value)
    assert msg.startswith(str(path / "manifest.yaml")), msg
    assert f"field {field!r}" in msg and says in msg, msg


def test_the_good_manifest_and_its_allowed_variants_load(tmp_path):
    path = _dataset(tmp_path)
    assert read_dataset(path).manifest.image_size == [640, 480]
    # whole-number floats as written by older COCO-18 imports, a background class, a well-formed split
    _edit(path, image_size=[1.0, 1.0], background=["a"], splits={"tas:1": {"train": ["r1"], "test": ["r2"]}})
    m = read_dataset(path).manifest
    assert m.image_size == [1, 1] and m.background == ["a"] and m.splits["tas:1"]["test"] == ["r2"]


def test_a_file_entry_that_links_outside_the_folder_is_refused(tmp_path):
    path = _dataset(tmp_path)
    outside = tmp_path / "outside.parquet"
    (path / "recordings" / "r1.parquet").rename(outside)
    (path / "recordings" / "r1.parquet").symlink_to(outside)
    with pytest.raises(DatasetError, match="outside the dataset folder"):
        read_dataset(path)


def test_writing_refuses_an_unsafe_id_before_anything_is_written(tmp_path):
    cols = pose2d_columns()
    t = frame_table("../../x", "", np.arange(4), 10, {c: np.ones(4) for c in cols})
    with pytest.raises(DatasetError, match=r"being written.*recordings\[0\].id.*'../../x' is not a safe name"):
        write_dataset(tmp_path / "ds", task="t", classes=[], fps=10, groups={"pose2d": cols}, tables={"../../x": t})
    assert list(tmp_path.iterdir()) == []


def test_float64_values_beyond_float32_are_refused_naming_file_and_column(tmp_path):
    path = _dataset(tmp_path)
    import pandas as pd

    f = path / "recordings" / "r2.parquet"
    t = pd.read_parquet(f)
    t[pose2d_columns()[3]] = t[pose2d_columns()[3]].astype("float64")
    t.loc[6, pose2d_columns()[3]] = 1e39
    t.to_parquet(f, index=False)
    with pytest.raises(
        DatasetError,
        match=rf"r2.parquet: column '{pose2d_columns()[3]}' = 1e\+39 at frame 6 does "
        r"not fit in float32",
    ):
        read_dataset(path)


def test_validate_manifest_rejects_non_mappings():
    for bad in (None, [], "task: x"):
        with pytest.raises(DatasetError, match="m.yaml: expected a mapping"):
            validate_manifest(bad, "m.yaml")

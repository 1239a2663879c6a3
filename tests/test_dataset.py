import numpy as np
import pandas as pd
import pytest
import yaml

from har_utils.core.dataset import DatasetError, frame_table, read_dataset, write_dataset
from har_utils.core.features import depth_columns, object_columns, pose2d_columns


def _tables(n=20, recs=("r1", "r2")):
    rng = np.random.default_rng(0)
    cols = pose2d_columns() + depth_columns() + object_columns(["a", "b"])
    out = {}
    for rid in recs:
        feats = {c: rng.random(n) for c in cols}
        feats[pose2d_columns()[0]][3] = np.nan  # a missing joint is allowed
        out[rid] = frame_table(rid, "op1", np.arange(n), 13, feats, labels=["x"] * (n // 2) + ["y"] * (n - n // 2))
    groups = {"pose2d": pose2d_columns(), "depth": depth_columns(), "obj": object_columns(["a", "b"])}
    return out, groups


def _write(tmp_path, tables=None, **kw):
    t, groups = _tables() if tables is None else (tables, _tables()[1])
    return write_dataset(tmp_path / "ds", task="t", classes=["x", "y"], fps=13, groups=groups, tables=t, **kw)


def test_round_trip_and_fingerprint(tmp_path):
    ds = _write(tmp_path)
    again = read_dataset(tmp_path / "ds")
    assert again.fingerprint == ds.fingerprint and len(ds.fingerprint) == 16
    assert again.recording_ids == ["r1", "r2"]
    X = again.recordings["r1"].matrix(again.manifest.feature_columns)
    assert X.shape == (20, 36 + 18 + 2) and X.dtype == np.float32 and np.isnan(X[3, 0])
    assert list(again.recordings["r1"].label_ids(["x", "y"])) == [0] * 10 + [1] * 10
    assert list(again.feature_groups("2d_obj")) == ["pose2d", "obj"]


def test_existing_folder_needs_overwrite_and_nothing_half_written(tmp_path):
    _write(tmp_path)
    with pytest.raises(FileExistsError):
        _write(tmp_path)
    bad, _ = _tables()
    bad["r2"].loc[5, "label"] = "zzz"
    with pytest.raises(DatasetError, match="zzz"):
        _write(tmp_path, tables=bad, overwrite=True)
    # the old dataset is intact and no temp folder is left behind
    assert read_dataset(tmp_path / "ds").n_frames() == 40
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def _corrupt(tmp_path, edit):
    _write(tmp_path)
    f = tmp_path / "ds" / "recordings" / "r2.parquet"
    t = pd.read_parquet(f)
    t = edit(t)
    t.to_parquet(f, index=False)
    return f


@pytest.mark.parametrize(
    "edit, pattern",
    [
        (lambda t: t.drop(columns=["depth.nose"]), r"r2\.parquet: missing feature columns \['depth.nose'\]"),
        (lambda t: t.assign(extra=1.0), r"unknown columns \['extra'\]"),
        (lambda t: t.assign(label=["x"] * 7 + ["bogus"] + ["y"] * 12), r"label 'bogus' at frame 7"),
        (
            lambda t: t.assign(frame=[0, 1, 2, 3, 5, 4] + list(range(6, 20))),
            r"not increasing at row 5 \(frame 5 then 4\)",
        ),
        (lambda t: t.assign(**{"obj.a": [np.nan] + [0.5] * 19}), r"'obj.a' is NaN at frame 0"),
        (lambda t: t.assign(**{"obj.b": [0.5] * 9 + [1.5] + [0.5] * 10}), r"'obj.b' = 1.5 at frame 9 is outside"),
        (lambda t: t.iloc[:15], r"has 15 rows but the manifest says recording 'r2' has 20 frames"),
        (lambda t: t.assign(label=[None] * 2 + ["x"] * 18), r"'label' is empty at frame 0"),
    ],
)
def test_validation_names_file_column_and_frame(tmp_path, edit, pattern):
    f = _corrupt(tmp_path, edit)
    with pytest.raises(DatasetError, match=pattern) as err:
        read_dataset(tmp_path / "ds")
    assert str(f) in str(err.value) or "r2" in str(err.value)


def test_unlabelled_dataset_reads_without_labels(tmp_path):
    _corrupt(tmp_path, lambda t: t.assign(label=[None] * 20))
    ds = read_dataset(tmp_path / "ds", require_labels=False)
    assert ds.recordings["r2"].table["label"].isna().all()


def test_manifest_errors(tmp_path):
    _write(tmp_path)
    m = tmp_path / "ds" / "manifest.yaml"
    d = yaml.safe_load(m.read_text())
    d["format"] = "other/9"
    m.write_text(yaml.safe_dump(d))
    with pytest.raises(DatasetError, match="field 'format'"):
        read_dataset(tmp_path / "ds")
    (tmp_path / "ds" / "manifest.yaml").unlink()
    with pytest.raises(DatasetError, match="no manifest"):
        read_dataset(tmp_path / "ds")


def test_unknown_feature_set_is_a_clear_error(tmp_path):
    ds = _write(tmp_path)
    with pytest.raises(ValueError, match="unknown feature set"):
        ds.feature_groups("3d_obj")


def test_written_files_get_ordinary_permissions(tmp_path):
    import os
    import stat

    from har_utils.core.atomic import write_text_atomic

    mask = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "a.txt", "x")
        ds = _write(tmp_path)
    finally:
        os.umask(mask)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o644
    assert stat.S_IMODE(ds.path.stat().st_mode) == 0o755


def test_background_classes_in_the_manifest(tmp_path):
    plain = _write(tmp_path)
    assert plain.background == [] and "background" not in yaml.safe_load(
        (tmp_path / "ds" / "manifest.yaml").read_text()
    )
    ds = _write(tmp_path, background=["x"], overwrite=True)
    assert read_dataset(tmp_path / "ds").background == ["x"]
    assert ds.fingerprint != plain.fingerprint  # declaring background changes what is scored
    with pytest.raises(DatasetError, match=r"field 'background': 'z' is not one of the classes"):
        _write(tmp_path, background=["z"], overwrite=True)
    m = tmp_path / "ds" / "manifest.yaml"
    d = yaml.safe_load(m.read_text())
    d["background"] = ["nope"]
    m.write_text(yaml.safe_dump(d))
    with pytest.raises(DatasetError, match=r"manifest.yaml: field 'background': 'nope' is not one of the classes"):
        read_dataset(tmp_path / "ds")

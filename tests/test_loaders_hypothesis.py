"""Property-based tests (hypothesis) of every loader and importer: truncated, corrupted, wrong types, huge
values. The property: a loader either returns data that keeps its documented invariants, or raises its
own error class with a message naming the file - never another exception (a bare traceback), never a
silently wrong result.

Each example is counted in TALLY (inputs tried, clear errors, loaded, tracebacks, silent wrongs); run
with `-s` to see the counts printed at the end of the module (they go into issue 11's closing note).

Tally (hypothesis 6.173.2, derandomized, 25 examples per test): 250 inputs, 225 clear errors, 25 loaded
with their invariants holding, 0 tracebacks, 0 silent wrongs. Before the fixes in the same commit these
tests found five tracebacks: a non-UTF-8 manifest.yaml or marker YAML (UnicodeDecodeError), a string
'time' column (ValueError naming no file), meta.json color_size null with frames (TypeError), and a
marker config's max_per_piece of '' / null (ValueError / TypeError).
"""

import collections
import json
import math
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from har_utils.capture.recording import RecordingError, RecordingReader, RecordingWriter  # noqa: E402
from har_utils.core.dataset import DatasetError, frame_table, read_dataset, write_dataset  # noqa: E402
from har_utils.core.features import depth_columns, object_columns, pose2d_columns  # noqa: E402
from har_utils.core.interfaces import Frame  # noqa: E402
from har_utils.core.markers import MarkerConfigError, load_marker_config  # noqa: E402
from har_utils.importers.coco18_csv import Coco18CsvError, read_coco18_csv  # noqa: E402
from har_utils.importers.tas import TASError, import_tas  # noqa: E402
from har_utils.perception.openpose_json import OpenPoseError, read_openpose_folder  # noqa: E402

SETTINGS = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
TALLY: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
F32_MAX = float(np.finfo(np.float32).max)

# values of the wrong type or out of range for any field
WEIRD = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["../../x", "/etc/passwd", "a b", "", "fast", "no", "1e400", "-0", "\x00"]),
    st.lists(st.integers(-5, 5), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@pytest.fixture(scope="module", autouse=True)
def _print_tally():
    yield
    total = collections.Counter()
    for loader, counts in sorted(TALLY.items()):
        total.update(counts)
        print(f"\n{loader:<22} {dict(counts)}")
    print(f"\nALL                    {dict(total)}")


def check(loader: str, fn, errors, names, validate=None):
    """Run `fn`; a clear error is one of `errors` naming one of `names`; anything else fails the test."""
    TALLY[loader]["inputs"] += 1
    try:
        result = fn()
    except errors as e:
        if not any(str(n) in str(e) for n in names):
            TALLY[loader]["unclear errors"] += 1
            raise AssertionError(f"{loader}: error does not name the file: {e}") from e
        TALLY[loader]["clear errors"] += 1
        return None
    except Exception:
        TALLY[loader]["tracebacks"] += 1
        raise
    if validate is not None:
        try:
            validate(result)
        except AssertionError:
            TALLY[loader]["silent wrongs"] += 1
            raise
    TALLY[loader]["loaded"] += 1
    return result


def _fresh(base: Path) -> Path:
    d = Path(tempfile.mkdtemp(dir=base.parent))
    shutil.copytree(base, d / base.name)
    return d / base.name


def _damage(data: bytes, cut: int, flips: list[tuple[int, int]]) -> bytes:
    b = bytearray(data[: max(0, min(cut, len(data)))])
    for pos, val in flips:
        if b:
            b[pos % len(b)] = val
    return bytes(b)


DAMAGE = st.tuples(st.integers(0, 5000), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=4))


# ----------------------------------------------------------------------------- dataset: manifest + parquet


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    n = 16
    cols = pose2d_columns() + depth_columns() + object_columns(["a"])
    rng = np.random.default_rng(0)
    tables = {
        rid: frame_table(rid, "op1", np.arange(n), 10, {c: rng.random(n) for c in cols}, labels=["x"] * 8 + ["y"] * 8)
        for rid in ("r1", "r2")
    }
    return write_dataset(
        tmp_path_factory.mktemp("ds") / "ds",
        task="t",
        classes=["x", "y"],
        fps=10,
        groups={"pose2d": pose2d_columns(), "depth": depth_columns(), "obj": object_columns(["a"])},
        tables=tables,
        image_size=[640, 480],
    ).path


def _valid_dataset(ds):
    m = ds.manifest
    assert math.isfinite(m.fps) and m.fps > 0 and isinstance(m.simulated, bool)
    assert m.image_size is None or (len(m.image_size) == 2 and all(type(v) is int and v > 0 for v in m.image_size))
    assert ds.n_frames() == sum(r.frames for r in m.recordings)  # no row lost
    for r in ds.recordings.values():
        x = r.matrix(m.feature_columns)
        assert not np.isinf(x).any()  # float32 did not overflow


MANIFEST_KEYS = st.sampled_from(
    [
        "task",
        "classes",
        "fps",
        "groups",
        "recordings",
        "image_size",
        "simulated",
        "description",
        "splits",
        "extra",
        "format",
        "background",
        "surprise",
        "recordings.0.id",
        "recordings.0.file",
        "recordings.0.frames",
        "recordings.1.operator",
        "groups.pose2d",
        "classes.0",
        "image_size.1",
    ]
)


@SETTINGS
@given(key=MANIFEST_KEYS, value=WEIRD)
def test_manifest_field_of_any_value(dataset, key, value):
    path = _fresh(dataset)
    m = yaml.safe_load((path / "manifest.yaml").read_text())
    *parents, last = key.split(".")
    node = m
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    node[int(last) if isinstance(node, list) else last] = value
    (path / "manifest.yaml").write_text(yaml.safe_dump(m))
    check("dataset manifest", lambda: read_dataset(path), DatasetError, ["manifest.yaml"], _valid_dataset)


@SETTINGS
@given(which=st.sampled_from(["manifest.yaml", "recordings/r1.parquet"]), damage=DAMAGE)
def test_truncated_or_corrupted_dataset_file(dataset, which, damage):
    path = _fresh(dataset)
    f = path / which
    f.write_bytes(_damage(f.read_bytes(), *damage))
    # a damaged manifest may name columns the tables lack: the error then names the table
    check("dataset files", lambda: read_dataset(path), DatasetError, ["manifest.yaml", ".parquet"], _valid_dataset)


@SETTINGS
@given(
    column=st.sampled_from(["frame", "time", "label", "recording", pose2d_columns()[0], depth_columns()[1], "obj.a"]),
    values=st.one_of(
        st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=16, max_size=16),
        st.lists(st.integers(-(2**63), 2**63 - 1), min_size=16, max_size=16),
        st.lists(st.text(max_size=4), min_size=16, max_size=16),
        st.lists(st.floats(min_value=-1e300, max_value=1e300), min_size=16, max_size=16),
    ),
)
def test_parquet_column_of_any_values(dataset, column, values):
    path = _fresh(dataset)
    f = path / "recordings" / "r2.parquet"
    t = pd.read_parquet(f)
    t[column] = values
    t.to_parquet(f, index=False)
    check("dataset parquet", lambda: read_dataset(path), DatasetError, ["r2.parquet"], _valid_dataset)


# ----------------------------------------------------------------------------- OpenPose JSON folder


def _op_file(folder, frame, people):
    (folder / f"clip_{frame:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))


@pytest.fixture(scope="module")
def openpose(tmp_path_factory):
    folder = tmp_path_factory.mktemp("op") / "clip"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for k in range(4):
        kp = np.column_stack([rng.uniform(10, 600, 25), rng.uniform(10, 400, 25), rng.uniform(0.2, 1, 25)])
        _op_file(folder, k, [{"pose_keypoints_2d": kp.ravel().round(3).tolist()}])
    return folder


def _valid_openpose(seq):
    kp = seq.keypoints
    present = ~np.isnan(kp[..., 0])
    assert (kp[..., :2][present] >= 0).all() and np.isfinite(kp[..., :2][present]).all()
    assert ((kp[..., 2][present] > 0) & (kp[..., 2][present] <= 1)).all()
    assert (np.diff(seq.frames) > 0).all()


@SETTINGS
@given(file=st.integers(0, 3), joint=st.integers(0, 74), value=WEIRD)
def test_openpose_value_of_any_type(openpose, file, joint, value):
    folder = _fresh(openpose)
    f = sorted(folder.iterdir())[file]
    doc = json.loads(f.read_text())
    doc["people"][0]["pose_keypoints_2d"][joint] = value
    f.write_text(json.dumps(doc))
    check("openpose json", lambda: read_openpose_folder(folder), OpenPoseError, [f.name], _valid_openpose)


@SETTINGS
@given(
    file=st.integers(0, 3),
    damage=DAMAGE,
    name=st.one_of(
        st.none(),
        st.sampled_from(
            ["99999999999999999999999_keypoints.json", "x_keypoints.json", "0_keypoints.json", "-3_keypoints.json"]
        ),
    ),
    people=st.one_of(st.none(), WEIRD, st.lists(WEIRD, max_size=2)),
)
def test_openpose_truncated_renamed_or_malformed_file(openpose, file, damage, name, people):
    folder = _fresh(openpose)
    f = sorted(folder.iterdir())[file]
    if people is not None:
        f.write_text(json.dumps({"people": people}))
    else:
        f.write_bytes(_damage(f.read_bytes(), *damage))
    if name is not None:
        f = f.rename(folder / name)
    check("openpose json", lambda: read_openpose_folder(folder), OpenPoseError, [folder.name], _valid_openpose)


# ----------------------------------------------------------------------------- COCO-18 CSV

HEADER = (
    ",".join(
        f"{j}_x,{j}_y"
        for j in (
            "nose neck Rshoulder Relbow Rwrist Lshoulder Lelbow Lwrist Rhip Rknee "
            "Rankle Lhip Lknee Lankle Reye Leye Rear Lear"
        ).split()
    )
    + ",class"
)


@pytest.fixture(scope="module")
def coco_csv(tmp_path_factory):
    rng = np.random.default_rng(2)
    rows = [",".join(f"{v:.2f}" for v in rng.uniform(0.05, 0.95, 36)) + f",{c}" for c in ["stand"] * 5 + ["wave"] * 5]
    path = tmp_path_factory.mktemp("csv") / "data.csv"
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    return path


def _valid_coco(table):
    xy = table[pose2d_columns()].to_numpy()
    assert ((np.isnan(xy)) | ((xy >= 0) & (xy <= 1))).all() and (table["label"] != "").all()


@SETTINGS
@given(
    row=st.integers(0, 10),
    col=st.integers(0, 37),
    cell=st.one_of(st.text(max_size=8), WEIRD.map(str)),
    damage=st.one_of(st.none(), DAMAGE),
)
def test_coco18_csv_cell_or_bytes_of_anything(coco_csv, row, col, cell, damage):
    path = Path(tempfile.mkdtemp(dir=coco_csv.parent)) / "data.csv"
    lines = coco_csv.read_text().splitlines()
    fields = lines[row].split(",")
    fields[col % len(fields)] = cell
    lines[row] = ",".join(fields)
    data = ("\n".join(lines) + "\n").encode("utf-8", errors="surrogatepass")
    path.write_bytes(_damage(data, *damage) if damage is not None else data)
    check("coco18 csv", lambda: read_coco18_csv(path), (Coco18CsvError,), [str(path)], _valid_coco)


# ----------------------------------------------------------------------------- TAS folder import


@pytest.fixture(scope="module")
def tas(tmp_path_factory):
    root = tmp_path_factory.mktemp("tas") / "tas"
    (root / "features").mkdir(parents=True)
    (root / "groundTruth").mkdir()
    (root / "splits").mkdir()
    (root / "mapping.txt").write_text("0 SIL\n1 take\n")
    for v in ("v1", "v2"):
        np.save(root / "features" / f"{v}.npy", np.random.default_rng(3).random((4, 10)).astype(np.float32))
        (root / "groundTruth" / f"{v}.txt").write_text("SIL\n" * 5 + "take\n" * 5)
    (root / "splits" / "train.split1.bundle").write_text("v1.txt\n")
    (root / "splits" / "test.split1.bundle").write_text("v2.txt\n")
    return root


def _valid_tas(ds):
    _valid_dataset(ds)
    assert ds.recording_ids == ["v1", "v2"] and ds.n_frames() == 20


@SETTINGS
@given(
    which=st.sampled_from(["features/v1.npy", "groundTruth/v2.txt", "mapping.txt", "splits/test.split1.bundle"]),
    damage=DAMAGE,
    array=st.one_of(
        st.none(),
        st.sampled_from(
            [
                np.full((4, 10), 1e39),
                np.full((4, 10), np.inf),
                np.zeros((4, 9)),
                np.zeros((3, 10)),
                np.zeros((10, 4)),
                np.array(["a"] * 40).reshape(4, 10),
                np.zeros(40),
                np.full((4, 10), 3e38, np.float32),
            ]
        ),
    ),
)
def test_tas_import_of_truncated_corrupted_or_wrong_files(tas, which, damage, array):
    root = _fresh(tas)
    f = root / which
    if array is not None and which.endswith(".npy"):
        np.save(f, array)
    else:
        f.write_bytes(_damage(f.read_bytes(), *damage))
    out = root.parent / "out"
    check("tas import", lambda: import_tas(root, out), (TASError, DatasetError), [f.name, "v1", "v2"], _valid_tas)
    if not out.exists():
        assert [p.name for p in root.parent.iterdir()] == ["tas"]  # nothing half-written


# ----------------------------------------------------------------------------- recording folder reader


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "rec"
    with RecordingWriter(path, {"task": "ech", "fps": 10}, workers=0) as w:
        for k in range(6):
            w.write(
                Frame(
                    index=k,
                    time=k / 10,
                    color=np.full((24, 32, 3), 20 * k, np.uint8),
                    depth=np.full((24, 32), 1000 + k, np.uint16),
                    depth_time=k / 10,
                )
            )
    return path


def _valid_recording(r):
    r.validate()
    assert len(r) <= 6 and (np.diff(r.times) > 0).all()
    if r.complete:
        assert len(r) == 6  # a complete recording loses no frame


@SETTINGS
@given(
    which=st.sampled_from(
        ["frames.csv", "meta.json", "camera.json", "complete.json", "color/000005.jpg", "depth/000002.png"]
    ),
    damage=DAMAGE,
    drop_complete=st.booleans(),
)
def test_recording_with_a_truncated_or_corrupted_file(recording, which, damage, drop_complete):
    path = _fresh(recording)
    f = path / which
    f.write_bytes(_damage(f.read_bytes(), *damage))
    if drop_complete and which != "complete.json":
        (path / "complete.json").unlink()  # an interrupted recording
    check(
        "recording reader",
        lambda: _open_and_validate(path),
        RecordingError,
        [which.split("/")[-1], "rec"],
        lambda r: None,
    )


def _open_and_validate(path):
    r = RecordingReader(path)
    _valid_recording(r)
    return r


@SETTINGS
@given(
    key=st.sampled_from(["fps", "color_size", "depth_size", "color_format", "format", "device", "extra", "task"]),
    value=WEIRD,
)
def test_recording_meta_of_any_value(recording, key, value):
    path = _fresh(recording)
    meta = json.loads((path / "meta.json").read_text())
    meta[key] = value
    (path / "meta.json").write_text(json.dumps(meta))
    check("recording meta", lambda: _open_and_validate(path), RecordingError, ["meta.json", "rec"], lambda r: None)


# ----------------------------------------------------------------------------- colour-marker configuration


@SETTINGS
@given(
    key=st.sampled_from(
        [
            "min_area",
            "full_area",
            "max_per_piece",
            "pieces",
            "pieces.roller",
            "pieces.roller.bgr",
            "pieces.roller.hsv",
            "pieces.roller.hsv.0",
        ]
    ),
    value=WEIRD,
    damage=st.one_of(st.none(), DAMAGE),
)
def test_marker_config_of_any_value(tmp_path_factory, key, value, damage):
    cfg = yaml.safe_load(Path(load_marker_config()["source"]).read_text())  # the shipped synthetic.yaml
    *parents, last = key.split(".")
    node = cfg
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    node[int(last) if isinstance(node, list) else last] = value
    path = tmp_path_factory.mktemp("markers") / "mine.yaml"
    text = yaml.safe_dump(cfg).encode()
    path.write_bytes(_damage(text, *damage) if damage is not None else text)

    def valid(c):
        assert 0 < c["min_area"] <= c["full_area"] < 1 and c["markers"]

    check("marker config", lambda: load_marker_config(path), MarkerConfigError, ["mine.yaml"], valid)

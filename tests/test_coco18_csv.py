"""COCO-18 CSV reader and importer, on the real stand/walk/squat/wave file and on small edited copies."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from har_utils.core.dataset import read_dataset
from har_utils.core.features import pose2d_columns
from har_utils.importers.coco18_csv import Coco18CsvError, block_ids, import_coco18_csv, read_coco18_csv

# The real file's header, spelling inconsistencies included (Rwrist_x next to RWrist_y).
HEADER = (
    "nose_x,nose_y,neck_x,neck_y,Rshoulder_x,Rshoulder_y,Relbow_x,Relbow_y,Rwrist_x,RWrist_y,"
    "LShoulder_x,LShoulder_y,LElbow_x,LElbow_y,LWrist_x,LWrist_y,RHip_x,RHip_y,RKnee_x,RKnee_y,"
    "RAnkle_x,RAnkle_y,LHip_x,LHip_y,LKnee_x,LKnee_y,LAnkle_x,LAnkle_y,REye_x,REye_y,LEye_x,LEye_y,"
    "REar_x,REar_y,LEar_x,LEar_y,class"
)


@pytest.fixture(scope="module")
def real_csv(shared_data):
    path = shared_data / "coco18_csv" / "stand_walk_squat_wave.csv"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path


@pytest.fixture(scope="module")
def raw(real_csv):
    """The file read naively by position, to check the reader against."""
    return pd.read_csv(real_csv)


def test_real_file_frames_classes_and_missing_joints(real_csv, raw):
    df = read_coco18_csv(real_csv)
    assert len(df) == 2826 and list(df.columns) == pose2d_columns() + ["label"]
    assert df["label"].value_counts().to_dict() == {"stand": 744, "walk": 722, "squat": 668, "wave": 692}
    assert list(pd.unique(df["label"])) == ["stand", "walk", "squat", "wave"]
    assert df.index[0] == 2 and df.index[-1] == 2827  # file line numbers
    xy = df[pose2d_columns()].to_numpy().reshape(-1, 18, 2)
    assert not ((xy[..., 0] == 0) & (xy[..., 1] == 0)).any()
    # x and y are missing together, exactly where the file has 0,0
    src = raw.iloc[:, :36].to_numpy().reshape(-1, 18, 2)
    zero = (src == 0).all(axis=2)
    np.testing.assert_array_equal(np.isnan(xy[..., 0]), zero)
    np.testing.assert_array_equal(np.isnan(xy[..., 1]), zero)
    assert 0 < zero.sum() < zero.size
    np.testing.assert_array_equal(xy[~zero], src[~zero])


def test_real_file_scaled_to_pixels(real_csv, raw):
    df = read_coco18_csv(real_csv, image_size=(640, 480))
    # by name, not position: the 9th/10th header columns are Rwrist_x, RWrist_y
    np.testing.assert_allclose(df["pose2d.r_wrist.x"].iloc[0], raw["Rwrist_x"].iloc[0] * 640)
    np.testing.assert_allclose(df["pose2d.r_wrist.y"].iloc[0], raw["RWrist_y"].iloc[0] * 480)
    values = df[pose2d_columns()].to_numpy()
    assert np.nanmax(values[:, 0::2]) <= 640 and np.nanmax(values[:, 1::2]) <= 480


def test_import_real_file_in_blocks(real_csv, tmp_path):
    ds = import_coco18_csv(real_csv, tmp_path / "ds", fps=10)
    again = read_dataset(tmp_path / "ds")  # validates from disk
    assert again.fingerprint == ds.fingerprint
    assert ds.task == "coco18_csv" and ds.classes == ["stand", "walk", "squat", "wave"]
    assert list(ds.manifest.groups) == ["pose2d"] and ds.manifest.image_size == [1, 1]
    assert ds.n_frames() == 2826
    counts = {c: 0 for c in ds.classes}
    frames = []
    for rid in ds.recording_ids:
        rec = ds.recordings[rid]
        labels = rec.table["label"].unique()
        assert len(labels) == 1 and rid.startswith(labels[0] + "_")  # blocks never mix classes
        assert 50 <= len(rec) < 150
        np.testing.assert_array_equal(np.diff(rec.frames), 1)  # contiguous rows of the file
        counts[labels[0]] += len(rec)
        frames.append(rec.frames)
    assert counts == {"stand": 744, "walk": 722, "squat": 668, "wave": 692}
    np.testing.assert_array_equal(np.concatenate(frames), np.arange(2826))
    assert [r.frames for r in ds.manifest.recordings if r.id.startswith("stand")] == [100] * 6 + [144]
    assert ds.feature_groups("2d")["pose2d"] == pose2d_columns()
    with pytest.raises(ValueError, match=r"needs groups \['depth'\]"):
        ds.feature_groups("3d")
    with pytest.raises(FileExistsError):
        import_coco18_csv(real_csv, tmp_path / "ds", fps=10)


def test_block_ids_cut_runs_and_merge_short_tails():
    labels = np.array(["a"] * 130 + ["b"] * 160 + ["a"] * 30 + ["c"] * 200)
    ids = block_ids(labels, 100)
    sizes = np.bincount(ids)
    assert list(sizes) == [130, 100, 60, 30, 100, 100]
    assert (np.diff(ids) >= 0).all()
    assert all(len(set(labels[ids == b])) == 1 for b in range(len(sizes)))


def _write(path, header=HEADER, rows=None):
    rows = (
        rows
        if rows is not None
        else [
            ",".join(["0.5"] * 36 + ["stand"]),
            ",".join(["0.25"] * 36 + ["stand"]),
            ",".join(["0.75"] * 36 + ["wave"]),
        ]
    )
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def test_header_mapped_by_name_in_any_order_and_spelling(tmp_path):
    names = HEADER.split(",")[:-1]
    values = [f"{0.01 * (i + 1):.2f}" for i in range(36)]
    order = np.random.default_rng(0).permutation(36)
    spelled = [n.replace("R", "right_", 1) if n.startswith("R") else n.upper() for n in names]
    header = ",".join(["Label"] + [spelled[i] for i in order])
    path = _write(tmp_path / "shuffled.csv", header, [",".join(["squat"] + [values[i] for i in order])])
    df = read_coco18_csv(path)
    np.testing.assert_allclose(df[pose2d_columns()].to_numpy()[0], np.array(values, dtype=float))
    assert df["label"].tolist() == ["squat"]


def test_single_zero_is_a_coordinate_both_zero_is_missing(tmp_path):
    row = ["0.5"] * 36
    row[0] = "0"  # nose x on the left border: kept
    row[2:4] = ["0", "0.00"]  # neck 0,0: missing
    df = read_coco18_csv(_write(tmp_path / "z.csv", rows=[",".join(row + ["stand"])]), image_size=(10, 20))
    assert df["pose2d.nose.x"].iloc[0] == 0 and df["pose2d.nose.y"].iloc[0] == 10
    assert np.isnan(df["pose2d.neck.x"].iloc[0]) and np.isnan(df["pose2d.neck.y"].iloc[0])


@pytest.mark.parametrize(
    "header, message",
    [
        (HEADER.replace("LEar_y", "tail_y"), r"header 'tail_y' \(column 36\) is not a COCO-18 joint"),
        (
            HEADER.replace("REar_x", "RShoulder_x"),
            r"headers 'Rshoulder_x' and 'RShoulder_x' both mean "
            r"pose2d.r_shoulder.x",
        ),
        (HEADER.replace(",class", ""), r"no label column"),
        (HEADER.replace("LEar_y,", "").replace("LEar_x,", ""), r"no column for \['pose2d.l_ear.x'"),
    ],
)
def test_bad_header_names_file_and_header(tmp_path, header, message):
    path = tmp_path / "bad_header.csv"
    n = len(header.split(","))
    path.write_text(header + "\n" + ",".join(["0.5"] * (n - 1) + ["stand"]) + "\n")
    with pytest.raises(Coco18CsvError, match="bad_header.csv: " + message):
        read_coco18_csv(path)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda r: r[:-6] + ",0.5,stand", r"line 3 has 38 fields, the header has 37"),
        (lambda r: r.split(",", 1)[1], r"line 3 has 36 fields"),
        (lambda r: "abc" + r[4:], r"line 3: column 'nose_x' value 'abc' is not a number"),
        (lambda r: r.replace("0.25,0.25", "0.25,nan", 1), r"line 3: column 'nose_y' value 'nan' is not a number"),
        (lambda r: r.replace("0.25", "", 1), r"line 3: column 'nose_x' value '' is not a number"),
        (lambda r: "1.5" + r[4:], r"line 3: column 'nose_x' value '1.5' is outside \[0, 1\]"),
        (lambda r: r[: -len("stand")], r"line 3: empty label"),
        (lambda r: "", r"line 3 has 1 fields"),
    ],
)
def test_bad_rows_name_file_and_line(tmp_path, edit, message):
    rows = [",".join(["0.5"] * 36 + ["stand"]), ",".join(["0.25"] * 36 + ["stand"]), ",".join(["0.75"] * 36 + ["wave"])]
    rows[1] = edit(rows[1])
    with pytest.raises(Coco18CsvError, match="bad_rows.csv: " + message):
        read_coco18_csv(_write(tmp_path / "bad_rows.csv", rows=rows))


def test_import_arguments_are_checked(tmp_path):
    path = _write(tmp_path / "ok.csv")
    with pytest.raises(ValueError, match="block_frames"):
        import_coco18_csv(path, tmp_path / "ds", block_frames=0, fps=10)
    with pytest.raises(ValueError, match="fps"):
        import_coco18_csv(path, tmp_path / "ds", fps=0)
    with pytest.raises(ValueError, match="image_size"):
        import_coco18_csv(path, tmp_path / "ds", fps=10, image_size=(640, -1))
    assert not (tmp_path / "ds").exists()
    ds = import_coco18_csv(path, tmp_path / "ds", block_frames=1, fps=10, image_size=(640, 480))
    assert ds.recording_ids == ["stand_000", "stand_001", "wave_000"] and ds.manifest.image_size == [640, 480]
    assert ds.recordings["wave_000"].table["pose2d.nose.y"].iloc[0] == pytest.approx(0.75 * 480)
    np.testing.assert_allclose(ds.recordings["stand_001"].table["time"], [0.1])  # frame 1 at 10 fps


def test_cli_import_csv_asks_for_the_frame_rate_then_imports(real_csv, tmp_path, capsys):
    from har_utils.cli import main

    assert main(["import-csv", str(real_csv), str(tmp_path / "no_fps")]) == 2
    err = capsys.readouterr().err
    assert "does not record its frame rate; pass --fps" in err and str(real_csv) in err
    assert not (tmp_path / "no_fps").exists()
    assert main(["import-csv", str(real_csv), str(tmp_path / "ds"), "--fps", "10"]) == 0
    from har_utils.core.dataset import read_dataset

    assert read_dataset(tmp_path / "ds").manifest.fps == 10

"""The pose-CSV importer on real Reach-to-Grasp files (a few of them) and on hostile copies made in tmp_path."""

from __future__ import annotations

import gzip
import shutil

import numpy as np
import pandas as pd
import pytest

from har_utils.cli import main
from har_utils.core.dataset import read_dataset
from har_utils.core.features import hands2d_columns, hands2d_conf_columns, joint_of, resolve_feature_set
from har_utils.core.skeleton import HAND_JOINTS
from har_utils.importers.pose_csv import PoseCsvError, import_pose_csv, parse_header, read_pose_csv

CLEAN = "P1/P1_S_01.csv.gz"  # time stamps increase throughout
REPEATED_LAST = "P1/P1_L_01.csv.gz"  # the last row repeats the time stamp before it (152 of the 214 files do)
CLOCK_JUMP = "P4/P4_S_07.csv.gz"  # the last row's time is -1.6e9 (another clock)


@pytest.fixture(scope="module")
def rtg(shared_data):
    folder = shared_data / "reach_to_grasp"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    return folder


@pytest.fixture(scope="module")
def raw(rtg):
    return pd.read_csv(rtg / CLEAN)


@pytest.fixture
def small(raw, tmp_path):
    """The clean file's first 20 rows as plain text lines (header first), to edit into hostile copies."""
    lines = (raw.head(20).to_csv(index=False)).splitlines()

    def write(lines_, name="bad.csv"):
        path = tmp_path / name
        path.write_text("\n".join(lines_) + "\n")
        return path

    return lines, write


# ----------------------------------------------------------------------------- the real files


def test_real_file_joints_by_name_missing_as_nan_and_time_kept(rtg, raw):
    r = read_pose_csv(rtg / CLEAN)
    assert len(r.frames) == len(raw) == 304 and r.frames[0] == 0
    np.testing.assert_array_equal(r.time, raw["Time"].to_numpy())
    names = {(j.kind, j.name): j.source for j in r.header.joints}
    assert names["pose2d", "r_shoulder"] == "RShoulder" and names["pose2d_extra", "mid_hip"] == "MidHip"
    assert names["hands2d", "r_hand_wrist"] == "RPalmBase" and names["hands2d", "l_pinky_tip"] == "LPinky4FingerTip"
    assert names["hands2d", "r_thumb_mcp"] == "RThumb2Knuckles" and names["hands2d", "r_index_pip"] == "RIndex2PIP"
    # the file lists each hand in OpenPose's order, which is HAND_JOINTS' order (left hand first in the file)
    hand_order = [j.name for j in r.header.joints if j.kind == "hands2d"]
    assert hand_order == list(HAND_JOINTS[21:]) + list(HAND_JOINTS[:21])
    src = raw.iloc[:, 1:].to_numpy().reshape(len(raw), -1, 3)
    zero = (src == 0).all(axis=2)
    assert 0 < zero.sum() < zero.size
    np.testing.assert_array_equal(np.isnan(r.xy).all(axis=2), zero)  # 0,0,0 -> NaN, nothing else
    np.testing.assert_array_equal(np.isnan(r.xy).any(axis=2), zero)
    np.testing.assert_array_equal(r.xy[~zero], src[..., :2][~zero])
    assert (r.conf[zero] == 0).all()
    np.testing.assert_allclose(r.conf[~zero], np.clip(src[..., 2][~zero], 0, 1))


def test_a_time_stamp_that_does_not_increase_is_an_error_or_dropped_and_listed(rtg):
    with pytest.raises(
        PoseCsvError,
        match=r"P1_L_01\.csv\.gz: line 309: column 'Time': time 5\.37338 repeats "
        r"5\.37338 \(line 308\)",
    ):
        read_pose_csv(rtg / REPEATED_LAST)
    with pytest.raises(
        PoseCsvError,
        match=r"P4_S_07\.csv\.gz: line 332: column 'Time': time -1605515900\.0 goes "
        r"back from 5\.472471 \(line 331\)",
    ):
        read_pose_csv(rtg / CLOCK_JUMP)
    r = read_pose_csv(rtg / CLOCK_JUMP, time_faults="drop")
    assert len(r.frames) == 330 and r.frames[-1] == 329 and r.dropped[0]["line"] == 332
    assert (np.diff(r.time) > 0).all()


@pytest.fixture(scope="module")
def imported(rtg, tmp_path_factory):
    files = [rtg / f for f in (CLEAN, REPEATED_LAST, "P2/P2_S_01.csv.gz")]
    out = tmp_path_factory.mktemp("pose_csv") / "ds"
    return import_pose_csv(files, out, operator_regex=r"^(P\d+)_", time_faults="drop")


def test_import_real_files_groups_operators_measured_fps_and_manifest_notes(imported):
    ds = read_dataset(imported.path, require_labels=False)
    assert ds.recording_ids == ["P1_S_01", "P1_L_01", "P2_S_01"]
    assert [ds.operator_of(r) for r in ds.recording_ids] == ["P1", "P1", "P2"]
    assert ds.manifest.groups["hands2d"] == hands2d_columns() and len(hands2d_columns()) == 84
    assert ds.manifest.groups["hands2d_conf"] == hands2d_conf_columns()
    assert ds.manifest.groups["pose2d_extra"] == ["pose2d_extra.mid_hip.x", "pose2d_extra.mid_hip.y"]
    extra = ds.manifest.extra
    assert "mid_hip" in extra["extra_joints"] and "kept" in extra["extra_joints"]
    assert "nose" in extra["absent_coco18_joints"] and "r_wrist" not in extra["absent_coco18_joints"]
    assert extra["absent_hand_points"] == [] and 0.01 < extra["missing_joint_fraction"] < 0.3
    t = ds.recordings["P1_S_01"].table
    assert t["pose2d.nose.x"].isna().all() and (t["pose2d_conf.nose"] == 0).all()
    # the fps is measured from the time stamps (about 60 in this data) and the manifest says so
    intervals = np.concatenate([np.diff(r.table["time"].to_numpy()) for r in ds.recordings.values()])
    assert ds.manifest.fps == pytest.approx(1 / np.median(intervals)) and 55 < ds.manifest.fps < 65
    assert extra["time"]["fps"].startswith("measured")
    assert extra["time"]["dropped_rows"] == {
        "P1_L_01": [{"line": 309, "time": 5.37338, "why": "repeats the time stamp before it"}]
    }
    assert len(ds.recordings["P1_L_01"]) == 307
    assert resolve_feature_set("2d_hands", ds.manifest.groups).keys() == {"pose2d", "hands2d"}
    assert len(resolve_feature_set("hands2d", ds.manifest.groups)["hands2d"]) == 84


def test_gzipped_and_plain_files_give_the_same_dataset_and_extra_joints_can_be_dropped(rtg, tmp_path):
    plain = tmp_path / "P1_S_01.csv"
    with gzip.open(rtg / CLEAN, "rb") as src, open(plain, "wb") as dst:
        shutil.copyfileobj(src, dst)
    a = import_pose_csv(rtg / CLEAN, tmp_path / "a")
    b = import_pose_csv(plain, tmp_path / "b", extra_joints="drop")
    ta, tb = a.recordings["P1_S_01"].table, b.recordings["P1_S_01"].table
    pd.testing.assert_frame_equal(ta.drop(columns=[c for c in ta if c.startswith("pose2d_extra")]), tb)
    assert "pose2d_extra" not in b.manifest.groups and "dropped" in b.manifest.extra["extra_joints"]
    assert b.manifest.extra["joints"]["MidHip"] == "dropped"


# ----------------------------------------------------------------------------- hostile files


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda h, rows: (
                h.replace(",Neck.y", ""),
                [r.split(",", 2)[0] + "," + r.split(",", 2)[1] + "," + r.split(",", 3)[3] for r in rows],
            ),
            r"bad\.csv: joint 'Neck' has 'Neck\.x', 'Neck\.prob' but no y column",
        ),
        (
            lambda h, rows: (h.replace("RShoulder.x", "RShoulder_x"), rows),
            r"bad\.csv: column 5 'RShoulder_x' spells its axis with '_' but column 'Neck\.x' with '\.'",
        ),
        (
            lambda h, rows: (
                h.replace("LElbow.x", "Left Shoulder.x")
                .replace("LElbow.y", "Left Shoulder.y")
                .replace("LElbow.prob", "Left Shoulder.prob"),
                rows,
            ),
            r"joints 'LShoulder' and 'Left Shoulder' both mean pose2d\.l_shoulder",
        ),
        (
            lambda h, rows: (h.replace("RWrist.prob", "RWrist.prob,RWrist.prob"), [r + ",0.5" for r in rows]),
            r"columns 'RWrist\.prob' and 'RWrist\.prob' \(columns 13 and 14\) are both the conf of joint 'RWrist'",
        ),
        (lambda h, rows: (h + ",label", [r + ",reach" for r in rows]), r"column 152 'label' is neither a time column"),
        (
            lambda h, rows: (h.replace("RElbow.prob", "RElbow.visibility"), rows),
            r"column 10 'RElbow\.visibility' is neither",
        ),
    ],
)
def test_hostile_headers_are_refused_naming_file_and_column(small, edit, message):
    lines, write = small
    header, rows = edit(lines[0], lines[1:])
    with pytest.raises(PoseCsvError, match=message):
        read_pose_csv(write([header, *rows]))


def _cell(lines, row, col, value):
    cells = lines[row].split(",")
    cells[col] = value
    out = list(lines)
    out[row] = ",".join(cells)
    return out


@pytest.mark.parametrize(
    "row, col, value, message",
    [
        (5, 4, "abc", r"bad\.csv: line 6: column 'RShoulder\.x' \(column 5\) is 'abc', not a finite number"),
        (7, 2, "", r"bad\.csv: line 8: column 'Neck\.y' \(column 3\) is empty"),
        (3, 1, "nan", r"line 4: column 'Neck\.x' \(column 2\) is 'nan', not a finite number"),
        (3, 1, "inf", r"line 4: column 'Neck\.x' \(column 2\) is 'inf', not a finite number"),
        (9, 3, "87", r"line 10: column 'Neck\.prob' = 87 is not a confidence in \[0, 1\] \(in percent\?\)"),
        (4, 0, "0.0001", r"line 5: column 'Time': time 0\.0001 goes back from 0\.31575155 \(line 4\)"),
    ],
)
def test_hostile_cells_are_refused_naming_file_line_and_column(small, row, col, value, message):
    lines, write = small
    with pytest.raises(PoseCsvError, match=message):
        read_pose_csv(write(_cell(lines, row, col, value)))


def test_a_ragged_row_names_its_line(small):
    lines, write = small
    bad = list(lines)
    bad[6] += ",1,2"
    with pytest.raises(PoseCsvError, match=r"bad\.csv: .*line 7"):
        read_pose_csv(write(bad))


def test_a_broken_gzip_file_is_named(rtg, tmp_path):
    blob = (rtg / CLEAN).read_bytes()
    for name, data in (
        ("not_gzip.csv.gz", b"Time,Neck.x\n"),
        ("cut.csv.gz", blob[: len(blob) // 2]),
        ("garbled.csv.gz", blob[:20] + bytes(200) + blob[220:]),
    ):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(PoseCsvError, match=rf"{name}: not a readable CSV"):
            read_pose_csv(tmp_path / name)


def test_all_zero_joints_missing_and_a_file_without_any_joint_refused(small):
    lines, write = small
    header = lines[0].split(",")
    # one joint never found: NaN with confidence 0 throughout, not a joint at the image corner
    at = header.index("RElbow.x")
    never = (at, at + 1, at + 2)
    rows = [",".join("0" if i in never else c for i, c in enumerate(r.split(","))) for r in lines[1:]]
    r = read_pose_csv(write([lines[0], *rows]))
    j = [k for k, jc in enumerate(r.header.joints) if jc.name == "r_elbow"][0]
    assert np.isnan(r.xy[:, j]).all() and (r.conf[:, j] == 0).all()
    # no joint in any frame: refused (no person in view, or the wrong file)
    empty = [r.split(",")[0] + ",0" * (len(header) - 1) for r in lines[1:]]
    with pytest.raises(PoseCsvError, match=r"bad\.csv: no joint is found in any of its 20 frames"):
        read_pose_csv(write([lines[0], *empty]))


def test_without_time_column_fps_is_required_and_without_prob_confidence_is_one(small, tmp_path):
    lines, write = small
    header = lines[0].split(",")
    keep = [i for i, h in enumerate(header) if h != "Time" and not h.endswith(".prob")]
    path = write([",".join(r.split(",")[i] for i in keep) for r in lines], "P7_S_01.csv")
    with pytest.raises(ValueError, match=r"P7_S_01\.csv: the files have no time column.*pass fps"):
        import_pose_csv(path, tmp_path / "no_fps")
    assert not (tmp_path / "no_fps").exists()
    ds = import_pose_csv(path, tmp_path / "ds", fps=30)
    t = ds.recordings["P7_S_01"].table
    np.testing.assert_allclose(t["time"], np.arange(20) / 30)
    found = t["pose2d.neck.x"].notna()
    assert (t.loc[found, "pose2d_conf.neck"] == 1).all() and (t.loc[~found, "pose2d_conf.neck"] == 0).all()
    assert "no confidence columns" in ds.manifest.extra["confidence"]


def test_files_that_disagree_are_refused_and_nothing_is_written(small, rtg, tmp_path):
    lines, write = small
    header = lines[0].split(",")
    drop = {i for i, h in enumerate(header) if h.startswith("MidHip")}
    fewer = write([",".join(c for i, c in enumerate(r.split(",")) if i not in drop) for r in lines], "P9_S_01.csv")
    with pytest.raises(
        PoseCsvError,
        match=r"P9_S_01\.csv: its joints differ from .*P1_S_01\.csv\.gz's: lacks "
        r"\['pose2d_extra\.mid_hip'\]",
    ):
        import_pose_csv([rtg / CLEAN, fewer], tmp_path / "out")
    assert not (tmp_path / "out").exists() and list(tmp_path.glob("*out*")) == []
    bad = write(_cell(lines, 3, 5, "x"), "P9_S_02.csv")
    with pytest.raises(PoseCsvError, match=r"P9_S_02\.csv: line 4: column 'RShoulder\.y'"):
        import_pose_csv([rtg / CLEAN, bad], tmp_path / "out")
    assert not (tmp_path / "out").exists()
    twice = tmp_path / "again"
    twice.mkdir()
    shutil.copy(rtg / CLEAN, twice / "P1_S_01.csv.gz")
    with pytest.raises(PoseCsvError, match=r"would both be recording 'P1_S_01'"):
        import_pose_csv([rtg / CLEAN, twice], tmp_path / "out")


def test_operator_regex_that_does_not_match_names_the_file(rtg, tmp_path):
    with pytest.raises(PoseCsvError, match=r"P1_S_01\.csv\.gz: recording id 'P1_S_01' does not match operator_regex"):
        import_pose_csv(rtg / CLEAN, tmp_path / "out", operator_regex=r"^(Q\d+)_")


def test_hand_names_in_mediapipe_and_openpose_spellings():
    header = [
        "t",
        "right_thumb_cmc_x",
        "right_thumb_cmc_y",
        "RIGHT_INDEX_FINGER_TIP_x",
        "RIGHT_INDEX_FINGER_TIP_y",
        "LThumbTip_x",
        "LThumbTip_y",
        "left_pinky_1_x",
        "left_pinky_1_y",
        "LWrist0_x",
        "LWrist0_y",
        "Nose_x",
        "Nose_y",
        "RBigToe_x",
        "RBigToe_y",
    ]
    h = parse_header(header)
    assert h.time == 0 and h.spelling == "_"
    assert [(j.kind, j.name) for j in h.joints] == [
        ("hands2d", "r_thumb_cmc"),
        ("hands2d", "r_index_tip"),
        ("hands2d", "l_thumb_tip"),
        ("hands2d", "l_pinky_mcp"),
        ("hands2d", "l_hand_wrist"),
        ("pose2d", "nose"),
        ("pose2d_extra", "r_big_toe"),
    ]
    # a hand column names its point, never the body's wrist (importance groups columns by it)
    assert joint_of("hands2d.r_thumb_cmc.x") == "r_thumb_cmc"
    assert joint_of("hands2d_conf.r_hand_wrist") == "r_hand_wrist"
    assert joint_of("pose2d.r_wrist.y") == "r_wrist"


# ----------------------------------------------------------------------------- the command line


def test_cli_imports_and_reports_a_bad_file_in_one_line(rtg, small, tmp_path, capsys):
    out = tmp_path / "ds"
    assert (
        main(
            [
                "import-pose-csv",
                str(rtg / CLEAN),
                str(rtg / CLOCK_JUMP),
                str(out),
                "--operator-regex",
                r"^(P\d+)_",
                "--time-faults",
                "drop",
            ]
        )
        == 0
    )
    assert "2 recordings" in capsys.readouterr().out.replace("recordings=2", "2 recordings")
    assert read_dataset(out, require_labels=False).manifest.extra["time"]["n_dropped_rows"] == 1
    assert main(["import-pose-csv", str(rtg / CLOCK_JUMP), str(tmp_path / "strict")]) == 2
    err = capsys.readouterr().err
    assert "P4_S_07.csv.gz: line 332: column 'Time'" in err and "--time-faults drop" in err
    assert "Traceback" not in err and not (tmp_path / "strict").exists()

"""OpenPose JSON import, proven on real OpenPose output (see ../shared/data/SOURCES.md).

Expected values are computed here independently from the raw JSON with the index
list SOURCES.md gives, never by calling the code under test twice.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from har_utils.cli import main
from har_utils.core.dataset import DatasetError, read_dataset
from har_utils.core.labels import SegmentsError
from har_utils.core.skeleton import JOINT_INDEX
from har_utils.importers.openpose import import_openpose
from har_utils.perception.openpose_json import OpenPoseError, read_openpose_folder
from har_utils.perception.operator import OperatorRule, OperatorTracker, choose_operator
from shared_data import SHARED_DATA

# The real data folder beside the checkout (as in conftest.py); HAR_SHARED_DATA moves it.
DATA = SHARED_DATA / "openpose_json"
ASSEMBLY = "assembly_lab_testo1"
BODY25_KEEP = [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]  # from SOURCES.md
NECK = JOINT_INDEX["neck"]


def clip(name: str) -> Path:
    path = DATA / name
    if not path.is_dir():
        pytest.skip(f"real OpenPose output not found at {path}")
    return path


def raw_people(path: Path) -> list[np.ndarray]:
    """People of one file as (25, 3) arrays straight from the JSON."""
    doc = json.loads(path.read_text())
    return [np.asarray(p["pose_keypoints_2d"], dtype=float).reshape(-1, 3) for p in doc["people"]]


def expected_coco18(raw: np.ndarray) -> np.ndarray:
    out = raw[BODY25_KEEP].copy()
    out[:, 2] = np.minimum(out[:, 2], 1.0)
    out[(out[:, 2] == 0) | ((out[:, 0] == 0) & (out[:, 1] == 0))] = np.nan
    return out


@pytest.fixture(scope="module")
def assembly():
    return read_openpose_folder(clip(ASSEMBLY), image_size=(1920, 1080))


@pytest.fixture(scope="module")
def assembly_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("import") / "testo1"
    return import_openpose(clip(ASSEMBLY), out, task="assembly", operator="op1", image_size=(1920, 1080))


# ----------------------------------------------------------------------------- reading real output


def test_frame_order_is_numeric_for_unpadded_names(assembly):
    assert len(assembly) == 2280
    assert np.array_equal(assembly.frames, np.arange(2280))
    assert assembly.files[9:12] == ("9_keypoints.json", "10_keypoints.json", "11_keypoints.json")
    assert sorted(assembly.files)[:3] == ["0_keypoints.json", "1000_keypoints.json", "1001_keypoints.json"]


def test_frame_order_for_padded_names():
    seq = read_openpose_folder(clip("multi_person_standing_2"))
    assert np.array_equal(seq.frames, np.arange(240))
    assert seq.files[12] == "standing_2_000000000012_keypoints.json"


@pytest.mark.parametrize("name", [ASSEMBLY, "multi_person_sleeping_3"])
def test_every_person_matches_the_raw_json(name):
    folder = clip(name)
    seq = read_openpose_folder(folder)
    assert seq.layout == "BODY_25"
    kp = seq.coco18()
    for t, file in enumerate(seq.files):
        people = raw_people(folder / file)
        assert seq.people_count[t] == len(people), file
        for k, raw in enumerate(people):
            np.testing.assert_array_equal(kp[seq.offsets[t] + k], expected_coco18(raw), err_msg=file)


def test_joint_mapping_body25_to_coco18(assembly, assembly_dataset):
    folder = clip(ASSEMBLY)
    table = assembly_dataset.recordings[ASSEMBLY].table
    # A one-person frame (after the first few) where r_wrist (BODY_25 4), MidHip (8), l_hip (12)
    # and l_ear (18) were all detected.
    for t, file in enumerate(assembly.files[30:], start=30):  # noqa: B007 (t is read after the break)
        people = raw_people(folder / file)
        if len(people) == 1 and (people[0][[4, 8, 12, 18], 2] > 0).all():
            raw = people[0]
            break
    row = table.iloc[t]
    assert row["pose2d.r_wrist.x"] == pytest.approx(raw[4, 0]) and row["pose2d.r_wrist.y"] == pytest.approx(raw[4, 1])
    assert row["pose2d.l_hip.x"] == pytest.approx(raw[12, 0]) and row["pose2d.l_hip.y"] == pytest.approx(raw[12, 1])
    assert row["pose2d.l_hip.x"] != pytest.approx(raw[8, 0])  # not MidHip
    assert row["pose2d.l_ear.x"] == pytest.approx(raw[18, 0])
    assert row["pose2d_conf.r_wrist"] == pytest.approx(min(raw[4, 2], 1.0))


def test_missing_joints_and_empty_frames_are_nan(assembly, assembly_dataset):
    table = assembly_dataset.recordings[ASSEMBLY].table
    empty = np.flatnonzero(assembly.people_count == 0)
    assert len(empty) == 27  # frames 4-20 and 908-917 of this clip
    position_cols = [c for c in table.columns if c.startswith("pose2d.")]
    conf_cols = [c for c in table.columns if c.startswith("pose2d_conf.")]
    assert table.iloc[empty][position_cols].isna().all().all()
    assert (table.iloc[empty][conf_cols] == 0).all().all()  # not found = confidence 0 in the dataset
    # Frame 2's only person lacks l_wrist (BODY_25 7 is 0,0,0): NaN position and confidence, not 0.
    assert assembly.people_count[2] == 1
    assert np.isnan(assembly.people(2)[0, 7]).all()
    # OpenPose confidences overshoot 1 (1.00886 at frame 41); they are clipped into [0, 1].
    raw = raw_people(clip(ASSEMBLY) / "41_keypoints.json")[0]
    assert raw[3, 2] > 1 and assembly.people(41)[0, 3, 2] == 1.0


def test_pixel_and_normalised_coordinates(tmp_path):
    pixels = read_openpose_folder(clip(ASSEMBLY))
    assert not pixels.normalised and pixels.units == "pixels"
    assert np.nanmax(pixels.keypoints[..., 0]) > 1000
    folder = clip("multi_person_standing_2")
    norm = read_openpose_folder(folder)
    assert norm.normalised and norm.units == "normalised" and norm.image_size is None
    assert np.nanmax(norm.keypoints[..., :2]) <= 1
    scaled = read_openpose_folder(folder, image_size=(640, 480))
    assert scaled.normalised and scaled.units == "pixels"
    raw = raw_people(folder / norm.files[0])[0]
    np.testing.assert_allclose(scaled.people(0)[0, 1, :2], raw[1, :2] * [640, 480])

    kept = import_openpose(folder, tmp_path / "norm", task="t")
    assert kept.manifest.image_size is None and kept.manifest.extra["pose2d_units"] == "normalised"
    assert "normalised" in kept.manifest.description
    px = import_openpose(folder, tmp_path / "px", task="t", image_size=(640, 480))
    assert px.manifest.image_size == [640, 480] and px.manifest.extra["pose2d_units"] == "pixels"
    assert px.manifest.extra["source"]["normalised_in_files"] is True


def test_normalised_and_image_size_mistakes_are_errors():
    with pytest.raises(OpenPoseError, match=r"assembly_lab_testo1/\d+_keypoints\.json: joint .* outside \[0, 1\]"):
        read_openpose_folder(clip(ASSEMBLY), normalised=True)
    with pytest.raises(OpenPoseError, match=r"_keypoints\.json: joint .* lies outside the image_size \[512, 424\]"):
        read_openpose_folder(clip(ASSEMBLY), image_size=(512, 424))
    forced = read_openpose_folder(clip("multi_person_standing_2"), normalised=False)
    assert not forced.normalised and forced.units == "pixels"
    with pytest.raises(ValueError, match="image_size must be"):
        read_openpose_folder(clip(ASSEMBLY), image_size=(1920.5, 1080))


# ----------------------------------------------------------------------------- the operator on real clips


def neck_jumps(pose: np.ndarray) -> np.ndarray:
    """Neck moves between consecutive frames where the operator (and its neck) was seen in both."""
    neck = pose[:, NECK, :2]
    step = np.linalg.norm(np.diff(neck, axis=0), axis=1)
    return step[~np.isnan(step)]


def test_operator_on_assembly_clip(assembly):
    pose = assembly.operator_pose()
    choice = choose_operator(assembly.coco18(), assembly.offsets)
    has_people = assembly.people_count > 0
    assert (choice.person >= 0).sum() >= 0.98 * has_people.sum()
    assert neck_jumps(pose).max() < 200  # px; the second "person" (a fragment at x~22) is ~800 px away
    several = np.flatnonzero(assembly.people_count > 1)
    assert len(several) == 12
    n_present = (~np.isnan(assembly.coco18()[..., 0])).sum(axis=1)
    for t in several:  # the whole body, never the 3-15 joint fragments around it
        assert choice.person[t] >= 0
        a, b = assembly.offsets[t], assembly.offsets[t + 1]
        others = np.delete(np.arange(a, b), choice.person[t] - a)
        assert n_present[choice.person[t]] > n_present[others].max()


def test_operator_on_two_person_clip():
    seq = read_openpose_folder(clip("multi_person_standing_2"))
    kp = seq.coco18()
    choice = choose_operator(kp, seq.offsets)
    assert (choice.person >= 0).all() and choice.acquired.sum() == 1
    assert neck_jumps(seq.operator_pose()).max() < 0.1  # the two people's necks are >= 0.13 apart
    present = ~np.isnan(kp[..., 0])
    area = np.array([np.ptp(p[m, 0]) * np.ptp(p[m, 1]) for p, m in zip(kp, present)])
    two = np.flatnonzero(seq.people_count == 2)
    assert len(two) == 180
    for t in two:  # the near (larger) person all the way, although OpenPose lists them in either order
        a = seq.offsets[t]
        assert choice.person[t] == a + int(np.argmax(area[a : a + 2]))


def test_operator_ignores_fragments_on_noisy_clip():
    seq = read_openpose_folder(clip("multi_person_sleeping_3"))
    kp = seq.coco18()
    choice = choose_operator(kp, seq.offsets)
    n_present = (~np.isnan(kp[..., 0])).sum(axis=1)
    checked = 0
    for t in np.flatnonzero(seq.people_count > 1):
        n = n_present[seq.offsets[t] : seq.offsets[t + 1]]
        if n.max() >= 8 and np.sort(n)[-2] <= 4:  # one whole body among arm/leg fragments
            checked += 1
            assert n_present[choice.person[t]] == n.max(), f"frame {seq.frames[t]} follows a fragment"
    assert checked >= 50
    assert choice.acquired.sum() == 1
    assert neck_jumps(seq.operator_pose()).max() < 0.25


def test_operator_on_mostly_empty_clip():
    seq = read_openpose_folder(clip("multi_person_sleeping_2"))
    choice = choose_operator(seq.coco18(), seq.offsets)
    assert (seq.people_count == 0).sum() == 256
    assert (choice.person[seq.people_count == 0] == -1).all()
    # Every acquisition follows more than max_missing frames without the operator.
    seen = np.flatnonzero(choice.person >= 0)
    for t in np.flatnonzero(choice.acquired)[1:]:
        assert t - seen[seen < t].max() > OperatorRule().max_missing


@pytest.mark.parametrize(
    "name, rule",
    [
        ("multi_person_sleeping_3", None),  # fragments around a body
        ("multi_person_sleeping_2", None),  # long empty stretches: re-acquisitions
        ("multi_person_standing_2", OperatorRule(max_missing=2, max_step=0.05)),  # a tight gate: tracks lost, retaken
    ],
)
def test_the_live_tracker_steps_to_the_whole_recording_choice(name, rule):
    """har live steps OperatorTracker one frame at a time; extraction runs choose_operator over the
    recording: the same person and the same acquisitions in every frame of a real multi-person clip."""
    seq = read_openpose_folder(clip(name))
    kp = seq.coco18()
    whole = choose_operator(kp, seq.offsets, rule)
    tracker = OperatorTracker(kp.shape[1], rule)
    stepped = [tracker.step(kp[seq.offsets[t] : seq.offsets[t + 1]]) for t in range(len(seq.offsets) - 1)]
    person = np.array([seq.offsets[t] + k if k >= 0 else -1 for t, (k, _) in enumerate(stepped)])
    np.testing.assert_array_equal(person, whole.person)
    np.testing.assert_array_equal([acq for _, acq in stepped], whole.acquired)
    # not a trivial clip: frames where the operator is lost or several people are seen
    assert (whole.person == -1).sum() >= 8 and (whole.acquired.sum() >= 5 or (seq.people_count > 1).sum() >= 100)
    tracker.reset()  # a new stream starts without an operator
    first = int(np.argmax(whole.acquired))  # where the clip's first track starts
    for t in range(first):
        tracker.step(kp[seq.offsets[t] : seq.offsets[t + 1]])
    a, b = seq.offsets[first], seq.offsets[first + 1]
    assert tracker.step(kp[a:b]) == (whole.person[first] - a, True)
    with pytest.raises(ValueError, match=r"not \(P, 18, >=2\) keypoints"):
        tracker.step(np.zeros((1, 25, 3)))


# ----------------------------------------------------------------------------- the operator, constructed cases


def write_clip(folder: Path, frames: list[list[np.ndarray]]) -> Path:
    """OpenPose-style files, one per frame, for people given as (25, 3) arrays with NaN = missing."""
    folder.mkdir()
    for t, people in enumerate(frames):
        flat = [np.nan_to_num(p, nan=0.0).ravel().round(3).tolist() for p in people]
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": f} for f in flat]}
        (folder / f"{t}_keypoints.json").write_text(json.dumps(doc))
    return folder


def real_operator_poses(n: int, start: int = 300) -> list[np.ndarray]:
    """n consecutive one-person BODY_25 poses from the assembly clip (raw, 0 = missing)."""
    folder = clip(ASSEMBLY)
    poses = [raw_people(folder / f"{t}_keypoints.json") for t in range(start, start + n)]
    assert all(len(p) == 1 for p in poses)
    return [p[0] for p in poses]


def scaled_copy(pose: np.ndarray, scale: float, shift: tuple[float, float]) -> np.ndarray:
    out = pose.copy()
    seen = out[:, 2] > 0
    centre = out[seen, :2].mean(axis=0)
    out[seen, :2] = (out[seen, :2] - centre) * scale + centre + shift
    return out


def test_larger_person_walking_in_does_not_take_over(tmp_path):
    ops = real_operator_poses(60)
    frames, truth = [], []
    for t, op in enumerate(ops):
        people = [op]
        if t >= 10:  # walks in from the right, 60 px per frame, stops 700 px beside the operator
            intruder = scaled_copy(ops[(t * 7) % 60], 1.5, (max(700.0, 2400.0 - 60.0 * (t - 10)), 60.0))  # y >= 0
            people = [intruder, op]  # listed first, and larger: both naive rules would take it
        if 30 <= t < 33:
            people = [p for p in people if p is not op]  # the operator is briefly not detected
        frames.append(people)
        truth.append(op if any(p is op for p in people) else None)
    seq = read_openpose_folder(write_clip(tmp_path / "walk_in", frames))
    pose = seq.operator_pose()
    for t, op in enumerate(truth):
        if op is None:
            assert np.isnan(pose[t]).all(), f"frame {t}: the intruder was taken while the operator was away"
        else:
            np.testing.assert_allclose(pose[t], expected_coco18(op.round(3)), err_msg=f"frame {t}")
    # The trap is real: from frame 10 on the intruder (listed first) has the larger box.
    area = [np.ptp(p[:, 0][p[:, 2] > 0]) * np.ptp(p[:, 1][p[:, 2] > 0]) for p in frames[40]]
    assert area[0] > 2 * area[1]


def test_fallback_to_largest_after_max_missing_frames(tmp_path):
    ops = real_operator_poses(40)
    stranger = scaled_copy(ops[0], 1.2, (700.0, 0.0))
    # Alone first (so acquired), then a larger stranger stands beside; the operator leaves at frame 20.
    frames = [[op] for op in ops[:5]] + [[op, stranger] for op in ops[5:20]] + [[stranger]] * 20
    seq = read_openpose_folder(write_clip(tmp_path / "leaves", frames))
    rule = OperatorRule(max_missing=5)
    choice = choose_operator(seq.coco18(), seq.offsets, rule)
    assert (choice.person[:20] == seq.offsets[:20]).all()  # the operator (listed first), not the larger one
    assert (choice.person[20:25] == -1).all()  # missing for max_missing frames ...
    assert (choice.person[25:] == seq.offsets[25:40]).all()  # ... then the stranger is the operator
    assert np.flatnonzero(choice.acquired).tolist() == [0, 25]


def test_operator_rule_and_input_validation():
    with pytest.raises(ValueError, match="invalid OperatorRule"):
        OperatorRule(max_step=0)
    with pytest.raises(ValueError, match="do not describe people per frame"):
        choose_operator(np.zeros((3, 18, 3)), np.array([0, 2]))


# ----------------------------------------------------------------------------- bad input (copies in tmp_path)


def bad_copy(tmp_path: Path, n: int = 6) -> Path:
    folder = tmp_path / "copy"
    folder.mkdir()
    for t in range(n):
        shutil.copy(clip(ASSEMBLY) / f"{t}_keypoints.json", folder)
    return folder


def test_wrong_keypoint_count_names_file_and_count(tmp_path):
    folder = bad_copy(tmp_path)
    doc = json.loads((folder / "3_keypoints.json").read_text())
    doc["people"][0]["pose_keypoints_2d"] = doc["people"][0]["pose_keypoints_2d"][:72]
    (folder / "3_keypoints.json").write_text(json.dumps(doc))
    with pytest.raises(
        OpenPoseError,
        match=r"copy/3_keypoints\.json: person 0 has 72 values .* expected 75 "
        r"\(BODY_25\) or 54 \(COCO\)",
    ):
        read_openpose_folder(folder)


def test_coco_layout_reads_as_is_and_layouts_cannot_mix(tmp_path):
    folder = bad_copy(tmp_path)
    body25 = read_openpose_folder(folder)
    coco = tmp_path / "coco"
    coco.mkdir()
    for f in folder.iterdir():
        doc = json.loads(f.read_text())
        for p in doc["people"]:
            p["pose_keypoints_2d"] = np.asarray(p["pose_keypoints_2d"]).reshape(25, 3)[BODY25_KEEP].ravel().tolist()
        (coco / f.name).write_text(json.dumps(doc))
    seq = read_openpose_folder(coco)
    assert seq.layout == "COCO" and seq.keypoints.shape[1] == 18
    np.testing.assert_array_equal(seq.coco18(), body25.coco18())
    with pytest.raises(
        OpenPoseError,
        match=r"coco/\d_keypoints\.json: person 0 has 54 values \(COCO\) but "
        r"layout='BODY_25' was asked for",
    ):
        read_openpose_folder(coco, layout="BODY_25")
    shutil.copy(clip(ASSEMBLY) / "1_keypoints.json", coco / "1_keypoints.json")
    with pytest.raises(
        OpenPoseError,
        match=r"coco/1_keypoints\.json: person 0 has 75 values \(BODY_25\) but "
        r"earlier files are COCO",
    ):
        read_openpose_folder(coco)


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"version":1.3,"people":[{"pose_keypoints_2d":[1908.5,250.7', r"not valid JSON"),
        ('{"version":1.3}', r"no list field 'people'"),
        ('{"version":1.3,"people":[{"face_keypoints_2d":[]}]}', r"person 0 has no list 'pose_keypoints_2d'"),
        (
            '{"version":1.3,"people":[{"pose_keypoints_2d":' + json.dumps([1.0] * 74 + [None]) + "}]}",
            r"'pose_keypoints_2d' holds None, expected numbers",
        ),
        (
            '{"version":1.3,"people":[{"pose_keypoints_2d":' + json.dumps([1.0] * 74 + [7.0]) + "}]}",
            r"person 0 joint 24 \(r_heel\) is \[1.0, 1.0, 7.0\]; expected .* confidence in \[0, 1\]",
        ),
    ],
)
def test_corrupt_files_name_the_file(tmp_path, content, message):
    folder = bad_copy(tmp_path)
    (folder / "4_keypoints.json").write_text(content)
    with pytest.raises(OpenPoseError, match=r"copy/4_keypoints\.json: " + message):
        read_openpose_folder(folder)


def test_file_name_problems(tmp_path):
    folder = bad_copy(tmp_path)
    shutil.copy(folder / "2_keypoints.json", folder / "cam_02_keypoints.json")
    with pytest.raises(
        OpenPoseError,
        match=r"files '(2|cam_02)_keypoints\.json' and '(2|cam_02)_keypoints\.json' "
        r"both have frame number 2",
    ):
        read_openpose_folder(folder)
    (folder / "cam_02_keypoints.json").rename(folder / "cam_keypoints.json")
    with pytest.raises(OpenPoseError, match=r"cam_keypoints\.json: no frame number"):
        read_openpose_folder(folder)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not OpenPose")
    with pytest.raises(OpenPoseError, match=r"empty: no \*_keypoints\.json files"):
        read_openpose_folder(empty)
    with pytest.raises(OpenPoseError, match="not a folder"):
        read_openpose_folder(tmp_path / "absent")


# ----------------------------------------------------------------------------- import_openpose


def test_import_of_a_folder_where_nobody_was_seen(tmp_path):
    folder = write_clip(tmp_path / "nobody", [[], [], []])
    ds = import_openpose(folder, tmp_path / "ds", task="t")
    table = ds.recordings["nobody"].table
    assert len(table) == 3 and table[ds.manifest.groups["pose2d"]].isna().all().all()
    assert (table[ds.manifest.groups["pose2d_conf"]] == 0).all().all()
    assert ds.manifest.extra["source"]["layout"] is None
    assert ds.manifest.extra["operator_choice"]["frames_with_operator"] == 0


def test_import_without_labels(assembly_dataset):
    ds = assembly_dataset
    assert ds.classes == [] and ds.recording_ids == [ASSEMBLY]
    rec = ds.recordings[ASSEMBLY]
    assert len(rec) == 2280 and rec.operator == "op1"
    assert rec.table["label"].isna().all()
    assert np.allclose(rec.table["time"], np.arange(2280) / 13.0)
    assert list(ds.manifest.groups) == ["pose2d", "pose2d_conf"] and ds.manifest.image_size == [1920, 1080]
    choice = ds.manifest.extra["operator_choice"]
    assert choice["frames_with_people"] == 2253 and choice["frames_with_several_people"] == 12
    pose_cols = [c for c in rec.table.columns if c.startswith("pose2d.")]
    assert choice["frames_with_operator"] == int(rec.table[pose_cols].notna().any(axis=1).sum()) == 2250
    again = read_dataset(ds.path, require_labels=False)  # classes [] with label None is a valid dataset
    assert again.fingerprint == ds.fingerprint
    # an unlabelled import says so and how to add labels (the segments format included)
    with pytest.raises(
        DatasetError,
        match=r"has no labels .*--labels segments.csv.*'start,end,action', frame "
        r"numbers, end inclusive",
    ):
        read_dataset(ds.path)
    with pytest.raises(FileExistsError):
        import_openpose(clip(ASSEMBLY), ds.path, task="assembly")


def test_import_with_segments_file_and_label_array(tmp_path):
    folder = clip("multi_person_standing_2")
    segs = tmp_path / "segments.csv"
    segs.write_text("start,end,action\n0,99,walk\n110,239,stand\n")
    ds = import_openpose(folder, tmp_path / "seg", task="t", labels=segs, gaps="background")
    assert ds.classes == ["walk", "stand", "transition"]
    assert ds.background == ["transition"]  # the gap class is not an action to segment
    labels = ds.recordings["multi_person_standing_2"].table["label"].tolist()
    assert labels == ["walk"] * 100 + ["transition"] * 10 + ["stand"] * 130
    read_dataset(ds.path)  # fully labelled: passes the strict check
    with pytest.raises(SegmentsError, match=r"segments\.csv: frame 100 is in no segment"):
        import_openpose(folder, tmp_path / "seg2", task="t", labels=segs)

    per_frame = np.array(["b"] * 120 + [None] * 20 + ["a"] * 100, dtype=object)
    ds = import_openpose(folder, tmp_path / "arr", task="t", labels=per_frame, recording="run7")
    assert ds.classes == ["b", "a"] and ds.recording_ids == ["run7"]
    assert ds.recordings["run7"].table["label"].isna().sum() == 20
    with pytest.raises(ValueError, match="label 'b' at frame 0 is not one of the classes"):
        import_openpose(folder, tmp_path / "arr2", task="t", labels=per_frame, classes=["a"])
    with pytest.raises(ValueError, match="labels has shape \\(3,\\) but the folder has 240 frames"):
        import_openpose(folder, tmp_path / "arr3", task="t", labels=["a", "b", "a"])
    assert not (tmp_path / "arr2").exists() and not (tmp_path / "arr3").exists()


def _har(*args) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return code, out.getvalue(), err.getvalue()


def test_har_import_openpose_says_the_frame_rate_it_assumed_and_offers_the_gap_option(tmp_path):
    folder = clip("multi_person_standing_2")
    code, out, _ = _har("import-openpose", folder, tmp_path / "assumed", "--task", "t")
    assert code == 0 and "fps 13 (the thesis's Kinect v2 rate, assumed: OpenPose JSON does not record" in out
    assert read_dataset(tmp_path / "assumed", require_labels=False).manifest.extra["time"]["fps"].startswith("the")
    code, out, _ = _har("import-openpose", folder, tmp_path / "given", "--task", "t", "--fps", "30")
    ds = read_dataset(tmp_path / "given", require_labels=False)
    assert code == 0 and "fps 30 (given by --fps)" in out and ds.manifest.fps == 30.0
    assert np.allclose(ds.recordings["multi_person_standing_2"].table["time"][:3], [0, 1 / 30, 2 / 30])

    segs = tmp_path / "segments.csv"
    segs.write_text("start,end,action\n0,99,walk\n110,239,stand\n")
    code, _, err = _har("import-openpose", folder, tmp_path / "gap", "--task", "t", "--labels", segs)
    assert code == 2 and "frame 100 is in no segment" in err and "--gaps background" in err  # an option har has
    assert not (tmp_path / "gap").exists()
    args = ("--labels", segs, "--gaps", "background", "--background", "idle")
    code, _, _ = _har("import-openpose", folder, tmp_path / "gap", "--task", "t", *args)
    ds = read_dataset(tmp_path / "gap")
    assert code == 0 and ds.classes == ["walk", "stand", "idle"] and ds.background == ["idle"]


def test_shared_data_is_untouched():
    names = sorted(p.name for p in clip(ASSEMBLY).iterdir())
    assert len(names) == 2280 and all(n.endswith("_keypoints.json") for n in names)

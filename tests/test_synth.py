"""The ECH/CCD simulator and the task YAMLs it reads (params/tasks/)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from har_utils.core.dataset import read_dataset
from har_utils.core.features import depth_columns, object_columns, pose2d_columns, pose2d_conf_columns
from har_utils.core.skeleton import BODY25_TO_COCO18
from har_utils.core.tasks import TaskSpecError, load_task
from har_utils.sim.simulator import Operator, default_operators, simulate_recording, write_synthetic_dataset

SMALL = dict(seed=3, n_operators=2, runs_per_operator=3, scale=0.25)
X_COLS = [c for c in pose2d_columns() if c.endswith(".x")]
Y_COLS = [c for c in pose2d_columns() if c.endswith(".y")]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Small ECH and CCD datasets (2 operators x 3 runs at a quarter of the durations)."""
    root = tmp_path_factory.mktemp("synth")
    return {task: write_synthetic_dataset(task, root / task, **SMALL) for task in ("ech", "ccd")}


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """Thesis-sized ECH (20 recordings) and CCD (14) datasets, seed 0: about a second each."""
    root = tmp_path_factory.mktemp("synth_full")
    return {task: write_synthetic_dataset(task, root / task, seed=0) for task in ("ech", "ccd")}


def _segments(labels: np.ndarray) -> list[tuple[str, int, int]]:
    """(label, first frame, end frame) of each run of equal labels."""
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    ends = np.r_[starts[1:], len(labels)]
    return [(labels[a], int(a), int(b)) for a, b in zip(starts, ends)]


def _all(ds) -> pd.DataFrame:
    return pd.concat([r.table for r in ds.recordings.values()], ignore_index=True)


# ----------------------------------------------------------------------------- task files


@pytest.mark.parametrize(
    "task, n_classes, pieces, threshold",
    [
        ("ech", 8, ["roller", "labyrinth_hanger", "shunt_bracket", "bumper_bracket", "anti_opening_device"], 0.85),
        ("ccd", 7, ["white_ring", "pin_hinge", "bottom_hinge", "lock"], 0.95),
    ],
)
def test_task_files_hold_the_thesis_facts(task, n_classes, pieces, threshold):
    spec = load_task(task)
    assert len(spec["classes"]) == n_classes and spec["classes"][0] == "start_pose"
    assert spec["work_pieces"] == pieces
    assert spec["object_threshold"] == threshold
    assert spec["fps"] == 13 and spec["image_size"] == [1920, 1080]
    seq = spec["sequence"]
    assert seq.count("handover") == 4 == len(spec["handovers"])
    # Task order = class order once repeated handovers are dropped.
    assert list(dict.fromkeys(seq)) == spec["classes"]
    # Every piece is handed over before the action that installs it.
    for action, piece in spec["installs"].items():
        k = next(i for i, g in enumerate(spec["handovers"]) if piece in g)
        handover_positions = [i for i, a in enumerate(seq) if a == "handover"]
        assert handover_positions[k] < seq.index(action)


def _write_variant(tmp_path: Path, edit) -> Path:
    spec = yaml.safe_load((Path(load_task("ech")["source"])).read_text())
    edit(spec)
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda s: s["simulator"]["camera"].pop("fx"), "simulator.camera.fx"),
        (lambda s: s.pop("sequence"), "sequence"),
        (lambda s: s["simulator"]["actions"]["rollers"].pop("targets"), "simulator.actions.rollers.targets"),
        (lambda s: s["sequence"].__setitem__(2, "rolers"), "sequence[2]"),
        (lambda s: s["handovers"].pop(), "handovers"),
        (
            lambda s: s["simulator"]["actions"]["rollers"].__setitem__("targets", ["nowhere"]),
            "simulator.actions.rollers.targets",
        ),
        (lambda s: s.__setitem__("object_threshold", 1.5), "object_threshold"),
        (
            lambda s: s["simulator"]["locations"].__setitem__("roller_left", [0.1, 0.2]),
            "simulator.locations.roller_left",
        ),
        (
            lambda s: s["simulator"]["actions"]["final_pose"].__setitem__("face", "plate"),
            "simulator.actions.final_pose.face",
        ),
    ],
)
def test_load_task_names_file_and_key_of_the_problem(tmp_path, edit, key):
    path = _write_variant(tmp_path, edit)
    with pytest.raises(TaskSpecError) as e:
        load_task(path)
    assert str(path) in str(e.value) and key in str(e.value)


def test_load_task_rejects_installing_before_the_handover(tmp_path):
    def swap(s):
        seq = s["sequence"]
        seq[1], seq[2] = seq[2], seq[1]  # rollers before the first handover

    with pytest.raises(TaskSpecError, match="before handover 1"):
        load_task(_write_variant(tmp_path, swap))


def test_unknown_task_lists_the_known_ones():
    with pytest.raises(TaskSpecError, match=r"not found.*'ccd', 'ech'"):
        load_task("xyz")


def test_har_params_env_points_at_another_params_folder(tmp_path, monkeypatch):
    (tmp_path / "tasks").mkdir()
    src = Path(load_task("ccd")["source"])
    (tmp_path / "tasks" / "mine.yaml").write_text(src.read_text())
    monkeypatch.setenv("HAR_PARAMS", str(tmp_path))
    assert load_task("mine")["source"] == str(tmp_path / "tasks" / "mine.yaml")


# ----------------------------------------------------------------------------- dataset shape


@pytest.mark.parametrize("task, n_pieces", [("ech", 5), ("ccd", 4)])
def test_dataset_shape_and_manifest(small, task, n_pieces):
    ds = small[task]
    spec = load_task(task)
    m = ds.manifest
    assert m.simulated is True and "SIMULATED" in m.description
    assert m.classes == spec["classes"] and m.fps == 13 and m.image_size == [1920, 1080]
    assert m.groups == {
        "pose2d": pose2d_columns(),
        "pose2d_conf": pose2d_conf_columns(),
        "depth": depth_columns(),
        "obj": object_columns(spec["work_pieces"]),
    }
    assert len(m.groups["obj"]) == n_pieces
    assert len(ds.recordings) == 6
    assert sorted({r.operator for r in ds.recordings.values()}) == ["op1", "op2"]
    assert m.extra["seed"] == 3 and m.extra["generator"].startswith("har_utils.sim.simulator")
    assert [o["id"] for o in m.extra["operators"]] == ["op1", "op2"]
    assert len(ds.feature_groups("all")["pose2d"]) == 36


@pytest.mark.parametrize("task", ["ech", "ccd"])
def test_full_size_matches_the_thesis_frame_count(full, task):
    spec = load_task(task)
    ds = full[task]
    assert len(ds.recordings) == spec["thesis"]["recordings"]
    assert abs(ds.n_frames() / spec["thesis"]["frames"] - 1.0) < 0.10
    labels = _all(ds)["label"]
    per_run = len(ds.recordings)
    # Short classes as in the thesis: start pose ~10 frames, handovers ~20 (ECH) / ~15 (CCD) each.
    assert 6 <= (labels == "start_pose").sum() / per_run <= 16
    assert 12 <= (labels == "handover").sum() / per_run / 4 <= 26


def test_same_seed_same_tables_other_seed_differs():
    spec = load_task("ech")
    op = default_operators(1, np.random.default_rng(0))[0]
    a = simulate_recording(spec, op, 2, np.random.default_rng(11), scale=0.3)
    b = simulate_recording(spec, op, 2, np.random.default_rng(11), scale=0.3)
    c = simulate_recording(spec, op, 2, np.random.default_rng(12), scale=0.3)
    pd.testing.assert_frame_equal(a, b)
    assert len(a) != len(c) or not a.equals(c)


def test_write_is_deterministic_and_refuses_to_overwrite(tmp_path):
    kw = dict(seed=5, n_operators=1, runs_per_operator=2, scale=0.2)
    a = write_synthetic_dataset("ccd", tmp_path / "a", **kw)
    b = write_synthetic_dataset("ccd", tmp_path / "b", **kw)
    for rid in a.recording_ids:
        pd.testing.assert_frame_equal(a.recordings[rid].table, b.recordings[rid].table)
    with pytest.raises(FileExistsError):
        write_synthetic_dataset("ccd", tmp_path / "a", **kw)
    c = write_synthetic_dataset("ccd", tmp_path / "a", **{**kw, "seed": 6}, overwrite=True)
    assert c.manifest.extra["seed"] == 6 and read_dataset(tmp_path / "a").manifest.extra["seed"] == 6
    assert c.fingerprint != b.fingerprint and a.fingerprint == b.fingerprint
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]  # no temporary folders left behind


def test_read_dataset_round_trip_equals_the_simulated_tables(small, tmp_path):
    ds = small["ech"]
    again = read_dataset(ds.path)
    assert again.fingerprint == ds.fingerprint and again.recording_ids == ds.recording_ids
    # The on-disk table is exactly what simulate_recording returns for the same (seed, operator, run).
    ops = default_operators(2, np.random.default_rng([SMALL["seed"], 0]))
    direct = simulate_recording(
        load_task("ech"), ops[1], 2, np.random.default_rng([SMALL["seed"], 2, 2]), scale=SMALL["scale"]
    )
    pd.testing.assert_frame_equal(again.recordings["ech_op2_run03"].table, direct, check_dtype=False)


# ----------------------------------------------------------------------------- task structure


@pytest.mark.parametrize("task", ["ech", "ccd"])
def test_actions_follow_the_task_sequence(small, task):
    seq = load_task(task)["sequence"]
    for rec in small[task].recordings.values():
        assert [s[0] for s in _segments(rec.table["label"].to_numpy())] == seq
        assert np.array_equal(rec.table["frame"].to_numpy(), np.arange(len(rec)))
        assert np.allclose(np.diff(rec.table["time"].to_numpy()), 1 / 13)


@pytest.mark.parametrize("task", ["ech", "ccd"])
def test_objects_absent_before_their_handover_present_after(small, task):
    spec = load_task(task)
    after = {p: [] for p in spec["work_pieces"]}
    for rec in small[task].recordings.values():
        handovers = [s for s in _segments(rec.table["label"].to_numpy()) if s[0] == "handover"]
        for k, group in enumerate(spec["handovers"]):
            for p in group:
                v = rec.table[f"obj.{p}"].to_numpy()
                assert (v[: handovers[k][1]] == 0).all(), f"{rec.id}: {p} seen before its handover"
                after[p].append(v[handovers[k][2] :] > 0)
        v = rec.table[object_columns(spec["work_pieces"])].to_numpy()
        # Thresholded as in the thesis: a score is 0 or at least the threshold.
        assert ((v == 0) | ((v >= spec["object_threshold"]) & (v <= 1))).all()
    share = {p: np.concatenate(a).mean() for p, a in after.items()}
    assert np.mean(list(share.values())) > 0.6, share
    assert min(share.values()) > 0.4, share  # small parts are missed more, but still seen
    assert max(share.values()) < 0.995, share  # occlusion and misses exist


# ----------------------------------------------------------------------------- sensor models


@pytest.mark.parametrize("task", ["ech", "ccd"])
def test_pose_and_depth_missing_rates_and_ranges(small, task):
    df = _all(small[task])
    x, y = df[X_COLS].to_numpy(), df[Y_COLS].to_numpy()
    conf = df[pose2d_conf_columns()].to_numpy()
    depth = df[depth_columns()].to_numpy()
    missing = np.isnan(x)
    assert np.array_equal(missing, np.isnan(y))
    assert 0.04 < missing.mean() < 0.25  # OpenPose misses ~10% of joints here
    assert 0.001 < missing.all(axis=1).mean() < 0.05  # whole-person misses, in bursts
    assert (conf[missing] == 0).all() and (conf[~missing] >= 0.1).all() and (conf <= 1).all()
    # Inside the image wherever detected.
    assert (x[~missing] >= 0).all() and (x[~missing] < 1920).all()
    assert (y[~missing] >= 0).all() and (y[~missing] < 1080).all()
    # Depth is invalid wherever the joint is missing, plus some invalid pixels of its own.
    d_nan = np.isnan(depth)
    assert d_nan[missing].all()
    assert 0.01 < d_nan[~missing].mean() < 0.2
    valid = depth[~d_nan]
    assert valid.min() >= 500 and valid.max() <= 4500  # Kinect v2 range, millimetres
    assert 1500 < np.median(valid) < 3500  # the operator stands 2-3 m away


def test_missing_joint_rate_resembles_real_openpose_at_an_assembly_place(small, shared_data):
    folder = shared_data / "openpose_json" / "assembly_lab_testo1"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    files = sorted(folder.glob("*_keypoints.json"))
    missing = []
    for f in files:
        people = json.loads(f.read_text())["people"]
        if not people:
            missing.append(np.ones(18, bool))
            continue
        k = np.asarray(people[0]["pose_keypoints_2d"]).reshape(25, 3)[list(BODY25_TO_COCO18)]
        missing.append(k[:, 2] == 0)
    real = np.mean(missing)
    for task in ("ech", "ccd"):
        sim = np.isnan(_all(small[task])[X_COLS].to_numpy()).mean()
        assert real / 2.5 < sim < real * 2.5, (task, sim, real)


def test_depth_follows_geometry_ccd_table_ends_are_nearer_the_camera(full):
    # The CCD camera faces the operator across the table: at the table ends (hinges) the operator is
    # closer to it than at the near edge (lock), and there the table top hides the legs (the knee
    # nearer the table's end stays hidden at the corners too).
    df = _all(full["ccd"])
    neck_depth = df.groupby("label")["depth.neck"].median()
    assert neck_depth["pin_hinge"] < neck_depth["lock"] - 300
    assert neck_depth["bottom_hinge"] < neck_depth["lock"] - 300
    knee_conf = df.groupby("label")[["pose2d_conf.r_knee", "pose2d_conf.l_knee"]].mean().max(axis=1)
    assert knee_conf["pin_hinge"] > knee_conf["lock"] + 0.3
    assert knee_conf["bottom_hinge"] > knee_conf["lock"] + 0.3


def test_ech_handover_shows_the_camera_the_other_side_of_the_head(full):
    # The ECH camera looks from the operator's right; turning round to the co-worker for a handover
    # shows it the left side of the head instead, and the final pose faces it (both ears seen).
    df = _all(full["ech"])
    ear_missing = df[["pose2d.r_ear.x", "pose2d.l_ear.x"]].isna().groupby(df["label"]).mean()
    ear_missing.columns = ["r", "l"]
    work = ["rollers", "labyrinth_hanger", "shunt_bracket", "bumper_bracket", "anti_opening_device"]
    assert (ear_missing.loc[work, "l"] > ear_missing.loc[work, "r"] + 0.4).all()
    assert ear_missing.loc["handover", "r"] > ear_missing.loc["handover", "l"] + 0.4
    assert ear_missing.loc["final_pose"].max() < 0.2


def test_ech_labyrinth_and_shunt_bracket_are_worked_on_side_by_side(full):
    # The thesis's hardest pair: in the image their work places are neighbours; the bumper bracket,
    # on the far side of the plate from this camera, is further away in the image and in depth.
    ds = full["ech"]
    hand = {o["id"]: o["handedness"][0] for o in ds.manifest.extra["operators"]}
    wrists = []
    for rec in ds.recordings.values():
        d = hand[rec.operator]  # the working (dominant) hand's wrist
        cols = [f"pose2d.{d}_wrist.x", f"pose2d.{d}_wrist.y", f"depth.{d}_wrist"]
        wrists.append(rec.table.groupby("label")[cols].median().set_axis(["x", "y", "depth"], axis=1))
    w = pd.concat(wrists).groupby(level=0).median()

    def image_gap(a, b):
        return float(np.linalg.norm(w.loc[a, ["x", "y"]] - w.loc[b, ["x", "y"]]))

    assert image_gap("labyrinth_hanger", "shunt_bracket") < 0.5 * image_gap("labyrinth_hanger", "bumper_bracket")
    assert image_gap("labyrinth_hanger", "shunt_bracket") < 80
    assert w.loc["bumper_bracket", "depth"] - w.loc["labyrinth_hanger", "depth"] > 150


# ----------------------------------------------------------------------------- operators


def test_default_operators_differ_in_size_and_tempo():
    for seed in range(20):
        ops = default_operators(2, np.random.default_rng(seed))
        assert abs(ops[0].height_m - ops[1].height_m) >= 0.1
        assert abs(ops[0].speed - ops[1].speed) >= 0.08
        assert ops[0].height_m * ops[0].shoulder_ratio < ops[1].height_m * ops[1].shoulder_ratio
    assert len({o.id for o in default_operators(5, np.random.default_rng(0))}) == 5


def test_body_size_and_speed_show_in_the_recording():
    spec = load_task("ccd")
    small_op = Operator("short", height_m=1.6, speed=1.15)
    tall_op = Operator("tall", height_m=1.9, speed=0.87)
    a = simulate_recording(spec, small_op, 0, np.random.default_rng(1), scale=0.5)
    b = simulate_recording(spec, tall_op, 0, np.random.default_rng(1), scale=0.5)

    def shoulder_px(t):
        return np.nanmedian(
            np.hypot(
                t["pose2d.r_shoulder.x"] - t["pose2d.l_shoulder.x"], t["pose2d.r_shoulder.y"] - t["pose2d.l_shoulder.y"]
            )
        )

    ratio = shoulder_px(b) / shoulder_px(a)
    assert 1.1 < ratio < 1.3  # 1.9 / 1.6 = 1.19
    assert len(b) > 1.15 * len(a)  # the slower operator needs more frames


def test_hand_built_task_spec_is_validated_too():
    spec = load_task("ech")
    spec.pop("source")
    del spec["simulator"]["pose"]["jitter_px"]
    with pytest.raises(TaskSpecError, match="task_spec: missing key 'simulator.pose.jitter_px'"):
        simulate_recording(spec, Operator("x"), 0, np.random.default_rng(0))


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="height_m"):
        Operator("x", height_m=3.0)
    with pytest.raises(ValueError, match="handedness"):
        Operator("x", handedness="both")
    with pytest.raises(ValueError, match="scale"):
        simulate_recording(load_task("ech"), Operator("x"), 0, np.random.default_rng(0), scale=0)
    with pytest.raises(ValueError, match="n_operators"):
        default_operators(0, np.random.default_rng(0))


@pytest.mark.parametrize("task", ["ech", "ccd"])
def test_realistic_variant_breaks_the_task_order_the_plain_one_keeps(tmp_path, task):
    plain = write_synthetic_dataset(task, tmp_path / "plain", seed=4, runs_per_operator=2, scale=0.3)
    real = write_synthetic_dataset(task, tmp_path / "real", seed=4, runs_per_operator=2, scale=0.3, variant="realistic")
    spec = load_task(task)
    assert len({r.operator for r in real.manifest.recordings}) >= 5
    assert real.manifest.extra["variant"] == "realistic" and real.manifest.simulated
    edits = real.manifest.extra["realistic"]["edits"]
    assert set(edits) == set(real.recording_ids)
    for rid, rec in plain.recordings.items():  # plain: exactly the task order
        segs = [s for i, s in enumerate(rec.table["label"]) if i == 0 or s != rec.table["label"].iloc[i - 1]]
        assert [s for s in segs] == list(spec["sequence"]), rid
    broken = [
        rid
        for rid, rec in real.recordings.items()
        if [s for i, s in enumerate(rec.table["label"]) if i == 0 or s != rec.table["label"].iloc[i - 1]]
        != list(spec["sequence"])
    ]
    assert len(broken) >= len(real.recording_ids) // 2  # most recordings leave the order
    assert any(e["skipped"] for e in edits.values()) and any(e["repeated"] for e in edits.values())
    assert any(e["rehandovers"] for e in edits.values())
    assert any(e["start_cut"] for e in edits.values()) and any(e["end_cut"] for e in edits.values())
    assert sum(e["crosstalk_frames"] for e in edits.values()) > 0
    for rid, rec in real.recordings.items():  # still a valid dataset, frames renumbered
        assert list(rec.table["frame"]) == list(range(len(rec)))
        e = edits[rid]
        first = rec.table["label"].iloc[0]
        assert (first == spec["sequence"][0]) or e["start_cut"], rid
    # cross-talk: some piece scores before any handover of it, which the plain simulator never does
    pieces = object_columns(spec["work_pieces"])
    early = sum(int((rec.table[pieces].iloc[:5] > 0).to_numpy().sum()) for rec in plain.recordings.values())
    assert early == 0
    with pytest.raises(ValueError, match="unknown simulator variant 'noisy'"):
        write_synthetic_dataset(task, tmp_path / "x", variant="noisy")

"""Training-time augmentation (issue 21 step 3): each transform against values computed by hand, the
configuration refused with the key named, and augmentation provably off at evaluation and in `har live`."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from har_utils.core.features import group_slices
from har_utils.live.streaming import StreamingRecognizer
from har_utils.models import augment as A
from har_utils.models.model_file import read_predictor, save_model
from har_utils.models.train import build_classifier, rebuild_predictor
from shared_data import REACH_TO_GRASP

NAMES = [
    "pose2d.nose.x",
    "pose2d.nose.y",
    "pose2d.r_wrist.x",
    "pose2d.r_wrist.y",
    "pose2d.l_wrist.x",
    "pose2d.l_wrist.y",
    "pose2d_conf.nose",
    "pose2d_conf.r_wrist",
    "pose2d_conf.l_wrist",
]


def _one_frame(nose, r, left, conf=(0.9, 0.8, 0.7)) -> np.ndarray:
    return np.array([[*nose, *r, *left, *conf]], dtype=np.float64)


# ----------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("cfg", "says"),
    [
        ({"rotate": 10}, "unknown transforms ['rotate']"),
        ({"mirror": 1.5}, "augment.mirror is 1.5"),
        ({"scale": -0.1}, "augment.scale"),
        ({"speed": 1.0}, "augment.speed"),
        ({"pose_hold_hz": [30, 10]}, "augment.pose_hold_hz"),
        ({"drop_joints": True}, "augment.drop_joints"),
        ([0.5], "must be a mapping"),
    ],
)
def test_a_bad_configuration_is_refused_naming_the_key(cfg, says):
    with pytest.raises(A.AugmentError, match=re_escape(says)):
        A.check_config(cfg)


def re_escape(s: str) -> str:
    import re

    return re.escape(s)


def test_a_bad_configuration_is_refused_before_training_starts():
    with pytest.raises(A.AugmentError, match="augment.rotate_deg"):
        build_classifier("fnn", 2, {"pose2d": slice(0, 4)}, {"augment": {"rotate_deg": 400}}, seed=0)


def test_off_is_the_default_and_none_and_empty_mean_off():
    assert A.check_config(None) == {} == A.check_config({})
    assert not A.Augmenter({"mirror": 0}, NAMES, None, 2).active
    assert A.Augmenter({"mirror": 0.5}, NAMES, None, 2).active


# ----------------------------------------------------------------------------- names


@pytest.mark.parametrize(
    ("name", "mirrored"),
    [
        ("r_wrist", "l_wrist"),
        ("l_index_tip", "r_index_tip"),
        ("r_hand_wrist", "l_hand_wrist"),
        ("RBigToe", "LBigToe"),
        ("LHeel", "RHeel"),
        ("nose", "nose"),
        ("MidHip", "MidHip"),
        ("reach_left", "reach_right"),
        ("reach_L", "reach_L"),  # the large cube, not a side
        ("rest", "rest"),
    ],
)
def test_mirror_names(name, mirrored):
    assert A.mirror_name(name) == mirrored


def test_sided_classes_swap_and_unsided_ones_stay():
    assert A.mirrored_classes(["rest", "reach_left", "reach_right", "reach_L"], 4).tolist() == [0, 2, 1, 3]
    assert A.mirrored_classes(["rest", "reach_S", "reach_M", "reach_L", "transport"], 5).tolist() == [0, 1, 2, 3, 4]


def test_the_layout_pairs_coordinates_with_their_confidence_and_mirror_columns():
    lay = A.Layout.from_names(NAMES)
    assert lay.x.tolist() == [0, 2, 4] and lay.y.tolist() == [1, 3, 5]
    assert lay.conf.tolist() == [6, 7, 8] and lay.depth.tolist() == [-1, -1, -1]
    assert lay.mirror.tolist() == [0, 1, 4, 5, 2, 3, 6, 8, 7]


# ----------------------------------------------------------------------------- transforms, by hand


def test_rotation_in_plane_about_the_centre():
    lay = A.Layout.from_names(NAMES)
    X = _one_frame((1, 3), (0, 0), (2, 0))  # centre (1, 1)
    out = A.rotate2d(X, lay, 90.0)  # (dx, dy) -> (-dy, dx)
    np.testing.assert_allclose(out[0, :6], [1 - 2, 1 + 0, 1 + 1, 1 - 1, 1 + 1, 1 + 1], atol=1e-12)
    np.testing.assert_array_equal(out[0, 6:], X[0, 6:])  # confidences untouched


def test_scale_about_the_centre_and_translation():
    lay = A.Layout.from_names(NAMES)
    X = _one_frame((1, 3), (0, 0), (2, 0))
    np.testing.assert_allclose(A.scale(X, lay, 2.0)[0, :6], [1, 5, -1, -1, 3, -1])
    np.testing.assert_allclose(A.translate(X, lay, 10.0, -5.0)[0, :6], [11, -2, 10, -5, 12, -5])


def test_mirror_flips_x_about_the_centre_and_swaps_left_and_right():
    lay = A.Layout.from_names(NAMES)
    X = _one_frame((1, 5), (0, 0), (5, 2))  # c_x = 2
    y = np.array([1])
    out, y2 = A.mirror(X, y, lay, np.array([0, 2, 1]))
    # nose 4 - 1 = 3; the new right wrist is the old left one, mirrored: 4 - 5 = -1; confidences swap too
    np.testing.assert_allclose(out[0], [3, 5, -1, 2, 4, 0, 0.9, 0.7, 0.8])
    assert y2.tolist() == [2]
    back, y3 = A.mirror(out, y2, lay, np.array([0, 2, 1]))
    np.testing.assert_allclose(back, X)
    assert y3.tolist() == [1]


def test_mirror_swaps_the_two_hands_of_hands2d():
    names = ["hands2d.r_index_tip.x", "hands2d.r_index_tip.y", "hands2d.l_index_tip.x", "hands2d.l_index_tip.y"]
    lay = A.Layout.from_names(names)
    out, _ = A.mirror(np.array([[0.0, 1.0, 10.0, 2.0]]), np.array([0]), lay, np.array([0]))
    np.testing.assert_allclose(out, [[0.0, 2.0, 10.0, 1.0]])  # c_x = 5: 10 -> 0 is the new right hand


def test_rotation_about_the_vertical_axis_with_depth():
    names = ["pose2d.r_wrist.x", "pose2d.r_wrist.y", "pose2d.l_wrist.x", "pose2d.l_wrist.y"]
    names += ["depth.r_wrist", "depth.l_wrist"]
    lay = A.Layout.from_names(names)
    X = np.array([[90.0, 7.0, 110.0, 7.0, 1000.0, 1000.0]])  # c_x 100, z_c 1000; f 100 -> X = -+100 mm
    out = A.rotate_vertical(X, lay, 90.0, focal_px=100.0)
    # (X, Z) = (-100, 0) -> (0, 100); (100, 0) -> (0, -100): both on the axis, one behind, one in front
    np.testing.assert_allclose(out[0], [100.0, 7.0, 100.0, 7.0, 1100.0, 900.0], atol=1e-9)
    with pytest.raises(A.AugmentError, match="focal_px"):
        A.Augmenter({"rotate_deg": 10}, names, None, 1)


def test_joint_drop_out_misses_like_the_pose_estimator():
    lay = A.Layout.from_names(NAMES)
    X = np.vstack([_one_frame((1, 5), (0, 0), (5, 2))] * 2)
    missed = np.array([[False, True, False], [True, False, False]])
    out = A.drop_joints(X, lay, missed)
    assert np.isnan(out[0, [2, 3]]).all() and out[0, 7] == 0.0  # r_wrist in frame 0: NaN, confidence 0
    assert np.isnan(out[1, [0, 1]]).all() and out[1, 6] == 0.0
    kept = ~np.isnan(out)
    np.testing.assert_array_equal(out[kept & (X != out)], [0.0, 0.0])  # only the two confidences became 0


def test_speed_resamples_frames_labels_and_time_stamps():
    X = np.arange(5, dtype=np.float64)[:, None]
    y = np.array([0, 0, 1, 1, 2])
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4]) + 7.0
    X2, y2, t2 = A.resample_speed(X, y, t, 2.0)  # twice as fast: every other frame
    assert X2[:, 0].tolist() == [0, 2, 4] and y2.tolist() == [0, 1, 2]
    np.testing.assert_allclose(t2, [7.0, 7.1, 7.2])  # the original frame rate, half the duration
    X3, y3, t3 = A.resample_speed(X, y, t, 0.5)  # half as fast: source positions 0, .5, 1, ... 4
    assert X3[:, 0].tolist() == [0, 1, 1, 2, 2, 3, 3, 4, 4]  # nearest, halves rounded up
    assert y3.tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2]
    np.testing.assert_allclose(t3, 7.0 + 0.1 * np.arange(9))
    assert np.all(np.diff(t3) > 0)


def test_the_augmenter_is_seeded_and_keeps_missing_joints_missing():
    rng = np.random.default_rng(0)
    X = rng.normal(300, 50, (40, len(NAMES)))
    X[:, 6:] = 0.9
    X[5, 2:4], X[5, 7] = np.nan, 0.0  # a joint the estimator missed
    y = np.repeat([0, 1], 20)
    aug = A.Augmenter(
        {"rotate_deg": 20, "scale": 0.2, "translate_px": 30, "mirror": 1.0, "drop_joints": 0.1, "speed": 0.3},
        NAMES,
        ["a", "b"],
        2,
    )
    one = aug(X, y, None, np.random.default_rng(1))
    two = aug(X, y, None, np.random.default_rng(1))
    np.testing.assert_array_equal(one[0], two[0])
    Xa = one[0]
    xy = Xa[:, :6].reshape(len(Xa), 3, 2)
    assert (np.isnan(xy[..., 0]) == np.isnan(xy[..., 1])).all()  # a point is missed whole
    conf = Xa[:, 6:]
    assert (conf[np.isnan(xy[..., 0])] == 0).all()
    assert not (Xa[:, :6] == 0).any()  # no zero that looks like a pose


def test_on_a_real_reach_to_grasp_recording(shared_data):  # the fixture skips where ../shared/data is absent
    from har_utils.importers.pose_csv import import_pose_csv

    path = sorted((shared_data / REACH_TO_GRASP.name / "P1").glob("*.csv*"))[0]
    ds = import_pose_csv([path], _tmp_dir() / "rtg", time_faults="drop")
    rec = ds.recordings[ds.recording_ids[0]]
    groups = ds.feature_groups("2d_hands")
    names = [c for cols in groups.values() for c in cols]
    X = rec.matrix(names).astype(np.float64)
    lay = A.Layout.from_names(names)
    assert len(lay.x) == 18 + 42
    back, _ = A.mirror(*A.mirror(X, np.zeros(len(X), int), lay, np.zeros(1, int)), lay, np.zeros(1, int))
    np.testing.assert_allclose(back, X, equal_nan=True, atol=1e-9)
    t = rec.table["time"].to_numpy()
    X2, _, t2 = A.resample_speed(X, np.zeros(len(X), int), t, 1.25)
    assert len(X2) == math.floor((len(X) - 1) / 1.25) + 1 and np.all(np.diff(t2) > 0)
    np.testing.assert_array_equal(np.isnan(A.rotate2d(X, lay, 7.0)), np.isnan(X))  # misses stay misses


def _tmp_dir():
    import tempfile
    from pathlib import Path

    return Path(tempfile.mkdtemp(prefix="har_augment_"))


# ----------------------------------------------------------------------------- off at evaluation and live

FEATURES = NAMES[:6]
AUG = {"rotate_deg": 15, "scale": 0.2, "translate_px": 10, "mirror": 0.5, "drop_joints": 0.1, "speed": 0.2}
SMALL_MSTCN = {"stages": 2, "layers": 3, "channels": 8, "causal": True, "epochs": 3, "threads": 1}


def _recordings(n: int = 4, T: int = 60):
    rng = np.random.default_rng(3)
    recs = []
    for _ in range(n):
        y = np.repeat([0, 1, 2], T // 3)
        X = rng.normal(200, 20, (T, len(FEATURES))) + y[:, None] * 15
        X[rng.random(X.shape) < 0.05] = np.nan
        recs.append((X.astype(np.float32), y.astype(np.int64)))
    return recs


def _fit(hp: dict):
    groups = {"pose2d": FEATURES}
    clf = build_classifier("mstcn", 3, group_slices(groups), {**SMALL_MSTCN, **hp}, 0, ["a", "b", "c"], FEATURES)
    recs = _recordings()
    clf.fit(recs[:3], recs[3:], progress=False)
    return clf, recs


@pytest.fixture(scope="module")
def augmented():
    return _fit({"augment": AUG})


def test_augmentation_changes_training_and_is_deterministic(augmented):
    clf, _ = augmented
    plain, _ = _fit({})
    again, _ = _fit({"augment": AUG})
    assert [h["loss"] for h in clf.history] != [h["loss"] for h in plain.history]
    assert [h["loss"] for h in clf.history] == [h["loss"] for h in again.history]


def test_evaluation_is_identical_with_and_without_augmentation_configured(augmented, tmp_path):
    clf, recs = augmented
    assert clf.hparams["augment"] == AUG
    state = clf.predictor.state_dict()
    plain_hp = {k: v for k, v in clf.hparams.items() if k != "augment"}
    outputs = []
    for hp in (clf.hparams, plain_hp):
        p = rebuild_predictor("mstcn", 3, clf.groups, hp, clf._mean, clf._std, clf.class_names, FEATURES)
        p.load_state_dict(state)
        outputs.append([p.predict_proba(X) for X, _ in recs])
    for a, b, (X, _) in zip(*outputs, recs):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, clf.predict_proba(X))
        np.testing.assert_array_equal(a, clf.predict_proba(X))  # asked twice: no random draw at inference
    # the validation score training logged is the un-augmented recording's, scored like inference
    val_X, val_y = recs[3]
    kept = clf.best_epochs[0] or len(clf.history)
    proba = torch.from_numpy(clf.predict_proba(val_X))
    acc = float((proba.argmax(1).numpy() == val_y).mean())
    assert clf.history[kept - 1]["val_acc"] == pytest.approx(acc)
    # the model file `har live` loads, and the stream it runs: the same numbers
    loaded = read_predictor(save_model(tmp_path / "m", clf, {"task": "t"}))
    stream = StreamingRecognizer(loaded).predict_stream(recs[0][0])
    np.testing.assert_allclose(stream, outputs[0][0], atol=1e-5)
    np.testing.assert_array_equal(loaded.predict_proba(recs[0][0]), outputs[0][0])


def test_pose_hold_refreshes_the_pose_at_the_drawn_rate_and_passes_other_columns():
    names = [*NAMES[:6], "obj.cube"]
    X = np.arange(10 * 7, dtype=np.float64).reshape(10, 7)
    t = 0.1 * np.arange(10)  # 10 Hz frames, held at 5 Hz: every fresh pose is shown on two frames
    aug = A.Augmenter({"pose_hold_hz": [5, 5]}, names, None, 1)
    out, _, _ = aug(X, np.zeros(10, int), t, np.random.default_rng(0))
    np.testing.assert_array_equal(out[:, 6], X[:, 6])  # not a pose column: every frame its own
    src = [int(np.flatnonzero((X[:, :6] == row).all(axis=1))[0]) for row in out[:, :6]]
    assert all(s <= k for k, s in enumerate(src))  # only the past is held
    runs = np.diff(np.flatnonzero(np.diff([-1, *src])))
    assert set(runs[1:].tolist()) == {2}  # held for two frames (the first maybe one), whatever the phase
    with pytest.raises(A.AugmentError, match="time stamps"):
        aug(X, np.zeros(10, int), None, np.random.default_rng(0))


def test_har_train_augments_with_the_recordings_time_stamps_and_logs_it(tiny_ech, mlflow_store):
    from mlflow.tracking import MlflowClient

    from har_utils.cli import main as har

    cfg = "{mirror: 0.5, speed: 0.2, pose_hold_hz: [5, 10], drop_joints: 0.05}"
    args = [str(tiny_ech.path), "--model", "fnn", "--features", "2d", "--set", "epochs=1", "--set", f"augment={cfg}"]
    assert har(["train", *args, "--no-model", "--quiet"]) == 0
    run = MlflowClient().search_runs([e.experiment_id for e in MlflowClient().search_experiments()])[0]
    assert run.data.params["augment.mirror"] == "0.5" and run.data.params["augment.pose_hold_hz"] == "[5, 10]"
    assert np.isfinite(run.data.metrics["test_accuracy_pct"])

"""hands2d through extraction and `har live`: a pose input with hands (`hands = True`) gives the
operator's hand points the same way offline and per frame, a model trained with hands runs on a
camera source and its messages are the offline model's, and a backend without hands is refused.

The MediaPipe Hands model itself, on real photos: tests/test_hands_mediapipe.py."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import pytest

from har_utils.capture.sources import SyntheticRGBDSource
from har_utils.core.features import HANDS2D, HANDS2D_CONF, hands2d_columns, hands2d_conf_columns
from har_utils.core.scheme_strings import SpecError
from har_utils.core.skeleton import HAND21_POINTS, HAND_JOINTS
from har_utils.live.runner import LiveOptions, run_live
from har_utils.perception.extract import extract_recording
from har_utils.perception.featurizer import FrameFeaturizer, feature_columns, operator_features
from har_utils.perception.pose_backends import PoseInputError, open_pose_backend
from live_models import train_predictor

N = 60
R_WRIST, L_WRIST = 4, 7  # COCO-18
# a hand's 21 points around its wrist: the wrist itself, then the fingers fanned out
FAN = np.array([[0.0, 0.0]] + [[(f - 2) * 3.0, -2.0 * (k + 1)] for f in range(5) for k in range(4)])


class HandTruthPoses:
    """The synthetic scene's true joints by frame index with both hands fanned out from the true
    wrists (a FramePoses with `hands`): the right hand missing in every 5th frame, a still bystander
    with hands of their own from frame 10, nobody in frames 20-22."""

    name = "synthetic-truth-hands"
    hands = True

    def __init__(self, source):
        self.source = source

    def person(self, xy: np.ndarray, conf: float) -> np.ndarray:
        body = np.concatenate([xy, np.full((18, 1), conf)], axis=1)
        hands = np.concatenate([np.c_[xy[w] + FAN, np.full(21, 0.9)] for w in (R_WRIST, L_WRIST)])
        return np.concatenate([body, hands])

    def poses_at(self, frame: int) -> np.ndarray:
        if 20 <= frame < 23:
            return np.zeros((0, 18 + 42, 3))
        op = self.person(self.source.truth(frame)["joints_px"], 0.8)
        if frame % 5 == 0:
            op[18:39] = [np.nan, np.nan, 0.0]  # the right hand not found
        if frame < 10:
            return op[None]
        bystander = self.person(np.stack([np.full(18, 10.0), 10.0 + np.arange(18)], axis=1), 0.3)
        return np.stack([bystander, op])


class BodyTruthPoses(HandTruthPoses):
    """The same people without their hands."""

    name = "synthetic-truth"
    hands = False

    def poses_at(self, frame: int) -> np.ndarray:
        return super().poses_at(frame)[:, :18]


@pytest.fixture(scope="module")
def scene():
    source = SyntheticRGBDSource("ech", seed=1, fps=13, size=(160, 120), scale=0.3)
    return source, [source.frame(k) for k in range(N)]


def _segments(source, n: int) -> pd.DataFrame:
    labels = [source.truth(k)["label"] for k in range(n)]
    starts = [k for k in range(n) if k == 0 or labels[k] != labels[k - 1]]
    ends = [s - 1 for s in starts[1:]] + [n - 1]
    return pd.DataFrame({"start": starts, "end": ends, "action": [labels[s] for s in starts]})


@pytest.fixture(scope="module")
def hands_dataset(scene, tmp_path_factory):
    source, frames = scene
    return extract_recording(
        frames,
        {"id": "take"},
        tmp_path_factory.mktemp("hands") / "ds",
        HandTruthPoses(source),
        None,
        task="ech",
        labels=_segments(source, N),
        progress=False,
    )


def test_extraction_writes_the_operators_hands_and_live_gives_the_same_rows(scene, hands_dataset, tmp_path):
    source, frames = scene
    ds = hands_dataset
    assert ds.manifest.groups[HANDS2D] == hands2d_columns()
    assert ds.manifest.groups[HANDS2D_CONF] == hands2d_conf_columns()
    table = ds.recordings["take"].table
    live = FrameFeaturizer(HandTruthPoses(source))
    assert live.columns == feature_columns(hands=True) == list(ds.manifest.feature_columns)
    rows = np.stack([live(f) for f in frames])
    np.testing.assert_array_equal(rows, table[live.columns].to_numpy(np.float32))  # bit for bit, NaN where NaN
    # the hands are the operator's (the bystander stands at x = 10), found where found, missing where not
    col = live.columns.index
    truth = np.array([source.truth(k)["joints_px"][L_WRIST] for k in range(N)])
    seen = np.ones(N, bool)
    seen[20:23] = False
    for point in ("l_hand_wrist", "l_index_tip"):
        k = HAND21_POINTS.index(point[2:])
        xy = rows[:, [col(f"hands2d.{point}.x"), col(f"hands2d.{point}.y")]]
        np.testing.assert_allclose(xy[seen], (truth + FAN[k])[seen], rtol=1e-6)
        assert np.isnan(xy[~seen]).all() and (rows[~seen, col(f"hands2d_conf.{point}")] == 0).all()
    right = rows[:, col("hands2d.r_pinky_tip.x")]
    no_right = (np.arange(N) % 5 == 0) | ~seen
    assert np.isnan(right[no_right]).all() and np.isfinite(right[~no_right]).all()
    assert (rows[no_right, col("hands2d_conf.r_pinky_tip")] == 0).all()
    assert (rows[~no_right, col("hands2d_conf.r_pinky_tip")] == np.float32(0.9)).all()
    # hands ride along: the body's features (operator choice, depth) are those of the same people without hands
    body = extract_recording(frames, {"id": "take"}, tmp_path / "body", BodyTruthPoses(source), None, progress=False)
    assert HANDS2D not in body.manifest.groups
    body_columns = list(body.manifest.feature_columns)
    pd.testing.assert_frame_equal(table[body_columns], body.recordings["take"].table[body_columns])


def test_operator_features_puts_hand_points_in_their_slots_and_refuses_other_joint_counts():
    pose = np.full((1, 18 + 42, 3), np.nan)
    pose[0, 18:] = np.c_[np.arange(42), 100 + np.arange(42), np.full(42, 0.6)]
    pose[0, 18 + 5, :2] = np.nan  # a hand point not found keeps no confidence
    out = operator_features(pose, np.full((1, 18), np.nan), scale=(2.0, 0.5))
    for k, joint in enumerate(HAND_JOINTS):
        if k == 5:
            assert np.isnan(out[f"hands2d.{joint}.x"][0]) and out[f"hands2d_conf.{joint}"][0] == 0
        else:
            assert out[f"hands2d.{joint}.x"][0] == 2.0 * k and out[f"hands2d.{joint}.y"][0] == 0.5 * (100 + k)
            assert out[f"hands2d_conf.{joint}"][0] == pytest.approx(0.6)
    assert "hands2d.r_hand_wrist.x" not in operator_features(pose[:, :18], np.full((1, 18), np.nan))
    with pytest.raises(ValueError, match="18 or 18 \\+ 42 joints"):
        operator_features(pose[:, :30], np.full((1, 18), np.nan))


def test_a_pose_input_that_promises_hands_but_gives_none_is_named(scene):
    source, frames = scene

    class Promises(BodyTruthPoses):
        name, hands = "promises-hands", True

    with pytest.raises(PoseInputError, match=r"'promises-hands' returned shape \(1, 18, 3\), expected \(P, 18 \+ 42"):
        FrameFeaturizer(Promises(source))(frames[0])


class Paced:
    """The synthetic source as a camera (realtime, so a latency budget applies), a little faster than its fps."""

    realtime, fps = True, 13.0

    def __init__(self, source):
        self.source = source

    def __iter__(self):
        for k, frame in enumerate(self.source):
            if k == N:
                return
            time.sleep(1 / 40)
            yield frame

    def close(self):
        self.source.close()


@pytest.mark.parametrize("mode", ["sequential", "pipelined", "budget"])
def test_a_model_trained_with_hands_runs_on_a_camera_source_as_offline(scene, hands_dataset, mode):
    model = train_predictor(hands_dataset, "fnn", "2d_hands")
    assert any(c.startswith("hands2d.") for c in model.feature_names)
    camera = SyntheticRGBDSource("ech", seed=1, fps=13, size=(160, 120), scale=0.3)
    if mode == "budget":  # a budget every pose fits: each frame gets its own pose through the pose worker
        options = LiveOptions(max_frames=N, stall_periods=1000, budget_ms=10_000.0)
    else:
        options = LiveOptions(realtime=False, max_frames=N, stall_periods=1000, pipeline=mode == "pipelined")
    msgs: list[dict] = []
    summary = run_live(
        Paced(camera) if mode == "budget" else camera,
        model,
        options,
        features=FrameFeaturizer(HandTruthPoses(camera)),
        publish=False,
        on_message=msgs.append,
    )
    assert summary.frames == N and [m["frame"] for m in msgs] == list(range(N))
    if mode == "budget":
        assert summary.budget_ms == 10_000.0 and all(m["pose_fresh"] for m in msgs)
    offline = hands_dataset.recordings["take"].matrix(list(model.feature_names))
    proba = np.array([[m["probabilities"][c] for c in hands_dataset.classes] for m in msgs])
    np.testing.assert_allclose(proba, model.predict_proba(offline), atol=1e-5, rtol=0)


def test_a_backend_without_hands_is_refused_when_hands_are_asked_for(hands_dataset, tmp_path):
    for spec in ("openpose_dnn:models/pose/coco", f"openpose_json:{tmp_path}"):
        with pytest.raises(PoseInputError, match=r"gives body joints only.*a backend that gives hands: mediapipe"):
            open_pose_backend(spec, hands=True)
    # har live with a model trained with hands, before anything is opened
    from har_utils.live.sources import open_live_source
    from har_utils.live.streaming import LoadedModel

    model = train_predictor(hands_dataset, "fnn", "2d_hands")
    loaded = LoadedModel(
        uri="test", predictor=model, run_id=None, columns=list(model.feature_names), classes=hands_dataset.classes
    )
    with pytest.raises(PoseInputError, match="'openpose_dnn:models/pose/coco' gives body joints only"):
        open_live_source("synthetic:ech", loaded, pose="openpose_dnn:models/pose/coco")
    with pytest.raises(SpecError, match="unknown source"):  # the source is still answered first
        open_live_source("nonsense:x", loaded, pose="openpose_dnn:models/pose/coco")

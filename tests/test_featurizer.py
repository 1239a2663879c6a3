"""One frame featurizer: extraction and live compute the same feature row for the same frame."""

import numpy as np
import pytest

from har_utils.capture.sources import SyntheticRGBDSource
from har_utils.core.tasks import load_task
from har_utils.perception.extract import ExtractError, extract_recording
from har_utils.perception.featurizer import FrameFeaturizer, feature_columns, operator_features
from har_utils.perception.objects import ColourMarkerDetector

ECH = load_task("ech")
N = 40


class TruthPoses:
    """The synthetic scene's true joints by frame index (a FramePoses), plus a still bystander at the
    left edge from frame 10 and nobody in frames 20-22, so operator choice has something to do."""

    name = "synthetic-truth"

    def __init__(self, source):
        self.source = source

    def poses_at(self, frame: int) -> np.ndarray:
        if 20 <= frame < 23:
            return np.zeros((0, 18, 3))
        xy = self.source.truth(frame)["joints_px"]
        op = np.concatenate([xy, np.full((18, 1), 0.8)], axis=1)
        op[17] = [np.nan, np.nan, 0.0] if frame % 3 == 0 else op[17]  # a joint the backend missed
        if frame < 10:
            return op[None]
        bystander = np.stack([np.full(18, 3.0), 5.0 + np.arange(18), np.full(18, 0.3)], axis=1)
        return np.stack([bystander, op])


@pytest.fixture(scope="module")
def scene():
    source = SyntheticRGBDSource("ech", seed=1, fps=13, size=(160, 120), scale=0.3)
    return source, [source.frame(k) for k in range(N)]


def test_extraction_and_live_give_the_same_row_for_every_frame(scene, tmp_path):
    source, frames = scene
    pieces = ECH["work_pieces"]
    ds = extract_recording(
        frames,
        {"id": "take"},
        tmp_path / "ds",
        TruthPoses(source),
        ColourMarkerDetector("synthetic", pieces),
        task="ech",
        progress=False,
    )
    table = ds.recordings["take"].table
    live = FrameFeaturizer(
        TruthPoses(source), ColourMarkerDetector("synthetic", pieces), pieces, threshold=ECH["object_threshold"]
    )
    assert live.columns == feature_columns(pieces) == list(ds.manifest.feature_columns)
    rows = np.stack([live(f) for f in frames])
    offline = table[live.columns].to_numpy(np.float32)
    np.testing.assert_array_equal(rows, offline)  # bit for bit, NaN where NaN
    # the comparison is not vacuous: people, depth, a missed joint, no-one frames and pieces all occur
    depth = rows[:, live.columns.index("depth.neck")]
    assert np.isfinite(depth[:20]).all() and np.isnan(depth[20:23]).all()
    assert np.isnan(rows[::3, live.columns.index("pose2d.l_ear.x")][:7]).all()
    assert (rows[:, [live.columns.index(f"obj.{p}") for p in pieces]] > 0).any()


def test_live_scales_joints_to_the_models_image_size(scene):
    source, frames = scene
    plain = FrameFeaturizer(TruthPoses(source))
    scaled = FrameFeaturizer(TruthPoses(source), image_size=(640, 360))
    a, b = plain(frames[5]), scaled(frames[5])
    x, y, c = (plain.columns.index(k) for k in ("pose2d.neck.x", "pose2d.neck.y", "pose2d_conf.neck"))
    assert b[x] == pytest.approx(a[x] * 4) and b[y] == pytest.approx(a[y] * 3) and b[c] == a[c] == np.float32(0.8)


def test_operator_features_thresholds_scores_and_zeroes_missing_confidence():
    pose = np.full((2, 18, 3), np.nan)
    pose[0] = np.c_[np.arange(18), np.arange(18), np.full(18, 0.7)]
    pose[0, 3, :2] = np.nan  # a missing joint keeps no confidence
    out = operator_features(
        pose, np.full((2, 18), 900.0), np.array([[0.9, 0.5], [0.2, 0.99]]), ["a", "b"], threshold=0.8
    )
    assert out["pose2d_conf.nose"].tolist() == pytest.approx([0.7, 0.0])
    assert out["pose2d_conf.r_elbow"][0] == 0.0
    assert out["obj.a"].tolist() == pytest.approx([0.9, 0.0]) and out["obj.b"].tolist() == pytest.approx([0.0, 0.99])


def test_a_featurizer_refuses_pieces_without_a_detector_and_extraction_names_pose_errors(scene, tmp_path):
    source, frames = scene
    with pytest.raises(ValueError, match="no object backend"):
        FrameFeaturizer(TruthPoses(source), None, ["roller"])

    class Flat(TruthPoses):
        name = "flat"

        def poses_at(self, frame):
            return np.zeros((18, 3))

    with pytest.raises(ExtractError, match=r"recording 'take' frame 0: pose backend 'flat' returned shape"):
        extract_recording(frames[:3], {"id": "take"}, tmp_path / "ds", Flat(source), None, progress=False)

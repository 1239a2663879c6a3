"""Skeleton preprocessing (models.preprocess): each step against values computed by hand, the causal ones
checked causal, the stream equal to the offline pipeline, the model file round trip and live = offline."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from har_utils.core.features import OPCAL, group_slices
from har_utils.importers.pose_csv import import_pose_csv
from har_utils.live.options import LiveError
from har_utils.live.runner import _column_index, _model_row
from har_utils.live.streaming import StreamingRecognizer
from har_utils.models.hparams import HparamsError, load_hparams
from har_utils.models.model_file import read_model_manifest, read_predictor, save_model
from har_utils.models.preprocess import STEPS, TRAIL, Pipeline, PreprocessError, hand_bones, is_causal
from har_utils.models.train import build_classifier

nan = np.nan


def pose(*joints: str) -> list[str]:
    return [f"pose2d.{j}.{a}" for j in joints for a in ("x", "y")]


def frames(columns: list[str], rows: list[dict[str, tuple[float, float]]], times=None) -> np.ndarray:
    """A (T, inputs) matrix from per-frame {joint: (x, y)}; absent joints are NaN; `time` last if given."""
    out = np.full((len(rows), len(columns) + (times is not None)), nan)
    for t, row in enumerate(rows):
        for joint, (x, y) in row.items():
            group = "hands2d" if f"hands2d.{joint}.x" in columns else "pose2d"
            out[t, columns.index(f"{group}.{joint}.x")] = x
            out[t, columns.index(f"{group}.{joint}.y")] = y
    if times is not None:
        out[:, -1] = times
    return out


def col(p: Pipeline, Y: np.ndarray, name: str) -> np.ndarray:
    return Y[:, p.output_columns.index(name)]


BODY = pose("neck", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder")


def test_center_subtracts_the_joint_and_keeps_the_root_trajectory():
    p = Pipeline(["center:neck"], BODY)
    Y = p.apply(frames(BODY, [{"neck": (10, 20), "r_wrist": (13, 24)}, {"neck": (12, 20), "r_wrist": (13, 20)}]))
    np.testing.assert_array_equal(col(p, Y, "pose2d.r_wrist.x"), [3, 1])
    np.testing.assert_array_equal(col(p, Y, "pose2d.r_wrist.y"), [4, 0])
    np.testing.assert_array_equal(col(p, Y, "pose2d.neck.x"), [0, 0])
    np.testing.assert_array_equal(col(p, Y, "root.x"), [10, 12])  # the body's own motion stays beside
    assert np.isnan(col(p, Y, "pose2d.r_elbow.x")).all()  # never seen: missing, not the origin


def test_center_on_a_midpoint_and_a_missing_origin_is_missing_not_zero():
    p = Pipeline(["center:r_shoulder+l_shoulder"], BODY)
    X = frames(BODY, [{"r_shoulder": (0, 0), "l_shoulder": (4, 2), "r_wrist": (5, 5)}, {"r_wrist": (5, 5)}])
    Y = p.apply(X)
    assert col(p, Y, "pose2d.r_wrist.x")[0] == 3 and col(p, Y, "pose2d.r_wrist.y")[0] == 4
    assert np.isnan(Y[1, : 2 * 5]).all() and np.isnan(col(p, Y, "root.x")[1])


def test_scale_is_the_running_median_of_the_shoulder_width_over_past_frames():
    p = Pipeline(["center:neck", "scale:shoulders?window=3"], BODY)
    widths = [5, nan, 7, 9]  # shoulders 3-4-5 apart, then unseen, then 7 and 9 apart
    rows = []
    for w in widths:
        row = {"neck": (0, 0), "r_wrist": (60, 0)}
        if not np.isnan(w):
            row |= {"r_shoulder": (0, 0), "l_shoulder": (w * 0.6, w * 0.8)}
        rows.append(row)
    Y = p.apply(frames(BODY, rows))
    # medians of the seen widths among the last 3 frames: [5], [5], [5, 7], [7, 9]
    np.testing.assert_allclose(col(p, Y, "pose2d.r_wrist.x"), 60 / np.array([5, 5, 6, 8]))
    s = p.stream()
    np.testing.assert_allclose(np.stack([s.step(x) for x in frames(BODY, rows)]), Y, rtol=1e-6)


def test_mask_marks_the_raw_gaps_and_carry_forward_fills_them_causally():
    p = Pipeline(["missing_mask", "carry_forward"], BODY)
    rows = [{}, {"r_wrist": (1, 2)}, {}, {}, {"r_wrist": (5, 6)}]
    Y = p.apply(frames(BODY, rows))
    np.testing.assert_array_equal(col(p, Y, "mask.r_wrist"), [1, 0, 1, 1, 0])
    np.testing.assert_array_equal(col(p, Y, "pose2d.r_wrist.x"), [nan, 1, 1, 1, 5])  # NaN before first sight
    gap = Pipeline(["carry_forward?max_gap=1"], BODY)
    np.testing.assert_array_equal(col(gap, gap.apply(frames(BODY, rows)), "pose2d.r_wrist.x"), [nan, 1, 1, nan, 5])


def test_interpolate_is_linear_in_time_and_offline_only():
    cols = BODY
    p = Pipeline(["interpolate", "velocity"], cols)
    rows = [{"r_wrist": (0, 0)}, {}, {"r_wrist": (4, 8)}]
    Y = p.apply(frames(cols, rows, times=[0.0, 0.75, 1.0]))
    np.testing.assert_allclose(col(p, Y, "pose2d.r_wrist.x"), [0, 3, 4])  # 3/4 of the way at t = 0.75
    assert not p.causal and not is_causal(["interpolate"]) and "noncausal" in STEPS.entry("interpolate").tags
    with pytest.raises(PreprocessError, match="carry_forward"):
        p.stream()


def test_velocity_uses_the_real_time_stamps():
    p = Pipeline(["velocity"], BODY)
    assert p.input_columns[-1] == "time"
    rows = [{"r_wrist": (0, 0)}, {"r_wrist": (1, 3)}, {"r_wrist": (2, 3)}, {"r_wrist": (3, 3)}]
    Y = p.apply(frames(BODY, rows, times=[0.0, 0.5, 0.6, 0.6]))
    np.testing.assert_allclose(col(p, Y, "vel.r_wrist.x"), [nan, 2, 10, nan])  # a repeated stamp: unknown
    np.testing.assert_allclose(col(p, Y, "vel.r_wrist.y"), [nan, 6, 0, nan])


def test_velocity_after_centring_includes_the_root():
    p = Pipeline(["center:neck", "velocity"], BODY)
    Y = p.apply(frames(BODY, [{"neck": (0, 0)}, {"neck": (2, 1)}], times=[0, 0.25]))
    assert col(p, Y, "vel.root.x")[1] == 8 and col(p, Y, "vel.root.y")[1] == 4


HAND = [f"hands2d.r_{p}.{a}" for p in ("hand_wrist", "thumb_tip", "index_tip", "pinky_tip") for a in ("x", "y")]


def test_bones_and_hand_shape_by_hand():
    cols = BODY + HAND
    p = Pipeline(["bones", "hand_shape"], cols)
    X = frames(
        cols,
        [
            {
                "r_shoulder": (1, 1),
                "r_elbow": (4, 5),
                "r_hand_wrist": (0, 0),
                "r_thumb_tip": (3, 0),
                "r_index_tip": (0, 4),
                "r_pinky_tip": (6, 4),
            }
        ],
    )
    Y = p.apply(X)
    assert col(p, Y, "bones.r_shoulder-r_elbow.x")[0] == 3 and col(p, Y, "bones.r_shoulder-r_elbow.y")[0] == 4
    assert col(p, Y, "handshape.r_aperture")[0] == 5  # thumb tip to index tip
    assert col(p, Y, "handshape.r_spread")[0] == 6  # index tip to pinky tip
    assert col(p, Y, "handshape.r_index_reach")[0] == 4
    assert len(hand_bones("l")) == 20 and hand_bones("r")[0] == ("r_hand_wrist", "r_thumb_cmc")


GEO_HAND = [f"hands2d.r_{p}.{a}" for p in ("hand_wrist", "middle_mcp", "thumb_tip", "index_tip") for a in ("x", "y")]


def test_hand_geometry_in_palm_lengths_by_hand_with_the_palms_running_median():
    cols = BODY + GEO_HAND
    p = Pipeline(["hand_geometry?window=2", "hand_shape", "trailing:10"], cols)
    # only the thumb and index tips of the right hand are in the input: one pair, two tip-wrist distances
    assert p.groups["handgeo"] == [
        "handgeo.r_thumb_tip-index_tip",
        "handgeo.r_thumb_tip-hand_wrist",
        "handgeo.r_index_tip-hand_wrist",
    ]
    assert "trail.max.r_aperture" in p.groups["trail"] and "trail.max.r_thumb_tip-index_tip" in p.groups["trail"]
    hand = {"r_hand_wrist": (0, 0), "r_thumb_tip": (3, 0), "r_index_tip": (0, 4)}
    X = frames(
        cols,
        [
            {**hand, "r_middle_mcp": (0, 2)},  # palm 2
            {**hand, "r_middle_mcp": (0, 4)},  # palm 4: the median of the last 2 is 3
            hand,  # the palm's end not seen: the median of the one palm seen in the window, 4
            {k: v for k, v in hand.items() if k != "r_index_tip"},  # index missing: its distances missing
        ],
        times=[0.0, 0.1, 0.2, 0.3],
    )
    Y = p.apply(X)
    np.testing.assert_allclose(col(p, Y, "handgeo.r_thumb_tip-index_tip")[:3], [5 / 2, 5 / 3, 5 / 4])
    np.testing.assert_allclose(col(p, Y, "handgeo.r_thumb_tip-hand_wrist")[:3], [3 / 2, 1, 3 / 4])
    np.testing.assert_allclose(col(p, Y, "handgeo.r_index_tip-hand_wrist")[:3], [2, 4 / 3, 1])
    assert np.isnan(col(p, Y, "handgeo.r_thumb_tip-index_tip")[3])  # missing, never a zero distance
    assert np.isnan(col(p, Y, "handgeo.r_thumb_tip-hand_wrist")[3])  # no palm in the last 2 frames: no size
    np.testing.assert_allclose(col(p, Y, "trail.max.r_thumb_tip-index_tip"), [5 / 2, 5 / 2, 5 / 2, 5 / 2])
    s = p.stream()
    np.testing.assert_allclose(np.stack([s.step(x) for x in X]), Y, equal_nan=True)
    # a person twice as far away (every distance halved) gives the same ratios
    half = X.copy()
    half[:, : len(cols)] /= 2
    np.testing.assert_allclose(
        p.apply(half)[:, [p.output_columns.index(c) for c in p.groups["handgeo"]]],
        Y[:, [p.output_columns.index(c) for c in p.groups["handgeo"]]],
        equal_nan=True,
    )


def test_trailing_window_by_hand_with_uneven_time_stamps():
    cols = BODY + HAND
    p = Pipeline(["hand_shape", "trailing:0.5"], cols)
    assert p.input_columns[-1] == "time"
    times = [0.0, 0.2, 0.5, 0.55, 1.0, 1.25]
    # windows (t - 0.5, t]: frame 0 leaves at t = 0.5 exactly, frame 2 at t = 1.0 exactly
    starts = [0, 0, 1, 1, 3, 4]
    aperture = [9, 5, nan, 4, nan, nan]  # thumb tip at the origin, index tip at (aperture, 0); NaN: no index tip
    wrist = [(0, 0), (1, 2), (2, 2), (4, 4), None, (7, 7)]
    rows = []
    for a, w in zip(aperture, wrist):
        row = {"r_thumb_tip": (0, 0)} | ({} if np.isnan(a) else {"r_index_tip": (a, 0)})
        rows.append(row | ({} if w is None else {"r_wrist": w}))
    X = frames(cols, rows, times=times)
    Y = p.apply(X)
    assert f"{TRAIL}.disp.l_wrist.x" not in p.output_columns  # the input has no left wrist: none followed
    assert p.groups[TRAIL][-3:] == ["trail.disp.r_wrist.x", "trail.disp.r_wrist.y", "trail.span"]
    assert "trail.max.r_aperture" in p.groups[TRAIL] and "trail.max.r_spread" in p.groups[TRAIL]
    # NaN ignored in the window's maximum, NaN when the whole window is
    np.testing.assert_array_equal(col(p, Y, "trail.max.r_aperture"), [9, 9, 5, 5, 4, nan])
    # now minus the oldest frame in the window: NaN when the wrist is missing now (4) or at the oldest (5)
    np.testing.assert_array_equal(col(p, Y, "trail.disp.r_wrist.x"), [0, 1, 1, 3, nan, nan])
    np.testing.assert_array_equal(col(p, Y, "trail.disp.r_wrist.y"), [0, 2, 0, 2, nan, nan])
    np.testing.assert_allclose(col(p, Y, "trail.span"), np.array(times) - np.array(times)[starts], rtol=1e-6)
    s = p.stream()
    np.testing.assert_array_equal(np.stack([s.step(x) for x in X]), Y)
    assert Pipeline(["hand_shape", "trailing"], cols)._trail_seconds == 0.67  # the default window


def test_trailing_follows_the_processed_wrist_and_the_seconds_not_the_frames():
    cols = BODY + HAND
    p = Pipeline(["center:neck", "carry_forward", "hand_shape", "trailing:0.1"], cols)
    hand = {"r_thumb_tip": (0, 0), "r_index_tip": (1, 0)}
    walk = [{"neck": (10 * k, 0), "r_wrist": (10 * k + 1, 0)} | hand for k in range(4)]  # the body walks along
    walk[2].pop("r_wrist")  # carried forward from pixel 11 while the neck walks to 20: 9 left of it
    at_30 = p.apply(frames(cols, walk, times=np.arange(4) / 30))
    # relative to the body: 1, 1, -9, 1 (the walk's 10 px a frame centred away); frame 3's window starts at 1
    np.testing.assert_allclose(col(p, at_30, "trail.disp.r_wrist.x"), [0, 0, -10, 0], atol=1e-9)
    np.testing.assert_allclose(col(p, at_30, "trail.span"), [0, 1 / 30, 2 / 30, 2 / 30])  # 3 frames in 0.1 s
    at_60 = p.apply(frames(cols, walk, times=np.arange(4) / 60))
    np.testing.assert_allclose(col(p, at_60, "trail.span"), [0, 1 / 60, 2 / 60, 3 / 60])  # all 4 at 60 fps


def test_drop_leaves_groups_out_after_the_steps_used_them():
    cols = BODY + HAND
    steps = ["center:neck", "velocity", "hand_shape", "trailing:0.5"]
    full = Pipeline(steps, cols)
    p = Pipeline([*steps, "drop:pose2d+hands2d+root"], cols)
    assert list(p.groups) == ["vel", "handshape", "trail"]
    assert p.output_columns == [c for g in ("vel", "handshape", "trail") for c in full.groups[g]]
    hand = {"r_thumb_tip": (0, 0), "r_index_tip": (3, 4)}
    rows = [{"neck": (10 * k, 0), "r_wrist": (10 * k + k, 0)} | hand for k in range(5)]
    X = frames(cols, rows, times=np.arange(5) / 30)
    Y, F = p.apply(X), full.apply(X)
    np.testing.assert_array_equal(Y, F[:, [full.output_columns.index(c) for c in p.output_columns]])
    # the dropped centred wrist still drives the trailing window: 1 px a frame relative to the walking neck
    np.testing.assert_allclose(col(p, Y, "trail.disp.r_wrist.x"), [0, 1, 2, 3, 4], atol=1e-9)
    np.testing.assert_allclose(col(p, Y, "handshape.r_aperture"), 5)
    s = p.stream()
    np.testing.assert_array_equal(np.stack([s.step(x) for x in X]), Y)


BOTH_HANDS = HAND + [c.replace(".r_", ".l_") for c in HAND]


def test_active_hand_mirrors_the_frames_whose_left_hand_is_working_by_hand():
    cols = BODY + pose("l_wrist") + BOTH_HANDS
    steps = ["center:neck", "scale:shoulders", "velocity", "hand_shape", "trailing:0.35", "active_hand?move=0.5"]
    p, plain = Pipeline(steps, cols), Pipeline(steps[:-1], cols)
    assert p.output_columns == plain.output_columns  # the same columns: the working hand's in the r_ ones
    # how far each wrist has moved outwards, per frame: the left from frame 4 to 9, the right from frame 13
    right_out = [0.0] * 13 + [1.0, 2.0, 3.0, 4.0]
    left_out = [0.0] * 4 + [1.0, 2.0, 3.0, 4.0, 5.0, 6.0] + [6.0] * 7
    rows = []
    for r, l_ in zip(right_out, left_out):  # shoulders 2 px apart: a body size is 2 px; 1 px a frame
        rows.append(
            {
                "neck": (0, 0),
                "r_shoulder": (-1, 0),
                "l_shoulder": (1, 0),
                "r_wrist": (-3 - r, 5),
                "l_wrist": (3 + l_, 5),
            }
            | {"r_thumb_tip": (-3, 6), "r_index_tip": (-5, 6), "l_thumb_tip": (3, 6), "l_index_tip": (4, 6)}
        )
    X = frames(cols, rows, times=np.arange(len(rows)) / 10)  # the window: the last 4 frames (0.35 s)
    Y, F = p.apply(X), plain.apply(X)
    # the left wrist moves from frame 4, when its window holds 1 px (0.5 body sizes) against the right's 0; it
    # stays the working hand while both rest (frames 10-12), the right takes over when its window holds 1 px
    # against the left's 0: frame 13
    working_left = np.array([0] * 4 + [1] * 9 + [0] * 4, dtype=bool)
    mirrored = ~np.all(np.isclose(Y, F, equal_nan=True), axis=1)
    np.testing.assert_array_equal(mirrored, working_left)
    k = 7
    assert col(p, Y, "pose2d.r_wrist.x")[k] == -col(plain, F, "pose2d.l_wrist.x")[k] == -(3 + 4) / 2
    assert col(p, Y, "pose2d.r_wrist.y")[k] == col(plain, F, "pose2d.l_wrist.y")[k] == 5 / 2
    assert col(p, Y, "trail.disp.r_wrist.x")[k] == -1.5 and col(p, Y, "trail.disp.l_wrist.x")[k] == 0
    assert col(p, Y, "vel.r_wrist.x")[k] == -5 and col(p, Y, "vel.l_wrist.x")[k] == 0  # 0.5 body sizes in 0.1 s
    # the left hand's 1 px grip in the right-hand column, in body sizes; the right's 2 px in the left's
    assert col(p, Y, "handshape.r_aperture")[k] == 0.5 and col(p, Y, "handshape.l_aperture")[k] == 1
    np.testing.assert_array_equal(col(p, Y, "root.x"), col(plain, F, "root.x"))  # where the body is: kept
    s = p.stream()
    np.testing.assert_array_equal(np.stack([s.step(x) for x in X]), Y)


@pytest.mark.parametrize(
    "steps, match",
    [
        (["centre:neck"], "unknown"),
        (["velocity", "drop:bones"], r"no output group \['bones'\]; this pipeline's groups are"),
        (["velocity", "drop:pose2d+vel"], "leaves the net no input"),
        (["velocity", "drop"], "drop"),
        (["velocity", "velocity"], "twice"),
        (["scale:shoulders"], "list center"),
        (["carry_forward", "interpolate"], "choose one"),
        (["center:r_hip"], "r_hip"),
        (["scale:height", "center"], "shoulders or scale:torso"),
        (["hand_shape"], "hands2d"),
        (["trailing:0.5"], "list one of them"),
        (["hand_geometry"], "middle MCP"),
        (["hand_geometry?window=0"], "window must be >= 1"),
        (["hand_shape", "trailing:0"], "SECONDS must be > 0"),
        (["hand_shape", "trailing:long"], "SECONDS 'long' is not a number"),
        (["center", "hand_shape", "trailing", "active_hand"], "list scale too"),
        (["center", "scale:shoulders", "hand_shape", "trailing", "active_hand?move=0"], "move must be > 0"),
    ],
)
def test_bad_steps_are_refused_naming_them(steps, match):
    with pytest.raises(PreprocessError, match=match):
        Pipeline(steps, BODY)


# ----------------------------------------------------------------------------- real movements


@pytest.fixture(scope="module")
def rtg(shared_data, tmp_path_factory):
    folder = shared_data / "reach_to_grasp"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    files = [folder / f"{m}.csv.gz" for m in ("P1/P1_S_01", "P2/P2_M_02", "P3/P3_L_05")]
    ds = import_pose_csv(files, tmp_path_factory.mktemp("pp") / "rtg", operator_regex=r"^(P\d+)_", time_faults="drop")
    groups = ds.feature_groups("2d_hands")
    return ds, groups


CAUSAL = [
    "center:neck",
    "scale:shoulders",
    "missing_mask",
    "carry_forward",
    "velocity",
    "bones",
    "hand_shape",
    "hand_geometry?window=40",
    "trailing",
]


def _inputs(ds, groups, pipeline, rid):
    return ds.recordings[rid].matrix(pipeline.input_columns)


@pytest.mark.parametrize("steps", [CAUSAL, [*CAUSAL, "drop:pose2d+hands2d+root"]], ids=["all", "derived"])
def test_the_stream_equals_the_offline_pipeline_on_real_movements(rtg, steps):
    ds, groups = rtg
    raw = [c for cols in groups.values() for c in cols]
    p = Pipeline(steps, raw)
    X = _inputs(ds, groups, p, ds.recording_ids[0])
    assert np.isnan(X).any()  # OpenPose missed joints here
    Y = p.apply(X)
    s = p.stream()
    Z = np.stack([s.step(x) for x in X])
    np.testing.assert_array_equal(np.isnan(Z), np.isnan(Y))
    np.testing.assert_allclose(Z, Y, rtol=1e-5, atol=1e-5, equal_nan=True)


def test_active_hand_sees_a_mirrored_person_as_the_original_once_a_hand_has_worked(rtg):
    from har_utils.models.augment import Layout, mirror

    ds, groups = rtg
    raw = [c for cols in groups.values() for c in cols]
    steps = [*CAUSAL, "active_hand", "drop:root"]  # the root: where the body is in the image, not mirrored
    p, plain = Pipeline(steps, raw), Pipeline([*CAUSAL, "drop:root"], raw)
    X = _inputs(ds, groups, p, ds.recording_ids[0])
    mirrored_person, _ = mirror(X, np.zeros(len(X), dtype=np.int64), Layout.from_names(p.input_columns), np.arange(1))
    body = [i for i, c in enumerate(p.output_columns) if c != "vel.root.x"]  # the root's velocity: kept as well
    Y, Ym = p.apply(X)[:, body], p.apply(mirrored_person)[:, body]
    same = np.all(np.isclose(Ym, Y, rtol=1e-5, atol=1e-5, equal_nan=True), axis=1)
    # from the first frame where a hand clearly worked (the reach), both say "this hand" alike, to the end
    first = int(np.argmax(same))
    assert first < len(X) // 2 and same[first:].all()
    assert not np.isclose(plain.apply(mirrored_person), plain.apply(X), equal_nan=True).all(axis=1)[first:].all()
    s = p.stream()
    np.testing.assert_allclose(np.stack([s.step(x) for x in mirrored_person])[:, body], Ym, rtol=1e-5, atol=1e-5)
    with pytest.raises(PreprocessError, match=r"lacks \['l_wrist'\]"):
        Pipeline(steps, [c for c in raw if ".l_wrist." not in c])


def test_a_frame_where_nobody_was_found_stays_missing_never_zeros(rtg):
    ds, groups = rtg
    raw = [c for cols in groups.values() for c in cols]
    p = Pipeline([s for s in CAUSAL if s != "carry_forward"], raw)
    X = _inputs(ds, groups, p, ds.recording_ids[0]).copy()
    X[10:15, : len(raw)] = nan  # the pose estimator found nobody (OpenPose's 0, 0, 0 imported as NaN)
    Y = p.apply(X)
    derived = [c for g in ("pose2d", "hands2d", "root", "bones", "handshape") for c in p.groups[g]]
    gone = Y[10:15][:, [p.output_columns.index(c) for c in derived]]
    assert np.isnan(gone).all()  # the standardisation makes them the training mean, never the origin
    assert (Y[10:15][:, [p.output_columns.index(c) for c in p.groups["mask"]]] == 1).all()


def test_changing_a_future_frame_changes_no_past_output(rtg):
    ds, groups = rtg
    raw = [c for cols in groups.values() for c in cols]
    for steps, causal in ((CAUSAL, True), (["center:neck", "interpolate", "velocity"], False)):
        p = Pipeline(steps, raw)
        X = _inputs(ds, groups, p, ds.recording_ids[1])[:120].copy()
        k = 80
        X[k - 3 : k, : len(raw)] = nan  # a gap up to the frame that changes: interpolation reads across it
        Y = p.apply(X)
        X2 = X.copy()
        X2[k:, : len(raw)] = X2[k:, : len(raw)] * 1.5 + 7  # the future moves elsewhere
        X2[k + 5 : k + 9, : len(raw)] = np.nan  # and goes missing
        Y2 = p.apply(X2)
        same = np.allclose(Y[:k], Y2[:k], equal_nan=True)
        assert same == causal, steps
        assert not np.allclose(Y[k:], Y2[k:], equal_nan=True)


# a window model (the LSTMs) streams preprocessed inputs too: tests/test_streaming.py, on simulated data
# the FNN's Reach-to-Grasp default (params/hparams/reach_to_grasp_sized.yaml), as shipped
SIZED_FNN = load_hparams("reach_to_grasp_sized", "fnn")["preprocess"]


@pytest.mark.parametrize(
    "model, hp, steps",
    [("mstcn", {"stages": 2, "layers": 3, "channels": 8}, CAUSAL), ("fnn", {}, CAUSAL), ("fnn", {}, SIZED_FNN)],
    ids=["mstcn", "fnn", "fnn-sized-default"],
)
def test_model_file_round_trip_and_live_equals_offline(rtg, tmp_path, model, hp, steps):
    torch.set_num_threads(1)
    ds, groups = rtg
    if "operator_scale" in steps:  # the sized default reads an operator's calibration: one, made up, per person
        geometry = Pipeline(["hand_geometry"], groups["hands2d"]).groups["handgeo"]
        groups = {**groups, OPCAL: [c.replace("handgeo.", f"{OPCAL}.") for c in geometry]}
    raw = [c for cols in groups.values() for c in cols]
    hp = {"epochs": 1, "threads": 1, "preprocess": steps, **hp, **({"causal": True} if model == "mstcn" else {})}
    clf = build_classifier(model, 2, group_slices(groups), hp, 0, ["rest", "reach"], raw)
    cols = clf.input_columns
    assert cols[-1] == "time" and clf.n_features == clf.preprocess.n_outputs
    positions = [c for c in clf.feature_names if c.split(".")[0] in ("pose2d", "hands2d", "root")]
    assert bool(positions) == (steps is CAUSAL)  # the sized default drops the positions and the root

    def matrix(r):
        calibration = {c: 1.0 + 0.1 * k + 0.05 * ds.recording_ids.index(r) for k, c in enumerate(groups.get(OPCAL, []))}
        return ds.recordings[r].table.assign(**calibration)[cols].to_numpy(np.float64)

    recs = [(matrix(r)[:150], np.arange(150) % 2) for r in ds.recording_ids]  # short: fast
    clf.fit(recs[:1], recs[2:], progress=False)
    X = matrix(ds.recording_ids[2])[:200]
    offline = clf.predict_proba(X)
    folder = save_model(tmp_path / "m", clf)
    manifest = read_model_manifest(folder)
    assert manifest["columns"] == cols and manifest["hparams"]["preprocess"] == steps
    assert manifest["preprocess"]["output_columns"] == clf.feature_names and manifest["format_version"] == 2
    back = read_predictor(folder)
    np.testing.assert_array_equal(back.predict_proba(X), offline)
    online = StreamingRecognizer(back).predict_stream(X)
    np.testing.assert_allclose(online, offline, atol=1e-5, rtol=0)


def test_live_refuses_an_offline_only_preprocessing_and_fills_the_time_column(rtg):
    ds, groups = rtg
    raw = [c for cols in groups.values() for c in cols]
    hp = {"epochs": 1, "threads": 1, "stages": 1, "layers": 2, "channels": 4, "causal": True}
    clf = build_classifier(
        "mstcn", 2, group_slices(groups), {**hp, "preprocess": ["interpolate"]}, 0, ["rest", "reach"], raw
    )
    rid = ds.recording_ids[0]
    clf.fit([(ds.recordings[rid].matrix(clf.input_columns), np.zeros(len(ds.recordings[rid]), dtype=np.int64))], [])
    with pytest.raises(LiveError, match="offline only"):
        StreamingRecognizer(clf.predictor)
    index = _column_index(raw[:3], raw[:2] + ["time"], "the source")
    np.testing.assert_array_equal(_model_row(np.array([1.0, 2.0, 3.0]), 4.5, index), [1.0, 2.0, 4.5])


def test_preprocess_is_a_checked_hyper_parameter(rtg):
    ds, groups = rtg
    raw = [c for cols in groups.values() for c in cols]
    with pytest.raises(HparamsError, match="unknown preprocessing step"):
        build_classifier("mstcn", 2, group_slices(groups), {"preprocess": ["centre"]}, 0, ["rest", "reach"], raw)
    with pytest.raises(HparamsError, match="list of preprocessing steps"):
        build_classifier("mstcn", 2, group_slices(groups), {"preprocess": "center"}, 0, ["rest", "reach"], raw)

"""The live runner as a pipeline (source thread -> pose thread -> features + model + publish): the same
messages as one stage after the other, drops counted where they happen, errors and Ctrl-C end it cleanly."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from har_utils.capture.sources import SyntheticRGBDSource
from har_utils.core.interfaces import Detection, Frame
from har_utils.live.publish import validate_message
from har_utils.live.runner import LiveOptions, LiveStageError, run_live
from har_utils.perception.featurizer import FrameFeaturizer, feature_columns
from har_utils.perception.objects import ColourMarkerDetector
from har_utils.sim.simulator import write_synthetic_dataset
from live_models import TruthPoses, train_predictor

PIECES = ["roller", "labyrinth_hanger", "shunt_bracket", "bumper_bracket", "anti_opening_device"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return write_synthetic_dataset(
        "ech", tmp_path_factory.mktemp("pipe") / "ds", seed=5, runs_per_operator=1, scale=0.3
    )


@pytest.fixture(scope="module")
def lstm3s(sim):
    return train_predictor(sim, "lstm3s", "all", window=3)


@pytest.fixture(scope="module")
def fnn2d(sim):
    return train_predictor(sim, "fnn", "2d")


def _live_threads() -> list[str]:
    return [t.name for t in threading.enumerate() if t.name.startswith("har-live") and t.is_alive()]


class Recording(FrameFeaturizer):
    """A FrameFeaturizer that keeps every feature row it computed, and may fail or stall on chosen frames."""

    def __init__(self, *args, fail_at: int | None = None, slow: float = 0.0, **kw):
        super().__init__(*args, **kw)
        self.rows, self.fail_at, self.slow = [], fail_at, slow

    def features_from(self, frame, people, stages=None, objects=None):
        if frame.index == self.fail_at:
            raise ValueError("depth image torn")
        time.sleep(self.slow)
        row = super().features_from(frame, people, stages, objects)
        self.rows.append(row)
        return row


class FixedPose:
    """A pose backend (estimate on the image) that sleeps `delay` s per image and may raise on its n-th call."""

    name = "fixed"

    def __init__(self, delay: float = 0.0, fail_on_call: int | None = None):
        self.delay, self.fail_on_call, self.calls = delay, fail_on_call, 0
        xy = np.stack([np.linspace(20, 140, 18), np.linspace(10, 110, 18)], axis=1)
        self.people = np.concatenate([xy, np.ones((18, 1))], axis=1)[None]

    def estimate(self, image):
        self.calls += 1
        if self.calls == self.fail_on_call:
            raise RuntimeError("pose graph crashed")
        time.sleep(self.delay)
        return self.people


class TimedPose(FixedPose):
    """FixedPose that records when each call ran: (frame number in call order, start, end)."""

    def __init__(self, delay: float):
        super().__init__(delay)
        self.spans = []

    def estimate(self, image):
        t0 = time.monotonic()
        people = super().estimate(image)
        self.spans.append((t0, time.monotonic()))
        return people


class TimedDetector:
    """An object backend that takes `delay` s per image, records when and in which thread it ran,
    and raises on its n-th call."""

    name = "timed"

    def __init__(self, delay: float, fail_on_call: int | None = None):
        self.delay, self.fail_on_call, self.spans, self.threads = delay, fail_on_call, [], []

    def detect(self, image):
        if len(self.spans) + 1 == self.fail_on_call:
            raise RuntimeError("detector weights unreadable")
        t0 = time.monotonic()
        time.sleep(self.delay)
        self.spans.append((t0, time.monotonic()))
        self.threads.append(threading.current_thread().name)
        return [Detection("roller", 0.9, (1.0, 2.0, 3.0, 4.0))]


class Camera:
    """`n` copies of one RGB-D image delivered every 1/fps s like a camera (realtime: the runner keeps the latest)."""

    def __init__(self, n: int, fps: float = 100.0, endless: bool = False):
        self.n, self.fps, self.endless, self.realtime = n, fps, endless, True
        self.color = np.full((120, 160, 3), 90, np.uint8)
        self.depth = np.full((120, 160), 2000, np.uint16)
        self.closed = threading.Event()

    def __iter__(self):
        k = 0
        while (self.endless or k < self.n) and not self.closed.is_set():
            yield Frame(index=k, time=k / self.fps, color=self.color, depth=self.depth)
            k += 1
            time.sleep(1.0 / self.fps)

    def close(self):
        self.closed.set()


def _featurizer(source):
    """The image path's featurizer on a synthetic source: its true joints (6 frames hidden), colour markers."""
    return Recording(
        TruthPoses(source, hide=range(20, 26)),
        ColourMarkerDetector("synthetic", PIECES),
        PIECES,
        threshold=0.85,
        image_size=(1920, 1080),
    )


def _image_run(sim, model, pipeline: bool, n: int = 50):
    source = SyntheticRGBDSource("ech", seed=0, fps=13, size=(320, 240), scale=0.3)
    featurizer = _featurizer(source)
    msgs = []
    summary = run_live(
        source,
        model,
        LiveOptions(realtime=False, max_frames=n, stall_periods=1000, pipeline=pipeline),
        features=featurizer,
        publish=False,
        on_message=msgs.append,
    )
    return summary, msgs, np.array(featurizer.rows)


def test_pipelined_gives_the_sequential_messages_which_equal_offline(sim, lstm3s):
    seq_summary, seq, seq_rows = _image_run(sim, lstm3s, pipeline=False)
    pipe_summary, pipe, pipe_rows = _image_run(sim, lstm3s, pipeline=True)
    assert not seq_summary.pipelined and pipe_summary.pipelined
    assert seq_summary.frames == pipe_summary.frames == 50 and pipe_summary.frames_skipped == 0
    assert [m["frame"] for m in pipe] == [m["frame"] for m in seq] == list(range(50))
    for key in ("probabilities", "action", "confidence", "no_person", "frames_skipped", "frames_skipped_by"):
        assert [m[key] for m in pipe] == [m[key] for m in seq], key  # bit for bit, not approximately
    np.testing.assert_array_equal(pipe_rows, seq_rows)
    assert "handoff" in pipe[0]["stages_ms"] and "handoff" not in seq[0]["stages_ms"]
    assert {"queue", "pose", "operator", "depth", "objects", "model"} <= set(pipe[0]["stages_ms"])
    for m in pipe:
        validate_message(m)
    # and both are the offline model on the same feature rows
    columns = feature_columns(PIECES)
    index = [columns.index(c) for c in lstm3s.feature_names]
    proba = np.array([[m["probabilities"][c] for c in sim.classes] for m in pipe])
    np.testing.assert_allclose(proba, lstm3s.predict_proba(pipe_rows[:, index]), atol=1e-5, rtol=0)
    assert [m["no_person"] for m in pipe] == [20 <= k < 26 for k in range(50)]


@pytest.mark.parametrize("slow_stage", ["pose", "recognition"])
def test_a_stage_too_slow_drops_frames_and_every_drop_is_in_the_stream(fnn2d, slow_stage):
    n = 40
    pose = FixedPose(delay=0.04 if slow_stage == "pose" else 0.0)  # frames come every 10 ms
    featurizer = Recording(pose, slow=0.04 if slow_stage == "recognition" else 0.0)
    msgs = []
    summary = run_live(  # no budget: the pose stage queues every frame it takes (a budget: below)
        Camera(n),
        fnn2d,
        LiveOptions(stall_periods=1000, budget_ms=None),
        features=featurizer,
        publish=False,
        on_message=msgs.append,
    )
    assert summary.pipelined and summary.frames < n
    assert summary.frames + summary.frames_skipped == n  # none lost silently
    assert summary.frames_dropped == summary.frames_skipped and summary.source_dropped == 0
    assert sum(m["frames_skipped"] for m in msgs) == summary.frames_skipped
    for m in msgs:
        assert sum(m["frames_skipped_by"].values()) == m["frames_skipped"]
        validate_message(m)
    by = {}
    for m in msgs:
        for k, v in m["frames_skipped_by"].items():
            by[k] = by.get(k, 0) + v
    assert by == summary.skipped_by and "source" not in by
    # the stage that could not keep up is named for (most of) the drops
    assert by.get(slow_stage, 0) > summary.frames_skipped / 2
    # frames that were posed were all predicted, and the pose backend saw no dropped frame
    assert pose.calls == summary.frames == len(featurizer.rows)


@pytest.mark.parametrize("pipeline", [True, False])
def test_a_failing_pose_stage_ends_the_run_naming_the_frame(fnn2d, pipeline):
    featurizer = FrameFeaturizer(FixedPose(fail_on_call=8))
    source = SyntheticRGBDSource("ech", seed=0, fps=13, size=(160, 120), scale=0.3)
    with pytest.raises(
        LiveStageError, match="the pose stage failed on frame 7 of synthetic:ech.*: RuntimeError: pose graph crashed"
    ) as err:
        run_live(
            source,
            fnn2d,
            LiveOptions(realtime=False, pipeline=pipeline, stall_periods=1000),
            features=featurizer,
            publish=False,
        )
    assert err.value.stage == "pose" and err.value.frame == 7
    assert err.value.summary.frames == 7  # the frames before it were predicted
    assert _live_threads() == []


@pytest.mark.parametrize("pipeline", [True, False])
def test_a_failing_features_stage_ends_the_run_naming_the_frame(fnn2d, pipeline):
    featurizer = Recording(FixedPose(), fail_at=5)
    source = SyntheticRGBDSource("ech", seed=0, fps=13, size=(160, 120), scale=0.3)
    with pytest.raises(
        LiveStageError, match="the recognition stage failed on frame 5 .*ValueError: depth image torn"
    ) as err:
        run_live(
            source,
            fnn2d,
            LiveOptions(realtime=False, pipeline=pipeline, stall_periods=1000),
            features=featurizer,
            publish=False,
        )
    assert err.value.stage == "recognition" and err.value.summary.frames == 5
    assert _live_threads() == []


@pytest.mark.parametrize("pipeline", [True, False])
def test_ctrl_c_and_the_time_limit_leave_no_thread_behind(fnn2d, pipeline):
    seen = []

    def ctrl_c_at_the_4th_message(message):  # not "at frame 3": that frame may well be dropped
        seen.append(message)
        if len(seen) == 4:
            raise KeyboardInterrupt

    camera = Camera(0, fps=50, endless=True)
    # the pose call in flight when Ctrl-C comes (0.1 s) is waited for, not abandoned
    summary = run_live(
        camera,
        fnn2d,
        LiveOptions(pipeline=pipeline),
        features=FrameFeaturizer(FixedPose(delay=0.1)),
        publish=False,
        on_message=ctrl_c_at_the_4th_message,
    )
    assert summary.interrupted and summary.frames == 4 and camera.closed.is_set()
    assert _live_threads() == []
    camera = Camera(0, fps=50, endless=True)
    summary = run_live(
        camera,
        fnn2d,
        LiveOptions(max_seconds=0.5, pipeline=pipeline),
        features=FrameFeaturizer(FixedPose(delay=0.02)),
        publish=False,
    )
    assert not summary.interrupted and summary.frames > 0 and camera.closed.is_set()
    assert _live_threads() == []


@pytest.mark.parametrize("buffer_frames", [1, 2])
def test_every_drop_is_counted_whatever_the_buffer(fnn2d, buffer_frames):
    n = 40
    summary = run_live(
        Camera(n),
        fnn2d,
        LiveOptions(stall_periods=1000, buffer_frames=buffer_frames, budget_ms=None),
        features=Recording(FixedPose(delay=0.04)),
        publish=False,
    )
    assert 0 < summary.frames < n and summary.frames + summary.frames_skipped == n


def test_a_buffer_of_no_frames_is_refused(fnn2d):
    with pytest.raises(ValueError, match="buffer_frames must be >= 1"):
        run_live(Camera(3), fnn2d, LiveOptions(buffer_frames=0), features=Recording(FixedPose()), publish=False)


@pytest.mark.parametrize("pipeline", [True, False])
def test_the_object_detector_runs_beside_the_frames_pose_when_pipelined(fnn2d, pipeline):
    # objects need the image only: pipelined, each frame's detection runs in its own thread while that
    # frame's pose runs (their spans overlap), and gives the same rows as one after the other
    n = 8
    pose, detector = TimedPose(delay=0.05), TimedDetector(delay=0.05)
    featurizer = Recording(pose, detector, ["roller"], threshold=0.5)
    msgs = []
    summary = run_live(
        Camera(n, fps=5),
        fnn2d,
        LiveOptions(realtime=False, stall_periods=1000, pipeline=pipeline),
        features=featurizer,
        publish=False,
        on_message=msgs.append,
    )
    assert summary.frames == n and len(pose.spans) == len(detector.spans) == n
    overlapping = [d0 < p1 and p0 < d1 for (p0, p1), (d0, d1) in zip(pose.spans, detector.spans)]
    if pipeline:
        assert all(overlapping) and set(detector.threads) == {"har-live-objects_0"}
        assert all({"objects", "objects wait"} <= set(m["stages_ms"]) for m in msgs)
    else:
        assert not any(overlapping) and set(detector.threads) == {threading.main_thread().name}
        assert all("objects wait" not in m["stages_ms"] for m in msgs)
    columns = feature_columns(["roller"])
    np.testing.assert_array_equal(np.array(featurizer.rows)[:, columns.index("obj.roller")], np.float32(0.9))
    assert _live_threads() == []


@pytest.mark.parametrize("pipeline", [True, False])
def test_a_failing_object_detector_ends_the_run_naming_the_frame(fnn2d, pipeline):
    featurizer = FrameFeaturizer(FixedPose(), TimedDetector(0.0, fail_on_call=4), ["roller"], threshold=0.5)
    source = SyntheticRGBDSource("ech", seed=0, fps=13, size=(160, 120), scale=0.3)
    with pytest.raises(
        LiveStageError, match="the recognition stage failed on frame 3 .*RuntimeError: detector weights unreadable"
    ) as err:
        run_live(
            source,
            fnn2d,
            LiveOptions(realtime=False, pipeline=pipeline, stall_periods=1000),
            features=featurizer,
            publish=False,
        )
    assert err.value.stage == "recognition" and err.value.frame == 3 and err.value.summary.frames == 3
    assert _live_threads() == []


def test_under_a_budget_a_slow_pose_costs_freshness_not_messages(fnn2d):
    # frames every 20 ms, a pose of 50 ms, a budget of 30 ms: no frame can wait for a pose, so the poses run
    # beside the frames (the first one's, then one every refresh_s) and every frame carries the last one
    n = 60
    pose = FixedPose(delay=0.05)
    featurizer = Recording(pose)
    msgs, notes = [], []
    summary = run_live(
        Camera(n, fps=50),
        fnn2d,
        LiveOptions(stall_periods=1000, budget_ms=30.0),
        features=featurizer,
        publish=False,
        on_message=msgs.append,
        on_note=notes.append,
    )
    assert summary.budget_ms == 30.0 and summary.pipelined
    assert summary.frames + summary.frames_skipped == n  # none lost silently
    assert "pose" not in summary.skipped_by  # no frame waited behind a pose
    assert 0 < summary.pose_refreshes <= pose.calls < summary.frames == len(featurizer.rows)
    times = {m["frame"]: m["stream_time"] for m in msgs}
    posed = set()
    for m in msgs:
        validate_message(m)
        if m["pose_fresh"]:
            assert m["pose_age_ms"] == 0.0
            posed.add(m["frame"])
        elif m["pose_age_ms"] is None:  # before the first pose landed: nobody, and the message says so
            assert m["no_person"]
        else:  # the carried pose is an earlier frame's, by the stream's time stamps
            source_time = m["stream_time"] - m["pose_age_ms"] / 1000
            assert m["pose_age_ms"] > 0 and any(abs(t - source_time) < 1e-6 for t in times.values())
            assert not m["no_person"]
    assert summary.pose_fresh_frames == len(posed)
    assert summary.pose_age_ms["n"] == sum(m["pose_age_ms"] is not None for m in msgs)
    assert len(notes) == 1 and "budget 30 ms" in notes[0]
    assert _live_threads() == []


def test_under_a_budget_every_frame_fresh_is_the_sequential_stream_which_is_offline(sim, lstm3s):
    # a budget every pose fits: each frame waits for its own pose, and the stream is the one without a budget
    source = SyntheticRGBDSource("ech", seed=0, fps=13, size=(320, 240), scale=0.3)

    class Paced:  # the synthetic source as a camera: realtime, so the budget applies
        realtime, fps = True, 13.0

        def __iter__(self):
            for k, frame in enumerate(source):
                if k == 30:
                    return
                time.sleep(1 / 40)
                yield frame

        def close(self):
            source.close()

    featurizer = _featurizer(source)
    msgs = []
    summary = run_live(
        Paced(),
        lstm3s,
        LiveOptions(stall_periods=1000, budget_ms=10_000.0),
        features=featurizer,
        publish=False,
        on_message=msgs.append,
    )
    assert summary.budget_ms == 10_000.0
    assert all(m["pose_fresh"] and m["pose_age_ms"] == 0.0 for m in msgs)
    assert summary.pose_refreshes == summary.pose_fresh_frames == summary.frames == len(msgs)
    rows = np.array(featurizer.rows)
    columns = featurizer.columns
    index = [columns.index(c) for c in lstm3s.feature_names]
    proba = np.array([[m["probabilities"][c] for c in sim.classes] for m in msgs])
    np.testing.assert_allclose(proba, lstm3s.predict_proba(rows[:, index]), atol=1e-5, rtol=0)


def test_under_a_budget_a_failing_pose_ends_the_run_naming_its_frame(fnn2d):
    with pytest.raises(LiveStageError, match="the pose stage failed on frame .*pose graph crashed") as err:
        run_live(
            Camera(40, fps=50),
            fnn2d,
            LiveOptions(stall_periods=1000, budget_ms=30.0),
            features=FrameFeaturizer(FixedPose(fail_on_call=3)),
            publish=False,
        )
    assert err.value.stage == "pose" and err.value.frame is not None and err.value.frame >= 2
    assert _live_threads() == []


@pytest.mark.parametrize("budget_ms", [0.0, -5.0, float("nan")])
def test_a_budget_that_is_not_a_positive_time_is_refused(fnn2d, budget_ms):
    with pytest.raises(ValueError, match="budget_ms must be a positive"):
        run_live(Camera(3), fnn2d, LiveOptions(budget_ms=budget_ms), features=Recording(FixedPose()), publish=False)

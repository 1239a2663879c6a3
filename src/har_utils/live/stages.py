"""The live pipeline's stages: the reader thread (stage 1), the pose thread (stage 2: a queue-fed
PoseStage, or under a latency budget a PoseWorker handed one frame at a time), and a featurizer split
into the halves they run (runner's module docstring describes the pipeline).

Stage 3, the recogniser and publishing, is `runner.run_live`'s own loop.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from .thread_priority import lower_pose_priority

END = object()  # the end of the frames, handed down the pipeline


def ms_since(t0: float) -> float:
    return 1000.0 * (time.perf_counter() - t0)


class Failure:
    """A stage raised: handed down the pipeline in frame order, so the frames before it are still
    predicted, and raised by the last stage as LiveSourceError/LiveStageError."""

    def __init__(self, stage: str, frame: int | None, error: BaseException):
        self.stage, self.frame, self.error = stage, frame, error


def put_until_stopped(q: queue.Queue, item: Any, stop: threading.Event) -> None:
    """Block until `item` is in `q`, but give up once `stop` is set (a stage must never hang on exit)."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return
        except queue.Full:
            continue


class Reader(threading.Thread):
    """Stage 1: iterates the source (capture and decode happen in its iterator) into a queue:
    keep-latest for realtime sources, blocking otherwise.

    A frame pushed out of the keep-latest queue by a newer one is recorded in `drops` as (frame
    number, the stage that was busy: `busy()`), for the next message's `frames_skipped_by`.
    `last_arrival` is when the source last delivered (the stall clock)."""

    def __init__(self, source: Any, keep_latest: bool, busy: Callable[[], str], buffer_frames: int = 1):
        super().__init__(name="har-live-source", daemon=True)
        self.source, self.keep_latest, self.busy = source, keep_latest, busy
        self.q: queue.Queue = queue.Queue(maxsize=buffer_frames if keep_latest else 8)
        self.stop = threading.Event()
        self.dropped = 0
        self.drops: deque[tuple[int, str]] = deque()
        self.last_arrival: float | None = None

    def _put(self, item: Any, droppable: bool) -> None:
        while not self.stop.is_set():
            if droppable and self.keep_latest:
                try:
                    self.q.put_nowait(item)
                    return
                except queue.Full:
                    try:
                        stale = self.q.get_nowait()  # the waiting frame is stale now: drop it
                    except queue.Empty:
                        continue
                    self.dropped += 1
                    self.drops.append((int(stale[0].index), self.busy()))
                    continue
            put_until_stopped(self.q, item, self.stop)
            return

    def run(self) -> None:
        try:
            for frame in self.source:
                if self.stop.is_set():
                    break
                self.last_arrival = time.monotonic()
                self._put((frame, self.last_arrival), droppable=True)
        except BaseException as e:  # handed to the last stage, which raises it with the frame named
            self._put(Failure("source", None, e), droppable=False)
            return
        self._put(END, droppable=False)


class PoseStage(threading.Thread):
    """Stage 2: the pose half of each frame's features (`prepare`), in frame order.

    Its output queue blocks (no dropping here): when stage 3 is behind, this thread waits with a
    finished frame (`busy` = "recognition") and newer frames are dropped at the reader's queue,
    before any pose work is spent on them. MediaPipe's graph runs in C++ threads without the GIL,
    so this overlaps the Python of stage 3 on the other core. Late frames (a number not after the
    last one) are discarded here, as the sequential loop does before the pose backend sees them:
    a stateful tracker gets exactly the same frames in both modes."""

    def __init__(
        self, inq: queue.Queue, prepare: Callable[[Any, dict], Any], slots: int, max_frames: int | None = None
    ):
        super().__init__(name="har-live-pose", daemon=True)
        self.inq, self.prepare, self.max_frames = inq, prepare, max_frames
        self.q: queue.Queue = queue.Queue(maxsize=slots)
        self.stop = threading.Event()
        self.busy = "pose"
        self.late = 0

    def _put(self, item: Any) -> None:
        put_until_stopped(self.q, item, self.stop)

    def run(self) -> None:
        last: int | None = None
        done = 0
        while not self.stop.is_set():
            if self.max_frames is not None and done >= self.max_frames:
                self._put(END)  # every frame posed is predicted: no pose work past the run's end
                return
            try:
                item = self.inq.get(timeout=0.1)
            except queue.Empty:
                continue
            if item is END or isinstance(item, Failure):
                self._put(item)
                return
            frame, arrival = item
            index = int(frame.index)
            if last is not None and index <= last:
                self.late += 1
                continue
            last = index
            stages = {"queue": 1000.0 * (time.monotonic() - arrival)}
            try:
                payload = self.prepare(frame, stages)
            except BaseException as e:  # handed on in order; the last stage raises it with the frame named
                self._put(Failure("pose", index, e))
                return
            self.busy = "recognition"
            self._put((frame, arrival, stages, payload, time.monotonic()))
            self.busy = "pose"
            done += 1


def feature_halves(
    featurizer: Any, objects_pool: ThreadPoolExecutor | None = None
) -> tuple[Callable[[Any, dict], Any] | None, Callable[[Any, Any, dict], np.ndarray]]:
    """(prepare, finish): a frame's features as two calls, prepare(frame, stages) -> payload for the
    pose stage and finish(frame, payload, stages) -> raw row for the last stage; both add their
    milliseconds to `stages`. A FrameFeaturizer splits at the pose (pose_of / features_from); with
    `objects_pool` its `objects_of` (which needs the image only) is submitted there as the pose
    starts, so the object detector runs on the other core while the pose backend runs, and finish
    collects it. Any other featurizer runs whole in `prepare`; without one (feature frames) there
    is no prepare."""
    if featurizer is None:

        def finish_features(frame, payload, stages):
            t = time.perf_counter()
            raw = np.asarray(frame.features, dtype=np.float32)
            stages["features"] = ms_since(t)
            return raw

        return None, finish_features
    if callable(getattr(featurizer, "pose_of", None)) and callable(getattr(featurizer, "features_from", None)):
        if objects_pool is None or not callable(getattr(featurizer, "objects_of", None)):
            return (
                lambda frame, stages: featurizer.pose_of(frame, stages=stages),
                lambda frame, people, stages: np.asarray(
                    featurizer.features_from(frame, people, stages), dtype=np.float32
                ),
            )

        def prepare_overlapped(frame, stages):
            object_stages: dict = {}
            found = objects_pool.submit(featurizer.objects_of, frame, object_stages)
            return featurizer.pose_of(frame, stages=stages), found, object_stages

        def finish_overlapped(frame, payload, stages):
            people, found, object_stages = payload
            t = time.perf_counter()
            objects = found.result()  # raises the detector's error here, on this frame
            stages.update(object_stages)
            stages["objects wait"] = ms_since(t)
            return np.asarray(featurizer.features_from(frame, people, stages, objects=objects), dtype=np.float32)

        return prepare_overlapped, finish_overlapped

    def prepare_whole(frame, stages):
        t = time.perf_counter()
        raw = np.asarray(featurizer(frame), dtype=np.float32)
        stages.update(getattr(featurizer, "last_stages_ms", {}) or {"features": ms_since(t)})
        return raw

    return prepare_whole, lambda frame, raw, stages: raw


class PoseWorker(threading.Thread):
    """The pose thread under a latency budget (budget.py): poses one frame when handed one (`submit`,
    refused while busy), never a queue of them, so the last stage never waits behind it. The last
    finished pose is `take`n by the last stage (frame, people, pose ms) or an error it raised
    (Failure("pose", frame)); `wait(timeout)` blocks until the pose in flight is done."""

    def __init__(self, pose: Callable[[Any, dict], Any]):
        super().__init__(name="har-live-pose", daemon=True)
        self.pose = pose
        self.stop = threading.Event()
        self._cond = threading.Condition()
        self._job: Any = None
        self._done: Any = None
        self._busy = False
        self.started_poses = 0

    @property
    def idle(self) -> bool:
        with self._cond:
            return not self._busy

    def submit(self, frame: Any) -> bool:
        with self._cond:
            if self._busy:
                return False
            self._job, self._busy = frame, True
            self.started_poses += 1
            self._cond.notify_all()
            return True

    def wait(self, timeout: float) -> bool:
        """True once no pose is in flight (the result is ready to take), False after `timeout` s."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._busy, timeout=max(0.0, timeout))

    def take(self) -> Any:
        """The pose finished since the last take: (frame, people, pose ms) or a Failure; None if none."""
        with self._cond:
            done, self._done = self._done, None
            return done

    def run(self) -> None:
        lower_pose_priority()  # the last stage gets the CPU first, the pose what is left (thread_priority)
        while not self.stop.is_set():
            with self._cond:
                if not self._cond.wait_for(lambda: self._job is not None or self.stop.is_set(), timeout=0.1):
                    continue
                frame, self._job = self._job, None
            if frame is None:
                continue
            stages: dict = {}
            try:
                people: Any = self.pose(frame, stages)
                done: Any = (frame, people, stages.get("pose", 0.0))
            except BaseException as e:  # handed to the last stage, which raises it with the frame named
                done = Failure("pose", int(frame.index), e)
            with self._cond:
                self._done, self._busy = done, False
                self._cond.notify_all()


def budget_halves(
    featurizer: Any, objects_pool: ThreadPoolExecutor | None = None
) -> tuple[Callable[[Any, dict], Any], Callable[[Any], Any], Callable[[Any, Any, Any, dict], np.ndarray]] | None:
    """(pose, begin, finish) of a FrameFeaturizer for the budgeted path, None for a featurizer that
    cannot split at the pose: pose(frame, stages) -> people (the PoseWorker's), begin(frame) -> the
    frame's objects started beside the pose (`objects_pool`) or None, finish(frame, people, begun,
    stages) -> raw row with whichever people the frame gets, its own or the carried ones."""
    if not (callable(getattr(featurizer, "pose_of", None)) and callable(getattr(featurizer, "features_from", None))):
        return None

    def pose(frame, stages):
        return featurizer.pose_of(frame, stages=stages)

    def begin(frame):
        if objects_pool is None or not callable(getattr(featurizer, "objects_of", None)):
            return None
        object_stages: dict = {}
        return objects_pool.submit(featurizer.objects_of, frame, object_stages), object_stages

    def finish(frame, people, begun, stages):
        objects = None
        if begun is not None:
            found, object_stages = begun
            t = time.perf_counter()
            objects = found.result()  # raises the detector's error here, on this frame
            stages.update(object_stages)
            stages["objects wait"] = ms_since(t)
        return np.asarray(featurizer.features_from(frame, people, stages, objects=objects), dtype=np.float32)

    return pose, begin, finish

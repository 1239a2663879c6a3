"""Live recognition: frames from a source -> features -> StreamingRecognizer -> JSON prediction messages.

`run_live(source, model, ...)` takes frames from either kind of source:

* `FeatureReplaySource` (here): a dataset recording's feature rows replayed at its fps (or faster),
  yielding `FeatureFrame`s. It makes the whole live path runnable and testable without a camera.
* any backends.Source of RGB-D `Frame`s (sources.open_source: cameras, PlaybackSource,
  SyntheticRGBDSource) with a perception.featurizer.FrameFeaturizer (pose backend -> depth per
  joint -> work-piece presence -> operator, the very code the extraction runs per frame).

and publishes one message per frame (publish.PredictionPublisher; schema in docs/stream_schema.md).

Documented choices (robustness):

* A pipeline of three stages in three threads, joined by bounded FIFO queues, so frames keep
  their order: (1) the source's iteration (capture, decode) in a reader thread; (2) with a
  featurizer, its pose half (`FrameFeaturizer.pose_of`: the pose backend, MediaPipe's C++ graph,
  which runs without the GIL) in a pose thread; (3) in the calling thread the rest of the
  features (`features_from`: depth per joint, objects, the online operator choice), the model,
  JSON and publishing. So the pose of frame k+1 overlaps the rest of frame k. The object
  detector needs the image only, so it runs for frame k in a fourth thread (`objects_of`) while
  frame k's pose runs, and stage 3 collects it (`objects wait`): it leaves the latency's
  critical path (measured: benchmarks/bench_live.py section 4). Stage 3 steps the
  recogniser once per frame in frame order on the very feature rows the sequential loop computes,
  so the messages are the same (tests/test_live_pipeline.py); `pipeline=False` runs stages 2 and
  3 one after the other in the calling thread (the loop before issue 13, for comparison).
* Where frames are dropped: only at the reader's queue, never after work was spent on them. A
  realtime source (a camera, a replay with realtime=True) never waits for the recogniser: when a
  newer frame arrives while `buffer_frames` (default 2) are already waiting, the oldest is dropped
  (`frames_dropped`), like a camera's small frame buffer, so latency never accumulates. The pose stage's output queue
  (one slot) blocks instead: when stage 3 is behind, the pose stage waits and the drops happen
  at the reader's queue. Each drop is recorded with the stage that was busy (`pose`, or
  `recognition` when the pose stage was held up by stage 3), and the next message's
  `frames_skipped_by` splits its `frames_skipped` into those and `source` (numbers the source
  itself never delivered: a camera's or a replay's pacing). A non-realtime source (a file read as
  fast as possible) blocks instead, so every frame is processed.
* Dropped frames are predicted through: windows then span the missing frames, as they would
  offline on a recording with drops. A frame whose number is not after the last processed one
  arrived late or out of order and is discarded (`late_frames`) before the pose backend sees it.
* Stalled source: when the source has delivered no frame for more than `stall_periods` frame
  periods (a frame still in the pose stage is news, not silence), a gap message (`gap: true`, no
  action, no probabilities) is published at the frame rate until frames resume, so a subscriber
  can tell "no news" from "a dead recogniser". When they resume, the recogniser restarts its
  windows (start padding again: a window must not join frames from before and after a stall)
  while the online task decoder keeps its progress (the task went on).
* Errors: a stage that raises hands the error down the pipeline in frame order, so the frames
  before it are still predicted; the run then ends with LiveSourceError (the source) or
  LiveStageError (pose or recognition, with the frame number). Ctrl-C, the time limit, the frame
  limit or an error stop every thread; a pose call in flight is waited for (up to 2 s).
* The pose backend finding nobody gives NaN pose features: the model still predicts (it saw such
  frames in training) and the message has `no_person` and `low_confidence` set.
* Latency: `latency_ms` in each message runs from the moment the frame left the source to the
  message being built; `stages_ms` splits it into queue (waiting for the pose stage, or for the
  loop without one), the featurizer's stages (pose, operator, depth, objects; `features` for a
  replay: column selection), handoff (pose done -> stage 3 took it), model and decode.
  Serialising + sending is measured per message and reported in the summary (`publish`).
* Threads: torch is set to `threads` (default 1) for the run because these nets are tiny: extra
  threads add scheduling jitter, not speed, and leave a core for the pose backend (measured on
  2 cores: 2 torch threads made the pipelined camera path slower, benchmarks/bench_live.py).

`live_main(argv)` is the `har live` command line (argparse).
"""
from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..capture.sources import (
    SOURCES,
    SourceError,
    Pacer,  # the one pacing rule of every replayed source (sources.PlaybackSource's)
    source_is_paced,
)
from ..core.atomic import write_text_atomic
from ..core.dataset import Dataset, read_dataset
from ..core.features import OBJECTS, group_of
from ..core.interfaces import Frame
from ..core.specs import PATH
from ..core.tasks import load_task
from ..evaluation.decoding import OnlineDecoder, task_graph
from ..models.nets import FramewisePredictor
from ..perception.featurizer import FrameFeaturizer
from ..perception.objects import OBJECT_SOURCES, open_object_source, parse_object_source
from ..perception.pose_backends import POSE_BACKENDS, open_pose_backend
from .publish import (
    DEFAULT_ENDPOINT,
    PredictionPublisher,
    gap_message,
    prediction_message,
    to_json,
)
from .streaming import (
    LSTM_MODES,
    LoadedModel,
    StreamingRecognizer,
    load_model,
)
from .targets import PUBLISH_TARGETS, open_outlets

DEFAULT_STALL_PERIODS = 3.0
_END = object()


# ----------------------------------------------------------------------------- feature replay

@dataclass
class FeatureFrame:
    """One frame's raw features as a FeatureReplaySource delivers them."""
    index: int                 # the recording's frame number
    time: float                # seconds since the replay's first frame
    features: np.ndarray       # (F,) float32 in the source's `columns` order, NaN = missing


class FeatureReplaySource:
    """A dataset recording's feature rows, replayed like a camera: at its fps x `speed` when
    `realtime`, else as fast as they are read.

    In realtime, each row waits for its timestamp and, as a camera with a one-frame buffer does, a
    row whose deadline (timestamp + one period) passed before it was asked for is dropped and
    counted in `dropped` (the pacing of sources.PlaybackSource). `labels` are the true labels of the
    replayed frames (for plots); `fps`, `task`, `recording_id` come from the dataset.
    """

    def __init__(self, dataset: str | Path | Dataset, recording: str | None = None, *, realtime: bool = True,
                 speed: float = 1.0, start: int = 0, stop: int | None = None):
        ds = dataset if isinstance(dataset, Dataset) else read_dataset(dataset, require_labels=False)
        where = ds.path or "dataset"
        rid = recording if recording is not None else ds.recording_ids[0]
        if rid not in ds.recordings:
            raise ValueError(f"{where}: no recording {rid!r}; it has {ds.recording_ids}")
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        rec = ds.recordings[rid]
        self.columns = list(ds.manifest.feature_columns)
        rows = slice(int(start), None if stop is None else int(stop))
        self._X = rec.matrix(self.columns)[rows]
        if len(self._X) == 0:
            raise ValueError(f"{where}: recording {rid!r} has no frames in [{start}, {stop})")
        self.frames = rec.frames[rows].astype(np.int64)
        self.times = rec.table["time"].to_numpy(dtype=float)[rows]
        self.labels = rec.table["label"].to_numpy(dtype=object)[rows]
        self.fps = float(ds.manifest.fps)
        self.nominal_fps = self.fps
        self.task, self.classes, self.recording_id = ds.task, list(ds.classes), rid
        self.realtime, self.speed = bool(realtime), float(speed)
        self.spec = f"replay:{where}#{rid}"
        self._pacer = None
        self._closed = threading.Event()

    def __len__(self) -> int:
        return len(self._X)

    @property
    def dropped(self) -> int:
        return self._pacer.dropped if self._pacer is not None else 0

    def __iter__(self) -> Iterator[FeatureFrame]:
        self._closed.clear()
        self._pacer = Pacer(1.0 / self.fps, self.speed) if self.realtime else None
        t0 = float(self.times[0])
        for i in range(len(self._X)):
            if self._closed.is_set():
                return
            t = float(self.times[i]) - t0
            if self._pacer is None or self._pacer.admit(t):
                yield FeatureFrame(index=int(self.frames[i]), time=t, features=self._X[i].copy())

    def close(self) -> None:
        self._closed.set()

    def labels_at(self, frames: Sequence[int]) -> np.ndarray | None:
        """True labels of the given frame numbers (object array), None when the recording is unlabelled."""
        if any(label is None for label in self.labels):
            return None
        frames = np.asarray(frames, dtype=np.int64)
        pos = np.searchsorted(self.frames, frames)
        if ((pos >= len(self.frames)) | (self.frames[np.minimum(pos, len(self.frames) - 1)] != frames)).any():
            raise ValueError(f"frames {list(frames)[:5]} ... are not all frames of recording {self.recording_id!r}")
        return self.labels[pos]


def prediction_arrays(messages: Sequence[dict], classes: Sequence[str]) -> dict[str, np.ndarray]:
    """The prediction messages of a run (gap messages left out) as arrays: frame, stream_time,
    proba (n, C) in `classes` order, latency_ms — for plots and checks."""
    preds = [m for m in messages if not m["gap"]]
    return {"frame": np.array([m["frame"] for m in preds], dtype=np.int64),
            "stream_time": np.array([m["stream_time"] for m in preds], dtype=float),
            "proba": np.array([[m["probabilities"][c] for c in classes] for m in preds],
                              dtype=float).reshape(-1, len(classes)),
            "latency_ms": np.array([m["latency_ms"] for m in preds], dtype=float)}


# ----------------------------------------------------------------------------- image frames -> features
# FrameFeaturizer (perception.featurizer) turns RGB-D frames into the extraction's feature columns.

def _ms_since(t0: float) -> float:
    return 1000.0 * (time.perf_counter() - t0)


# ----------------------------------------------------------------------------- the runner

def _stats(values: Sequence[float]) -> dict[str, float]:
    if len(values) == 0:
        return {"n": 0}
    v = np.asarray(values, dtype=float)
    return {"n": int(len(v)), "p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max()), "mean": float(v.mean())}


@dataclass
class LiveSummary:
    """What a live run did; `to_dict()` is JSON-ready, `table()` prints it."""
    model_id: str
    endpoint: str | None
    frames: int = 0                 # frames predicted (one message each)
    messages: int = 0               # messages built: predictions + gaps
    gap_messages: int = 0
    stalls: int = 0                 # times the source went silent for more than stall_periods
    frames_skipped: int = 0         # frame numbers missing between processed frames (source or queue drops)
    frames_dropped: int = 0         # of those, dropped by the runner's one-frame queue (a newer frame waited)
    source_dropped: int = 0         # dropped by the source's own pacing (a deadline passed)
    skipped_by: dict = field(default_factory=dict)   # frames_skipped by where: source, pose, recognition
    late_frames: int = 0            # frames not newer than the last processed one, discarded
    low_confidence: int = 0
    no_person: int = 0
    sent: int = 0                   # messages handed to ZeroMQ
    subscribers: int = 0            # subscriptions known at the end
    seconds: float = 0.0
    interrupted: bool = False
    pipelined: bool = False         # the pose stage ran in its own thread (run_live's `pipeline`)
    latency_ms: dict = field(default_factory=dict)
    stages_ms: dict = field(default_factory=dict)
    publish_ms: dict = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        return {**asdict(self), "fps": self.fps}

    def table(self) -> str:
        lines = [f"model {self.model_id}  ->  {self.endpoint or 'not published'}",
                 f"{self.frames} frames in {self.seconds:.1f} s ({self.fps:.1f} fps), {self.messages} messages "
                 f"({self.gap_messages} gap, {self.stalls} stalls), {self.sent} sent, {self.subscribers} subscribers",
                 f"frames skipped {self.frames_skipped} (runner queue {self.frames_dropped}, source "
                 f"{self.source_dropped}; by stage: "
                 f"{', '.join(f'{k} {v}' for k, v in self.skipped_by.items()) or 'none'}), late {self.late_frames}, "
                 f"low confidence {self.low_confidence}, no person {self.no_person}",
                 f"{'pipelined: pose in its own thread' if self.pipelined else 'sequential: one stage after the other'}"]
        rows = [("latency", self.latency_ms), *self.stages_ms.items(), ("publish", self.publish_ms)]
        lines.append(f"{'stage':<10} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
        for name, s in rows:
            if s.get("n"):
                lines.append(f"{name:<10} {s['p50']:8.3f} {s['p99']:8.3f} {s['max']:8.3f}")
        return "\n".join(lines)


class LiveSourceError(RuntimeError):
    """The source raised; `summary` holds what the run did until then."""

    def __init__(self, message: str, summary: LiveSummary):
        super().__init__(message)
        self.summary = summary


class LiveStageError(LiveSourceError):
    """A stage after the source raised on a frame: `stage` (pose: the pose backend; recognition:
    the rest of the features, the model or publishing) and `frame` (its number) say where."""

    def __init__(self, message: str, summary: LiveSummary, stage: str, frame: int | None):
        super().__init__(message, summary)
        self.stage, self.frame = stage, frame


def _recognizer(model: Any, *, lstm_mode: str, decode_lag: int | None, low_confidence: float,
                task: str | None) -> tuple[StreamingRecognizer, str]:
    """A StreamingRecognizer and a model id from a URI, a LoadedModel, a predictor or a recogniser."""
    if isinstance(model, StreamingRecognizer):
        if decode_lag is not None:
            raise ValueError("a ready StreamingRecognizer brings its own decoder: pass decoder= to it, not decode_lag")
        return model, type(model.predictor).__name__
    if isinstance(model, (str, Path)):
        model = load_model(str(model))
    if isinstance(model, LoadedModel):
        task = task or model.task
        predictor, classes, columns, model_id = model.predictor, model.classes, model.columns, model.model_id
    elif isinstance(model, FramewisePredictor):
        predictor, classes, columns = model, model.class_names, model.feature_names
        model_id = type(model).__name__
    else:
        raise TypeError(f"model must be an MLflow model URI, a LoadedModel, a FramewisePredictor or a "
                        f"StreamingRecognizer, got {type(model).__name__}")
    decoder = None
    if decode_lag is not None:
        if not task or not classes:
            raise ValueError("online task decoding needs the task and the model's class names")
        graph, eps = task_graph(task, classes)
        decoder = OnlineDecoder(graph, decode_lag, eps=eps)
    rec = StreamingRecognizer(predictor, lstm_mode=lstm_mode, class_names=classes, feature_names=columns,
                              decoder=decoder, low_confidence=low_confidence)
    return rec, model_id


def _column_index(source_columns: Sequence[str], model_columns: Sequence[str], what: str) -> np.ndarray:
    index = {c: i for i, c in enumerate(source_columns)}
    missing = [c for c in model_columns if c not in index]
    if missing:
        raise ValueError(f"the model needs feature columns {missing[:6]}{' ...' if len(missing) > 6 else ''} "
                         f"that {what} does not provide (it has {len(source_columns)} columns: "
                         f"{list(source_columns)[:4]} ...)")
    return np.array([index[c] for c in model_columns], dtype=np.int64)


class _Failure:
    """A stage raised: handed down the pipeline in frame order, so the frames before it are still
    predicted, and raised by the last stage as LiveSourceError/LiveStageError."""

    def __init__(self, stage: str, frame: int | None, error: BaseException):
        self.stage, self.frame, self.error = stage, frame, error


def _put_until_stopped(q: queue.Queue, item: Any, stop: threading.Event) -> None:
    """Block until `item` is in `q`, but give up once `stop` is set (a stage must never hang on exit)."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return
        except queue.Full:
            continue


class _Reader(threading.Thread):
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
                        stale = self.q.get_nowait()    # the waiting frame is stale now: drop it
                    except queue.Empty:
                        continue
                    self.dropped += 1
                    self.drops.append((int(stale[0].index), self.busy()))
                    continue
            _put_until_stopped(self.q, item, self.stop)
            return

    def run(self) -> None:
        try:
            for frame in self.source:
                if self.stop.is_set():
                    break
                self.last_arrival = time.monotonic()
                self._put((frame, self.last_arrival), droppable=True)
        except BaseException as e:  # handed to the last stage, which raises it with the frame named
            self._put(_Failure("source", None, e), droppable=False)
            return
        self._put(_END, droppable=False)


class _PoseStage(threading.Thread):
    """Stage 2: the pose half of each frame's features (`prepare`), in frame order.

    Its output queue blocks (no dropping here): when stage 3 is behind, this thread waits with a
    finished frame (`busy` = "recognition") and newer frames are dropped at the reader's queue,
    before any pose work is spent on them. MediaPipe's graph runs in C++ threads without the GIL,
    so this overlaps the Python of stage 3 on the other core. Late frames (a number not after the
    last one) are discarded here, as the sequential loop does before the pose backend sees them:
    a stateful tracker gets exactly the same frames in both modes."""

    def __init__(self, inq: queue.Queue, prepare: Callable[[Any, dict], Any], slots: int,
                 max_frames: int | None = None):
        super().__init__(name="har-live-pose", daemon=True)
        self.inq, self.prepare, self.max_frames = inq, prepare, max_frames
        self.q: queue.Queue = queue.Queue(maxsize=slots)
        self.stop = threading.Event()
        self.busy = "pose"
        self.late = 0

    def _put(self, item: Any) -> None:
        _put_until_stopped(self.q, item, self.stop)

    def run(self) -> None:
        last: int | None = None
        done = 0
        while not self.stop.is_set():
            if self.max_frames is not None and done >= self.max_frames:
                self._put(_END)              # every frame posed is predicted: no pose work past the run's end
                return
            try:
                item = self.inq.get(timeout=0.1)
            except queue.Empty:
                continue
            if item is _END or isinstance(item, _Failure):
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
                self._put(_Failure("pose", index, e))
                return
            self.busy = "recognition"
            self._put((frame, arrival, stages, payload, time.monotonic()))
            self.busy = "pose"
            done += 1


def _halves(featurizer: Any, objects_pool: ThreadPoolExecutor | None = None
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
            stages["features"] = _ms_since(t)
            return raw
        return None, finish_features
    if callable(getattr(featurizer, "pose_of", None)) and callable(getattr(featurizer, "features_from", None)):
        if objects_pool is None or not callable(getattr(featurizer, "objects_of", None)):
            return lambda frame, stages: featurizer.pose_of(frame, stages=stages), lambda frame, people, stages: np.asarray(
                featurizer.features_from(frame, people, stages), dtype=np.float32)

        def prepare_overlapped(frame, stages):
            object_stages: dict = {}
            found = objects_pool.submit(featurizer.objects_of, frame, object_stages)
            return featurizer.pose_of(frame, stages=stages), found, object_stages

        def finish_overlapped(frame, payload, stages):
            people, found, object_stages = payload
            t = time.perf_counter()
            objects = found.result()          # raises the detector's error here, on this frame
            stages.update(object_stages)
            stages["objects wait"] = _ms_since(t)
            return np.asarray(featurizer.features_from(frame, people, stages, objects=objects), dtype=np.float32)
        return prepare_overlapped, finish_overlapped

    def prepare_whole(frame, stages):
        t = time.perf_counter()
        raw = np.asarray(featurizer(frame), dtype=np.float32)
        stages.update(getattr(featurizer, "last_stages_ms", {}) or {"features": _ms_since(t)})
        return raw
    return prepare_whole, lambda frame, raw, stages: raw


def run_live(source: Any, model: Any, *, features: Callable[[Frame], np.ndarray] | None = None,
             publish: bool | PredictionPublisher = True, endpoint: str = DEFAULT_ENDPOINT, fps: float | None = None,
             lstm_mode: str = "staggered", decode_lag: int | None = None, task: str | None = None,
             low_confidence: float = 0.5, stall_periods: float = DEFAULT_STALL_PERIODS,
             realtime: bool | None = None, max_frames: int | None = None, max_seconds: float | None = None,
             wait_for_subscribers: int = 0, subscriber_timeout: float = 5.0,
             on_message: Callable[[dict], None] | None = None, threads: int | None = 1,
             model_id: str | None = None, pipeline: bool = True, buffer_frames: int = 2) -> LiveSummary:
    """Recognise frames from `source` live and publish one message per frame (module docstring).

    source: a FeatureReplaySource (or any iterable of FeatureFrame with `columns`), or a
      backends.Source of Frames together with `features`, a FrameFeaturizer (or any callable
      Frame -> (F,) with `columns`).
    model: an MLflow URI (runs:/<id>/model, models:/<name>/<version>), a streaming.LoadedModel, a
      FramewisePredictor (with feature/class names) or a ready StreamingRecognizer (used as is: its
      own lstm_mode, decoder and threshold).
    publish: True binds a PredictionPublisher on `endpoint` (closed at the end), a publisher object
      is used as is, False publishes nothing (messages still go to `on_message`).
    fps: the expected frame rate (default: the source's `fps`/`nominal_fps`, else the model's run).
    realtime: keep-latest queueing (default: the source's own `realtime` flag, True for cameras).
    buffer_frames: how many newest frames a realtime source may have waiting before the oldest is
      dropped. 2 rides out one slow pose call (MediaPipe's tracker re-detecting a lost person takes
      more than a 30 fps period now and then) at the price of one period's latency for the frame
      behind it; 1 keeps only the newest frame.
    wait_for_subscribers: wait (up to subscriber_timeout s) for that many subscribers before the
      first frame: the slow-joiner handshake of publish.PredictionPublisher.
    on_message: called with every message dict after it was sent (plots, logs, tests).
    model_id: the messages' `model_id` (default: the URI / run it was loaded from).
    pipeline: with a featurizer, run its pose half in its own thread (module docstring); False runs
      every stage of a frame one after the other in this thread (the same messages, slower).
    Returns a LiveSummary; Ctrl-C ends the run cleanly with `interrupted` set. A source that raises
    ends it with LiveSourceError, a stage that raises (pose, features, model, publishing) with
    LiveStageError naming the stage and the frame; both carry the summary.
    """
    if lstm_mode not in LSTM_MODES:
        raise ValueError(f"unknown lstm_mode {lstm_mode!r}; choose one of {list(LSTM_MODES)}")
    if not stall_periods > 0:
        raise ValueError(f"stall_periods must be > 0, got {stall_periods!r}")
    if int(buffer_frames) < 1:
        raise ValueError(f"buffer_frames must be >= 1, got {buffer_frames!r}")
    import torch
    threads_before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))           # process-wide in torch: restored at the end
    loaded_fps = model.fps if isinstance(model, LoadedModel) else None
    recognizer, default_id = _recognizer(model, lstm_mode=lstm_mode, decode_lag=decode_lag,
                                         low_confidence=low_confidence, task=task)
    model_id = model_id or default_id
    if recognizer.feature_names is None or recognizer.class_names is None:
        raise ValueError("the model does not name its feature columns and classes; load it with "
                         "streaming.load_model (which reads the run's model_info.json)")
    featurizer = features
    source_columns = getattr(featurizer if featurizer is not None else source, "columns", None)
    if source_columns is None:
        raise ValueError("cannot tell which feature columns the source delivers: give a FeatureReplaySource or "
                         "a featurizer with a `columns` list (FrameFeaturizer)")
    col_index = _column_index(source_columns, recognizer.feature_names,
                              "the featurizer" if featurizer is not None else "the source")
    fps = float(fps or getattr(source, "fps", None) or getattr(source, "nominal_fps", None) or loaded_fps or 13.0)
    period = 1.0 / fps
    keep_latest = bool(getattr(source, "realtime", True) if realtime is None else realtime)
    # pipelined: the object detector runs in its own thread beside the pose (one worker: frame order)
    objects_pool = (ThreadPoolExecutor(1, thread_name_prefix="har-live-objects")
                    if pipeline and getattr(featurizer, "objects", None) is not None else None)
    prepare, finish = _halves(featurizer, objects_pool)

    publisher = PredictionPublisher(endpoint) if publish is True else (publish or None)
    own_publisher = publish is True
    summary = LiveSummary(model_id=model_id, endpoint=publisher.endpoint if publisher else None,
                          pipelined=bool(pipeline and prepare is not None))
    if publisher is not None and wait_for_subscribers:
        publisher.wait_for_subscribers(int(wait_for_subscribers), subscriber_timeout)

    latencies: list[float] = []
    stage_values: dict[str, list[float]] = {}
    publish_values: list[float] = []
    decoded_frames: deque[int] = deque(maxlen=(recognizer.decoder.lag + 1) if recognizer.decoder else 1)
    seq = 0

    def send(message: dict) -> None:
        nonlocal seq
        seq += 1
        summary.messages += 1
        if publisher is not None:
            t = time.perf_counter()
            publisher.send_bytes(to_json(message))
            publish_values.append(_ms_since(t))

    # What the one worker of the sequential loop is doing, for the reader's drop attribution
    # (the pipeline's pose stage keeps its own `busy`).
    doing = "pose" if prepare is not None else "recognition"
    pose_stage: _PoseStage | None = None
    reader = _Reader(source, keep_latest, lambda: pose_stage.busy if pose_stage is not None else doing,
                     int(buffer_frames))
    if summary.pipelined:
        pose_stage = _PoseStage(reader.q, prepare, slots=1 if keep_latest else 8, max_frames=max_frames)
    inq = pose_stage.q if pose_stage is not None else reader.q
    start = time.monotonic()
    last_index: int | None = None
    last_time = 0.0
    next_gap: float | None = None      # when the next gap message is due while stalled
    stalled = False
    failure: _Failure | None = None
    reader.start()
    if pose_stage is not None:
        pose_stage.start()
    try:
        while True:
            now = time.monotonic()
            if max_seconds is not None and now - start >= max_seconds:
                break
            # silence is measured at the source, not here: a frame still in the pose stage is news
            silent_since = reader.last_arrival if reader.last_arrival is not None else start
            first_gap = silent_since + stall_periods * period
            due = next_gap if next_gap is not None else first_gap
            try:
                item = inq.get(timeout=max(0.0, min(period, due - now)) + 1e-4)
            except queue.Empty:
                now = time.monotonic()
                if now >= first_gap and (next_gap is None or now >= next_gap):
                    if not stalled:
                        stalled = True
                        summary.stalls += 1
                    gap = now - silent_since
                    message = gap_message(seq=seq, last_frame=last_index, stream_time=last_time + gap,
                                          gap_seconds=gap, model_id=model_id)
                    send(message)
                    summary.gap_messages += 1
                    if on_message is not None:
                        on_message(message)
                    next_gap = (next_gap if next_gap is not None else first_gap) + period
                    if next_gap < now:                 # fell behind (a long pause): restart the grid from now
                        next_gap = now + period
                continue
            if item is _END:
                break
            if isinstance(item, _Failure):
                failure = item
                break
            if pose_stage is not None:
                frame, arrival, stages, payload, posed = item
                stages["handoff"] = 1000.0 * (time.monotonic() - posed)
                index = int(frame.index)
            else:
                frame, arrival = item
                index = int(frame.index)
                if last_index is not None and index <= last_index:
                    summary.late_frames += 1
                    continue
                stages = {"queue": 1000.0 * (time.monotonic() - arrival)}
                payload = None
                if prepare is not None:
                    doing = "pose"
                    try:
                        payload = prepare(frame, stages)
                    except Exception as e:
                        failure = _Failure("pose", index, e)
                        break
                    doing = "recognition"
            if stalled:                                # frames are back: new windows, same task progress
                recognizer.reset(decoder=False)
                stalled = False
            next_gap = None
            skipped = 0 if last_index is None else index - last_index - 1
            by = {"pose": 0, "recognition": 0}
            while reader.drops and reader.drops[0][0] < index:
                dropped_index, where = reader.drops.popleft()
                if last_index is not None and dropped_index > last_index:
                    by[where] += 1
            skipped_by = {"source": max(0, skipped - by["pose"] - by["recognition"]), **by}
            try:
                x = finish(frame, payload, stages)[col_index]
                step = recognizer.step(x)
                stages["model"] = step.model_ms
                decoded_frame = None
                if recognizer.decoder is not None:
                    decoded_frames.append(index)
                    stages["decode"] = step.decode_ms
                    if step.decoded_action is not None:
                        decoded_frame = decoded_frames[0]
                latency = 1000.0 * (time.monotonic() - arrival)
                message = prediction_message(seq=seq, frame=index, stream_time=float(frame.time), step=step,
                                             classes=recognizer.class_names, model_id=model_id,
                                             latency_ms=latency, stages_ms=stages, frames_skipped=skipped,
                                             decoded_frame=decoded_frame, skipped_by=skipped_by)
                send(message)
            except Exception as e:
                failure = _Failure("recognition", index, e)
                break
            summary.frames += 1
            summary.frames_skipped += skipped
            for k, v in skipped_by.items():
                summary.skipped_by[k] = summary.skipped_by.get(k, 0) + v
            summary.low_confidence += int(step.low_confidence)
            summary.no_person += int(step.no_person)
            latencies.append(latency)
            for k, v in stages.items():
                stage_values.setdefault(k, []).append(v)
            last_index, last_time = index, float(frame.time)
            if on_message is not None:
                on_message(message)
            if max_frames is not None and summary.frames >= max_frames:
                break
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        reader.stop.set()
        if pose_stage is not None:
            pose_stage.stop.set()
        try:
            source.close()
        except Exception:  # closing is best effort; the run's outcome is what matters
            pass
        reader.join(timeout=2.0)
        if pose_stage is not None:
            pose_stage.join(timeout=2.0)           # a pose call in flight finishes first
            summary.late_frames += pose_stage.late
        if objects_pool is not None:
            objects_pool.shutdown(wait=True, cancel_futures=True)    # a detection in flight finishes first
        summary.seconds = time.monotonic() - start
        summary.frames_dropped = reader.dropped
        summary.source_dropped = int(getattr(source, "dropped", 0) or 0)
        summary.latency_ms = _stats(latencies)
        summary.stages_ms = {k: _stats(v) for k, v in stage_values.items()}
        summary.publish_ms = _stats(publish_values)
        summary.skipped_by = {k: v for k, v in summary.skipped_by.items() if v}
        if publisher is not None:
            summary.sent = publisher.sent
            summary.subscribers = publisher.subscribers
            if own_publisher:
                publisher.close()
        torch.set_num_threads(threads_before)
    if failure is not None:
        name = getattr(source, "spec", None) or type(source).__name__
        error = failure.error
        if failure.stage == "source":
            where = f"after frame {last_index}" if last_index is not None else "before its first frame"
            raise LiveSourceError(f"source {name} failed {where}: {type(error).__name__}: {error}",
                                  summary) from error
        raise LiveStageError(f"the {failure.stage} stage failed on frame {failure.frame} of {name}: "
                             f"{type(error).__name__}: {error}", summary, failure.stage, failure.frame) from error
    return summary


# ----------------------------------------------------------------------------- command line

# The live command's sources: every capture source plus the replay of a dataset's feature rows.
LIVE_SOURCES = SOURCES.extended()
LIVE_SOURCES.register("replay", lambda s, recording=None, realtime=True, speed=1.0: FeatureReplaySource(
                          s.arg, recording, realtime=realtime, speed=speed),
                      "a dataset recording's feature rows at its fps (no camera; see --recording, --speed)",
                      arg="DATASET", arg_help="dataset folder", arg_kind=PATH, arg_required=True)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="har live", description="Live action recognition: frames -> model -> "
                                "JSON prediction messages on a ZeroMQ PUB socket (docs/stream_schema.md).",
                                epilog="\n\n".join(r.describe() for r in (LIVE_SOURCES, POSE_BACKENDS,
                                                                              OBJECT_SOURCES, PUBLISH_TARGETS)),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="MLflow model URI: runs:/<run id>/model or models:/<name>/<version>, "
                   "or a model folder")
    p.add_argument("--trust-pickle", action="store_true",
                   help="also load a pickled model logged by an earlier har_utils (a pickle can run arbitrary code: "
                        "only for models you logged yourself)")
    p.add_argument("--source", required=True, help=f"{LIVE_SOURCES.choices()} (options: below)")
    p.add_argument("--recording", help="recording id for replay: (default: the dataset's first)")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed factor (replay:)")
    p.add_argument("--as-fast-as-possible", action="store_true", help="replay without pacing (every frame processed)")
    p.add_argument("--pose", default="mediapipe", help=f"pose backend for image sources: {POSE_BACKENDS.choices()}")
    p.add_argument("--objects", default="none",
                   help=f"work-piece detector for image sources: {OBJECT_SOURCES.choices()}")
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                   help=f"ZeroMQ endpoint to bind (default {DEFAULT_ENDPOINT}: this machine only)")
    p.add_argument("--no-publish", action="store_true", help="do not open a socket; print/summary only")
    p.add_argument("--publish", action="append", metavar="TARGET",
                   help=f"publish here instead (repeatable; default: ZeroMQ on --endpoint): {PUBLISH_TARGETS.choices()}")
    p.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                   help="wait for N subscribers before the first frame (slow-joiner handshake)")
    p.add_argument("--subscriber-timeout", type=float, default=10.0)
    p.add_argument("--lstm-mode", choices=LSTM_MODES, default="staggered",
                   help="staggered/window: exact; carried: cheaper, approximate (see har_utils.live.streaming)")
    p.add_argument("--decode-lag", type=int, help="online task-order decoding with this many frames of delay")
    p.add_argument("--stall-periods", type=float, default=DEFAULT_STALL_PERIODS,
                   help="frame periods without a frame before gap messages start")
    p.add_argument("--max-frames", type=int)
    p.add_argument("--max-seconds", type=float)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--sequential", action="store_true",
                   help="run pose, features, model and publishing one after the other (no pose thread)")
    p.add_argument("--print", dest="echo", action="store_true", help="print one line per message")
    p.add_argument("--summary", help="write the run summary as JSON to this file")
    return p


def _echo(message: dict, truth: dict | None = None) -> None:
    """One line per message; with `truth` (frame -> true label, a replay) the true label beside it."""
    if message["gap"]:
        print(f"#{message['seq']:<6} GAP {message['gap_seconds']:.2f} s since frame {message['frame']}", flush=True)
        return
    flags = " low" if message["low_confidence"] else ""
    flags += " no-person" if message["no_person"] else ""
    decoded = f"  decoded[{message['decoded']['frame']}]={message['decoded']['action']}" if message["decoded"] else ""
    true = ""
    if truth is not None:
        label = truth.get(int(message["frame"]))
        true = f"  true={label} {'ok' if label == message['action'] else 'WRONG'}" if label is not None else ""
    print(f"#{message['seq']:<6} frame {message['frame']:<6} {message['action']:<22} {message['confidence']:.2f}"
          f"{flags}  {message['latency_ms']:.1f} ms{true}{decoded}", flush=True)


def _test_recording(loaded: LoadedModel) -> str | None:
    """The first test recording of the model's run (its logged split), or None when the run does not say."""
    if loaded.run_id is None:
        return None
    from mlflow.tracking import MlflowClient
    try:
        params = MlflowClient().get_run(loaded.run_id).data.params
    except Exception:  # a models:/ URI on a server without the run: fall back to the dataset's first
        return None
    tests = [r for r in params.get("test_recordings", "").split(",") if r]
    return tests[0] if tests else None


def _open(args: argparse.Namespace, loaded: LoadedModel) -> tuple[Any, Any]:
    """(source, featurizer or None) from the command line. Every spec is checked before anything
    is opened, the source's first, so a bad --source is answered about the source."""
    _, source_spec = LIVE_SOURCES.parse(args.source)
    if source_spec.scheme == "replay":
        # by default a recording the model never trained on: the first test recording of its run
        recording = args.recording or _test_recording(loaded)
        replay = LIVE_SOURCES.open(args.source, recording=recording, realtime=not args.as_fast_as_possible,
                                   speed=args.speed)
        why = "given by --recording" if args.recording else (
            "a test recording of the model's run" if recording else "the dataset's first; the run logs no test split")
        print(f"har live: replaying {replay.recording_id} ({why})", file=sys.stderr)
        return replay, None
    POSE_BACKENDS.parse(args.pose)
    _, objects_spec = parse_object_source(args.objects)
    pieces = [c.split(".", 1)[1] for c in loaded.columns if group_of(c) == OBJECTS]
    if pieces and objects_spec.scheme == "none":
        raise ValueError(f"the model uses work-piece features {pieces}: give --objects "
                         f"({OBJECT_SOURCES.choices()})")
    threshold = 0.0
    if pieces and loaded.task:
        threshold = float(load_task(loaded.task)["object_threshold"])
    image_size = loaded.info.get("image_size")
    if image_size is None and loaded.task:
        image_size = load_task(loaded.task)["image_size"]
        print(f"har live: the run does not say which image size its pose coordinates refer to; assuming the "
              f"task's {image_size[0]}x{image_size[1]}", file=sys.stderr)
    # A model without obj features needs no detector, whatever --objects says.
    objects = open_object_source(args.objects, pieces) if pieces else None
    featurizer = FrameFeaturizer(open_pose_backend(args.pose), objects, pieces, threshold, image_size=image_size)
    return SOURCES.open(args.source), featurizer


def _echoer(source: Any):
    """`--print`'s callback: a replay knows the true labels, so they are printed beside the prediction."""
    labels = getattr(source, "labels", None)
    if isinstance(source, FeatureReplaySource) and labels is not None:
        truth = {int(f): lab for f, lab in zip(source.frames, labels) if lab is not None}
        return lambda message: _echo(message, truth)
    return _echo


def live_main(argv: Sequence[str] | None = None) -> int:
    """`har live ...`: returns the process exit code (0 ok, 1 source failure, 2 bad arguments)."""
    args = _parser().parse_args(argv)
    try:
        loaded = load_model(args.model, trust_pickle=args.trust_pickle)
        source, featurizer = _open(args, loaded)
        outlets = open_outlets(args.publish, model_id=loaded.model_id, endpoint=args.endpoint, config={
            "source": args.source, "lstm_mode": args.lstm_mode, "decode_lag": args.decode_lag,
            "classes": loaded.classes}) if args.publish and not args.no_publish else None
    except (ValueError, OSError, ImportError, SourceError) as e:   # bad spec, missing file/SDK/package/camera
        print(f"har live: {e}", file=sys.stderr)
        return 2
    try:
        realtime = (not args.as_fast_as_possible) if featurizer is None else source_is_paced(args.source)
        summary = run_live(source, loaded, features=featurizer, publish=outlets or not args.no_publish,
                           endpoint=args.endpoint,
                           realtime=realtime,
                           lstm_mode=args.lstm_mode, decode_lag=args.decode_lag, stall_periods=args.stall_periods,
                           max_frames=args.max_frames, max_seconds=args.max_seconds,
                           wait_for_subscribers=args.wait_subscribers, subscriber_timeout=args.subscriber_timeout,
                           on_message=_echoer(source) if args.echo else None, threads=args.threads,
                           pipeline=not args.sequential)
        code = 0
    except LiveSourceError as e:
        print(f"har live: {e}", file=sys.stderr)
        summary, code = e.summary, 1
    except (ValueError, OSError) as e:
        print(f"har live: {e}", file=sys.stderr)
        return 2
    finally:
        if outlets is not None:
            outlets.close()
    print(summary.table())
    if outlets is not None:
        print(outlets.table())
    if args.summary:
        write_text_atomic(args.summary, json.dumps({**summary.to_dict(), **(
            {"outlets": outlets.report()} if outlets is not None else {})}, indent=2))
    return code


__all__ = ["LIVE_SOURCES", "FeatureFrame", "FeatureReplaySource", "FrameFeaturizer", "LiveSourceError", "LiveStageError",
           "LiveSummary",
           "live_main", "prediction_arrays", "run_live"]

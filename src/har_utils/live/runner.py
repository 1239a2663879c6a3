"""Live recognition: frames from a source -> features -> StreamingRecognizer -> JSON prediction messages.

`run_live(source, model, ...)` takes frames from either kind of source:

* `FeatureReplaySource` (replay.py): a dataset recording's feature rows replayed at its fps (or faster),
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
* The latency budget (issue 26; `LiveOptions.budget_ms`, default 50 ms; budget.py): with a realtime
  source and a featurizer that splits at the pose, stage 2 is a PoseWorker that poses one frame when
  handed one instead of a queue of them. The last stage takes every frame as it arrives, starts the
  pose on it whenever the worker is idle (paced down where the messages come close to their budget),
  waits for it only if the frame can still make its budget with it (never past its deadline), and
  otherwise predicts it at once with the last pose finished (`pose_fresh: false`, `pose_age_ms`).
  So no frame waits behind another frame's pose,
  the buffer never grows, and a slow pose lowers the pose refresh rate, not the message rate. With
  every pose fresh the rows, and so the messages, are those of the sequential loop
  (tests/test_live_pipeline.py). `on_note` gets the start-up line (pose time measured, rate expected).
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

The command line `har live` is in cli.py; its sources (`LIVE_SOURCES`) in sources.py.
"""

from __future__ import annotations

import queue
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..core.features import OPCAL, group_of
from ..core.interfaces import Frame
from ..evaluation.decoding import OnlineDecoder, task_graph
from ..models.nets import FramewisePredictor
from ..models.preprocess import TIME_COLUMN
from ..perception.featurizer import FrameFeaturizer
from .budget import LatencyBudget
from .options import CALIBRATION_HINT, LSTM_MODES, LiveError, LiveOptions
from .outlet import Outlets
from .publish import (
    PredictionPublisher,
    gap_message,
    prediction_message,
    to_json,
)
from .replay import FeatureFrame, FeatureReplaySource, prediction_arrays
from .sources import LIVE_SOURCES
from .stages import END, Failure, PoseStage, PoseWorker, Reader, budget_halves, feature_halves, ms_since
from .streaming import LoadedModel, StreamingRecognizer, load_model
from .summary import LiveSourceError, LiveStageError, LiveSummary, latency_stats


def _recognizer(
    model: Any, *, lstm_mode: str, decode_lag: int | None, low_confidence: float, task: str | None
) -> tuple[StreamingRecognizer, str]:
    """A StreamingRecognizer and a model id from a URI, a LoadedModel, a predictor or a recogniser."""
    if isinstance(model, StreamingRecognizer):
        if decode_lag is not None:
            raise LiveError("a ready StreamingRecognizer brings its own decoder: pass decoder= to it, not decode_lag")
        return model, type(model.predictor).__name__
    if isinstance(model, (str, Path)):
        model = load_model(str(model))
    if isinstance(model, LoadedModel):
        task = task or model.task
        predictor, classes, columns, model_id = model.predictor, model.classes, model.columns, model.model_id
    elif isinstance(model, FramewisePredictor):
        predictor, classes, columns = model, model.class_names, model.input_names
        model_id = type(model).__name__
    else:
        raise TypeError(
            f"model must be an MLflow model URI, a LoadedModel, a FramewisePredictor or a "
            f"StreamingRecognizer, got {type(model).__name__}"
        )
    decoder = None
    if decode_lag is not None:
        if not task or not classes:
            raise LiveError("online task decoding needs the task and the model's class names")
        graph, eps = task_graph(task, classes)
        decoder = OnlineDecoder(graph, decode_lag, eps=eps)
    rec = StreamingRecognizer(
        predictor,
        lstm_mode=lstm_mode,
        class_names=classes,
        feature_names=columns,
        decoder=decoder,
        low_confidence=low_confidence,
    )
    return rec, model_id


def _column_index(
    source_columns: Sequence[str], model_columns: Sequence[str], what: str, constants: Sequence[str] = ()
) -> np.ndarray:
    """Where each model column is in the source's row; the time stamp a preprocessing step reads (column
    `time`) is the frame's own, appended after the source's columns, and then the `constants`
    (LiveOptions.calibration's columns) the source does not deliver (`_model_row`)."""
    index = {c: i for i, c in enumerate(source_columns)}
    index.setdefault(TIME_COLUMN, len(source_columns))
    for k, c in enumerate(constants):
        index.setdefault(c, len(source_columns) + 1 + k)
    missing = [c for c in model_columns if c not in index]
    if missing:
        calibration = any(group_of(c) == OPCAL for c in missing)
        raise LiveError(
            f"the model needs feature columns {missing[:6]}{' ...' if len(missing) > 6 else ''} "
            f"that {what} does not provide (it has {len(source_columns)} columns: "
            f"{list(source_columns)[:4]} ...)" + (f"; {CALIBRATION_HINT}" if calibration else "")
        )
    return np.array([index[c] for c in model_columns], dtype=np.int64)


_NO_CONSTANTS = np.zeros(0, dtype=np.float32)


def _model_row(
    features: np.ndarray, frame_time: float, col_index: np.ndarray, constants: np.ndarray = _NO_CONSTANTS
) -> np.ndarray:
    """The model's raw input row: the source's features in the model's order, the frame time and the
    `constants` (float32, `_column_index`) where it asks."""
    if len(col_index) and col_index.max() >= len(features):
        features = np.concatenate([np.asarray(features, dtype=np.float32), [np.float32(frame_time)], constants])
    return features[col_index]


def run_live(
    source: Any,
    model: Any,
    options: LiveOptions | None = None,
    *,
    features: Callable[[Frame], np.ndarray] | None = None,
    publish: bool | PredictionPublisher | Outlets = True,
    on_message: Callable[[dict], None] | None = None,
    on_note: Callable[[str], None] | None = None,
) -> LiveSummary:
    """Recognise frames from `source` live and publish one message per frame (module docstring).

    source: a FeatureReplaySource (or any iterable of FeatureFrame with `columns`), or a
      backends.Source of Frames together with `features`, a FrameFeaturizer (or any callable
      Frame -> (F,) with `columns`).
    model: an MLflow URI (runs:/<id>/model, models:/<name>/<version>), a streaming.LoadedModel, a
      FramewisePredictor (with feature/class names) or a ready StreamingRecognizer (used as is: its
      own lstm_mode, decoder and threshold).
    options: how it runs (LiveOptions: frame rate, queueing, limits, threads, the pipeline, ...);
      default LiveOptions().
    publish: True binds a PredictionPublisher on `options.endpoint` (closed at the end), a publisher
      object is used as is, False publishes nothing (messages still go to `on_message`).
    on_message: called with every message dict after it was sent (plots, logs, tests).
    on_note: called with the start-up line of a budgeted run (budget.LatencyBudget.note: the pose time
      measured on the first poses, the pose rate to expect, the budget); `har live` prints it.
    Returns a LiveSummary; Ctrl-C ends the run cleanly with `interrupted` set. A source that raises
    ends it with LiveSourceError, a stage that raises (pose, features, model, publishing) with
    LiveStageError naming the stage and the frame; both carry the summary.
    """
    options = options if options is not None else LiveOptions()
    if options.lstm_mode not in LSTM_MODES:
        raise LiveError(f"unknown lstm_mode {options.lstm_mode!r}; choose one of {list(LSTM_MODES)}")
    if not options.stall_periods > 0:
        raise LiveError(f"stall_periods must be > 0, got {options.stall_periods!r}")
    if int(options.buffer_frames) < 1:
        raise LiveError(f"buffer_frames must be >= 1, got {options.buffer_frames!r}")
    if options.budget_ms is not None and not (np.isfinite(options.budget_ms) and options.budget_ms > 0):
        raise LiveError(f"budget_ms must be a positive number of milliseconds or None, got {options.budget_ms!r}")
    import torch

    threads_before = torch.get_num_threads()
    if options.threads:
        torch.set_num_threads(int(options.threads))  # process-wide in torch: restored at the end
    loaded_fps = model.fps if isinstance(model, LoadedModel) else None
    recognizer, default_id = _recognizer(
        model,
        lstm_mode=options.lstm_mode,
        decode_lag=options.decode_lag,
        low_confidence=options.low_confidence,
        task=options.task,
    )
    model_id = options.model_id or default_id
    if recognizer.feature_names is None or recognizer.class_names is None:
        raise LiveError(
            "the model does not name its feature columns and classes; load it with "
            "streaming.load_model (which reads the run's model_info.json)"
        )
    featurizer = features
    source_columns = getattr(featurizer if featurizer is not None else source, "columns", None)
    if source_columns is None:
        raise LiveError(
            "cannot tell which feature columns the source delivers: give a FeatureReplaySource or "
            "a featurizer with a `columns` list (FrameFeaturizer)"
        )
    calibration = dict(options.calibration or {})
    constants = np.array(list(calibration.values()), dtype=np.float32)
    col_index = _column_index(
        source_columns,
        recognizer.feature_names,
        "the featurizer" if featurizer is not None else "the source",
        list(calibration),
    )
    fps = float(
        options.fps or getattr(source, "fps", None) or getattr(source, "nominal_fps", None) or loaded_fps or 13.0
    )
    period = 1.0 / fps
    keep_latest = bool(getattr(source, "realtime", True) if options.realtime is None else options.realtime)
    # pipelined: the object detector runs in its own thread beside the pose (one worker: frame order)
    objects_pool = (
        ThreadPoolExecutor(1, thread_name_prefix="har-live-objects")
        if options.pipeline and getattr(featurizer, "objects", None) is not None
        else None
    )
    prepare, finish = feature_halves(featurizer, objects_pool)
    # the latency budget (budget.py): a realtime image source whose featurizer splits at the pose
    halves = budget_halves(featurizer, objects_pool) if options.budget_ms is not None and options.pipeline else None
    budget = LatencyBudget(options.budget_ms) if halves is not None and keep_latest and options.budget_ms else None

    publisher = PredictionPublisher(options.endpoint) if publish is True else (publish or None)
    own_publisher = publish is True
    summary = LiveSummary(
        model_id=model_id,
        endpoint=publisher.endpoint if publisher else None,
        pipelined=bool(options.pipeline and prepare is not None),
        budget_ms=budget.budget_ms if budget is not None else None,
    )
    if publisher is not None and options.wait_for_subscribers:
        publisher.wait_for_subscribers(int(options.wait_for_subscribers), options.subscriber_timeout)

    latencies: list[float] = []
    pose_ages: list[float] = []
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
            publish_values.append(ms_since(t))

    # What the one worker of the sequential loop is doing, for the reader's drop attribution
    # (the pipeline's pose stage keeps its own `busy`).
    doing = "pose" if prepare is not None else "recognition"
    pose_stage: PoseStage | None = None
    reader = Reader(
        source, keep_latest, lambda: pose_stage.busy if pose_stage is not None else doing, int(options.buffer_frames)
    )
    worker: PoseWorker | None = None
    carried: tuple[Any, Any] | None = None  # (frame, people) of the last pose finished, under a budget
    noted = False
    backend_name = getattr(getattr(featurizer, "pose", None), "name", type(featurizer).__name__)
    if budget is not None and halves is not None:
        worker = PoseWorker(halves[0])
        doing = "recognition"  # the last stage waits for a pose only within a frame's budget ("pose" then)
    elif summary.pipelined:
        pose_stage = PoseStage(reader.q, prepare, slots=1 if keep_latest else 8, max_frames=options.max_frames)
    inq = pose_stage.q if pose_stage is not None else reader.q
    start = time.monotonic()
    last_index: int | None = None
    last_time = 0.0
    next_gap: float | None = None  # when the next gap message is due while stalled
    stalled = False
    failure: Failure | None = None
    reader.start()
    if pose_stage is not None:
        pose_stage.start()
    if worker is not None:
        worker.start()
    try:
        while True:
            now = time.monotonic()
            if options.max_seconds is not None and now - start >= options.max_seconds:
                break
            # silence is measured at the source, not here: a frame still in the pose stage is news
            silent_since = reader.last_arrival if reader.last_arrival is not None else start
            first_gap = silent_since + options.stall_periods * period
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
                    message = gap_message(
                        seq=seq, last_frame=last_index, stream_time=last_time + gap, gap_seconds=gap, model_id=model_id
                    )
                    send(message)
                    summary.gap_messages += 1
                    if on_message is not None:
                        on_message(message)
                    next_gap = (next_gap if next_gap is not None else first_gap) + period
                    if next_gap < now:  # fell behind (a long pause): restart the grid from now
                        next_gap = now + period
                continue
            if item is END:
                break
            if isinstance(item, Failure):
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
                if worker is not None and budget is not None and halves is not None:
                    # the budget: a fresh pose for this frame only if it can make it in time (budget.py)
                    begun = halves[1](frame)
                    now = time.monotonic()
                    start_pose, wait = budget.decide(now, arrival, worker.idle)
                    if start_pose and worker.submit(frame):
                        budget.started(now)
                        if wait:
                            doing = "pose"
                            t = time.perf_counter()
                            worker.wait(budget.deadline(arrival) - time.monotonic())
                            stages["pose wait"] = ms_since(t)
                            doing = "recognition"
                    done = worker.take()
                    if isinstance(done, Failure):
                        failure = done
                        break
                    if done is not None:
                        carried = (done[0], done[1])
                        budget.pose_ms.append(done[2])
                        summary.pose_refreshes += 1
                        if carried[0] is frame:
                            stages["pose"] = done[2]
                    if not noted and on_note is not None and len(budget.pose_ms) >= 15:
                        on_note(budget.note(fps, backend_name))
                        noted = True
                    payload = (carried, begun, time.monotonic())
                elif prepare is not None:
                    doing = "pose"
                    try:
                        payload = prepare(frame, stages)
                    except Exception as e:
                        failure = Failure("pose", index, e)
                        break
                    doing = "recognition"
            if stalled:  # frames are back: new windows, same task progress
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
            pose_fresh, pose_age = True, 0.0  # every frame posed itself (or replays its recorded pose)
            try:
                if budget is not None and halves is not None:
                    carried_now, begun, rest_from = payload
                    people = carried_now[1] if carried_now is not None else np.zeros((0, 18, 3))
                    pose_fresh = carried_now is not None and carried_now[0] is frame
                    pose_age = None  # no pose yet
                    if carried_now is not None:
                        pose_age = 0.0 if pose_fresh else 1000.0 * (float(frame.time) - float(carried_now[0].time))
                        pose_age = max(0.0, pose_age)
                    x = _model_row(halves[2](frame, people, begun, stages), float(frame.time), col_index, constants)
                else:
                    x = _model_row(finish(frame, payload, stages), float(frame.time), col_index, constants)
                step = recognizer.step(x)
                stages["model"] = step.model_ms
                decoded_frame = None
                if recognizer.decoder is not None:
                    decoded_frames.append(index)
                    stages["decode"] = step.decode_ms
                    if step.decoded_action is not None:
                        decoded_frame = decoded_frames[0]
                latency = 1000.0 * (time.monotonic() - arrival)
                message = prediction_message(
                    seq=seq,
                    frame=index,
                    stream_time=float(frame.time),
                    step=step,
                    classes=recognizer.class_names,
                    model_id=model_id,
                    latency_ms=latency,
                    stages_ms=stages,
                    frames_skipped=skipped,
                    decoded_frame=decoded_frame,
                    skipped_by=skipped_by,
                    pose_fresh=pose_fresh,
                    pose_age_ms=pose_age,
                )
                if budget is not None:
                    budget.rest_ms.append(1000.0 * (time.monotonic() - payload[2]))
                    budget.frame_done(latency, skipped)
                send(message)
            except Exception as e:
                failure = Failure("recognition", index, e)
                break
            summary.frames += 1
            summary.frames_skipped += skipped
            for k, v in skipped_by.items():
                summary.skipped_by[k] = summary.skipped_by.get(k, 0) + v
            summary.low_confidence += int(step.low_confidence)
            summary.no_person += int(step.no_person)
            latencies.append(latency)
            summary.pose_fresh_frames += int(pose_fresh)
            if pose_age is not None:
                pose_ages.append(pose_age)
            for k, v in stages.items():
                stage_values.setdefault(k, []).append(v)
            last_index, last_time = index, float(frame.time)
            if on_message is not None:
                on_message(message)
            if options.max_frames is not None and summary.frames >= options.max_frames:
                break
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        reader.stop.set()
        if pose_stage is not None:
            pose_stage.stop.set()
        if worker is not None:
            worker.stop.set()
        try:
            source.close()
        except Exception:  # closing is best effort; the run's outcome is what matters
            pass
        reader.join(timeout=2.0)
        if pose_stage is not None:
            pose_stage.join(timeout=2.0)  # a pose call in flight finishes first
            summary.late_frames += pose_stage.late
        if worker is not None:
            worker.join(timeout=2.0)  # a pose call in flight finishes first
            summary.poses_started = worker.started_poses
        if budget is not None:
            summary.expected_pose_rate = budget.expected_rate(fps)
            if not noted and on_note is not None:
                on_note(budget.note(fps, backend_name))
        else:
            summary.pose_refreshes = summary.frames  # every predicted frame had its own pose (or its recorded one)
        summary.pose_age_ms = latency_stats(pose_ages)
        if objects_pool is not None:
            objects_pool.shutdown(wait=True, cancel_futures=True)  # a detection in flight finishes first
        summary.seconds = time.monotonic() - start
        summary.frames_dropped = reader.dropped
        summary.source_dropped = int(getattr(source, "dropped", 0) or 0)
        summary.latency_ms = latency_stats(latencies)
        summary.stages_ms = {k: latency_stats(v) for k, v in stage_values.items()}
        summary.publish_ms = latency_stats(publish_values)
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
            raise LiveSourceError(f"source {name} failed {where}: {type(error).__name__}: {error}", summary) from error
        raise LiveStageError(
            f"the {failure.stage} stage failed on frame {failure.frame} of {name}: {type(error).__name__}: {error}",
            summary,
            failure.stage,
            failure.frame,
        ) from error
    return summary


# The names callers import from here (the replay source, the summary and its errors moved out of this module).
__all__ = [
    "LIVE_SOURCES",
    "FeatureFrame",
    "FeatureReplaySource",
    "FrameFeaturizer",
    "LiveOptions",
    "LiveSourceError",
    "LiveStageError",
    "LiveSummary",
    "prediction_arrays",
    "run_live",
]

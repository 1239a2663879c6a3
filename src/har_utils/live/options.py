"""The settings of a live run (`LiveOptions`) and their defaults, importable without torch, MLflow or
ZeroMQ: the CLI's parser reads them, and publish.py and streaming.py take their defaults from here."""

from __future__ import annotations

from dataclasses import dataclass

from ..core.errors import HarError


class LiveError(HarError, ValueError):
    """A live setting, source, model or message that does not fit (`har live` prints it in one line)."""


DEFAULT_ENDPOINT = "tcp://127.0.0.1:5556"  # loopback: this machine only, unless the user binds wider
LSTM_MODES = ("staggered", "window", "carried")
DEFAULT_STALL_PERIODS = 3.0
# camera to message: a 30 fps pose of 20 ms (this machine) or 34 ms (a 2.6 GHz Xeon, issue 26) plus 5 ms of
# features and model fits; every frame is fresh on the first, every other one on the second (live/budget.py)
DEFAULT_BUDGET_MS = 50.0


# what a missing column of the group opcal means (runner._column_index, sources._replay_fits)
CALIBRATION_HINT = "they are an operator's calibration: give --calibration DATASET --operator NAME"


@dataclass(frozen=True)
class LiveOptions:
    """How `runner.run_live` runs; the runner's module docstring explains each choice.

    endpoint: where a publisher run_live opens itself binds (publish=True).
    fps: the expected frame rate (default: the source's `fps`/`nominal_fps`, else the model's run).
    lstm_mode, decode_lag, task, low_confidence: the StreamingRecognizer made from the model
      (decode_lag: online task-order decoding with that delay; task: default the model's). A ready
      StreamingRecognizer is used as is, with its own.
    stall_periods: frame periods without a frame before gap messages start.
    realtime: keep-latest queueing (default: the source's own `realtime` flag, True for cameras).
    max_frames, max_seconds: end the run after that many predicted frames / seconds.
    wait_for_subscribers: wait (up to subscriber_timeout s) for that many subscribers before the
      first frame: the slow-joiner handshake of publish.PredictionPublisher.
    threads: torch threads for the run (restored after it); None leaves torch's setting.
    model_id: the messages' `model_id` (default: the URI / run it was loaded from).
    pipeline: with a featurizer, run its pose half in its own thread; False runs every stage of a
      frame one after the other in the calling thread (the same messages, slower).
    buffer_frames: how many newest frames a realtime source may have waiting before the oldest is
      dropped. 2 rides out one slow pose call (MediaPipe's tracker re-detecting a lost person takes
      more than a 30 fps period now and then) at the price of one period's latency for the frame
      behind it; 1 keeps only the newest frame.
    budget_ms: the latency budget, camera to message (live/budget.py): with a realtime image source
      and the pipeline, the pose runs on the newest frame only when it can finish within it, and the
      frames in between are predicted at once with the carried pose (`pose_fresh: false`,
      `pose_age_ms`), so every frame gets a message. None: the pose stage queues every frame it takes
      (the pipeline before issue 26; frames are dropped when it cannot keep up).
    calibration: {column: value} the source does not deliver but the model reads, the same on every frame:
      an operator's calibration (models.operator_calibration.live_reference) for a model with the
      preprocessing step operator_scale.
    """

    endpoint: str = DEFAULT_ENDPOINT
    fps: float | None = None
    lstm_mode: str = "staggered"
    decode_lag: int | None = None
    task: str | None = None
    low_confidence: float = 0.5
    stall_periods: float = DEFAULT_STALL_PERIODS
    realtime: bool | None = None
    max_frames: int | None = None
    max_seconds: float | None = None
    wait_for_subscribers: int = 0
    subscriber_timeout: float = 5.0
    threads: int | None = 1
    model_id: str | None = None
    pipeline: bool = True
    buffer_frames: int = 2
    budget_ms: float | None = DEFAULT_BUDGET_MS
    calibration: dict[str, float] | None = None

"""The latency budget: when a live frame gets a fresh pose and when it carries the last one.

A pose estimator slower than the frame period used to make the frames queue behind it and the oldest be
dropped (no message for them). Under a budget (`LiveOptions.budget_ms`, default 50 ms camera to
message) every frame gets a message, and the pose is refreshed as often as the machine allows:

* the pose worker (stages.PoseWorker) runs on one frame at a time, and only on the newest: the frame
  the last stage is handling;
* whenever it is idle it is started on that frame, paced (below). The frame waits for its own pose only
  if it can still make its budget with it: the frame's age + the pose time expected (p90 of the last
  poses) + the rest expected (features, model, message: p90 of the last frames) fits; never past its
  deadline (arrival + budget - the slowest recent rest - a margin); a pose that misses it, or that no
  frame waited for, is carried from the next frame on;
* every other frame (the worker busy, or no time left) is featurized and predicted at once with the
  carried pose: the last pose the worker finished, marked `pose_fresh: false` with its `pose_age_ms`
  (this frame's time stamp minus the posed frame's). No frame waits behind another frame's pose, and
  the buffer never grows: the last stage takes each frame as it comes.
* pacing: on a machine too slow for both, the pose would take the CPU the last stage needs and frames
  would go without a message. After every frame (`frame_done`) the gap between pose starts grows by
  half where the frame came close to its budget (> 80 %) or frames were skipped, and shrinks by 2 % where
  it did not; it never exceeds `refresh_s`. So the pose rate settles where the messages keep their
  budget, whatever the CPU, without knowing its speed. (Measured: benchmarks/bench_live.py --cpu-cap.)
* if no pose was started for `refresh_s`, one is started anyway, so the pose keeps being refreshed
  and its time measured.

Why carry the pose rather than track it: no tracker was built (issue 26 leaves it optional). The carried
pose is exactly what core.pose_hold reproduces on recorded skeletons, so its cost in accuracy is measured
(benchmarks/bench_pose_rate.py) and a model can be trained with the same hold; a tracker (optical flow
of the joints, a constant-velocity extrapolation) would give the model inputs it never saw in training
and would have to be measured against the carried pose first.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .options import DEFAULT_BUDGET_MS

DEFAULT_REFRESH_S = 0.5
_WINDOW = 60  # the last poses / frames the expectations are taken from (2 s at 30 fps)
_INITIAL_REST_MS = 5.0  # features + model + message before any was measured (bench_live: 2-6 ms)
_MARGIN_MS = 2.0  # a waiting frame's margin beyond its slowest recent rest: the hand-off to the subscriber
_CLOSE = 0.8  # a frame whose latency passed this share of the budget slows the pose down
_GROW, _SHRINK = 1.5, 0.98  # the pacing gap's factors after a frame close to its budget / a frame well within
_MIN_GROWN_GAP_S = 0.01  # the smallest gap a first slow-down sets (from no gap at all)


class LatencyBudget:
    """The budget's bookkeeping: measured pose and rest times, and the start / wait decision.

    Times are in milliseconds (durations) and seconds (clock readings, time.monotonic)."""

    def __init__(self, budget_ms: float = DEFAULT_BUDGET_MS, refresh_s: float = DEFAULT_REFRESH_S):
        if not (math.isfinite(budget_ms) and budget_ms > 0):
            raise ValueError(f"budget_ms must be a positive number of milliseconds, got {budget_ms!r}")
        self.budget_ms, self.refresh_s = float(budget_ms), float(refresh_s)
        self.pose_ms: deque[float] = deque(maxlen=_WINDOW)
        self.rest_ms: deque[float] = deque(maxlen=_WINDOW)
        self.last_start: float | None = None
        self.gap_s = 0.0  # pacing: the least time between two pose starts (frame_done)

    def expected_pose_ms(self) -> float | None:
        return float(np.percentile(self.pose_ms, 90)) if self.pose_ms else None

    def expected_rest_ms(self) -> float:
        return float(np.percentile(self.rest_ms, 90)) if self.rest_ms else _INITIAL_REST_MS

    def decide(self, now: float, arrival: float, worker_idle: bool) -> tuple[bool, bool]:
        """(start the pose on this frame, and wait for it): see the module docstring."""
        if not worker_idle:
            return False, False
        # within the pacing gap: no start (the gap never exceeds refresh_s, so an overdue pose always starts)
        if self.last_start is not None and now - self.last_start < self.gap_s:
            return False, False
        age_ms = 1000.0 * (now - arrival)
        pose = self.expected_pose_ms()
        fits = age_ms + (pose or 0.0) + self.expected_rest_ms() <= self.budget_ms
        return True, fits

    def frame_done(self, latency_ms: float, skipped: int) -> None:
        """Pacing: a frame's camera-to-message latency and the frames skipped before it."""
        if skipped > 0 or latency_ms > _CLOSE * self.budget_ms:
            self.gap_s = min(self.refresh_s, max(_MIN_GROWN_GAP_S, self.gap_s * _GROW))
        else:
            self.gap_s *= _SHRINK
            if self.gap_s < 0.001:
                self.gap_s = 0.0

    def started(self, now: float) -> None:
        self.last_start = now

    def deadline(self, arrival: float) -> float:
        """The clock reading until which a frame may wait for its own pose."""
        slowest = max(self.rest_ms) if self.rest_ms else _INITIAL_REST_MS
        return arrival + (self.budget_ms - slowest - _MARGIN_MS) / 1000.0

    def expected_rate(self, fps: float) -> float | None:
        """Pose refreshes per second this machine should give at `fps` frames/s if it has the CPU for both
        (pacing lowers it where it has not): every frame while the pose (p90) fits a period, else every
        k-th frame, k the periods a pose spans (the next pose starts on the frame after one ends)."""
        pose = self.expected_pose_ms()
        if pose is None:
            return None
        return fps / max(1, math.ceil(pose / (1000.0 / fps)))

    def note(self, fps: float, backend: str) -> str:
        """The start-up line `har live` prints: the pose time measured and what it means here."""
        pose, rate = self.expected_pose_ms(), self.expected_rate(fps)
        if pose is None or rate is None:
            return f"pose backend {backend}: no pose measured yet; budget {self.budget_ms:.0f} ms camera to message"
        return (
            f"pose backend {backend}: {pose:.1f} ms a pose (p90 of the first {len(self.pose_ms)}) on this machine: "
            f"expect {rate:.1f} pose refreshes/s at {fps:.1f} frames/s, a message for every frame, "
            f"budget {self.budget_ms:.0f} ms camera to message"
        )

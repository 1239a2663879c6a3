"""The latency budget's decisions (live/budget.py) on a clock we set, and MediaPipe's automatic threads."""

from __future__ import annotations

import pytest

from har_utils.live.budget import LatencyBudget
from har_utils.perception.pose_mediapipe import MAX_AUTO_THREADS, auto_threads


def _budget(pose_ms: float | None, rest_ms: float = 5.0, budget_ms: float = 50.0) -> LatencyBudget:
    b = LatencyBudget(budget_ms)
    if pose_ms is not None:
        b.pose_ms.extend([pose_ms] * 10)
    b.rest_ms.extend([rest_ms] * 10)
    return b


def test_a_pose_that_fits_is_started_and_waited_for_until_the_deadline():
    b = _budget(pose_ms=20.0)
    assert b.decide(now=10.002, arrival=10.0, worker_idle=True) == (True, True)  # 2 + 20 + 5 <= 50
    # arrival + budget - the slowest recent rest (5) - the 2 ms margin for the hand-off
    assert b.deadline(10.0) == pytest.approx(10.043)
    b.rest_ms.append(12.0)  # one slow rest among the last frames moves the deadline by all of it
    assert b.deadline(10.0) == pytest.approx(10.036)


def test_a_busy_worker_means_the_carried_pose_and_no_wait():
    assert _budget(pose_ms=20.0).decide(now=10.0, arrival=10.0, worker_idle=False) == (False, False)


def test_a_frame_too_old_for_its_pose_still_starts_one_that_no_frame_waits_for():
    b = _budget(pose_ms=34.0)
    b.started(9.99)
    # 15 + 34 + 5 > 50: this frame carries the last pose, and the idle worker poses it for the next ones
    assert b.decide(now=10.015, arrival=10.0, worker_idle=True) == (True, False)


def test_frames_close_to_their_budget_space_the_poses_out_and_frames_well_within_bring_them_back():
    b = _budget(pose_ms=34.0)
    b.started(10.0)
    b.frame_done(latency_ms=45.0, skipped=0)  # > 80 % of 50 ms: slow the pose down
    assert b.gap_s == pytest.approx(0.01)
    b.frame_done(latency_ms=10.0, skipped=2)  # frames skipped: slower still
    assert b.gap_s == pytest.approx(0.015)
    assert b.decide(now=10.010, arrival=10.009, worker_idle=True) == (False, False)  # within the gap
    assert b.decide(now=10.016, arrival=10.015, worker_idle=True)[0]  # past it
    for _ in range(30):
        b.frame_done(latency_ms=49.0, skipped=0)
    assert b.gap_s == b.refresh_s  # never longer than the overdue refresh
    assert b.decide(now=10.0 + b.refresh_s, arrival=10.0 + b.refresh_s, worker_idle=True)[0]  # overdue: started
    for _ in range(400):
        b.frame_done(latency_ms=10.0, skipped=0)
    assert b.gap_s == 0.0  # well within the budget long enough: every idle moment poses again


def test_the_first_frame_waits_for_its_pose_before_any_was_measured():
    assert _budget(pose_ms=None).decide(now=0.0, arrival=0.0, worker_idle=True) == (True, True)


@pytest.mark.parametrize(
    ("pose_ms", "fps", "rate"),
    [(18.0, 30.0, 30.0), (33.5, 30.0, 15.0), (40.0, 30.0, 15.0), (70.0, 30.0, 10.0)],
)
def test_the_expected_pose_rate_is_every_frame_or_every_kth(pose_ms, fps, rate):
    # 33.5 ms (issue 26's slower Xeon) spans two 30 fps periods; 70 ms three: the pose no frame can wait
    # for still refreshes the carried pose every third frame
    assert _budget(pose_ms).expected_rate(fps) == pytest.approx(rate)
    assert "budget 50 ms" in _budget(pose_ms).note(fps, "mediapipe_pose")


@pytest.mark.parametrize("budget_ms", [0.0, -1.0, float("nan"), float("inf")])
def test_a_budget_must_be_a_positive_time(budget_ms):
    with pytest.raises(ValueError, match="budget_ms"):
        LatencyBudget(budget_ms)


@pytest.mark.parametrize(
    ("cores", "load", "threads"),
    [(2, 0.0, 1), (2, 1.5, 1), (4, 0.0, 3), (4, 2.2, 1), (16, 0.0, MAX_AUTO_THREADS), (1, 0.0, 1), (8, 30.0, 1)],
)
def test_mediapipe_threads_come_from_the_cores_free_leaving_one_to_the_live_path(cores, load, threads):
    assert auto_threads(cores, load) == threads

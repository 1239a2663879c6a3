"""The pose's threads go below the rest of the live process (live/thread_priority.py)."""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest

from har_utils.live.thread_priority import lower_pose_priority, pose_nice, threads_named

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="per-thread nice values are Linux's")


def _thread_named(name: str):
    """A thread whose OS name is `name` (as MediaPipe names its graph threads), parked until released."""
    ready, release, tid = threading.Event(), threading.Event(), []

    def park():
        tid.append(threading.get_native_id())
        Path(f"/proc/self/task/{tid[0]}/comm").write_text(name)
        ready.set()
        release.wait(10)

    t = threading.Thread(target=park, daemon=True)
    t.start()
    ready.wait(10)
    return t, release, tid[0]


def test_the_calling_thread_and_the_pose_backends_named_threads_are_lowered_and_no_other():
    graph, release_graph, graph_tid = _thread_named("mediapipe/1")
    other, release_other, other_tid = _thread_named("har-live-source")
    changed, caller = [], []

    def pose_worker():  # lower_pose_priority runs in the pose worker's own thread
        caller.append(threading.get_native_id())
        changed.extend(lower_pose_priority())

    try:
        assert graph_tid in threads_named(("mediapipe/",)) and other_tid not in threads_named(("mediapipe/",))
        worker = threading.Thread(target=pose_worker)
        worker.start()
        worker.join()
        assert sorted(changed) == sorted([caller[0], graph_tid])
        assert os.getpriority(os.PRIO_PROCESS, graph_tid) == pose_nice() > os.getpriority(os.PRIO_PROCESS, os.getpid())
        assert os.getpriority(os.PRIO_PROCESS, other_tid) == os.getpriority(os.PRIO_PROCESS, 0)  # unchanged
    finally:
        release_graph.set()
        release_other.set()
        graph.join()
        other.join()


def test_a_thread_already_lower_is_not_raised():
    graph, release, tid = _thread_named("mediapipe/2")
    try:
        if pose_nice() == 19:
            pytest.skip("the process runs at nice 9 or more: no value is lower than the pose's")
        os.setpriority(os.PRIO_PROCESS, tid, 19)
        done: list[list[int]] = []
        t = threading.Thread(target=lambda: done.append(lower_pose_priority()))
        t.start()
        t.join()
        assert tid not in done[0] and os.getpriority(os.PRIO_PROCESS, tid) == 19
    finally:
        release.set()
        graph.join()

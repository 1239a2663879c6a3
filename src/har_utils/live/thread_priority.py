"""The pose's threads below the rest of the live process, so a short CPU gives the messages first.

Under a latency budget (budget.py) every frame must get its message in time, and the pose is refreshed
with what CPU is left. Pacing alone (budget.py) reacts after frames came close to their budget; a lower
scheduling priority makes the operating system hand the last stage the CPU the moment it needs it, and
the pose the rest. Linux's nice value is per thread (a thread id is a pid to setpriority), and a
thread's share of a contended core goes with its weight: 10 nice levels below the process (its main
thread's value; at most 19) the pose's threads get ~10 % of the CPU the last stage also wants (weights
110 vs 1024), all of it when the last stage is idle.

The pose backend's own worker threads do the heavy part: MediaPipe runs its graph (the two TFLite
models) on threads it names `mediapipe/<tid>`, started when the backend is built. They are found by
that name. Elsewhere (no /proc, not Linux) nothing is changed.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

log = logging.getLogger(__name__)

POSE_NICE_STEP = 10  # nice levels below the process
POSE_BACKEND_THREAD_PREFIXES = ("mediapipe/",)  # the worker threads pose backends start, by name
_TASKS = Path("/proc/self/task")


def threads_named(prefixes: tuple[str, ...]) -> list[int]:
    """This process's thread ids whose name starts with one of `prefixes` ([] without /proc)."""
    found = []
    try:
        tasks = list(_TASKS.iterdir())
    except OSError:
        return []
    for task in tasks:
        try:
            name = (task / "comm").read_text().strip()
        except OSError:  # the thread ended meanwhile
            continue
        if name.startswith(prefixes):
            found.append(int(task.name))
    return found


def pose_nice() -> int:
    """The nice value the pose's threads get: POSE_NICE_STEP below the process's main thread, at most 19."""
    return min(19, os.getpriority(os.PRIO_PROCESS, os.getpid()) + POSE_NICE_STEP)


def lower_pose_priority() -> list[int]:
    """Lower the calling thread and the pose backend's worker threads to `pose_nice()` (never raise one
    that is already lower); the thread ids changed. Where this is refused, log why and change nothing."""
    if not hasattr(os, "setpriority"):
        return []
    nice, changed = pose_nice(), []
    for tid in [threading.get_native_id(), *threads_named(POSE_BACKEND_THREAD_PREFIXES)]:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
                changed.append(tid)
        except OSError as e:
            log.info("har_utils: the pose thread %d keeps its priority (%s)", tid, e)
    return changed

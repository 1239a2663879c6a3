"""A resumed extraction equals an uninterrupted one, also with a pose backend that keeps state
(MediaPipe's video mode): killed with SIGKILL in the middle of a recording, then re-run."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from har_utils.core.dataset import read_dataset
from har_utils.perception.extract import extract_recordings
from test_extract import make_frame, plan

ROOT = Path(__file__).resolve().parents[1]


class TrackingPose:
    """A stateful backend: each joint is smoothed with the previous frames (like a tracker), so a
    frame's output depends on every frame since the last reset. `die_at` raises there once."""

    name = "tracking"
    stateful = True

    def __init__(self, die_at=None):
        self.die_at, self.memory, self.resets = die_at, None, 0

    def reset(self):
        self.memory, self.resets = None, self.resets + 1

    def estimate(self, image):
        k = int(image[0, 0, 0]) + 256 * int(image[0, 0, 1])
        if k == self.die_at:
            self.die_at = None
            raise RuntimeError("killed")
        people = plan(k)
        if not len(people):
            return people
        op = people[-1].copy()
        if self.memory is not None:
            op[:, :2] = 0.5 * op[:, :2] + 0.5 * self.memory
        self.memory = np.where(np.isnan(op[:, :2]), self.memory if self.memory is not None else 0, op[:, :2])
        return np.concatenate([people[:-1], op[None]])


def _recordings():
    return [([make_frame(k) for k in range(24)], {"id": rid}) for rid in ("a", "b")]


def test_a_stateful_backend_restarts_the_interrupted_recording_and_equals_the_uninterrupted_run(tmp_path):
    full = extract_recordings(_recordings(), tmp_path / "full", TrackingPose(), None, chunk_frames=4, progress=False)
    pose = TrackingPose(die_at=14)  # dies in recording a at frame 14, after its chunks of rows 0-11
    with pytest.raises(Exception, match="killed"):
        extract_recordings(_recordings(), tmp_path / "resumed", pose, None, chunk_frames=4, progress=False)
    assert len(list((tmp_path / ".resumed.extract" / "a").glob("chunk_*"))) == 3
    resumed = extract_recordings(_recordings(), tmp_path / "resumed", pose, None, chunk_frames=4, progress=False)
    for rid in ("a", "b"):
        pd.testing.assert_frame_equal(full.recordings[rid].table, resumed.recordings[rid].table)
    summary = resumed.manifest.extra["recordings"]["a"]
    assert summary["pose_pass_restarted"] and summary["resumed_from_row"] == 0
    assert not resumed.manifest.extra["recordings"]["b"]["pose_pass_restarted"]


def test_without_the_restart_the_stateful_backend_would_differ(tmp_path):
    """The test above can fail: resuming the chunks of a stateful backend gives other rows."""
    pose = TrackingPose()
    frames = _recordings()[0][0]
    whole = [pose.estimate(f.color) for f in frames]
    pose.reset()
    cut = [pose.estimate(f.color) for f in frames[:12]]
    pose.reset()  # what a new process after a kill starts with
    cut += [pose.estimate(f.color) for f in frames[12:]]
    assert any(not np.allclose(a, b, equal_nan=True) for a, b in zip(whole, cut))


def _finished(p: subprocess.Popen, timeout: float) -> int:
    """Its exit code once it has ended, its pipes read (and so closed: no ResourceWarning); stderr on failure."""
    _, err = p.communicate(timeout=timeout)
    if p.returncode != 0:
        print(err, file=sys.stderr)
    return p.returncode


def _har(*args, **kw):
    env = {**os.environ, "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return subprocess.Popen(
        [sys.executable, "-m", "har_utils.cli", *map(str, args)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


@pytest.mark.slow
def test_mediapipe_extraction_killed_with_sigkill_resumes_exactly(tmp_path):
    pytest.importorskip("mediapipe")
    rec = tmp_path / "rec"
    p = _har("record", "synthetic:ech?size=320x240", rec, "--frames", 48)
    assert _finished(p, 120) == 0
    common = ["--pose", "mediapipe", "--objects", "none", "--chunk-frames", 8]
    p = _har("extract", rec, "--out", tmp_path / "full", *common)
    assert _finished(p, 300) == 0

    out, work = tmp_path / "resumed", tmp_path / ".resumed.extract" / "rec"
    p = _har("extract", rec, "--out", out, *common)
    deadline = time.monotonic() + 300
    while len(list(work.glob("chunk_*.parquet"))) < 2:  # in the middle of the recording's pose pass
        assert p.poll() is None, f"finished before it could be killed: {p.stderr.read()}"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    os.kill(p.pid, signal.SIGKILL)
    p.communicate(timeout=30)  # reads and closes its pipes (wait() left them open: ResourceWarning)
    assert p.returncode == -signal.SIGKILL and not out.exists()
    assert len(list(work.glob("chunk_*.parquet"))) >= 2

    p = _har("extract", rec, "--out", out, *common)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    a, b = read_dataset(tmp_path / "full", require_labels=False), read_dataset(out, require_labels=False)
    pd.testing.assert_frame_equal(a.recordings["rec"].table, b.recordings["rec"].table)
    assert "pose pass starts again from the first frame" in err
    assert a.recordings["rec"].table["pose2d_conf.neck"].gt(0).mean() > 0.5  # MediaPipe found the person
    assert b.manifest.extra["recordings"]["rec"]["pose_pass_restarted"]
    assert not work.parent.exists()

"""Live recognition speed: per-frame classifier latency, recurrent state vs re-run windows, end to end.

    python benchmarks/bench_live.py [--frames 2000] [--json out.json]

Everything runs on ONE core (torch.set_num_threads(1)), as the live runner does.

1. Classifier latency per frame, p50/p99, of `StreamingRecognizer.step` (standardise, net(s),
   softmax, argmax) for every model with the thesis's ECH and CCD windows, in each LSTM mode
   (staggered and window are exact, carried is approximate), taking turns every 100 frames so
   that load from other processes hits every model alike. Target: p99 <= 2 ms. Latency does
   not depend on the weights' values, so the nets are freshly initialised (their standardisation
   fitted on simulated frames); inputs are simulated ECH frames with their NaN gaps.
2. Recurrent state vs re-running the window, the LSTM alone (F = H = 59): re-running nn.LSTM over
   the w frames (what the offline predictor does per frame), the exact staggered update (w states
   advanced by one batched step) and the approximate carried state (one step), with the multiply-
   adds each needs. Then how far the carried state is from the trained model: an 1S-LSTM trained
   briefly on simulated ECH, carried vs exact on a simulated test recording (max |dp|, argmax
   agreement).
3. End to end: `run_live` on a FeatureReplaySource of a simulated recording -> model -> JSON ->
   ZeroMQ PUB with a subscriber reading in another thread: frames/s as fast as possible, and the
   latency breakdown when paced at the recording's 13 fps.
4. Camera path, end to end at 30 fps (issue 13): a recorded 640x480 synthetic RGB-D scene delivered
   as a camera delivers (each frame captured at its timestamp, late ones dropped; `--camera memory`, the
   default, hands over images decoded before the run as an RGB-D SDK hands over its buffers, `--camera
   files` decodes the PNGs in this process as they are read), pose
   (MediaPipe when importable) -> operator -> depth per joint -> colour-marker objects -> 3S-LSTM
   -> JSON -> ZeroMQ -> a subscriber process, 60 s, with run_live sequential (the old loop) and
   pipelined (the pose stage in its own thread) in the same process one after the other: fps,
   frames skipped and where, camera-to-message latency (capture -> subscriber), every stage's
   p50/p99, peak RSS. Target: 0 skipped and p99 <= 60 ms. Also with the scene's true joints in
   place of a pose estimator (labelled so), which measures every other stage.
   Issue 26 adds the latency budget (`LiveOptions.budget_ms`, `har live`'s default; the other modes
   run with the budget off) and, per mode, messages/s, pose refreshes/s, pose age p50/p99 and frames
   without a message; target of the budget rows: a message for every frame and camera-to-message p99
   within the budget. `--cpu-cap 0.5` runs every mode a second time with the recogniser process (all
   its threads: reader, pose, MediaPipe's graph, the last stage; not the subscriber) capped at half of
   one core's time, on one core: a cgroup of the `cpu` controller (v1 `cpu.cfs_quota_us` / v2 `cpu.max`,
   10 ms period, so the throttling is finer than a frame period; CpuCap says why one core), which binds
   however loaded the machine is
   (a competing busy process would only take a share that depends on the other load, and
   `systemd-run` needs a running systemd, which this container has not). It emulates a machine half
   as fast as the issue suggests: at full speed the camera path needs ~0.7 of a core.

Wall-clock latency is what a robot sees; the thread's CPU time is what the model costs (on a virtual
machine it also counts time the hypervisor gave to other guests). On a shared machine p99 is set by
the other processes, not by the model: the load average is printed with the results.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib.util
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch
import zmq

from bench_models import table  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from har_utils.core.features import group_slices
from har_utils.live.publish import DEFAULT_TOPIC, PredictionPublisher
from har_utils.live.runner import FeatureReplaySource, LiveOptions, run_live
from har_utils.live.streaming import LSTMWindowState, StreamingRecognizer
from har_utils.models.nets import LSTM1S
from har_utils.models.train import build_classifier
from har_utils.sim.simulator import write_synthetic_dataset

# (model, hyper-parameters) with the thesis's windows: ECH (Tables 6.2-6.5) and CCD (Tables 6.7-6.10).
CONFIGS = [
    ("fnn", "-", {}),
    ("lstm1s", "ECH", {"window": 3}),
    ("lstm1s", "CCD", {"window": 12}),
    ("lstm3s", "ECH", {"window": 3}),
    ("lstm3s", "CCD", {"window": 12}),
    ("tslstm", "ECH", {"windows": [3, 7, 12, 15]}),
    ("tslstm", "CCD", {"windows": [7, 12, 20, 25]}),
    ("mstcn", "causal 4x10x64", {"causal": True}),
]
TARGET_P99_MS = 2.0
BLOCK = 100  # frames per model and turn in the latency measurement
TARGET_CAMERA_P99_MS = 60.0  # camera-to-message p99 at 30 fps (issue 13), with 0 frames skipped


def load_average() -> str:
    try:
        return " / ".join(f"{v:.1f}" for v in os.getloadavg()) + f" (1/5/15 min) on {os.cpu_count()} cores"
    except OSError:
        return "unknown"


def _percentiles(wall_ms: np.ndarray, cpu_ms: np.ndarray) -> dict:
    return {
        "p50_ms": float(np.percentile(wall_ms, 50)),
        "p99_ms": float(np.percentile(wall_ms, 99)),
        "cpu_p50_ms": float(np.percentile(cpu_ms, 50)),
        "cpu_p99_ms": float(np.percentile(cpu_ms, 99)),
    }


def per_frame(fn, frames, warmup: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Milliseconds of fn(frame) for every frame after `warmup`: wall clock, and this thread's CPU time
    (which leaves out the time other processes had the core: the model's own cost)."""
    wall, cpu = [], []
    for i, x in enumerate(frames):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn(x)
        if i >= warmup:
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
    return 1000 * np.asarray(wall), 1000 * np.asarray(cpu)


def simulated(tmp: Path, seed: int):
    ds = write_synthetic_dataset("ech", tmp / "ech", seed=seed, runs_per_operator=2)
    groups = ds.feature_groups("all")
    columns = [c for cols in groups.values() for c in cols]
    recs = [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes)) for r in ds.recording_ids]
    return ds, groups, columns, recs


# ----------------------------------------------------------------------------- 1. classifier latency


def classifier_latency(ds, groups, columns, recs, frames: int) -> list[dict]:
    """Every recogniser steps through the same frames in turns of BLOCK frames, so a burst of load from
    other processes hits all of them alike and their figures stay comparable."""
    X = np.concatenate([X for X, _ in recs])[:frames]
    rows, recognizers = [], []
    for name, task, hp in CONFIGS:
        clf = build_classifier(
            name,
            len(ds.classes),
            group_slices(groups),
            {"epochs": 1, "threads": 1, **hp},
            seed=0,
            class_names=ds.classes,
            feature_names=columns,
        )
        predictor = _quick_fit(clf, recs)
        modes = ["staggered", "window", "carried"] if name in ("lstm1s", "lstm3s", "tslstm") else ["staggered"]
        for mode in modes:
            rec = StreamingRecognizer(predictor, lstm_mode=mode)
            label = mode if len(modes) > 1 else "(own)" if name == "mstcn" else "frame"
            rows.append({"model": name, "windows": task, "mode": label, "exact": "yes" if rec.exact else "NO"})
            recognizers.append(rec)
    wall = np.zeros((len(X), len(recognizers)))
    cpu = np.zeros_like(wall)
    for start in range(0, len(X), BLOCK):  # blocks: caches stay warm as with one live model
        for k, rec in enumerate(recognizers):
            for i in range(start, min(start + BLOCK, len(X))):
                t0, c0 = time.perf_counter(), time.thread_time()
                rec.step(X[i])
                wall[i, k], cpu[i, k] = time.perf_counter() - t0, time.thread_time() - c0
    warm = slice(50, None)
    for k, row in enumerate(rows):
        row.update(_percentiles(1000 * wall[warm, k], 1000 * cpu[warm, k]))
        row["target"] = "ok" if row["p99_ms"] <= TARGET_P99_MS else "MISSED"
    return rows


def _quick_fit(clf, recs):
    """One epoch on 300 frames: real trained weights are not needed for timing, a fitted predictor is."""
    X, y = recs[0]
    clf.fit([(X[:300], y[:300])], [], progress=False)
    assert torch.get_num_threads() == 1, "fit changed torch's thread count: pass threads=1 in the hyper-parameters"
    return clf.predictor


# ----------------------------------------------------------------------------- 2. state vs re-run


def recurrent_cost(frames: int, F: int = 59) -> list[dict]:
    rows = []
    rng = np.random.default_rng(0)
    Z = torch.from_numpy(rng.standard_normal((frames, F)).astype(np.float32))
    for w in (3, 7, 12, 15, 20, 25):
        net = LSTM1S(F, 8).eval()
        buf = Z[:w].clone()
        with torch.inference_mode():
            _, rerun = per_frame(lambda z: net.lstm(buf.unsqueeze(0)), Z)  # CPU time: the cost itself
            staggered = LSTMWindowState(net.lstm, w, "staggered")
            staggered.start(Z[0])
            _, exact = per_frame(staggered.advance, Z)
            carried = LSTMWindowState(net.lstm, w, "carried")
            carried.start(Z[0])
            _, approx = per_frame(carried.advance, Z)
        H = F
        macs = {
            "rerun": w * (F * 4 * H + H * 4 * H),
            "staggered": F * 4 * H + w * H * 4 * H,
            "carried": F * 4 * H + H * 4 * H,
        }
        rows.append(
            {
                "window": w,
                "rerun_us": 1000 * np.median(rerun),
                "staggered_us": 1000 * np.median(exact),
                "carried_us": 1000 * np.median(approx),
                "rerun_over_staggered": np.median(rerun) / np.median(exact),
                "rerun_over_carried": np.median(rerun) / np.median(approx),
                "macs_rerun_over_carried": macs["rerun"] / macs["carried"],
                "macs_rerun_over_staggered": macs["rerun"] / macs["staggered"],
            }
        )
    return rows


def carried_disagreement(ds, groups, columns, recs, epochs: int) -> list[dict]:
    rows = []
    train, test = recs[1:], recs[0]
    for w in (3, 12):
        clf = build_classifier(
            "lstm1s",
            len(ds.classes),
            group_slices(groups),
            {"epochs": epochs, "window": w, "threads": 1},
            seed=0,
            class_names=ds.classes,
            feature_names=columns,
        )
        clf.fit(train, [], progress=False)
        X, y = test
        exact = StreamingRecognizer(clf.predictor).predict_stream(X)
        carried = StreamingRecognizer(clf.predictor, lstm_mode="carried").predict_stream(X)
        rows.append(
            {
                "window": w,
                "epochs": epochs,
                "frames": len(X),
                "max_abs_dp": float(np.abs(exact - carried).max()),
                "argmax_agree": float((exact.argmax(1) == carried.argmax(1)).mean()),
                "acc_exact": float((exact.argmax(1) == y).mean()),
                "acc_carried": float((carried.argmax(1) == y).mean()),
            }
        )
    return rows


# ----------------------------------------------------------------------------- 3. end to end


class _Drain(threading.Thread):
    def __init__(self, endpoint: str):
        super().__init__(daemon=True)
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.SUBSCRIBE, DEFAULT_TOPIC.encode())
        self.sock.connect(endpoint)
        self.received = 0
        self.stop = threading.Event()

    def run(self):
        while not (self.stop.is_set() and not self.sock.poll(100)):
            if self.sock.poll(100):
                self.sock.recv_multipart()
                self.received += 1
        self.sock.close(0)
        self.ctx.term()


def end_to_end(ds, groups, columns, recs, seconds: float) -> list[dict]:
    clf = build_classifier(
        "lstm3s",
        len(ds.classes),
        group_slices(groups),
        {"epochs": 1, "window": 3, "threads": 1},
        seed=0,
        class_names=ds.classes,
        feature_names=columns,
    )
    predictor = _quick_fit(clf, recs)
    rows = []
    rid = max(ds.recording_ids, key=lambda r: len(ds.recordings[r]))
    for label, realtime in (("as fast as possible", False), ("paced at 13 fps", True)):
        stop = None if not realtime else int(seconds * ds.manifest.fps)
        source = FeatureReplaySource(ds, rid, realtime=realtime, stop=stop)
        with PredictionPublisher("tcp://127.0.0.1:*", sndhwm=100000) as pub:
            drain = _Drain(pub.endpoint)
            drain.start()
            s = run_live(
                source,
                predictor,
                LiveOptions(wait_for_subscribers=1, subscriber_timeout=10, model_id="bench lstm3s"),
                publish=pub,
            )
            drain.stop.set()
            drain.join(10)
        st = s.stages_ms
        rows.append(
            {
                "run": label,
                "frames": s.frames,
                "fps": s.fps,
                "received": drain.received,
                "latency_p50": s.latency_ms["p50"],
                "latency_p99": s.latency_ms["p99"],
                "queue_p50": st["queue"]["p50"],
                "features_p50": st["features"]["p50"],
                "model_p50": st["model"]["p50"],
                "model_p99": st["model"]["p99"],
                "publish_p50": s.publish_ms["p50"],
                "publish_p99": s.publish_ms["p99"],
                "skipped": s.frames_skipped,
            }
        )
    return rows


# ----------------------------------------------------------------------------- 4. camera path


class _TruthPoses:
    """Poses by frame index (extract.FramePoses) from the synthetic scene's truth: NOT a pose estimator."""

    name = "synthetic ground truth (no estimator)"

    def __init__(self, scene):
        self.scene = scene

    def poses_at(self, frame: int) -> np.ndarray:
        xy = self.scene.truth(frame)["joints_px"]
        return np.concatenate([xy, np.ones((18, 1))], axis=1)[None]


class _PacedCamera:
    """A recording delivered as a camera delivers: frame k is captured at its timestamp (the pacing
    rule of PlaybackSource(realtime=True), sources.Pacer: a frame whose deadline passed before it
    was asked for is dropped), then handed over. `captured[k]` is the capture moment (the frame's due
    time on the monotonic clock, not when a late reader got to it) and `decode_ms[k]` the hand-over,
    so the subscriber can measure camera-to-message latency.

    How a frame is handed over (`camera`): "files" reads and decodes its PNGs at that moment, in this
    process (the replay's cost, ~2.5 ms colour and depth on this machine, most of it the 16-bit depth
    PNG); "memory" copies images decoded before the run, as an RGB-D camera's SDK hands over decoded
    colour and depth buffers: the first `loop` frames of the recording, looped, with every frame's own
    index and timestamp. "memory" is what a camera costs the recogniser; "files" adds the replay's
    decoding to it."""

    realtime = True

    def __init__(self, folder: Path, frames: int | None = None, camera: str = "memory", loop: int = 150):
        from har_utils.capture.recording import RecordingReader

        if camera not in CAMERAS:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        self.reader = RecordingReader(folder)
        self.times = np.asarray(self.reader.times, dtype=float)[:frames]
        self.nominal_fps = float(self.reader.meta.fps)
        self.camera = camera
        self.spec = f"paced camera replay of {folder.name} ({camera})"
        self.decoded = [self.reader[k] for k in range(min(loop, len(self.times)))] if camera == "memory" else []
        self.captured: dict[int, float] = {}
        self.decode_ms: dict[int, float] = {}
        self._pacer = None
        self._closed = threading.Event()

    def _frame(self, k: int):
        if self.camera == "files":
            return self.reader[k]
        image = self.decoded[k % len(self.decoded)]
        depth = None if image.depth is None else image.depth.copy()
        return dataclasses.replace(
            image,
            index=k,
            time=float(self.times[k]),
            color=image.color.copy(),
            depth=depth,
            depth_time=None if image.depth_time is None else float(self.times[k]) + image.depth_time - image.time,
        )

    @property
    def dropped(self) -> int:
        return self._pacer.dropped if self._pacer is not None else 0

    def __iter__(self):
        from har_utils.capture.sources import Pacer

        self._pacer = Pacer(float(np.median(np.diff(self.times))))
        origin = None
        for k in range(len(self.times)):
            if self._closed.is_set():
                return
            t = float(self.times[k] - self.times[0])
            if self._pacer.admit(t):
                origin = time.monotonic() - t if origin is None else origin
                self.captured[k] = origin + t
                t0 = time.perf_counter()
                frame = self._frame(k)
                self.decode_ms[k] = 1000 * (time.perf_counter() - t0)
                yield frame

    def close(self) -> None:
        self._closed.set()


# The robot's side: a subscriber in a process of its own (as a controller is), so its receiving and
# JSON parsing share the cores but not this process's GIL. It stamps each arrival on the monotonic
# clock (CLOCK_MONOTONIC: one clock for every process on the machine, as the camera's capture) and
# prints [arrival, frame, gap] for every message once SIGTERM asks it to finish.
_SUBSCRIBER = r"""
import json, signal, sys, time, zmq
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
ctx = zmq.Context()
sock = ctx.socket(zmq.SUB)
sock.setsockopt(zmq.SUBSCRIBE, sys.argv[2].encode())
sock.connect(sys.argv[1])
got = []
while True:
    if sock.poll(100):
        got.append((time.monotonic(), sock.recv_multipart()[1]))
    elif stop:
        break
sock.close(0)
ctx.term()
json.dump([[t, m["frame"], m["gap"]] for t, m in ((t, json.loads(p)) for t, p in got)], sys.stdout)
"""


class _SubscriberProcess:
    """A subscriber process (above); `finish()` returns its [(arrival, frame, gap)]."""

    def __init__(self, endpoint: str):
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _SUBSCRIBER, endpoint, DEFAULT_TOPIC], stdout=subprocess.PIPE, text=True
        )

    def finish(self) -> list[tuple[float, int, bool]]:
        time.sleep(0.3)  # the last messages are on their way
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=30)
        if self.proc.returncode != 0:
            raise RuntimeError(f"the subscriber process exited with {self.proc.returncode}")
        # a gap message before the first frame (a start slower than stall_periods) has frame null
        return [(float(t), -1 if f is None else int(f), bool(g)) for t, f, g in json.loads(out)]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _p(values) -> dict:
    v = np.asarray(list(values), dtype=float)
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))} if len(v) else {}


CAMERA_STAGES = [
    "camera hand-over",
    "queue",
    "pose",
    "handoff",
    "operator",
    "depth",
    "objects",
    "objects wait",
    "model",
    "publish",
    "runner latency",
    "camera to message",
]


class CpuCap:
    """This process (every thread) in a cgroup of the cpu controller capped at `fraction` of one core's
    time, and on one core, for the `with` block; the subscriber process (started before) stays outside.
    Needs root.

    Why one core: the kernel hands a cgroup's quota to each CPU's run queue in slices (5 ms by default,
    sched_cfs_bandwidth_slice_us), so with a 5 ms quota and threads on two idle cores one core's queue can
    hold the whole quota while the other's threads are throttled: measured on an idle 2-core machine, the
    recogniser used 0.36 of its 0.5 core and still lost 20-35 frames, and met the target whenever another
    process kept the second core busy. Half of ONE core is also what the emulated machine is."""

    def __init__(self, fraction: float, period_us: int = 10_000):
        self.quota, self.period = int(fraction * period_us), int(period_us)
        v1 = Path("/sys/fs/cgroup/cpu")
        self.root = v1 if (v1 / "cpu.cfs_quota_us").exists() else Path("/sys/fs/cgroup")
        self.dir = self.root / f"har_bench_live_{os.getpid()}"
        self.affinity: dict[int, set[int]] = {}

    def _pin(self, cpus: dict[int, set[int]] | set[int]) -> None:
        """Every thread of this process on `cpus` (a set, or each thread's own set to restore)."""
        for task in Path("/proc/self/task").iterdir():
            tid = int(task.name)
            with contextlib.suppress(OSError):  # a thread may have ended meanwhile
                if isinstance(cpus, dict):
                    if tid in cpus:
                        os.sched_setaffinity(tid, cpus[tid])
                else:
                    self.affinity[tid] = os.sched_getaffinity(tid)
                    os.sched_setaffinity(tid, cpus)

    def __enter__(self) -> CpuCap:
        self._pin({max(os.sched_getaffinity(0))})  # threads started later inherit it from their creator
        self.dir.mkdir(exist_ok=True)
        if (self.dir / "cpu.cfs_quota_us").exists():
            (self.dir / "cpu.cfs_period_us").write_text(str(self.period))
            (self.dir / "cpu.cfs_quota_us").write_text(str(self.quota))
        else:
            (self.dir / "cpu.max").write_text(f"{self.quota} {self.period}")
        (self.dir / "cgroup.procs").write_text(str(os.getpid()))  # all threads of the process move
        return self

    def __exit__(self, *exc) -> None:
        (self.root / "cgroup.procs").write_text(str(os.getpid()))
        self.dir.rmdir()
        self._pin(self.affinity)


def camera_run(
    folder: Path,
    frames: int,
    predictor,
    make_pose,
    pieces,
    pipeline: bool,
    warm: bool,
    buffer_frames: int = 1,
    budget_ms: float | None = None,
    cap: float | None = None,
    camera_kind: str = "memory",
) -> tuple[dict, dict]:
    """One paced run of the whole camera path through ZeroMQ to a subscriber: (row, per-stage p50/p99)."""
    from bench_models import PeakRSS
    from har_utils.perception.featurizer import FrameFeaturizer
    from har_utils.perception.objects import ColourMarkerDetector

    camera = _PacedCamera(folder, frames, camera_kind)
    pose = make_pose()
    warm_ms = None
    if warm:  # a live app starts its pose backend before the camera: a fresh graph's
        first = camera.reader[0].color  # first images cost 100-200 ms each (printed, not hidden)
        t0 = time.perf_counter()
        for _ in range(3):
            pose.estimate(first)
        warm_ms = 1000 * (time.perf_counter() - t0)
    featurizer = FrameFeaturizer(
        pose, ColourMarkerDetector("synthetic", pieces), pieces, threshold=0.85, image_size=(1920, 1080)
    )
    load = os.getloadavg()[0]
    try:
        with PredictionPublisher("tcp://127.0.0.1:*", sndhwm=100000) as pub, PeakRSS() as mem:
            sub = _SubscriberProcess(pub.endpoint)
            try:
                capped = CpuCap(cap) if cap else contextlib.nullcontext()
                with capped:
                    cpu0 = time.process_time()
                    s = run_live(
                        camera,
                        predictor,
                        LiveOptions(
                            realtime=True,
                            wait_for_subscribers=1,
                            subscriber_timeout=10,
                            model_id="bench camera path",
                            pipeline=pipeline,
                            buffer_frames=buffer_frames,
                            budget_ms=budget_ms,
                        ),
                        features=featurizer,
                        publish=pub,
                    )
                    cpu = time.process_time() - cpu0  # every thread of this process, MediaPipe's too
                arrivals = sub.finish()
            finally:
                sub.kill()
    finally:
        if hasattr(pose, "close"):
            pose.close()  # a MediaPipe graph holds ~100 MB until closed
    c2m = []
    for arrived, frame, gap in arrivals:
        if not gap:
            c2m.append(1000 * (arrived - camera.captured[frame]))
    st = {k: {"p50": v["p50"], "p99": v["p99"]} for k, v in s.stages_ms.items() if v.get("n")}
    st["camera hand-over"] = _p(camera.decode_ms.values())  # decoding included with --camera files
    st["publish"] = {"p50": s.publish_ms["p50"], "p99": s.publish_ms["p99"]}
    st["runner latency"] = {"p50": s.latency_ms["p50"], "p99": s.latency_ms["p99"]}
    st["camera to message"] = _p(c2m)
    frames = len(camera.times)
    mode = ("pipelined" if s.pipelined else "sequential") + f" b{buffer_frames}"
    if s.budget_ms is not None:
        mode = f"budget {s.budget_ms:g} ms b{buffer_frames}"
    age = s.pose_age_ms if s.pose_age_ms.get("n") else {}
    row = {
        "mode": mode,
        "cap": f"{cap:g} core" if cap else "-",
        "budget_ms": s.budget_ms,
        "msgs_per_s": len(c2m) / (frames / camera.nominal_fps),
        "without_message": frames - s.frames,
        "pose_per_s": s.pose_refreshes / (frames / camera.nominal_fps),
        "expected_pose_per_s": s.expected_pose_rate,
        "age_p50": age.get("p50", float("nan")),
        "age_p99": age.get("p99", float("nan")),
        "pipelined": s.pipelined,
        "buffer_frames": buffer_frames,
        "frames": s.frames,
        "of": frames,
        "fps": s.frames / (frames / camera.nominal_fps),
        "received": len(c2m),
        "skipped": frames - s.frames,
        "where": ", ".join(f"{k} {v}" for k, v in s.skipped_by.items()) or "-",
        "c2m_p50": st["camera to message"].get("p50", float("nan")),
        "c2m_p99": st["camera to message"].get("p99", float("nan")),
        "cpu_per_frame": 1000 * cpu / max(s.frames, 1),
        "cores": cpu / s.seconds,
        "rss_mb": mem.peak / 2**20,
        "rss_start_mb": mem.baseline / 2**20,
        "load": load,
    }
    if warm_ms is not None:
        row["warm_ms"] = warm_ms
    limit = s.budget_ms if s.budget_ms is not None else TARGET_CAMERA_P99_MS
    row["target"] = "met" if row["skipped"] == 0 and row["c2m_p99"] <= limit else "MISSED"
    return row, st


CAMERAS = ("memory", "files")  # how the paced camera hands frames over (_PacedCamera)
MODES = {  # name: (pipeline, buffer_frames, budget_ms)
    "sequential": (False, 1, None),
    "pipelined_b1": (True, 1, None),
    "pipelined_b2": (True, 2, None),
    "budget": (True, 2, 50.0),
}


def camera_path(
    seconds: float,
    fps: float,
    modes: list[str] | None = None,
    caps: tuple = (None,),
    truth: bool = True,
    camera_kind: str = "memory",
) -> tuple[list[dict], dict, list[str]]:
    """A recorded 640x480 RGB-D scene delivered at `fps` for `seconds` -> decode -> pose -> operator ->
    depth -> colour markers -> 3S-LSTM -> JSON -> ZeroMQ -> subscriber, run sequentially (the old loop)
    and pipelined, one after the other in this process, so the ratio is of the same machine state."""
    from har_utils.capture.record import record
    from har_utils.capture.sources import SyntheticRGBDSource
    from har_utils.perception.extract import open_pose_backend

    notes, poses = [], []
    scene = SyntheticRGBDSource("ech", seed=0, fps=fps, size=(640, 480))
    if importlib.util.find_spec("mediapipe") is None:
        notes.append(
            "MediaPipe: not importable (the optional extra is not installed here), so no pose estimator "
            "was measured; the rows below replace ONLY the pose stage by the scene's true joints"
        )
    else:
        poses.append(("mediapipe", lambda: open_pose_backend("mediapipe"), True, seconds))
    # every stage but the pose estimator, for a third of the time
    if truth:
        poses.append(("truth (no estimator)", lambda: _TruthPoses(scene), False, max(5.0, seconds / 3)))
    ds = write_synthetic_dataset("ech", Path(tempfile.mkdtemp()) / "ds", seed=0, runs_per_operator=1, scale=0.3)
    groups = ds.feature_groups("all")
    columns = [c for cols in groups.values() for c in cols]
    pieces = [c.split(".", 1)[1] for c in groups["obj"]]
    clf = build_classifier(
        "lstm3s",
        len(ds.classes),
        group_slices(groups),
        {"epochs": 1, "window": 3, "threads": 1},
        seed=0,
        class_names=ds.classes,
        feature_names=columns,
    )
    predictor = _quick_fit(
        clf, [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes)) for r in ds.recording_ids]
    )
    rows, stages = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        longest = max(secs for *_, secs in poses)
        record(scene, Path(tmp) / "rec", frames=int(round(longest * fps)), progress=False)
        for label, make_pose, warm, secs in poses:
            # b1 / b2: frames a realtime source may have waiting (run_live's buffer_frames); sequential b1 is
            # the loop before the pipeline
            for name in modes or list(MODES):
                pipeline, buffer_frames, budget_ms = MODES[name]
                for cap in caps:
                    row, st = camera_run(
                        Path(tmp) / "rec",
                        int(round(secs * fps)),
                        predictor,
                        make_pose,
                        pieces,
                        pipeline,
                        warm,
                        buffer_frames,
                        budget_ms,
                        cap,
                        camera_kind,
                    )
                    rows.append({"pose": label, **row})
                    stages[f"{label[:9]} {row['mode'][:4]} {row['mode'][-2:]}{' cap' if cap else ''}"] = st
    if any("warm_ms" in r for r in rows):
        notes.append(
            "the pose backend is warmed on the first image (3 calls) before the camera starts, as a live "
            "app does at start-up: " + ", ".join(f"{r['mode']} {r['warm_ms']:.0f} ms" for r in rows if "warm_ms" in r)
        )
    return rows, stages, notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000, help="frames per latency measurement")
    ap.add_argument("--epochs", type=int, default=10, help="training epochs of the carried-state accuracy check")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the paced end-to-end runs")
    ap.add_argument("--fps", type=float, default=30.0, help="camera frame rate of the camera path (section 4)")
    ap.add_argument(
        "--camera-seconds",
        type=float,
        default=60.0,
        help="length of each MediaPipe run of the camera path (the pose-free runs take a third)",
    )
    ap.add_argument("--modes", default=",".join(MODES), help=f"camera-path modes (section 4): {list(MODES)}")
    ap.add_argument(
        "--cpu-cap",
        type=float,
        help="also run each camera-path mode with the recogniser capped at this fraction of one core (cgroup)",
    )
    ap.add_argument(
        "--camera",
        choices=CAMERAS,
        default="memory",
        help="how the paced camera hands frames over: decoded before the run (an SDK's buffers) or read from PNGs",
    )
    ap.add_argument("--no-truth", action="store_true", help="skip the camera-path rows without a pose estimator")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sections", default="1,2,3,4", help="which of the four parts to run, e.g. 1,2")
    ap.add_argument("--json", type=Path, help="also write the results as JSON (atomically) to this file")
    args = ap.parse_args(argv)
    sections = {int(v) for v in args.sections.split(",") if v.strip()}
    if not sections or not sections <= {1, 2, 3, 4}:
        ap.error(f"--sections takes numbers 1-4, got {args.sections!r}")
    torch.set_num_threads(1)
    lat, cost, dis, e2e, cam, notes, cam_stages = [], [], [], [], [], [], {}

    with tempfile.TemporaryDirectory() as tmp:
        ds, groups, columns, recs = simulated(Path(tmp), args.seed)
        print(
            f"data: har_utils.sim.simulator ECH, {len(recs)} recordings, {sum(len(y) for _, y in recs)} frames, "
            f"{len(columns)} features; torch {torch.__version__}, {torch.get_num_threads()} thread; "
            f"load average {load_average()}\n"
        )
        if 1 in sections:
            lat = classifier_latency(ds, groups, columns, recs, args.frames)
            print(
                f"1. Classifier latency per frame, StreamingRecognizer.step, 1 thread, models taking turns "
                f"every {BLOCK} frames (target p99 <= {TARGET_P99_MS} ms)"
            )
            print(
                table(
                    lat,
                    [
                        ("model", "model", "s"),
                        ("windows", "windows", "s"),
                        ("mode", "mode", "s"),
                        ("exact", "exact", "s"),
                        ("p50_ms", "wall p50 ms", ".3f"),
                        ("p99_ms", "wall p99 ms", ".3f"),
                        ("cpu_p50_ms", "CPU p50 ms", ".3f"),
                        ("cpu_p99_ms", "CPU p99 ms", ".3f"),
                        ("target", "wall p99 target", "s"),
                    ],
                )
            )
        if 2 in sections:
            cost = recurrent_cost(args.frames)
            print(
                "\n2a. LSTM per frame (F = H = 59): re-run the window vs exact staggered states vs carried state "
                "(median CPU us; MACs = multiply-adds)"
            )
            print(
                table(
                    cost,
                    [
                        ("window", "w", "d"),
                        ("rerun_us", "re-run us", ".1f"),
                        ("staggered_us", "staggered us", ".1f"),
                        ("carried_us", "carried us", ".1f"),
                        ("rerun_over_staggered", "re-run/staggered", ".2f"),
                        ("rerun_over_carried", "re-run/carried", ".2f"),
                        ("macs_rerun_over_staggered", "MACs re-run/stag.", ".2f"),
                        ("macs_rerun_over_carried", "MACs re-run/carried", ".1f"),
                    ],
                )
            )
            dis = carried_disagreement(ds, groups, columns, recs, args.epochs)
            print(
                f"\n2b. Carried state vs the trained model (1S-LSTM, {args.epochs} epochs on simulated ECH, "
                "one simulated test recording)"
            )
            print(
                table(
                    dis,
                    [
                        ("window", "w", "d"),
                        ("frames", "frames", "d"),
                        ("max_abs_dp", "max |dp|", ".3f"),
                        ("argmax_agree", "argmax agree", ".3f"),
                        ("acc_exact", "acc exact", ".3f"),
                        ("acc_carried", "acc carried", ".3f"),
                    ],
                )
            )
        if 3 in sections:
            e2e = end_to_end(ds, groups, columns, recs, args.seconds)
            print("\n3. End to end: feature replay -> 3S-LSTM (w 3) -> JSON -> ZeroMQ PUB -> subscriber thread (ms)")
            print(
                table(
                    e2e,
                    [
                        ("run", "run", "s"),
                        ("frames", "frames", "d"),
                        ("fps", "fps", ",.0f"),
                        ("received", "received", "d"),
                        ("latency_p50", "latency p50", ".3f"),
                        ("latency_p99", "latency p99", ".3f"),
                        ("queue_p50", "queue p50", ".3f"),
                        ("features_p50", "features p50", ".4f"),
                        ("model_p50", "model p50", ".3f"),
                        ("model_p99", "model p99", ".3f"),
                        ("publish_p50", "publish p50", ".3f"),
                        ("publish_p99", "publish p99", ".3f"),
                        ("skipped", "skipped", "d"),
                    ],
                )
            )
    if 4 in sections:
        caps = (None, args.cpu_cap) if args.cpu_cap else (None,)
        modes = [m for m in args.modes.split(",") if m]
        if [m for m in modes if m not in MODES]:
            ap.error(f"--modes takes {list(MODES)}, got {args.modes!r}")
        cam, cam_stages, notes = camera_path(args.camera_seconds, args.fps, modes, caps, not args.no_truth, args.camera)
        handed = {"memory": "decoded before the run, as an SDK hands frames over", "files": "PNGs decoded as read"}
        print(
            f"\n4. Camera path, end to end: a recorded synthetic 640x480 RGB-D scene delivered at {args.fps:g} fps "
            f"({args.camera_seconds:g} s; camera {args.camera}: {handed[args.camera]}) -> pose -> operator -> "
            f"depth -> colour markers -> 3S-LSTM -> "
            f"JSON -> ZeroMQ -> subscriber process; sequential (one stage after the other) vs pipelined (pose in "
            f"its own thread, objects beside it), one after the other in this process. "
            f"Target: 0 frames skipped and camera-to-"
            f"message p99 <= {TARGET_CAMERA_P99_MS:g} ms (ms; CPU: the recogniser process's CPU time per predicted "
            f"frame, all threads, the subscriber's not counted; load = 1-min load average at the run's start)"
        )
        for note in notes:
            print(f"   {note}")
        print(
            table(
                cam,
                [
                    ("pose", "pose", "s"),
                    ("mode", "mode", "s"),
                    ("cap", "CPU cap", "s"),
                    ("msgs_per_s", "msgs/s", ".1f"),
                    ("without_message", "frames w/o msg", "d"),
                    ("pose_per_s", "poses/s", ".1f"),
                    ("age_p50", "pose age p50", ".1f"),
                    ("age_p99", "pose age p99", ".1f"),
                    ("frames", "frames", "d"),
                    ("of", "of", "d"),
                    ("fps", "fps", ".1f"),
                    ("skipped", "skipped", "d"),
                    ("where", "skipped where", "s"),
                    ("received", "received", "d"),
                    ("c2m_p50", "cam->msg p50", ".1f"),
                    ("c2m_p99", "cam->msg p99", ".1f"),
                    ("cpu_per_frame", "CPU ms/frame", ".1f"),
                    ("cores", "cores busy", ".2f"),
                    ("rss_start_mb", "RSS at start MB", ".0f"),
                    ("rss_mb", "peak RSS MB", ".0f"),
                    ("load", "load", ".1f"),
                    ("target", "target", "s"),
                ],
            )
        )
        runs = list(cam_stages)
        stage_rows = [
            {
                "stage": k,
                **{f"{r} {q}": cam_stages[r][k][q] for r in runs if cam_stages[r].get(k) for q in ("p50", "p99")},
            }
            for k in CAMERA_STAGES
        ]
        print(
            "\n4b. Per stage of the rows above (ms, p50 / p99; queue: waiting for the pose stage, handoff: pose "
            "done -> features; runner latency: source -> message built; camera to message: capture -> subscriber)"
        )
        print(
            table(
                stage_rows,
                [("stage", "stage", "s")] + [(f"{r} {q}", f"{r} {q}", ".2f") for r in runs for q in ("p50", "p99")],
            )
        )
    print(f"\nload average at the end: {load_average()}")
    if args.json:
        payload = {
            "latency": lat,
            "recurrent_cost": cost,
            "carried_disagreement": dis,
            "end_to_end": e2e,
            "camera": cam,
            "camera_stages": cam_stages,
            "camera_notes": notes,
            "load_average": load_average(),
        }
        tmp = args.json.with_name(f".{args.json.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(payload, indent=2, default=float))
        tmp.replace(args.json)
    # the target is the runner as `har live` runs it (pipelined, run_live's default buffer) with a real pose
    # estimator; the other rows are for comparison
    default = LiveOptions()
    missed = [r for r in lat if r["target"] != "ok"] + [
        r
        for r in cam
        if r["target"] == "MISSED"
        and r["pose"] == "mediapipe"
        and r["pipelined"]
        and r["buffer_frames"] == default.buffer_frames
        and r["budget_ms"] == default.budget_ms
    ]
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())

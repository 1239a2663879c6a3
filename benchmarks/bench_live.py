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
4. Camera path: a recorded 640x480 synthetic RGB-D scene played back in real time (13 fps) ->
   pose -> operator -> depth per joint -> colour-marker objects -> model -> message, fps and
   per-stage breakdown (target >= 13 fps) with MediaPipe when it is importable; always also with
   the scene's true joints in place of a pose estimator (labelled so), which measures every other
   stage of the camera path.

Wall-clock latency is what a robot sees; the thread's CPU time is what the model costs (on a virtual
machine it also counts time the hypervisor gave to other guests). On a shared machine p99 is set by
the other processes, not by the model: the load average is printed with the results.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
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
from har_utils.live.runner import FeatureReplaySource, run_live
from har_utils.models.nets import LSTM1S
from har_utils.live.publish import DEFAULT_TOPIC, PredictionPublisher
from har_utils.live.streaming import StreamingRecognizer, LSTMWindowState
from har_utils.sim.simulator import write_synthetic_dataset
from har_utils.models.train import build_classifier

# (model, hyper-parameters) with the thesis's windows: ECH (Tables 6.2-6.5) and CCD (Tables 6.7-6.10).
CONFIGS = [
    ("fnn", "-", {}),
    ("lstm1s", "ECH", {"window": 3}), ("lstm1s", "CCD", {"window": 12}),
    ("lstm3s", "ECH", {"window": 3}), ("lstm3s", "CCD", {"window": 12}),
    ("tslstm", "ECH", {"windows": [3, 7, 12, 15]}), ("tslstm", "CCD", {"windows": [7, 12, 20, 25]}),
    ("mstcn", "causal 4x10x64", {"causal": True}),
]
TARGET_P99_MS = 2.0
BLOCK = 100                # frames per model and turn in the latency measurement
TARGET_FPS = 13.0


def load_average() -> str:
    try:
        return " / ".join(f"{v:.1f}" for v in os.getloadavg()) + f" (1/5/15 min) on {os.cpu_count()} cores"
    except OSError:
        return "unknown"


def _percentiles(wall_ms: np.ndarray, cpu_ms: np.ndarray) -> dict:
    return {"p50_ms": float(np.percentile(wall_ms, 50)), "p99_ms": float(np.percentile(wall_ms, 99)),
            "cpu_p50_ms": float(np.percentile(cpu_ms, 50)), "cpu_p99_ms": float(np.percentile(cpu_ms, 99))}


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
        clf = build_classifier(name, len(ds.classes), group_slices(groups), {"epochs": 1, "threads": 1, **hp},
                               seed=0, class_names=ds.classes, feature_names=columns)
        predictor = _quick_fit(clf, recs)
        modes = ["staggered", "window", "carried"] if name in ("lstm1s", "lstm3s", "tslstm") else ["staggered"]
        for mode in modes:
            rec = StreamingRecognizer(predictor, lstm_mode=mode)
            label = mode if len(modes) > 1 else "(own)" if name == "mstcn" else "frame"
            rows.append({"model": name, "windows": task, "mode": label, "exact": "yes" if rec.exact else "NO"})
            recognizers.append(rec)
    wall = np.zeros((len(X), len(recognizers)))
    cpu = np.zeros_like(wall)
    for start in range(0, len(X), BLOCK):              # blocks: caches stay warm as with one live model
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
            _, rerun = per_frame(lambda z: net.lstm(buf.unsqueeze(0)), Z)     # CPU time: the cost itself
            staggered = LSTMWindowState(net.lstm, w, "staggered")
            staggered.start(Z[0])
            _, exact = per_frame(staggered.advance, Z)
            carried = LSTMWindowState(net.lstm, w, "carried")
            carried.start(Z[0])
            _, approx = per_frame(carried.advance, Z)
        H = F
        macs = {"rerun": w * (F * 4 * H + H * 4 * H), "staggered": F * 4 * H + w * H * 4 * H,
                "carried": F * 4 * H + H * 4 * H}
        rows.append({"window": w, "rerun_us": 1000 * np.median(rerun), "staggered_us": 1000 * np.median(exact),
                     "carried_us": 1000 * np.median(approx),
                     "rerun_over_staggered": np.median(rerun) / np.median(exact),
                     "rerun_over_carried": np.median(rerun) / np.median(approx),
                     "macs_rerun_over_carried": macs["rerun"] / macs["carried"],
                     "macs_rerun_over_staggered": macs["rerun"] / macs["staggered"]})
    return rows


def carried_disagreement(ds, groups, columns, recs, epochs: int) -> list[dict]:
    rows = []
    train, test = recs[1:], recs[0]
    for w in (3, 12):
        clf = build_classifier("lstm1s", len(ds.classes), group_slices(groups),
                               {"epochs": epochs, "window": w, "threads": 1}, seed=0,
                               class_names=ds.classes, feature_names=columns)
        clf.fit(train, [], progress=False)
        X, y = test
        exact = StreamingRecognizer(clf.predictor).predict_stream(X)
        carried = StreamingRecognizer(clf.predictor, lstm_mode="carried").predict_stream(X)
        rows.append({"window": w, "epochs": epochs, "frames": len(X),
                     "max_abs_dp": float(np.abs(exact - carried).max()),
                     "argmax_agree": float((exact.argmax(1) == carried.argmax(1)).mean()),
                     "acc_exact": float((exact.argmax(1) == y).mean()),
                     "acc_carried": float((carried.argmax(1) == y).mean())})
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
    clf = build_classifier("lstm3s", len(ds.classes), group_slices(groups),
                           {"epochs": 1, "window": 3, "threads": 1}, seed=0, class_names=ds.classes,
                           feature_names=columns)
    predictor = _quick_fit(clf, recs)
    rows = []
    rid = max(ds.recording_ids, key=lambda r: len(ds.recordings[r]))
    for label, realtime in (("as fast as possible", False), ("paced at 13 fps", True)):
        stop = None if not realtime else int(seconds * ds.manifest.fps)
        source = FeatureReplaySource(ds, rid, realtime=realtime, stop=stop)
        with PredictionPublisher("tcp://127.0.0.1:*", sndhwm=100000) as pub:
            drain = _Drain(pub.endpoint)
            drain.start()
            s = run_live(source, predictor, publish=pub, wait_for_subscribers=1, subscriber_timeout=10,
                         model_id="bench lstm3s")
            drain.stop.set()
            drain.join(10)
        st = s.stages_ms
        rows.append({"run": label, "frames": s.frames, "fps": s.fps, "received": drain.received,
                     "latency_p50": s.latency_ms["p50"], "latency_p99": s.latency_ms["p99"],
                     "queue_p50": st["queue"]["p50"], "features_p50": st["features"]["p50"],
                     "model_p50": st["model"]["p50"], "model_p99": st["model"]["p99"],
                     "publish_p50": s.publish_ms["p50"], "publish_p99": s.publish_ms["p99"],
                     "skipped": s.frames_skipped})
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


def camera_path(seconds: float) -> tuple[list[dict], list[str]]:
    """Recorded 640x480 playback (real time, 13 fps) -> pose -> operator -> depth -> markers -> 3S-LSTM -> message."""
    from har_utils.perception.extract import open_pose_backend
    from har_utils.live.runner import FrameFeaturizer
    from har_utils.perception.objects import ColourMarkerDetector
    from har_utils.capture.record import record
    from har_utils.capture.sources import PlaybackSource, SyntheticRGBDSource
    notes, poses = [], []
    scene = SyntheticRGBDSource("ech", seed=0, fps=13, size=(640, 480))
    if importlib.util.find_spec("mediapipe") is None:
        notes.append("MediaPipe: not importable (the optional extra is not installed here), so no pose estimator "
                     "was measured; the row below replaces ONLY the pose stage by the scene's true joints")
    else:
        poses.append(("mediapipe", open_pose_backend("mediapipe")))
    poses.append(("truth (no estimator)", _TruthPoses(scene)))
    ds = write_synthetic_dataset("ech", Path(tempfile.mkdtemp()) / "ds", seed=0, runs_per_operator=1, scale=0.3)
    groups = ds.feature_groups("all")
    columns = [c for cols in groups.values() for c in cols]
    pieces = [c.split(".", 1)[1] for c in groups["obj"]]
    clf = build_classifier("lstm3s", len(ds.classes), group_slices(groups),
                           {"epochs": 1, "window": 3, "threads": 1}, seed=0, class_names=ds.classes,
                           feature_names=columns)
    predictor = _quick_fit(clf, [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes))
                                 for r in ds.recording_ids])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        record(scene, Path(tmp) / "rec", frames=int(seconds * 13), progress=False)
        for label, pose in poses:
            featurizer = FrameFeaturizer(pose, ColourMarkerDetector("synthetic", pieces), pieces, threshold=0.85,
                                         image_size=(1920, 1080))
            s = run_live(PlaybackSource(Path(tmp) / "rec", realtime=True), predictor, features=featurizer,
                         publish=False, realtime=True, model_id="bench camera path")
            rows.append({"pose": label, "frames": s.frames, "fps": s.fps, "skipped": s.frames_skipped,
                         "latency_p50": s.latency_ms["p50"], "latency_p99": s.latency_ms["p99"],
                         **{f"{k}_p50": v["p50"] for k, v in s.stages_ms.items()},
                         "target": ("ok" if s.fps >= TARGET_FPS * 0.97 else "MISSED") if label == "mediapipe"
                         else "n/a"})
    return rows, notes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000, help="frames per latency measurement")
    ap.add_argument("--epochs", type=int, default=10, help="training epochs of the carried-state accuracy check")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the paced end-to-end runs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sections", default="1,2,3,4", help="which of the four parts to run, e.g. 1,2")
    ap.add_argument("--json", type=Path, help="also write the results as JSON (atomically) to this file")
    args = ap.parse_args(argv)
    sections = {int(v) for v in args.sections.split(",") if v.strip()}
    if not sections or not sections <= {1, 2, 3, 4}:
        ap.error(f"--sections takes numbers 1-4, got {args.sections!r}")
    torch.set_num_threads(1)
    lat, cost, dis, e2e, cam, notes = [], [], [], [], [], []

    with tempfile.TemporaryDirectory() as tmp:
        ds, groups, columns, recs = simulated(Path(tmp), args.seed)
        print(f"data: har_utils.sim.simulator ECH, {len(recs)} recordings, {sum(len(y) for _, y in recs)} frames, "
              f"{len(columns)} features; torch {torch.__version__}, {torch.get_num_threads()} thread; "
              f"load average {load_average()}\n")
        if 1 in sections:
            lat = classifier_latency(ds, groups, columns, recs, args.frames)
            print(f"1. Classifier latency per frame, StreamingRecognizer.step, 1 thread, models taking turns "
                  f"every {BLOCK} frames (target p99 <= {TARGET_P99_MS} ms)")
            print(table(lat, [("model", "model", "s"), ("windows", "windows", "s"), ("mode", "mode", "s"),
                              ("exact", "exact", "s"), ("p50_ms", "wall p50 ms", ".3f"),
                              ("p99_ms", "wall p99 ms", ".3f"), ("cpu_p50_ms", "CPU p50 ms", ".3f"),
                              ("cpu_p99_ms", "CPU p99 ms", ".3f"), ("target", "wall p99 target", "s")]))
        if 2 in sections:
            cost = recurrent_cost(args.frames)
            print("\n2a. LSTM per frame (F = H = 59): re-run the window vs exact staggered states vs carried state "
                  "(median CPU us; MACs = multiply-adds)")
            print(table(cost, [("window", "w", "d"), ("rerun_us", "re-run us", ".1f"),
                               ("staggered_us", "staggered us", ".1f"), ("carried_us", "carried us", ".1f"),
                               ("rerun_over_staggered", "re-run/staggered", ".2f"),
                               ("rerun_over_carried", "re-run/carried", ".2f"),
                               ("macs_rerun_over_staggered", "MACs re-run/stag.", ".2f"),
                               ("macs_rerun_over_carried", "MACs re-run/carried", ".1f")]))
            dis = carried_disagreement(ds, groups, columns, recs, args.epochs)
            print(f"\n2b. Carried state vs the trained model (1S-LSTM, {args.epochs} epochs on simulated ECH, "
                  "one simulated test recording)")
            print(table(dis, [("window", "w", "d"), ("frames", "frames", "d"), ("max_abs_dp", "max |dp|", ".3f"),
                              ("argmax_agree", "argmax agree", ".3f"), ("acc_exact", "acc exact", ".3f"),
                              ("acc_carried", "acc carried", ".3f")]))
        if 3 in sections:
            e2e = end_to_end(ds, groups, columns, recs, args.seconds)
            print("\n3. End to end: feature replay -> 3S-LSTM (w 3) -> JSON -> ZeroMQ PUB -> subscriber thread (ms)")
            print(table(e2e, [("run", "run", "s"), ("frames", "frames", "d"), ("fps", "fps", ",.0f"),
                              ("received", "received", "d"), ("latency_p50", "latency p50", ".3f"),
                              ("latency_p99", "latency p99", ".3f"), ("queue_p50", "queue p50", ".3f"),
                              ("features_p50", "features p50", ".4f"), ("model_p50", "model p50", ".3f"),
                              ("model_p99", "model p99", ".3f"), ("publish_p50", "publish p50", ".3f"),
                              ("publish_p99", "publish p99", ".3f"), ("skipped", "skipped", "d")]))
    if 4 in sections:
        cam, notes = camera_path(args.seconds)
        print("\n4. Camera path: recorded synthetic 640x480 RGB-D played back at 13 fps -> pose -> operator -> depth "
              "-> colour markers -> 3S-LSTM -> message (ms)")
        for note in notes:
            print(f"   {note}")
        keys = [k for k in cam[0] if k not in ("pose", "frames", "fps", "skipped", "target")]
        print(table(cam, [("pose", "pose", "s"), ("frames", "frames", "d"), ("fps", "fps", ".1f"),
                          ("skipped", "skipped", "d")] + [(k, k, ".3f") for k in keys]
                    + [("target", f">= {TARGET_FPS:g} fps", "s")]))
    print(f"\nload average at the end: {load_average()}")
    if args.json:
        payload = {"latency": lat, "recurrent_cost": cost, "carried_disagreement": dis, "end_to_end": e2e,
                   "camera": cam, "camera_notes": notes, "load_average": load_average()}
        tmp = args.json.with_name(f".{args.json.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(payload, indent=2, default=float))
        tmp.replace(args.json)
    missed = [r for r in lat if r["target"] != "ok"] + [r for r in cam if r["target"] == "MISSED"]
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())

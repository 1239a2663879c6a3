"""Frames per second of the extraction stages on 640x480 synthetic RGB-D frames.

Stages, each timed alone on the same pre-rendered frames (rendering is not timed):
- depth per joint (depth.depth_at_joints, 18 joints, the default patch: 7x7 at 640 and 512 wide), on the
  640x480 registered depth, on a Kinect-like 512x424 depth read by coordinate scaling, and on a
  1920x1080 registered depth (23x23 patches);
- colour markers (objects.ColourMarkerDetector, the ECH pieces);
- YOLO output decoding + class-wise NMS of a YOLOv8n-sized output (1, 4 + 5, 8400) (no network),
  with a few and with thousands of candidates above the confidence threshold;
- the pose backend when MediaPipe is importable (else reported as skipped);
- the whole extraction without a pose network (extract.extract_recording with the scene's true
  joints as the pose input and colour markers: per-frame work, chunk writes, assembly, QA strip).
The target is a live 30 fps camera: every stage but the pose network must be far faster than
30 frames/s. Best and median of `--repeat` runs. Usage:

    .venv/bin/python benchmarks/bench_extract.py [--frames 120] [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from har_utils.capture.sources import SyntheticRGBDSource
from har_utils.core.tasks import load_task
from har_utils.perception.depth import depth_at_joints
from har_utils.perception.extract import extract_recording, open_pose_backend
from har_utils.perception.objects import ColourMarkerDetector, decode_yolov8, input_transform, select_detections

TARGET_FPS = 30.0


def _rate(fn, items, repeat: int) -> tuple[float, float]:
    """(best, median) items per second of fn over all items, `repeat` times."""
    rates = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for it in items:
            fn(it)
        rates.append(len(items) / (time.perf_counter() - t0))
    return max(rates), statistics.median(rates)


class _TruePoses:
    """The synthetic scene's true joints as a FramePoses input (no pose network)."""

    name = "synthetic-truth"

    def __init__(self, joints):
        self.joints = joints

    def poses_at(self, frame: int) -> np.ndarray:
        return np.c_[self.joints[frame], np.ones(18)][None]


def run(n_frames: int = 120, repeat: int = 5) -> list[tuple[str, float, float]]:
    src = SyntheticRGBDSource("ech", seed=0, fps=30, size=(640, 480), scale=0.1)
    n = min(n_frames, len(src))
    frames = [src.frame(k) for k in range(n)]
    joints = [src.truth(k)["joints_px"] for k in range(n)]
    rows = []
    pairs = [(f.depth, j) for f, j in zip(frames, joints)]
    rows.append(
        (
            "depth per joint, 640x480 registered",
            *_rate(lambda p: depth_at_joints(p[0], p[1], (640, 480)), pairs, repeat),
        )
    )
    kinect = [(cv2.resize(f.depth, (512, 424), interpolation=cv2.INTER_NEAREST), j) for f, j in zip(frames, joints)]
    rows.append(
        ("depth per joint, 512x424 scaled", *_rate(lambda p: depth_at_joints(p[0], p[1], (640, 480)), kinect, repeat))
    )
    big = cv2.resize(frames[0].depth, (1920, 1080), interpolation=cv2.INTER_NEAREST)
    big_pairs = [(big, j * 3) for j in joints]
    rows.append(
        (
            "depth per joint, 1920x1080 registered",
            *_rate(lambda p: depth_at_joints(p[0], p[1], (1920, 1080)), big_pairs, repeat),
        )
    )
    markers = ColourMarkerDetector(pieces=load_task("ech")["work_pieces"])
    rows.append(("colour markers (5 pieces)", *_rate(lambda f: markers.detect(f.color), frames, repeat)))

    rng = np.random.default_rng(0)
    t = input_transform((640, 480), (640, 640), letterbox=True)
    names = load_task("ech")["work_pieces"]
    for label, noise in (("20 boxes above 0.25", 0.1), ("~5000 above 0.25, capped", 0.3)):
        out = np.concatenate([rng.uniform(0, 640, (1, 4, 8400)), rng.uniform(0, noise, (1, 5, 8400))], axis=1)
        out[0, 4:, :20] = 0.9
        rows.append(
            (
                f"YOLOv8 decode + NMS (1, 9, 8400), {label}",
                *_rate(lambda o: select_detections(decode_yolov8(o), t, (640, 480), names, 0.25), [out] * 50, repeat),
            )
        )

    try:
        pose = open_pose_backend("mediapipe")
    except Exception as e:  # mediapipe is an optional extra
        rows.append((f"pose backend mediapipe: skipped ({type(e).__name__}: {str(e).splitlines()[0][:60]})", 0, 0))
    else:
        rows.append(("pose backend mediapipe", *_rate(lambda f: pose.estimate(f.color), frames[:30], 1)))

    rates = []
    with tempfile.TemporaryDirectory(prefix="bench_extract-") as tmp:
        for i in range(repeat):
            t0 = time.perf_counter()
            extract_recording(
                frames,
                {"id": "bench", "fps": 30},
                Path(tmp) / f"ds{i}",
                _TruePoses(joints),
                markers,
                task="ech",
                chunk_frames=64,
                progress=False,
            )
            rates.append(n / (time.perf_counter() - t0))
    rows.append(("whole extraction without a pose network", max(rates), statistics.median(rates)))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    rows = run(args.frames, args.repeat)
    print(f"extraction stages on 640x480 synthetic RGB-D frames ({args.frames} frames, {args.repeat} runs)")
    print(f"{'stage':<58} {'best fps':>10} {'median fps':>11}")
    missed = []
    for name, best, median in rows:
        if best == 0:
            print(name)
            continue
        print(f"{name:<58} {best:>10.1f} {median:>11.1f}")
        if best < TARGET_FPS and not name.startswith("pose backend"):
            missed.append(name)
    print(
        f"target: every stage but the pose network >= {TARGET_FPS:.0f} frames/s: "
        + ("met" if not missed else f"MISSED by {missed}")
    )
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())

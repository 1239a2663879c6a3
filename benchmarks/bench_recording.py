"""Recording throughput: the synthetic RGB-D source recorded in real time into a recording folder.

Records `SyntheticRGBDSource(realtime=True)` (colour + depth, default 640x480 at 30 fps) for
`--seconds` of wall-clock time through `record()` and prints the achieved frame rate, the dropped
frames (frames whose capture deadline passed while the recorder was behind: gaps in the frame
numbers), the write throughput in MB/s and the per-stage cost (render, JPEG, PNG-16, whole
`store` per frame in the writer threads) and how many depth frames the writer stored uncompressed
because it was behind. Then the same recording as fast as possible (`realtime=False`) for the
headroom (there the writer is always behind, so most depth frames are stored uncompressed). Target: the real-time run keeps 30 fps without a dropped
frame. The machine's load average is printed, since other processes share the two cores, and a
control run consumes the real-time source without writing: its drops are the machine's. Usage:

    .venv/bin/python benchmarks/bench_recording.py [--seconds 10] [--fps 30] [--size 640x480]
        [--workers 2] [--color-format jpg] [--png-compression 1] [--no-adaptive] [--task ech]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2

from har_utils.capture.record import record
from har_utils.capture.sources import SyntheticRGBDSource


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def stage_costs(source: SyntheticRGBDSource, png_compression: int, n: int = 30) -> dict[str, float]:
    """Median milliseconds of rendering and of each encoder over ``n`` frames (single thread)."""
    render, jpeg, png = [], [], []
    params = [cv2.IMWRITE_PNG_COMPRESSION, png_compression, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP,
              cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    for k in range(0, 10 * n, 10):
        t0 = time.perf_counter()
        f = source.frame(k)
        t1 = time.perf_counter()
        cv2.imencode(".jpg", f.color, [cv2.IMWRITE_JPEG_QUALITY, 95])
        t2 = time.perf_counter()
        cv2.imencode(".png", f.depth, params)
        t3 = time.perf_counter()
        render.append(t1 - t0)
        jpeg.append(t2 - t1)
        png.append(t3 - t2)
    return {name: 1000 * statistics.median(v) for name, v in (("render", render), ("jpeg", jpeg), ("png16", png))}


def source_only(seconds: float, fps: float, size: tuple[int, int], task: str) -> dict:
    """The control: the real-time source rendered and consumed without writing anything. Frames it
    drops are the machine's (other processes taking the cores), not the recorder's."""
    source = SyntheticRGBDSource(task, seed=0, fps=fps, size=size, realtime=True)
    n, worst, last = 0, 0.0, None
    for f in source:
        now = time.perf_counter()
        worst = max(worst, now - last) if last is not None else 0.0
        last, n = now, n + 1
        if f.time >= seconds:
            break
    return {"frames": n, "dropped": source.dropped, "max_gap_ms": 1000 * worst}


def run(seconds: float, fps: float, size: tuple[int, int], workers: int, color_format: str, png_compression: int,
        task: str, realtime: bool, out: Path, adaptive: bool = True) -> dict:
    source = SyntheticRGBDSource(task, seed=0, fps=fps, size=size, realtime=realtime)
    t0 = time.perf_counter()
    rec = record(source, out, duration_s=seconds, progress=False, workers=workers, color_format=color_format,
                 png_compression=png_compression, adaptive_compression=adaptive)
    wall = time.perf_counter() - t0
    summary = rec.summary()
    return {"wall_s": wall, "frames": summary["frames"], "fps": summary["fps_achieved"] or 0.0,
            "dropped": summary["dropped_frames"], "mb": summary["megabytes"], "mb_s": summary["megabytes"] / wall,
            "store_ms": rec.completion.get("mean_store_ms"), "max_gap_ms": 1000 * (summary["max_gap_s"] or 0.0),
            "stored": rec.completion.get("depth_stored_uncompressed", 0)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--size", type=_size, default=(640, 480))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--color-format", default="jpg", choices=["jpg", "png"])
    parser.add_argument("--png-compression", type=int, default=1)
    parser.add_argument("--no-adaptive", action="store_true", help="never store depth uncompressed when behind")
    parser.add_argument("--task", default="ech")
    args = parser.parse_args(argv)
    w, h = args.size
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"recording the synthetic {args.task} source, colour + depth {w}x{h} at {args.fps:g} fps, "
          f"{args.workers} writer threads, colour {args.color_format}, PNG-16 level {args.png_compression}"
          f"{'' if args.no_adaptive else ' (adaptive)'}; "
          f"{os.cpu_count()} cores, load average {load:.2f} at start")
    costs = stage_costs(SyntheticRGBDSource(args.task, seed=0, fps=args.fps, size=args.size), args.png_compression)
    print(f"  per frame (median, one thread): render {costs['render']:.1f} ms, JPEG q95 {costs['jpeg']:.1f} ms, "
          f"PNG-16 {costs['png16']:.1f} ms")
    control = source_only(args.seconds, args.fps, args.size, args.task)
    print(f"  control: source only  {control['frames']:5d} frames, {control['dropped']:3d} dropped without any writing, "
          f"largest gap {control['max_gap_ms']:.0f} ms")
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_recording-") as tmp:
        for realtime in (True, False):
            name = "real time" if realtime else "as fast as possible"
            r = run(args.seconds, args.fps, args.size, args.workers, args.color_format, args.png_compression,
                    args.task, realtime, Path(tmp) / ("realtime" if realtime else "fast"), not args.no_adaptive)
            results[name] = r
            print(f"  {name:<20} {r['frames']:5d} frames in {r['wall_s']:5.2f} s wall: {r['fps']:6.2f} fps "
                  f"(source time), {r['dropped']:3d} dropped, largest gap {r['max_gap_ms']:.0f} ms, "
                  f"{r['mb']:.1f} MB = {r['mb_s']:.1f} MB/s, store {r['store_ms']:.1f} ms/frame in the writer, "
                  f"{r['stored']} depth frames stored uncompressed while behind")
    rt = results["real time"]
    fast = results["as fast as possible"]
    print(f"  headroom: {fast['frames'] / fast['wall_s']:.1f} frames/s when not paced")
    ok = rt["dropped"] == 0 and rt["fps"] >= 0.99 * args.fps
    load_end = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"  target {args.fps:g} fps without dropped frames in real time: {'met' if ok else 'NOT met'} "
          f"(load average {load_end:.2f} at the end; the source alone dropped {control['dropped']})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Recording throughput at the cameras' native geometries: the synthetic RGB-D source recorded in real time.

Three parts, every figure beside the machine's load average (other processes share the cores):

1. Per-frame cost of each stage in one thread, per geometry: rendering (with and without the colour
   sensor noise that makes JPEG cost and size camera-like), JPEG (q95, q90) and PNG-16 (level 1,
   level 0 = stored) of the colour and depth sizes, median and p99 milliseconds and kB per frame.
2. Writer designs on the heaviest geometry the targets name (1920x1080 colour + 512x424 depth):
   frames encoded per second by 1, 2 or 3 writer threads and by 2 writer processes (frames
   pickled across, as a process pool must), while the main thread renders as the recorder's does.
3. Per geometry, each in a child process of its own (so that its peak RSS and CPU are its own):
   a control run (the real-time source alone, no writing: its drops are the machine's), then
   `record()` of `SyntheticRGBDSource(realtime=True)` for `--seconds`. Geometries: 640x480, the
   same while a busy-loop process takes one core ("vga+busy"), RealSense 1280x720 and Kinect v2
   1920x1080 + 512x424 ("kinect-raw"); `--geometries` may add "kinect" (registered 1920x1080
   depth). Printed: frames, dropped, fps, MB/s, CPU (process, main thread = render + queueing,
   writer threads per stream, in cores; "needs" = CPU seconds per recorded frame x fps, what keeping
   up takes whatever the machine gave), store ms p50/p99 per stream, largest gap, depth frames
   stored uncompressed while behind, peak RSS, and the target (0 dropped at 30 fps, peak RSS
   < 1 GB): met or missed. Exits non-zero if a target is missed.

`make bench` runs it with the default 20 s per run (~4 min; with 60 s ~10 min, the issue's figures):

    .venv/bin/python benchmarks/bench_recording.py --seconds 60

Other options: [--fps 30] [--geometries vga,vga+busy,realsense,kinect-raw] [--workers 2]
[--jpeg-quality 95] [--png-compression 1] [--no-adaptive] [--max-pending N] [--color-noise 2]
[--skip-stages] [--skip-designs] [--task ech]. Recordings go to a temporary folder, deleted
after each run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from har_utils.capture.record import record
from har_utils.capture.sources import GEOMETRIES, SyntheticRGBDSource

RUNS = {  # name -> (geometry, busy core)
    "vga": ("vga", False),
    "vga+busy": ("vga", True),
    "realsense": ("realsense", False),
    "kinect-raw": ("kinect-raw", False),
    "kinect": ("kinect", False),
}
DEFAULT_RUNS = "vga,vga+busy,realsense,kinect-raw"
RSS_LIMIT_MB = 1024


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"


def _png_params(level: int) -> list[int]:
    """The writer's depth settings (RecordingWriter: the "up" filter and RLE; none when stored)."""
    return [
        cv2.IMWRITE_PNG_COMPRESSION,
        level,
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_UP if level else cv2.IMWRITE_PNG_FILTER_NONE,
        cv2.IMWRITE_PNG_STRATEGY,
        cv2.IMWRITE_PNG_STRATEGY_RLE,
    ]


def _timed(fn, reps: int) -> tuple[list[float], object]:
    ms, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        ms.append(1000 * (time.perf_counter() - t0))
    return ms, out


def _p(ms: list[float], q: float) -> float:
    return float(np.percentile(ms, q))


# ----------------------------------------------------------------------------- 1. stage costs


def stage_costs(geometries: list[str], task: str, color_noise: float, n: int = 20) -> None:
    print(f"1. per-frame cost, one thread (ms p50 / p99, kB per frame); load {_load()}")
    for g in geometries:
        (cw, ch), dsize, _ = GEOMETRIES[g]
        dw, dh = dsize or (cw, ch)
        clean = SyntheticRGBDSource(task, seed=0, geometry=g)
        noisy = SyntheticRGBDSource(task, seed=0, geometry=g, color_noise=color_noise)
        ks = range(0, 15 * n, 15)
        render = [_timed(lambda k=k, src=clean: src.frame(k), 1)[0][0] for k in ks]
        frames = []
        render_noisy = []
        for k in ks:
            ms, f = _timed(lambda k=k, src=noisy: src.frame(k), 1)
            render_noisy.append(ms[0])
            frames.append(f)
        cells = [
            f"render {statistics.median(render):.1f}/{_p(render, 99):.1f}",
            f"+noise {statistics.median(render_noisy):.1f}/{_p(render_noisy, 99):.1f}",
        ]
        for label, ext, key, params in (
            ("JPEG q95", ".jpg", "color", [cv2.IMWRITE_JPEG_QUALITY, 95]),
            ("JPEG q90", ".jpg", "color", [cv2.IMWRITE_JPEG_QUALITY, 90]),
            ("PNG-16 l1", ".png", "depth", _png_params(1)),
            ("PNG-16 l0", ".png", "depth", _png_params(0)),
        ):
            ms, sizes = [], []
            for f in frames:
                t, (ok, buf) = _timed(lambda f=f: cv2.imencode(ext, getattr(f, key), params), 1)
                ms.append(t[0])
                sizes.append(buf.size)
            cells.append(
                f"{label} {statistics.median(ms):.1f}/{_p(ms, 99):.1f} ({statistics.mean(sizes) / 1e3:.0f} kB)"
            )
        print(f"  {g:<10} {cw}x{ch} + {dw}x{dh} depth: " + ", ".join(cells))
        del clean, noisy, frames


# ----------------------------------------------------------------------------- 2. writer designs

_JPEG = [cv2.IMWRITE_JPEG_QUALITY, 95]


def _encode(color: np.ndarray, depth: np.ndarray) -> int:
    """One frame's work in a writer (module level: a process pool pickles it)."""
    return int(cv2.imencode(".jpg", color, _JPEG)[1].size + cv2.imencode(".png", depth, _png_params(1))[1].size)


def writer_designs(task: str, color_noise: float, seconds: float = 4.0) -> None:
    geometry = "kinect-raw"
    source = SyntheticRGBDSource(task, seed=0, geometry=geometry, color_noise=color_noise)
    frames = [source.frame(k) for k in range(0, 240, 10)]
    print(
        f"2. writer designs, {geometry} (JPEG q95 + PNG-16 l1), the main thread rendering meanwhile as the "
        f"recorder's does; load {_load()}"
    )
    designs = [
        ("1 thread", lambda: ThreadPoolExecutor(1)),
        ("2 threads", lambda: ThreadPoolExecutor(2)),
        ("3 threads", lambda: ThreadPoolExecutor(3)),
        ("2 processes", lambda: ProcessPoolExecutor(2)),
    ]
    for name, make in designs:
        with make() as pool:
            pool.submit(_encode, frames[0].color, frames[0].depth).result()  # start the workers
            t0, c0 = time.perf_counter(), time.process_time()
            pending, done, rendered, k = [], 0, 0, 0
            while time.perf_counter() - t0 < seconds:
                while len(pending) < 8:  # a bounded queue, as the writer's
                    f = frames[k % len(frames)]
                    pending.append(pool.submit(_encode, f.color, f.depth))
                    k += 1
                source.frame(rendered)
                rendered += 1
                still = [p for p in pending if not p.done()]
                done += len(pending) - len(still)
                pending = still
            for p in pending:
                p.result()
            wall = time.perf_counter() - t0
            cpu = (time.process_time() - c0) / wall
        print(
            f"  {name:<11} {done / wall:5.1f} frames/s encoded while rendering {rendered / wall:5.1f} frames/s "
            f"(this process {cpu:.2f} cores{'' if 'thread' in name else ', workers not counted'})"
        )
    print(f"  load {_load()}")


# ----------------------------------------------------------------------------- 3. real-time runs (child)


def _child(args) -> dict:
    """One control or recording run in this (child) process; returns its figures."""
    source = SyntheticRGBDSource(
        args.task, seed=0, fps=args.fps, geometry=args.geometry, realtime=True, color_noise=args.color_noise, runs=None
    )
    t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
    if args.child == "control":
        n, worst, last = 0, 0.0, None
        for f in source:
            now = time.perf_counter()
            worst = max(worst, now - last) if last is not None else 0.0
            last, n = now, n + 1
            if f.time >= args.seconds:
                break
        wall = time.perf_counter() - t0
        out = {"frames": n, "dropped": source.dropped, "max_gap_ms": 1000 * worst, "wall_s": wall}
    else:
        options = dict(
            workers=args.workers,
            jpeg_quality=args.jpeg_quality,
            png_compression=args.png_compression,
            adaptive_compression=not args.no_adaptive,
        )
        if args.max_pending:
            options["max_pending"] = args.max_pending
        rec = record(source, args.out, duration_s=args.seconds, progress=False, **options)
        wall = time.perf_counter() - t0
        s, c = rec.summary(), rec.completion
        out = {
            "frames": s["frames"],
            "dropped": s["dropped_frames"],
            "fps": s["fps_achieved"] or 0.0,
            "max_gap_ms": 1000 * (s["max_gap_s"] or 0.0),
            "mb": s["megabytes"],
            "mb_s": s["megabytes"] / wall,
            "stored": c.get("depth_stored_uncompressed", 0),
            "max_pending": c.get("max_pending"),
            "streams": c.get("streams", {}),
            "wall_s": wall,
        }
    out["cpu_process"] = (time.process_time() - c0) / wall
    out["cpu_main"] = (time.thread_time() - m0) / wall
    out["rss_mb"] = _peak_rss_mb()
    out["load"] = _load()
    return out


def _peak_rss_mb() -> float:
    """This process's peak resident memory. VmHWM, not ru_maxrss: Linux carries ru_maxrss over an exec, so a
    child would report its parent's peak."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1 << 20 if sys.platform == "darwin" else 1024)


_BUSY = (
    "import os, time\nparent, end = os.getppid(), time.monotonic() + {limit}\n"
    "while time.monotonic() < end and os.getppid() == parent:\n    sum(range(10000))\n"
)


def _spawn(args, run: str, mode: str, out: Path) -> dict:
    geometry, _ = RUNS[run]
    cmd = [
        sys.executable,
        __file__,
        "--child",
        mode,
        "--geometry",
        geometry,
        "--out",
        str(out),
        "--seconds",
        str(args.seconds),
        "--fps",
        str(args.fps),
        "--workers",
        str(args.workers),
        "--jpeg-quality",
        str(args.jpeg_quality),
        "--png-compression",
        str(args.png_compression),
        "--color-noise",
        str(args.color_noise),
        "--task",
        args.task,
        "--max-pending",
        str(args.max_pending or 0),
    ]
    if args.no_adaptive:
        cmd.append("--no-adaptive")
    # A child that outlives its budget is killed; it stops by itself after --seconds anyway.
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=3 * args.seconds + 120)
    if res.returncode:
        raise RuntimeError(f"{run} {mode} run failed ({res.returncode}):\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def realtime_runs(args, runs: list[str]) -> bool:
    print(
        f"3. real time at {args.fps:g} fps for {args.seconds:g} s per run, {args.workers} writer threads, JPEG "
        f"q{args.jpeg_quality}, PNG-16 level {args.png_compression}{'' if args.no_adaptive else ' (adaptive)'}, "
        f"colour noise sd {args.color_noise:g}; CPU in cores (1.0 = one core busy); {os.cpu_count()} cores"
    )
    all_ok = True
    with tempfile.TemporaryDirectory(prefix="bench_recording-") as tmp:
        for run in runs:
            geometry, busy = RUNS[run]
            (cw, ch), dsize, _ = GEOMETRIES[geometry]
            dw, dh = dsize or (cw, ch)
            burner = None
            if busy:
                burner = subprocess.Popen([sys.executable, "-c", _BUSY.format(limit=3 * args.seconds + 300)])
            try:
                control = _spawn(args, run, "control", Path(tmp) / "none")
                out = Path(tmp) / run
                r = _spawn(args, run, "record", out)
            finally:
                if burner is not None:
                    burner.terminate()
                    burner.wait(timeout=30)
                shutil.rmtree(Path(tmp) / run, ignore_errors=True)
            ok = r["dropped"] == 0 and r["fps"] >= 0.99 * args.fps and r["rss_mb"] < RSS_LIMIT_MB
            all_ok &= ok
            streams = r["streams"]
            per = ", ".join(
                f"{name} {st['cpu_s'] / r['wall_s']:.2f} cores, {st['bytes'] / 1e6 / r['wall_s']:.1f} MB/s, "
                f"store {st['ms_p50']:.1f}/{st['ms_p99']:.1f} ms p50/p99"
                for name, st in streams.items()
            )
            print(
                f"  {run:<10} {cw}x{ch} + {dw}x{dh}{' (+ a busy core)' if busy else ''}: {r['frames']} frames, "
                f"{r['dropped']} dropped, {r['fps']:.2f} fps, {r['mb_s']:.1f} MB/s, largest gap "
                f"{r['max_gap_ms']:.0f} ms, {r['stored']} depth frames stored uncompressed, queue "
                f"{r['max_pending']} frames, peak RSS {r['rss_mb']:.0f} MB, target {'met' if ok else 'MISSED'}"
            )
            # What keeping up takes, whatever the machine gave: CPU seconds per recorded frame x fps.
            need = r["cpu_process"] * r["wall_s"] / max(1, r["frames"]) * args.fps
            print(
                f"  {'':<10} CPU: process {r['cpu_process']:.2f} (needs {need:.2f} at {args.fps:g} fps), main thread "
                f"(render + queue) {r['cpu_main']:.2f}, {per}"
            )
            print(
                f"  {'':<10} control (source alone, no writing): {control['frames']} frames, {control['dropped']} "
                f"dropped, largest gap {control['max_gap_ms']:.0f} ms, CPU {control['cpu_process']:.2f}, peak RSS "
                f"{control['rss_mb']:.0f} MB; load {r['load']} at the end"
            )
    return all_ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--geometries", default=DEFAULT_RUNS, help=f"comma-separated, of {', '.join(RUNS)}")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--jpeg-quality", type=int, default=95)
    parser.add_argument("--png-compression", type=int, default=1)
    parser.add_argument("--no-adaptive", action="store_true", help="never store depth uncompressed when behind")
    parser.add_argument("--max-pending", type=int, default=0, help="frames in flight (0: the writer's default)")
    parser.add_argument("--color-noise", type=float, default=2.0)
    parser.add_argument("--skip-stages", action="store_true")
    parser.add_argument("--skip-designs", action="store_true")
    parser.add_argument("--task", default="ech")
    parser.add_argument("--child", choices=["control", "record"], help=argparse.SUPPRESS)
    parser.add_argument("--geometry", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args)))
        return 0
    runs = [r.strip() for r in args.geometries.split(",") if r.strip()]
    unknown = [r for r in runs if r not in RUNS]
    if unknown:
        parser.error(f"--geometries: unknown {unknown}; choose from {', '.join(RUNS)}")
    print(f"recording benchmark, synthetic {args.task} scene; {os.cpu_count()} cores, load average {_load()} at start")
    if not args.skip_stages:
        stage_costs(["vga", "realsense", "kinect-raw", "kinect"], args.task, args.color_noise)
    if not args.skip_designs:
        writer_designs(args.task, args.color_noise)
    ok = realtime_runs(args, runs)
    print(
        f"targets (0 dropped at {args.fps:g} fps, peak RSS < {RSS_LIMIT_MB} MB): {'all met' if ok else 'NOT all met'}; "
        f"load average {_load()} at the end"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

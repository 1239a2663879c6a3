"""Throughput of the OpenPose JSON import on real output (assembly_lab_testo1, 2,280 frames).

Prints frames/s for each stage and for the whole import (read + operator choice +
writing the dataset), best and median of `--repeat` runs; the best run is compared
with the target of 2,000 frames/s (the best is the least disturbed by other load on
the machine). Stdlib `json` only. Usage:

    .venv/bin/python benchmarks/bench_openpose.py [--folder DIR] [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from har_utils.importers.openpose import import_openpose
from har_utils.perception.openpose_json import read_openpose_folder
from har_utils.perception.operator import choose_operator

# The real data folder beside the checkout; HAR_SHARED_DATA moves it (as for the tests).
SHARED_DATA = Path(os.environ.get("HAR_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
DEFAULT_FOLDER = SHARED_DATA / "openpose_json" / "assembly_lab_testo1"
TARGET_FPS = 2000.0


def run(folder: Path = DEFAULT_FOLDER, repeat: int = 5, image_size: tuple[int, int] = (1920, 1080)) -> dict:
    """Seconds per stage for each repeat: {'read': [...], 'choose': [...], 'import': [...]}, plus 'frames'."""
    times: dict[str, list[float]] = {"read": [], "choose": [], "import": []}
    frames = 0
    with tempfile.TemporaryDirectory(prefix="bench_openpose-") as tmp:
        for i in range(repeat):
            t0 = time.perf_counter()
            seq = read_openpose_folder(folder, image_size=image_size)
            t1 = time.perf_counter()
            choose_operator(seq.coco18(), seq.offsets)
            t2 = time.perf_counter()
            import_openpose(folder, Path(tmp) / f"run{i}", task="bench", image_size=image_size)
            t3 = time.perf_counter()
            times["read"].append(t1 - t0)
            times["choose"].append(t2 - t1)
            times["import"].append(t3 - t2)
            frames = len(seq)
    return {"frames": frames, **times}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=DEFAULT_FOLDER)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        print(f"skipped: {args.folder} not found")
        return 0
    result = run(args.folder, args.repeat)
    n = result["frames"]
    print(f"OpenPose import of {args.folder.name}: {n} frames, {args.repeat} runs")
    for stage, label in (
        ("read", "read JSON"),
        ("choose", "choose operator"),
        ("import", "read + choose + write dataset"),
    ):
        secs = result[stage]
        print(
            f"  {label:<30} best {n / min(secs):9.0f} frames/s   median {n / statistics.median(secs):9.0f} "
            f"frames/s   ({min(secs) * 1e3:.0f} ms best)"
        )
    best = n / min(result["import"])
    ok = best >= TARGET_FPS
    print(f"  target >= {TARGET_FPS:.0f} frames/s for the whole import: {'met' if ok else 'NOT met'} ({best:.0f})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""Run every benchmark and print its figures (`make bench`). Each benchmark is also a script of its own."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = ["bench_models.py", "bench_openpose.py", "bench_mediapipe.py", "bench_recording.py", "bench_tcn.py", "bench_extract.py", "bench_live.py", "bench_cell.py"]


def main() -> int:
    failed = []
    for name in BENCHMARKS:
        print(f"\n=== {name} ===", flush=True)
        rc = subprocess.call([sys.executable, str(HERE / name)])
        if rc:
            failed.append(name)
    if failed:
        print(f"\nbenchmarks with a non-zero exit (target missed or error): {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

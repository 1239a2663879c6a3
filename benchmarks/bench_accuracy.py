"""Accuracy after a fixed number of epochs, over seeds: did a training change move it beyond noise?

    python benchmarks/bench_accuracy.py [--epochs 10] [--seeds 0,1,2] [--models fnn,lstm1s,...] [--threads N]
                                        [--json out.json]

Same data and split as bench_models.py (the ECH-sized simulated set: 1 test, 2 val, 17 train
recordings), the thesis ECH hyper-parameters with `epochs` fixed and no early stopping. Printed per
model: mean ± std over the seeds of the val accuracy with the kept weights (best epoch on
val_loss, what a run logs) and of the last epoch's val_acc. To compare two versions of the
trainer, run it once with each on PYTHONPATH; the run is deterministic per seed and thread count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench_models import generated_ech, simulated_ech, table
from har_utils.core.atomic import write_text_atomic
from har_utils.core.features import group_slices
from har_utils.models.hparams import training_defaults
from har_utils.models.registry import THESIS_MODELS
from har_utils.models.train import build_classifier


def accuracy(
    name: str, train, val, groups, n_classes: int, epochs: int, seed: int, threads: int | None = None
) -> tuple[float, float]:
    """(val acc with the kept weights, last epoch's val_acc) of one fit."""
    hp = {**training_defaults(name), "epochs": epochs, "patience": None, "threads": threads}
    clf = build_classifier(name, n_classes, group_slices(groups), hp, seed=seed)
    clf.fit(train, val, progress=False)
    kept = float(np.mean(np.concatenate([clf.predict_proba(X).argmax(1) == y for X, y in val])))
    last = np.mean([h[-1]["val_acc"] for h in clf.member_histories.values()])  # TS-LSTM: members' mean
    return kept, float(last)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=19900)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--models", default=",".join(THESIS_MODELS))
    ap.add_argument("--threads", type=int, help="torch threads (default: the trainer's, min(2, cores))")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if [m for m in models if m not in THESIS_MODELS] or not seeds or args.epochs < 1:
        ap.error(f"models must be among {THESIS_MODELS}, at least one seed and one epoch")
    recs, groups, n_classes, source = simulated_ech(args.frames, 0) or generated_ech(args.frames, 20, 0)
    val, train = recs[1:3], recs[3:]
    import har_utils

    print(f"data: {source}; har_utils from {Path(har_utils.__file__).parent}; {args.epochs} epochs, seeds {seeds}")
    rows = []
    for name in models:
        t0 = time.perf_counter()
        runs = np.array([accuracy(name, train, val, groups, n_classes, args.epochs, s, args.threads) for s in seeds])
        rows.append(
            {
                "model": name,
                "kept_mean": runs[:, 0].mean(),
                "kept_std": runs[:, 0].std(ddof=1) if len(seeds) > 1 else 0.0,
                "last_mean": runs[:, 1].mean(),
                "last_std": runs[:, 1].std(ddof=1) if len(seeds) > 1 else 0.0,
                "per_seed": " ".join(f"{a:.4f}" for a in runs[:, 0]),
            }
        )
        print(f"  {name}: {time.perf_counter() - t0:.0f} s, load average {os.getloadavg()[0]:.2f}", file=sys.stderr)
    print(
        table(
            rows,
            [
                ("model", "model", "s"),
                ("kept_mean", "val acc (kept)", ".4f"),
                ("kept_std", "± std", ".4f"),
                ("last_mean", "val_acc (last epoch)", ".4f"),
                ("last_std", "± std", ".4f"),
                ("per_seed", "kept, per seed", "s"),
            ],
        )
    )
    if args.json:
        write_text_atomic(
            args.json, json.dumps({"source": source, "epochs": args.epochs, "seeds": seeds, "models": rows}, indent=2)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

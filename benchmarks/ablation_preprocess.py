"""The skeleton-preprocessing ablation of issue 21 on the Reach-to-Grasp data: MS-TCN on the raw pixel
coordinates against each preprocessing lever alone and all together, participants left out.

Not part of `make bench` (hours on the full protocol). Each run appends one JSON line to --out:

    PYTHONPATH=src .venv/bin/python benchmarks/ablation_preprocess.py /work/rtgdata/data/rtg_sized \\
        --configs raw,center_scale,all --folds P1 --seeds 0 --causal 1 --set epochs=10 --out ablation.jsonl

Folds are `--split operator` (leave one participant out); validation recordings (`n_val`) come from
the training participants only, and the kept weights are the best epoch on their loss; `val_acc` is
the figure to choose a configuration by, the test metrics are only reported. `reach_acc` is the frame
accuracy on the frames whose true label is a reach (reach, reach_S/M/L). `har grid
params/grids/preprocess_rtg.yaml` runs the same cells through MLflow (all folds).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import pandas as pd

from har_utils.core.dataset import read_dataset
from har_utils.core.features import group_slices
from har_utils.core.splits import make_folds
from har_utils.experiments.experiment import evaluate_predictions, prediction_table
from har_utils.models.hparams import parse_overrides
from har_utils.models.train import build_classifier

ALL = ["center:neck", "scale:shoulders", "missing_mask", "carry_forward", "velocity", "bones", "hand_shape"]
# name -> (feature set, preprocess steps); `raw` is the baseline: pixel x, y of body and hands
CONFIGS = {
    "raw": ("2d_hands", []),
    "no_hands": ("2d", []),
    "center_scale": ("2d_hands", ["center:neck", "scale:shoulders"]),
    "mask": ("2d_hands", ["missing_mask", "carry_forward"]),
    "velocity": ("2d_hands", ["velocity"]),
    "bones": ("2d_hands", ["bones"]),
    "hand_shape": ("2d_hands", ["hand_shape"]),
    "trailing": (
        "2d_hands",
        ["center:neck", "scale:shoulders", "missing_mask", "carry_forward", "velocity", "hand_shape", "trailing"],
    ),
    "all": ("2d_hands", ALL),
    "all_no_hands": ("2d", ["center:neck", "scale:shoulders", "missing_mask", "carry_forward", "velocity", "bones"]),
}


def run(dataset, config, fold, seed, causal, overrides, stride=1) -> dict:
    features, steps = CONFIGS[config]
    groups = dataset.feature_groups(features)
    raw = [c for cols in groups.values() for c in cols]
    hp = {"threads": 1, **overrides, "causal": bool(causal), "preprocess": steps}
    clf = build_classifier(
        "mstcn", len(dataset.classes), group_slices(groups), hp, seed, class_names=dataset.classes, feature_names=raw
    )
    columns = clf.input_columns or raw

    def arrays(ids):  # every stride-th frame (their own time stamps, so velocities stay in units per second)
        recs = [dataset.recordings[r] for r in ids]
        return [(rec.matrix(columns)[::stride], rec.label_ids(dataset.classes)[::stride]) for rec in recs]

    t0 = time.perf_counter()
    val = arrays(fold.val)
    clf.fit(arrays(fold.train), val, progress=False)
    seconds = time.perf_counter() - t0
    hits = np.concatenate([clf.predict_proba(X).argmax(axis=1) == y for X, y in val])
    frames = []
    for r in fold.test:
        rec = dataset.recordings[r]
        proba = clf.predict_proba(rec.matrix(columns)[::stride])
        frames.append(prediction_table(r, rec.table.iloc[::stride], proba, dataset.classes))
    pred = pd.concat(frames, ignore_index=True)
    metrics, _ = evaluate_predictions(pred, dataset.classes, dataset.background)
    reach = pred["label"].str.startswith("reach").to_numpy()
    return {
        "dataset": str(dataset.path),
        "config": config,
        "features": features,
        "preprocess": steps,
        "fold": fold.name,
        "seed": seed,
        "causal": bool(causal),
        "epochs": clf.hparams["epochs"],
        "stride": stride,
        "mstcn": {k: clf.hparams[k] for k in ("stages", "layers", "channels", "lr")},
        "best_epoch": clf.best_epochs[0],
        "n_net_features": clf.n_features,
        "val_acc": float(hits.mean()),
        "acc": metrics["test_accuracy_pct"] / 100,
        "edit": metrics["test_edit_pct"],
        "f1_10": metrics["test_f1_10_pct"],
        "f1_25": metrics["test_f1_25_pct"],
        "f1_50": metrics["test_f1_50_pct"],
        "reach_acc": float((pred["pred"].to_numpy()[reach] == pred["label"].to_numpy()[reach]).mean()),
        "train_seconds": seconds,
        "load_average": os.getloadavg(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {list(CONFIGS)}")
    ap.add_argument("--folds", default="", help="participants to leave out, e.g. P1,P4 (default all)")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--causal", default="1", help="1, 0 or 0,1")
    ap.add_argument("--n-val", type=int, default=12, help="validation recordings from the training participants")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="MS-TCN hyper-parameters")
    ap.add_argument("--stride", type=int, default=1, help="use every N-th frame (60 fps / 4 = 15 fps)")
    ap.add_argument("--out", default="ablation_preprocess.jsonl")
    args = ap.parse_args()
    ds = read_dataset(args.dataset)
    folds = make_folds(ds, "operator", seed=0, n_val=args.n_val)
    wanted = [f for f in args.folds.split(",") if f]
    folds = [f for f in folds if not wanted or f.name.removeprefix("operator-") in wanted]
    overrides = parse_overrides(args.set)
    for config in args.configs.split(","):
        for causal in (int(c) for c in args.causal.split(",")):
            for fold in folds:
                for seed in (int(s) for s in args.seeds.split(",")):
                    row = run(ds, config, fold, seed, causal, overrides, args.stride)
                    print(json.dumps(row), flush=True)
                    with open(args.out, "a") as fh:
                        fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()

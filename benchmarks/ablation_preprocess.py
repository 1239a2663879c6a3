"""The skeleton-preprocessing ablation of issue 21 on the Reach-to-Grasp data: MS-TCN (or MS-GCN,
`--model msgcn`) on the raw pixel coordinates against each preprocessing lever alone and all together,
participants left out.

Not part of `make bench` (hours on the full protocol). Each run appends one JSON line to --out:

    PYTHONPATH=src .venv/bin/python benchmarks/ablation_preprocess.py /work/rtgdata/data/rtg_sized \\
        --configs raw,center_scale,all --folds P1 --seeds 0 --causal 1 --set epochs=10 --out ablation.jsonl

and `--summary` prints the markdown table of such a file (no training):

    PYTHONPATH=src .venv/bin/python benchmarks/ablation_preprocess.py --summary ablation.jsonl

Folds are `--split operator` (leave one participant out); validation recordings (`n_val`) come from
the training participants only, or with `--split operator:1` all recordings of one other participant
(a person the model is not trained on, as at test); the kept weights are the best epoch on their loss; `val_acc_pct`
is the figure to choose a configuration by, the test metrics are only reported. Every percentage-like
figure is on the 0-100 scale with a `_pct` name, as the project logs them: `acc_pct` the test frame
accuracy, `reach_acc_pct` the frame accuracy on the frames whose true label is a reach (reach,
reach_S/M/L), `edit` and `f1_<k>` the segment metrics. On the sized labels (reach_S/M/L, see
`evaluation.anticipation`) a row also has `anticipation_<p>_pct` for p = 20, 40, 60, 80, 100 (the
"frame" rule: the object named at the last frame seen after p % of each reach, `test_anticipation_<p>_pct`
of `evaluate_predictions`), `object_frame_acc_pct` (argmax over all classes on the object classes'
frames, `test_object_frame_accuracy_pct`) and `anticipation_movements`; on labels without object
classes (rtg_phases) these are null. `hparams` records the net's size and learning rate.

The summary has one row per (dataset, model, config, causal, stride, epochs): the mean over folds of
each seed, then the mean +- std (ddof 1) of those over the seeds, and the folds x seeds it covers
(a seed with fewer folds than the others is flagged: its mean is over other participants). Rows of
older files (`acc`, `reach_acc`, `val_acc` as fractions, no `model`) are read as MS-TCN rows in percent.
`har grid params/grids/preprocess_rtg.yaml` runs the same cells through MLflow (all folds).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd

from har_utils.core.dataset import read_dataset
from har_utils.core.features import group_slices
from har_utils.core.splits import make_folds
from har_utils.evaluation.anticipation import FRACTIONS, metric_name
from har_utils.experiments.experiment import evaluate_predictions, prediction_table
from har_utils.models import registry
from har_utils.models.augment import Layout, mirror, mirrored_classes
from har_utils.models.hparams import parse_overrides
from har_utils.models.train import build_classifier

# the sequence models on the skeleton, MS-TCN and the graph front-end MS-GCN, and the per-frame FNN
# (causal by construction: it sees one frame, and the trailing step's window of the frames before it)
MODELS = ("mstcn", "msgcn", "fnn")
SEQUENCE_MODELS = ("mstcn", "msgcn")
ANTICIPATION = [metric_name("anticipation", f) for f in FRACTIONS]  # anticipation_20 .. anticipation_100
# the "mean" rule: the object probabilities averaged from the labelled onset (evaluation.anticipation)
ANTICIPATION_MEAN = [metric_name("anticipation_mean", f) for f in FRACTIONS]
NET_KEYS = ("stages", "layers", "channels", "lr", "graph_layers", "graph_channels")

ALL = ["center:neck", "scale:shoulders", "missing_mask", "carry_forward", "velocity", "bones", "hand_shape"]
TRAILING_GEOMETRY_BASE = [
    "center:neck",
    "scale:shoulders",
    "missing_mask",
    "carry_forward",
    "velocity",
    "hand_shape",
    "hand_geometry",
]


def _nomask(features: str, *steps: str) -> tuple[str, list[str]]:
    """derived_geometry_nomask's input with `steps` in place of its trailing window."""
    return features, [*TRAILING_GEOMETRY_BASE, *steps, "drop:pose2d+hands2d+root+mask"]


CALIBRATED_BASE = ["center:neck", "scale:shoulders", "carry_forward", "hand_geometry", "operator_scale"]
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
    "geometry": ("2d_hands", ["center:neck", "scale:shoulders", "missing_mask", "carry_forward", "hand_geometry"]),
    "all_geometry": ("2d_hands", [*ALL, "hand_geometry"]),
    "trailing_geometry": ("2d_hands", [*TRAILING_GEOMETRY_BASE, "trailing"]),
    # the window's length (a reach lasts 0.38-0.90 s, median 0.53, in RtG_onset_end.csv)
    "trailing_geometry_0.33": ("2d_hands", [*TRAILING_GEOMETRY_BASE, "trailing:0.33"]),
    "trailing_geometry_1.0": ("2d_hands", [*TRAILING_GEOMETRY_BASE, "trailing:1.0"]),
    # only what is derived from the points: the positions themselves (and the root's pixel path) left out
    "derived_geometry": ("2d_hands", [*TRAILING_GEOMETRY_BASE, "trailing", "drop:pose2d+hands2d+root"]),
    "derived_geometry_nomask": ("2d_hands", [*TRAILING_GEOMETRY_BASE, "trailing", "drop:pose2d+hands2d+root+mask"]),
    # the same with each frame mirrored when the left hand is the working one
    "derived_geometry_nomask_active": _nomask("2d_hands", "trailing", "active_hand"),
    "derived_geometry_nomask_active1": _nomask("2d_hands", "trailing", "active_hand?move=1.0"),
    # the same with each hand-geometry feature in the operator's own usual opening (har calibrate-operators)
    "derived_geometry_nomask_opcal": _nomask("2d_hands_opcal", "operator_scale", "trailing"),
    "derived_geometry_nomask_opcal_t1": _nomask("2d_hands_opcal", "operator_scale", "trailing:1.0"),
    "derived_geometry_nomask_opcal_t033": _nomask("2d_hands_opcal", "operator_scale", "trailing:0.33"),
    # calibrated, without the body-scaled hand_shape (the calibrated geometry says it in the hand's own units)
    "derived_opcal_noshape": (
        "2d_hands_opcal",
        [*CALIBRATED_BASE[:3], "velocity", *CALIBRATED_BASE[3:], "trailing", "drop:pose2d+hands2d+root"],
    ),
    # ... and without the velocities: the hand's calibrated geometry and the trailing window alone
    "derived_opcal_lean": ("2d_hands_opcal", [*CALIBRATED_BASE, "trailing", "drop:pose2d+hands2d+root"]),
    "all_geometry_opcal": ("2d_hands_opcal", [*ALL, "hand_geometry", "operator_scale"]),
    "all_no_hands": ("2d", ["center:neck", "scale:shoulders", "missing_mask", "carry_forward", "velocity", "bones"]),
}


def run(dataset, config, fold, seed, causal, overrides, stride=1, model="mstcn", mirror_test=False) -> dict:
    features, steps = CONFIGS[config]
    groups = dataset.feature_groups(features)
    raw = [c for cols in groups.values() for c in cols]
    hp = {"threads": 1, **overrides, "preprocess": steps}
    if model in SEQUENCE_MODELS:
        hp["causal"] = bool(causal)
    elif not causal:
        raise SystemExit(f"{model} sees one frame (and the trailing window behind it): it has no offline variant")
    clf = build_classifier(
        model, len(dataset.classes), group_slices(groups), hp, seed, class_names=dataset.classes, feature_names=raw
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
    val_frames = [
        prediction_table(r, dataset.recordings[r].table.iloc[::stride], clf.predict_proba(X), dataset.classes)
        for r, (X, _) in zip(fold.val, val)
    ]
    val_metrics, _ = evaluate_predictions(pd.concat(val_frames, ignore_index=True), dataset.classes, dataset.background)
    frames = []
    if mirror_test:  # the held-out people as their mirror images: left-handed reaches (these labels are unsided)
        layout, same_classes = Layout.from_names(columns), mirrored_classes(dataset.classes, len(dataset.classes))
        assert (same_classes == np.arange(len(dataset.classes))).all(), "sided classes: mirror the labels too"
    for r in fold.test:
        rec = dataset.recordings[r]
        X = rec.matrix(columns)[::stride]
        if mirror_test:
            X, _ = mirror(X, np.zeros(len(X), dtype=np.int64), layout, same_classes)
        proba = clf.predict_proba(X)
        frames.append(prediction_table(r, rec.table.iloc[::stride], proba, dataset.classes))
    pred = pd.concat(frames, ignore_index=True)
    metrics, _ = evaluate_predictions(pred, dataset.classes, dataset.background)
    reach = pred["label"].str.startswith("reach").to_numpy()

    def test(key, of=metrics):  # a metric of evaluate_predictions; None where the labels have none (no object classes)
        value = of.get(f"test_{key}")
        return None if value is None or math.isnan(value) else float(value)

    return {
        "dataset": str(dataset.path),
        "model": model,
        "config": config,
        "features": features,
        "preprocess": steps,
        "fold": fold.name,
        "seed": seed,
        "causal": bool(causal),
        "epochs": clf.hparams["epochs"],
        "stride": stride,
        "hparams": {k: clf.hparams[k] for k in NET_KEYS if k in clf.hparams},
        "augment": clf.hparams.get("augment") or None,
        "balance": bool(clf.hparams.get("balance")),
        "members": clf.hparams.get("members", 1),
        "test_mirrored": bool(mirror_test),
        "best_epoch": clf.best_epochs[0],
        "n_net_features": clf.n_features,
        "val_acc_pct": 100 * float(hits.mean()),
        # the validation participants' anticipation (a choice for the robot's question reads these, never test)
        **{f"val_{name}_pct": test(f"{name}_pct", val_metrics) for name in ANTICIPATION},
        "val_anticipation_mean_pct": _mean_or_none([test(f"{name}_pct", val_metrics) for name in ANTICIPATION]),
        "acc_pct": metrics["test_accuracy_pct"],
        "edit": metrics["test_edit_pct"],
        "f1_10": metrics["test_f1_10_pct"],
        "f1_25": metrics["test_f1_25_pct"],
        "f1_50": metrics["test_f1_50_pct"],
        "reach_acc_pct": 100 * float((pred["pred"].to_numpy()[reach] == pred["label"].to_numpy()[reach]).mean()),
        **{f"{name}_pct": test(f"{name}_pct") for name in ANTICIPATION},
        **{f"{name}_pct": test(f"{name}_pct") for name in ANTICIPATION_MEAN},
        **{f"val_{name}_pct": test(f"{name}_pct", val_metrics) for name in ANTICIPATION_MEAN},
        "object_frame_acc_pct": test("object_frame_accuracy_pct"),
        "anticipation_movements": test("anticipation_movements"),
        "train_seconds": seconds,
        "load_average": os.getloadavg(),
    }


def _mean_or_none(values: list) -> float | None:
    return None if any(v is None for v in values) else float(np.mean(values))


KEY_HEADINGS = ("dataset", "model", "split", "config", "causal", "stride", "epochs")  # one summary row per these
# the summary's figures: (heading, row key)
SUMMARY_COLUMNS = [
    ("val acc %", "val_acc_pct"),
    ("val antic. %", "val_anticipation_mean_pct"),  # the mean over the five fractions, validation participants
    ("acc %", "acc_pct"),
    ("edit", "edit"),
    ("F1@50", "f1_50"),
    ("reach acc %", "reach_acc_pct"),
    *[(f"antic. {round(100 * f)}%", f"{name}_pct") for f, name in zip(FRACTIONS, ANTICIPATION)],
]


def _normalise(row: dict) -> dict:
    """A row of an older file in today's names: fractions as percent, the model MS-TCN."""
    row = dict(row)
    row.setdefault("model", "mstcn")
    row.setdefault("split", "operator")
    if row.get("augment"):  # --set augment=...: its own cell
        row["config"] = f"{row['config']}+augment"
    if row.get("balance"):  # --set balance=true: its own cell
        row["config"] = f"{row['config']}+balance"
    if row.get("test_mirrored"):  # --mirror-test: the test participants mirrored, their own cell
        row["config"] = f"{row['config']}+mirrored_test"
    if row.get("members", 1) > 1:  # --set members=N (a seed ensemble): its own cell
        row["config"] = f"{row['config']}+members{row['members']}"
    for old in ("val_acc", "acc", "reach_acc"):
        if old in row and f"{old}_pct" not in row:
            row[f"{old}_pct"] = 100 * row.pop(old)
    return row


def _mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.1f}"
    return f"{np.mean(values):.1f} ± {np.std(values, ddof=1):.1f}"


def summary(path: str) -> str:
    """The markdown table of a results file: per cell, each seed's mean over folds, then mean ± std over seeds."""
    cells: dict[tuple, dict[int, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for line in Path(path).read_text().splitlines():
        if line.strip():
            row = _normalise(json.loads(line))
            key = (Path(row["dataset"]).name, *(row[k] for k in KEY_HEADINGS[1:]))
            cells[key][row["seed"]].append(row)
    head = [*KEY_HEADINGS, *(h for h, _ in SUMMARY_COLUMNS), "folds × seeds"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, seeds in cells.items():
        figures = []
        for _, column in SUMMARY_COLUMNS:
            per_seed = []  # each seed's mean over its folds (a seed without the figure is left out)
            for rows in seeds.values():
                values = [r[column] for r in rows if r.get(column) is not None and not math.isnan(r[column])]
                if values:
                    per_seed.append(float(np.mean(values)))
            figures.append(_mean_std(per_seed))
        folds = sorted({len({r["fold"] for r in rows}) for rows in seeds.values()})
        uneven = len(folds) > 1  # seeds over different participants
        cover = f"{'/'.join(map(str, folds))} × {len(seeds)}" + (" (uneven)" if uneven else "")
        out.append(
            "| " + " | ".join([*(str(int(k) if isinstance(k, bool) else k) for k in key), *figures, cover]) + " |"
        )
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?", help="a data set directory (not with --summary)")
    ap.add_argument("--model", default="mstcn", choices=MODELS, help="the model (default mstcn)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {list(CONFIGS)}")
    ap.add_argument("--folds", default="", help="participants to leave out, e.g. P1,P4 (default all)")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--causal", default="1", help="1, 0 or 0,1")
    ap.add_argument("--n-val", type=int, default=12, help="validation recordings from the training participants")
    ap.add_argument(
        "--split", default="operator", help="operator (n_val recordings) or operator:N (N whole people) validation"
    )
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="the model's hyper-parameters")
    ap.add_argument("--stride", type=int, default=1, help="use every N-th frame (60 fps / 4 = 15 fps)")
    ap.add_argument(
        "--mirror-test",
        action="store_true",
        help="score the held-out participants mirrored (as left-handed people); validation stays as recorded",
    )
    ap.add_argument("--out", default="ablation_preprocess.jsonl")
    ap.add_argument("--summary", metavar="FILE.jsonl", help="print the markdown table of a results file and exit")
    args = ap.parse_args()
    if args.summary:
        print(summary(args.summary))
        return
    if not args.dataset:
        ap.error("a dataset is needed (or --summary FILE.jsonl)")
    registry.get(args.model)  # still registered under that name
    ds = read_dataset(args.dataset)
    if args.split.partition(":")[0] != "operator":
        ap.error("--split: participants are left out: operator or operator:N")
    folds = make_folds(ds, args.split, seed=0, n_val=args.n_val)
    wanted = [f for f in args.folds.split(",") if f]
    folds = [f for f in folds if not wanted or f.name.removeprefix("operator-") in wanted]
    overrides = parse_overrides(args.set)
    for config in args.configs.split(","):
        for causal in (int(c) for c in args.causal.split(",")):
            for fold in folds:
                for seed in (int(s) for s in args.seeds.split(",")):
                    row = {
                        **run(ds, config, fold, seed, causal, overrides, args.stride, args.model, args.mirror_test),
                        "split": args.split,
                    }
                    print(json.dumps(row), flush=True)
                    with open(args.out, "a") as fh:
                        fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()

"""Reach-to-Grasp, which cube: a causal model (MS-TCN, MS-GCN or the FNN) with the task's defaults,
participants left out.

    python benchmarks/bench_anticipation.py train OUT [--model fnn] [--folds all] [--seeds 0,1]
        [--split operator:1] [--stride 4] [--augment '{rotate_deg: 10, ...}'] [--set epochs=12 ...]
    python benchmarks/bench_anticipation.py summary [NAME=]OUT[,OUT...] ... [--figure anticipation]

`train`: for each seed and each held-out participant (`--split`'s fold: `operator`, validation
recordings drawn from the training participants, or `operator:1`, every recording of one other
participant), trains `--model` (MS-TCN and MS-GCN with `causal: true`; the FNN is causal by
construction) with `threads: 1` and the task file's hyper-parameters, its preprocessing included
(params/hparams/reach_to_grasp_sized.yaml), on `--features 2d_hands` of /work/rtgdata/data/rtg_sized
(every `--stride`-th frame, to fit a shared 2-core machine), and writes the test recordings' per-frame
probabilities (<fold>_seed<s>.parquet) and the fold's metrics (metrics.jsonl). `summary`: per NAME
(its folders pooled), every run's frame accuracy, Edit, F1@50, the frame accuracy on the reach frames,
and the anticipation accuracy at 20..100 % of the reach (`evaluation.anticipation`), mean ± std over
the runs, and the figure beside the study's. Not part of `make bench` (an hour of CPU); the README's
anticipation paragraph quotes its output.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import pandas as pd
import yaml

from har_utils.core.dataset import read_dataset
from har_utils.core.features import group_slices
from har_utils.core.splits import make_folds
from har_utils.evaluation.anticipation import FRACTIONS, anticipation_metrics, metric_name
from har_utils.evaluation.figures import anticipation_figure, save_figure
from har_utils.experiments.experiment import evaluate_predictions, prediction_table
from har_utils.models.hparams import load_hparams, parse_overrides
from har_utils.models.train import build_classifier

DATA = "/work/rtgdata/data/rtg_sized"
SEQUENCE_MODELS = ("mstcn", "msgcn")
LABELS = {"mstcn": "MS-TCN", "msgcn": "MS-GCN", "fnn": "FNN"}


def _print_epoch(op: str, seed: int, epoch: int, row: dict) -> None:
    print(time.strftime("%H:%M:%S"), op, seed, epoch, row, flush=True)


def train(a: argparse.Namespace) -> None:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    ds = read_dataset(a.data)
    overrides = {"threads": 1, **({"causal": True} if a.model in SEQUENCE_MODELS else {}), **parse_overrides(a.set)}
    if a.augment:
        overrides["augment"] = yaml.safe_load(a.augment)
    hp = load_hparams(ds.task, a.model, None, overrides)
    for k in ("n_val", "split_seed", "seed", "repeats", "seeds"):
        hp.pop(k, None)
    groups = ds.feature_groups(a.features)
    raw = [c for cols in groups.values() for c in cols]
    folds = {f.name: f for f in make_folds(ds, a.split, seed=0, n_val=a.n_val)}
    s = a.stride
    ops = sorted({ds.operator_of(r) for r in ds.recording_ids}) if a.folds == "all" else a.folds.split(",")

    def arrays(ids):
        return [(ds.recordings[r].matrix(columns)[::s], ds.recordings[r].label_ids(ds.classes)[::s]) for r in ids]

    for seed in [int(x) for x in a.seeds.split(",")]:
        for op in ops:
            fold, dest = folds[f"operator-{op}"], out / f"{op}_seed{seed}.parquet"
            if dest.exists():
                continue
            clf = build_classifier(a.model, len(ds.classes), group_slices(groups), hp, seed, ds.classes, raw)
            columns = clf.input_columns or raw  # a preprocessing that needs the time stamps adds `time`
            t0 = time.perf_counter()
            clf.fit(
                arrays(fold.train),
                arrays(fold.val),
                progress=False,
                train_times=[ds.recordings[r].table["time"].to_numpy()[::s] for r in fold.train],
                on_epoch=functools.partial(_print_epoch, op, seed),
            )
            secs = time.perf_counter() - t0
            preds = pd.concat(
                [
                    prediction_table(
                        r,
                        ds.recordings[r].table.iloc[::s].reset_index(drop=True),
                        clf.predict_proba(ds.recordings[r].matrix(columns)[::s]),
                        ds.classes,
                    )
                    for r in fold.test
                ],
                ignore_index=True,
            )
            m, _ = evaluate_predictions(preds, ds.classes, ds.background)
            preds.to_parquet(dest)
            row = {
                "fold": op,
                "seed": seed,
                "model": a.model,
                "split": a.split,
                "preprocess": hp.get("preprocess"),
                "members": clf.hparams.get("members", 1),
                "train_seconds": secs,
                "best_epoch": clf.best_epochs,
                "val": fold.val,
            }
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps({**row, **{k: v for k, v in m.items() if k.startswith("test_")}}) + "\n")
            print("done", op, seed, f"{secs:.0f} s", flush=True)


def summary(a: argparse.Namespace) -> None:
    curves = {}
    for spec in a.outs:
        name, _, paths = spec.rpartition("=")
        folders = [Path(x) for x in paths.split(",")]
        name = name or folders[0].name
        rows = []
        for f in sorted(p for folder in folders for p in folder.glob("*.parquet")):
            folder = f.parent
            preds = pd.read_parquet(f)
            classes = [c[len("prob.") :] for c in preds.columns if c.startswith("prob.")]
            recs = [
                (str(rid), p["label"].to_numpy(), p[[f"prob.{c}" for c in classes]].to_numpy())
                for rid, p in preds.groupby("recording", sort=False)
            ]
            m = anticipation_metrics(recs, classes)
            fold, seed = f.stem.split("_seed")
            logged = [json.loads(line) for line in open(folder / "metrics.jsonl")]
            mm = next(x for x in logged if x["fold"] == fold and x["seed"] == int(seed))
            model = mm.get("model", "mstcn")  # older files: MS-TCN only
            rows.append(
                {
                    "run": f"{fold}/s{seed}",
                    "acc": mm["test_accuracy_pct"],
                    "reach_acc": 100 * m["object_frame_accuracy"],
                    "edit": mm["test_edit_pct"],
                    "f1_50": mm["test_f1_50_pct"],
                    **{f"ant{round(100 * p)}": 100 * m[metric_name("anticipation", p)] for p in FRACTIONS},
                    **{f"mean{round(100 * p)}": 100 * m[metric_name("anticipation_mean", p)] for p in FRACTIONS},
                    "train_s": mm["train_seconds"],
                }
            )
        df = pd.DataFrame(rows)
        print(f"== {name}: {len(df)} runs")
        print(df.round(1).to_string(index=False))
        mean, std = df.mean(numeric_only=True), df.std(numeric_only=True, ddof=1)
        print("mean ± std: " + "  ".join(f"{k} {mean[k]:.1f} ± {std[k]:.1f}" for k in mean.index))
        label = f"causal {LABELS.get(model, model)}, {name}, {len(df)} runs (ours)"
        curves[label] = [(mean[f"ant{round(100 * p)}"], std[f"ant{round(100 * p)}"]) for p in FRACTIONS]
    if a.figure:
        fig = anticipation_figure(curves, title="Reach-to-Grasp, which cube, participants left out")
        print("figure:", *save_figure(fig, a.figure))
    print(json.dumps({k: [round(float(v), 1) for v, _ in c] for k, c in curves.items()}))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("out")
    t.add_argument("--data", default=DATA)
    t.add_argument("--model", default="mstcn", choices=[*SEQUENCE_MODELS, "fnn"])
    t.add_argument("--split", default="operator", help="operator or operator:N (N whole validation participants)")
    t.add_argument("--folds", default="P1,P2", help="participants left out, comma-separated, or all")
    t.add_argument("--seeds", default="0,1")
    t.add_argument("--features", default="2d_hands")
    t.add_argument("--n-val", type=int, default=10)
    t.add_argument("--stride", type=int, default=4)
    t.add_argument("--augment", default=None)
    t.add_argument("--set", action="append", default=[])
    s = sub.add_parser("summary")
    s.add_argument("outs", nargs="+")
    s.add_argument("--figure", default=None)
    a = p.parse_args()
    if a.cmd == "train":
        train(a)
    else:
        summary(a)


if __name__ == "__main__":
    main()

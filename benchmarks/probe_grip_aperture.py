"""Reach-to-Grasp: how far does the grip aperture alone name the cube, read per movement, and with the
operator's own scale?

    python benchmarks/probe_grip_aperture.py [/work/rtgdata/data/rtg_sized]

An analysis, not a model: it reads the LABELLED reach (onset and end, as the study did), so it is not
causal the way `har live` is. Per movement and fraction p of the reach (20..100 %), two numbers from the
right hand's `hand_geometry` thumb-index distance (in palm lengths): its maximum over the reach seen so
far and its value at the last frame seen. A logistic regression on them, trained on the movements of
the training participants, names the cube of the held-out participant's movements. Two protocols, as
the benchmarks use: `validation` (participant k+1 scored, k and k+1 out of training: the numbers any
choice may read) and `test` (participant k scored, the other five trained on; reported only).
`operator scale`: each movement's two numbers divided by the median, over the SAME operator's OTHER
recordings, of the recording's 95th percentile of the aperture: no label, but other recordings of the
person (the rule of `har calibrate-operators`, which the step `operator_scale` applies in the models).
`all geometry`: the same two numbers for each of the right hand's 15 hand-geometry features (fingertip
pairs and fingertip-wrist), standardised, an L2-regularised logistic regression (C = 0.1 and 1: the
validation rows say which).

    python benchmarks/probe_grip_aperture.py [DATASET] --learning-curve

adds, for `all geometry` with the operator scale on the test protocol, the accuracy when training on 2..5
participants and 4 / 8 / 12 movements per cube of each (5 random draws per held-out participant): does more
data of the kind we have move the ceiling?
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
from sklearn.linear_model import LogisticRegression
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from har_utils.core.dataset import read_dataset
from har_utils.evaluation.anticipation import FRACTIONS, movements, object_classes
from har_utils.models.operator_calibration import operator_references
from har_utils.models.preprocess import HAND_GEOMETRY, Pipeline

APERTURE = "handgeo.r_thumb_tip-index_tip"  # every participant here reaches with the right hand
RIGHT = f"{HAND_GEOMETRY}.r_"


def movement_table(ds) -> pd.DataFrame:
    groups = ds.feature_groups("2d_hands")
    pipe = Pipeline(
        ["center:neck", "scale:shoulders", "carry_forward", "hand_geometry"], [c for g in groups.values() for c in g]
    )
    cols = [i for i, c in enumerate(pipe.output_columns) if c.startswith(RIGHT)]
    assert pipe.output_columns[cols[0]] == APERTURE  # feature 0 is the aperture
    objs = object_classes(ds.classes)
    rows = []
    for rid, rec in ds.recordings.items():
        a = pipe.apply(rec.matrix(list(pipe.input_columns)))[:, cols]
        labels = rec.table["label"].to_numpy()
        for m in movements(rid, labels, objs):
            row = {"recording": rid, "operator": rec.operator, "cube": objs[m.target]}
            for p in FRACTIONS:
                seen = a[m.start : m.seen_until(p) + 1]
                for j in range(len(cols)):
                    row[f"max{round(100 * p)}_{j}"], row[f"now{round(100 * p)}_{j}"] = (
                        np.nanmax(seen[:, j]),
                        seen[-1, j],
                    )
            rows.append(row)
    return pd.DataFrame(rows)


def operator_scaled(ds, df: pd.DataFrame) -> pd.DataFrame:
    """Each movement's numbers over its recording's reference by `har calibrate-operators`' own rule."""
    names, per_recording, _ = operator_references(ds)
    right = [k for k, n in enumerate(names) if f"{HAND_GEOMETRY}.{n}".startswith(RIGHT)]
    refs = np.stack([per_recording[r][right] for r in df.recording])  # (movements, features)
    out = df.copy()
    for c in df.columns:
        if c.startswith(("max", "now")):
            out[c] = df[c].to_numpy(np.float64) / refs[:, int(c.rpartition("_")[2])]
    return out


def aperture(p: float) -> list[str]:
    return [f"max{round(100 * p)}_0", f"now{round(100 * p)}_0"]


def all_geometry(p: float) -> list[str]:
    return [f"{k}{round(100 * p)}_{j}" for k in ("max", "now") for j in range(15)]


def _fit(train: pd.DataFrame, cols: list[str], C: float | None):
    if C is None:  # the aperture reading: sklearn's defaults on the two numbers
        return LogisticRegression().fit(train[cols], train.cube)
    return make_pipeline(StandardScaler(), LogisticRegression(C=C, max_iter=2000)).fit(train[cols], train.cube)


def accuracy(df: pd.DataFrame, p: float, protocol: str, features=aperture, C: float | None = None) -> float:
    cols = features(p)
    ops, hits = sorted(df.operator.unique()), []
    for k, held in enumerate(ops):
        scored = ops[(k + 1) % len(ops)] if protocol == "validation" else held
        train = df[~df.operator.isin({held, scored})].dropna(subset=cols)
        test = df[df.operator == scored].dropna(subset=cols)
        hits.append(float((_fit(train, cols, C).predict(test[cols]) == test.cube).mean()))
    return 100 * float(np.mean(hits))


def learning_curve(df: pd.DataFrame, draws: int = 5) -> None:
    rng = np.random.default_rng(0)
    ops = sorted(df.operator.unique())
    print("\nall geometry, operator scale, test protocol (C = 0.1): trained on N participants, M movements per cube")
    print("| participants | per cube | " + " | ".join(f"{round(100 * p)} %" for p in FRACTIONS) + " | mean |")
    print("|---|---|" + "---|" * (len(FRACTIONS) + 1))
    for n_ops in range(2, len(ops)):
        for per_cube in (4, 8, 12):
            res = []
            for p in FRACTIONS:
                cols, hits = all_geometry(p), []
                for held in ops:
                    others = [o for o in ops if o != held]
                    test = df[df.operator == held].dropna(subset=cols)
                    for _ in range(draws):
                        chosen = list(rng.choice(others, n_ops, replace=False))
                        train = df[df.operator.isin(chosen)].dropna(subset=cols)
                        train = train.sample(frac=1.0, random_state=int(rng.integers(2**31)))
                        train = train.groupby(["operator", "cube"]).head(per_cube)
                        hits.append(float((_fit(train, cols, 0.1).predict(test[cols]) == test.cube).mean()))
                res.append(100 * float(np.mean(hits)))
            print(f"| {n_ops} | {per_cube} | " + " | ".join(f"{r:.1f}" for r in res) + f" | {np.mean(res):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", nargs="?", default="/work/rtgdata/data/rtg_sized")
    ap.add_argument("--learning-curve", action="store_true")
    args = ap.parse_args()
    ds = read_dataset(args.dataset)
    df = movement_table(ds)
    scaled = operator_scaled(ds, df)
    print(f"{len(df)} movements of {df.operator.nunique()} participants; cube named (%), mean over the 6 folds")
    print("| reading | protocol | " + " | ".join(f"{round(100 * p)} %" for p in FRACTIONS) + " |")
    print("|---|---|" + "---|" * len(FRACTIONS))
    readings = [
        ("aperture", df, aperture, None),
        ("aperture, operator scale", scaled, aperture, None),
        ("all geometry, C 1", df, all_geometry, 1.0),
        ("all geometry, C 0.1", df, all_geometry, 0.1),
        ("all geometry, operator scale, C 1", scaled, all_geometry, 1.0),
        ("all geometry, operator scale, C 0.1", scaled, all_geometry, 0.1),
    ]
    for name, table, features, C in readings:
        for protocol in ("validation", "test"):
            print(
                f"| {name} | {protocol} | "
                + " | ".join(f"{accuracy(table, p, protocol, features, C):.1f}" for p in FRACTIONS)
                + " |",
                flush=True,
            )
    if args.learning_curve:
        learning_curve(scaled)


if __name__ == "__main__":
    main()

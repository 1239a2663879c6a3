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
person (a calibration over the operator's session, which no model here does yet).
"""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd
from sklearn.linear_model import LogisticRegression

from har_utils.core.dataset import read_dataset
from har_utils.evaluation.anticipation import FRACTIONS, movements, object_classes
from har_utils.models.preprocess import Pipeline

APERTURE = "handgeo.r_thumb_tip-index_tip"  # every participant here reaches with the right hand


def movement_table(path: str) -> pd.DataFrame:
    ds = read_dataset(path)
    groups = ds.feature_groups("2d_hands")
    pipe = Pipeline(
        ["center:neck", "scale:shoulders", "carry_forward", "hand_geometry"], [c for g in groups.values() for c in g]
    )
    k = list(pipe.output_columns).index(APERTURE)
    objs = object_classes(ds.classes)
    rows = []
    for rid, rec in ds.recordings.items():
        a = pipe.apply(rec.matrix(list(pipe.input_columns)))[:, k]
        labels = rec.table["label"].to_numpy()
        for m in movements(rid, labels, objs):
            row = {"recording": rid, "operator": rec.operator, "cube": objs[m.target], "p95": np.nanpercentile(a, 95)}
            for p in FRACTIONS:
                seen = a[m.start : m.seen_until(p) + 1]
                row[f"max{round(100 * p)}"], row[f"now{round(100 * p)}"] = np.nanmax(seen), seen[-1]
            rows.append(row)
    return pd.DataFrame(rows)


def operator_scaled(df: pd.DataFrame) -> pd.DataFrame:
    out = df.copy()
    for i, row in df.iterrows():
        others = df[(df.operator == row.operator) & (df.recording != row.recording)]
        ref = float(np.median(others.p95))
        for c in df.columns:
            if c.startswith(("max", "now")):
                out.loc[i, c] = row[c] / ref
    return out


def accuracy(df: pd.DataFrame, p: float, protocol: str) -> float:
    cols = [f"max{round(100 * p)}", f"now{round(100 * p)}"]
    ops, hits = sorted(df.operator.unique()), []
    for k, held in enumerate(ops):
        scored = ops[(k + 1) % len(ops)] if protocol == "validation" else held
        train = df[~df.operator.isin({held, scored})]
        test = df[df.operator == scored].dropna(subset=cols)
        fit = LogisticRegression().fit(train.dropna(subset=cols)[cols], train.dropna(subset=cols).cube)
        hits.append(float((fit.predict(test[cols]) == test.cube).mean()))
    return 100 * float(np.mean(hits))


def main() -> None:
    df = movement_table(sys.argv[1] if len(sys.argv) > 1 else "/work/rtgdata/data/rtg_sized")
    print(f"{len(df)} movements of {df.operator.nunique()} participants; cube named (%), mean over the 6 folds")
    print("| reading | protocol | " + " | ".join(f"{round(100 * p)} %" for p in FRACTIONS) + " |")
    print("|---|---|" + "---|" * len(FRACTIONS))
    for name, table in (("aperture", df), ("aperture, operator scale", operator_scaled(df))):
        for protocol in ("validation", "test"):
            print(
                f"| {name} | {protocol} | "
                + " | ".join(f"{accuracy(table, p, protocol):.1f}" for p in FRACTIONS)
                + " |"
            )


if __name__ == "__main__":
    main()

"""The simulator's realistic variant: a plain simulated recording edited at the level of its steps
and sensors (skipped, repeated and re-inserted steps, confusable pieces, detector cross-talk, cuts
mid-task); simulator.py's module docstring describes it."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..core.features import OBJECTS
from .errors import SimulatorError
from .numeric import _bursts

VARIANTS = ("plain", "realistic")
# Per-recording rates of the realistic variant (module docstring); simulator.realistic overrides.
REALISTIC = {
    "operators": 5,  # default operator count of the variant
    "skip": 0.15,  # probability that a work step is skipped (per work step)
    "repeat": 0.15,  # probability that a work step is redone after the next step (A B A)
    "rehandover": 0.15,  # probability of an extra handover after a work step
    "confusable": {"rate": 0.01, "frames": 15},  # bursts where a piece is reported as its look-alike
    "crosstalk": {"rate": 0.01, "frames": 6, "score": [0.86, 0.97]},  # spurious scores of absent pieces
    "truncate_start": 0.3,  # probability the recording starts inside its first 1-3 steps
    "truncate_end": 0.3,  # probability it ends inside its last 1-3 steps
}


def realistic_settings(spec: dict) -> dict:
    """REALISTIC with the task's ``simulator.realistic`` overrides (validated)."""
    given = (spec.get("simulator") or {}).get("realistic") or {}
    unknown = sorted(set(given) - set(REALISTIC))
    if unknown:
        raise SimulatorError(
            f"{spec.get('source', spec.get('name'))}: unknown keys {unknown} in simulator.realistic "
            f"(known: {sorted(REALISTIC)})"
        )
    out = {**REALISTIC, **given}
    for key in ("skip", "repeat", "rehandover", "truncate_start", "truncate_end"):
        if not 0.0 <= float(out[key]) <= 1.0:
            raise SimulatorError(f"simulator.realistic.{key} must be a probability, got {out[key]!r}")
    return out


def _segments(labels: np.ndarray) -> list[tuple[str, int, int]]:
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(labels)]])
    return [(str(labels[a]), int(a), int(b)) for a, b in zip(starts, ends, strict=False)]


def realistic_edit(
    table: pd.DataFrame, spec: dict, rng: np.random.Generator, settings: dict | None = None
) -> tuple[pd.DataFrame, dict]:
    """A plain simulated recording made realistic (module docstring); returns the table and what was done."""
    cfg = settings or realistic_settings(spec)
    labels = table["label"].to_numpy(dtype=object)
    segs = _segments(labels)
    fixed = {spec["handover_class"], spec["sequence"][0], spec["sequence"][-1]}
    handovers = [s for s in segs if s[0] == spec["handover_class"]]
    plan, log = [], {"skipped": [], "repeated": [], "rehandovers": 0}
    redo = None  # a work step done again after the next step (A B A)
    for k, (label, a, b) in enumerate(segs):
        work = label not in fixed
        if work and rng.random() < cfg["skip"]:
            log["skipped"].append(label)
            continue
        plan.append((a, b))
        if redo is not None and label != redo[0] and label != spec["sequence"][-1]:
            plan.append(redo[1:])
            log["repeated"].append(redo[0])
            redo = None
        if work and redo is None and rng.random() < cfg["repeat"]:
            redo = (label, a, b)
        if work and handovers and k + 1 < len(segs) and rng.random() < cfg["rehandover"]:
            h = handovers[int(rng.integers(len(handovers)))]
            plan.append((h[1], h[2]))
            log["rehandovers"] += 1
    rows = np.concatenate([np.arange(a, b) for a, b in plan])
    # mid-task start/end: cut inside one of the first/last three kept segments
    bounds = np.cumsum([0] + [b - a for a, b in plan])
    lo, hi = 0, len(rows)
    if rng.random() < cfg["truncate_start"] and len(plan) > 4:
        j = int(rng.integers(1, 4))
        lo = int(rng.integers(bounds[j], bounds[j + 1]))
    if rng.random() < cfg["truncate_end"] and len(plan) > 4:
        j = len(plan) - int(rng.integers(1, 4))
        hi = int(rng.integers(bounds[j] + 1, bounds[j + 1] + 1))
    if hi - lo < 10:
        lo, hi = 0, len(rows)
    rows = rows[lo:hi]
    log.update(start_cut=bool(lo > 0), end_cut=bool(hi < bounds[-1]))
    out = table.iloc[rows].reset_index(drop=True)
    n = len(out)
    fps = float(spec["fps"])
    out["frame"] = np.arange(n, dtype=np.int64)
    out["time"] = out["frame"] / fps
    pieces = list(spec["work_pieces"])
    cols = [f"{OBJECTS}.{p}" for p in pieces]
    scores = out[cols].to_numpy(dtype=float).copy()
    threshold = float(spec["object_threshold"])
    # confusable pieces: in bursts the detector names a present piece as a look-alike (the next or
    # previous piece of the list: ECH's labyrinth hanger/shunt bracket, CCD's hinges)
    conf = _bursts(rng, n, (len(pieces),), float(cfg["confusable"]["rate"]), float(cfg["confusable"]["frames"]))
    for k in range(len(pieces)):
        other = k + 1 if k + 1 < len(pieces) else k - 1
        if other < 0:
            continue
        hit = conf[:, k] & (scores[:, k] > 0)
        scores[hit, other] = np.maximum(scores[hit, other], scores[hit, k])
        scores[hit, k] = 0.0
    # cross-talk: bursts of confident scores of a piece that is not there
    talk = _bursts(rng, n, (len(pieces),), float(cfg["crosstalk"]["rate"]), float(cfg["crosstalk"]["frames"]))
    lo_s, hi_s = (float(v) for v in cfg["crosstalk"]["score"])
    fake = rng.uniform(lo_s, hi_s, size=scores.shape)
    scores = np.where(talk & (scores == 0), fake, scores)
    scores = np.where(scores >= threshold, scores, 0.0)
    for k, c in enumerate(cols):
        out[c] = scores[:, k].astype(np.float32)
    log.update(confusable_frames=int(conf.any(axis=1).sum()), crosstalk_frames=int(talk.any(axis=1).sum()))
    return out, log

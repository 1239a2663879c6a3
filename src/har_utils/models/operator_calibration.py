"""Operator calibration: how wide THIS person's hand usually opens, for the `operator_scale` step.

On Reach-to-Grasp the grip aperture names the cube, but one person's hand opens wider for the small cube
than another's for the large one: across participants the aperture in palm lengths told the cubes apart
less well than within a person. A calibration measures each operator's own scale without any label:

- per recording, each hand-geometry feature (`preprocess` step ``hand_geometry``: fingertip distances in
  palm lengths, with ``carry_forward``) is read at its 95th percentile over the recording's frames: the
  widest the hand opened there, robust to a few tracking outliers;
- an operator's reference for a recording is the median of that over the operator's OTHER recordings
  (never the recording itself: its own opening is what the model is asked about), NaN where those never
  showed that hand.

`calibrate_operators` writes a copy of a dataset with these references as the group ``opcal`` (one column
per hand-geometry feature, ``opcal.r_thumb_tip-index_tip``, constant over a recording) and, in the
manifest, each operator's reference over ALL their recordings: what a live session of that person uses
(`har live --calibration DATASET --operator NAME`). An operator with a single recording has no other one
to calibrate from: an error naming them. The model sees nothing of the calibration but the divided
features (`operator_scale`).
"""

from __future__ import annotations

import os

import numpy as np

from ..core.dataset import Dataset, read_dataset, read_manifest, write_dataset
from ..core.errors import HarError
from ..core.features import HANDS2D, OPCAL
from ..core.outputs import DATASET, check_output
from .preprocess import HAND_GEOMETRY, Pipeline

PERCENTILE = 95.0
# the geometry as a model's pipeline computes it with hand_geometry's default palm window (300 frames)
REFERENCE_STEPS = ("carry_forward", "hand_geometry")
RULE = (
    f"per recording each hand_geometry feature's {PERCENTILE:g}th percentile over its frames "
    f"({' + '.join(REFERENCE_STEPS)}); a recording's reference = the median of that over the SAME operator's "
    "OTHER recordings (NaN where they never showed that hand); live: the median over all of them"
)


class CalibrationError(HarError, ValueError):
    """A dataset that cannot be calibrated, or an operator it has no calibration of; names the dataset and whom."""


def recording_openings(ds: Dataset) -> tuple[list[str], dict[str, np.ndarray]]:
    """(the hand-geometry feature names, {recording: each feature's 95th percentile over its frames})."""
    hands = ds.feature_groups([HANDS2D])[HANDS2D]
    pipe = Pipeline(list(REFERENCE_STEPS), hands)
    cols = [i for i, c in enumerate(pipe.output_columns) if c.startswith(f"{HAND_GEOMETRY}.")]
    names = [pipe.output_columns[i].removeprefix(f"{HAND_GEOMETRY}.") for i in cols]
    out = {}
    for rid, rec in ds.recordings.items():
        geo = pipe.apply(rec.matrix(list(pipe.input_columns)))[:, cols].astype(np.float64)
        seen = np.isfinite(geo).any(axis=0)
        p = np.full(len(names), np.nan)
        if seen.any():
            p[seen] = np.nanpercentile(geo[:, seen], PERCENTILE, axis=0)
        out[rid] = p
    return names, out


def _median(rows: list[np.ndarray]) -> np.ndarray:
    """Per column the median of the rows' finite values, NaN where none is (at least one row: see the callers)."""
    stack = np.stack(rows)
    seen = np.isfinite(stack).any(axis=0)
    ref = np.full(stack.shape[1], np.nan)
    ref[seen] = np.nanmedian(stack[:, seen], axis=0)
    return ref


def operator_references(ds: Dataset) -> tuple[list[str], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(feature names, {recording: its reference from the operator's other recordings},
    {operator: the reference over all their recordings})."""
    names, openings = recording_openings(ds)
    by_operator: dict[str, list[str]] = {}
    for rid, rec in ds.recordings.items():
        if not rec.operator:
            raise CalibrationError(f"{ds.path}: recording {rid!r} names no operator: a calibration is per person")
        by_operator.setdefault(rec.operator, []).append(rid)
    alone = sorted(op for op, rids in by_operator.items() if len(rids) < 2)
    if alone:
        raise CalibrationError(
            f"{ds.path}: operator(s) {alone} have a single recording: a recording is calibrated from the "
            "same person's OTHER recordings"
        )
    per_recording = {
        rid: _median([openings[o] for o in by_operator[rec.operator] if o != rid]) for rid, rec in ds.recordings.items()
    }
    per_operator = {op: _median([openings[r] for r in rids]) for op, rids in by_operator.items()}
    return names, per_recording, per_operator


def calibrate_operators(
    dataset: Dataset | str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False
) -> Dataset:
    """A copy of `dataset` with the group `opcal` (see the module docstring); labels and groups unchanged."""
    check_output(out, overwrite, DATASET)
    ds = dataset if isinstance(dataset, Dataset) else read_dataset(dataset, require_labels=False)
    if OPCAL in ds.manifest.groups:
        raise CalibrationError(f"{ds.path}: already has the group {OPCAL!r} (calibrate the dataset it was made from)")
    names, per_recording, per_operator = operator_references(ds)
    columns = [f"{OPCAL}.{n}" for n in names]
    tables = {
        rid: rec.table.assign(**{c: float(v) for c, v in zip(columns, per_recording[rid])})
        for rid, rec in ds.recordings.items()
    }
    extra = {
        **ds.manifest.extra,
        "operator_calibration": {
            "rule": RULE,
            "operators": {op: dict(zip(columns, map(_number, ref))) for op, ref in sorted(per_operator.items())},
            "uncalibrated": {
                rid: [c for c, v in zip(columns, ref) if not np.isfinite(v)]
                for rid, ref in per_recording.items()
                if not np.isfinite(ref).all()
            },
        },
    }
    return write_dataset(
        out,
        task=ds.task,
        classes=list(ds.classes),
        fps=ds.manifest.fps,
        groups={**ds.manifest.groups, OPCAL: columns},
        tables=tables,
        image_size=ds.manifest.image_size,
        simulated=ds.manifest.simulated,
        description=ds.manifest.description + f"; operator-calibrated (group {OPCAL})",
        splits=ds.manifest.splits,
        extra=extra,
        overwrite=overwrite,
        background=list(ds.background),
    )


def _number(v: float) -> float | None:  # JSON and YAML have no NaN that every reader takes
    return float(v) if np.isfinite(v) else None


def live_reference(dataset: str | os.PathLike, operator: str) -> dict[str, float]:
    """{opcal column: value} of one operator for a live session (`har live --calibration DATASET --operator
    NAME`): the median over all their recordings, from a calibrated dataset's manifest; NaN where none."""
    manifest = read_manifest(dataset)
    known = (manifest.extra.get("operator_calibration") or {}).get("operators") or {}
    if operator not in known:
        raise CalibrationError(
            f"{dataset}: no calibration of operator {operator!r} (it has {sorted(known) or 'none'}; a dataset "
            "written by har calibrate-operators has one per operator)"
        )
    return {str(c): float("nan") if v is None else float(v) for c, v in known[operator].items()}

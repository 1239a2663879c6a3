"""Label the Reach-to-Grasp recordings (``../shared/data/reach_to_grasp``) from the source's onset/end file.

The study (Dagioglou, Soulounias, Giannakopoulos, HCII 2022; nsoul97/object_size_prediction) gives, per
movement, the time its reach-to-grasp phase starts and ends (``RtG_onset_end.csv``: ``Movement, RtG onset,
RtG end`` in seconds from the file's first frame). The pose files are imported first, like any user's
(pose_csv.py, one recording per file, id = file name: ``P3_S_07``); this step writes a labelled copy.

Documented choices
- Phases by the source's rule: ``rest`` before the onset, ``reach`` when onset <= time <= end, ``transport``
  after the end (the cube is lifted and moved). ``sized=True`` names the reach after the cube:
  ``reach_S`` / ``reach_M`` / ``reach_L`` (the anticipation question: which cube is the hand going to?).
- No class is declared background: rest and transport are phases of the movement, scored like the reach.
- The cube (S, M, L; 2.5, 5.5, 7.5 cm) comes from the file name and is kept per recording in the
  manifest's ``extra.recordings`` with the participant, the take and the onset/end times.
- Operator = participant (``P3``), so ``--split operator`` is leave-one-participant-out; an operator
  the import gave that disagrees with the name is an error.
- Every recording needs its row in the onset/end file (else an error naming it); rows for movements
  the dataset does not hold (a slice of the data) are counted in the manifest, not an error.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.dataset import Dataset, read_dataset, write_dataset
from ..core.errors import HarError
from ..core.outputs import DATASET, check_output

TASK = "reach_to_grasp"
PHASES = ("rest", "reach", "transport")
CUBE_SIZE_CM = {"S": 2.5, "M": 5.5, "L": 7.5}
MOVEMENT = re.compile(r"(?P<participant>P\d+)_(?P<cube>[SML])_(?P<take>\d+)")
COLUMNS = ("Movement", "RtG onset", "RtG end")


class ReachToGraspError(HarError, ValueError):
    """The onset/end file or the dataset does not fit; the message names the file, line or recording."""


def classes(sized: bool = False) -> list[str]:
    reach = [f"reach_{c}" for c in CUBE_SIZE_CM] if sized else ["reach"]
    return [PHASES[0], *reach, PHASES[2]]


def read_onset_end(path: str | os.PathLike) -> pd.DataFrame:
    """The onset/end file as a table indexed by movement id (``P5_S_07``) with float columns onset, end."""
    path = Path(path)
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        raise ReachToGraspError(f"{path}: not a readable CSV ({' '.join(str(e).split())})") from None
    raw.columns = [c.strip() for c in raw.columns]
    missing = [c for c in COLUMNS if c not in raw.columns]
    if missing:
        raise ReachToGraspError(f"{path}: no column {missing} (header {list(raw.columns)}, expected {list(COLUMNS)})")
    movement = raw["Movement"].str.strip().str.replace(r"\.csv(\.gz)?$", "", regex=True)
    out = pd.DataFrame({"line": np.arange(len(raw)) + 2}, index=pd.Index(movement, name="movement"))
    for col, key in (("RtG onset", "onset"), ("RtG end", "end")):
        v = pd.to_numeric(raw[col], errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise ReachToGraspError(f"{path}: line {i + 2}: column {col!r} is {raw[col].iloc[i]!r}, not a time in s")
        out[key] = v
    dup = out.index.duplicated()
    if dup.any():
        i = int(np.argmax(dup))
        raise ReachToGraspError(f"{path}: line {i + 2}: movement {out.index[i]!r} is listed twice")
    wrong = out["end"] < out["onset"]
    if wrong.any():
        i = int(np.argmax(wrong.to_numpy()))
        raise ReachToGraspError(
            f"{path}: line {i + 2}: movement {out.index[i]!r} ends ({out['end'].iloc[i]}) before "
            f"its onset ({out['onset'].iloc[i]})"
        )
    return out


def phase_labels(time: np.ndarray, onset: float, end: float, reach: str = "reach") -> np.ndarray:
    """rest before the onset, `reach` for onset <= time <= end (the source's rule), transport after."""
    time = np.asarray(time, dtype=float)
    return np.where(time < onset, PHASES[0], np.where(time <= end, reach, PHASES[2])).astype(object)


def label_reach_to_grasp(
    dataset: Dataset | str | os.PathLike,
    onset_end: str | os.PathLike,
    out: str | os.PathLike,
    *,
    sized: bool = False,
    overwrite: bool = False,
) -> Dataset:
    """A labelled copy of an imported Reach-to-Grasp dataset (see the module docstring)."""
    check_output(out, overwrite, DATASET)
    ds = dataset if isinstance(dataset, Dataset) else read_dataset(dataset, require_labels=False)
    table = read_onset_end(onset_end)
    tables, meta = {}, {}
    for rid in ds.recording_ids:
        m = MOVEMENT.fullmatch(rid)
        if m is None:
            raise ReachToGraspError(
                f"recording {rid!r} of {ds.path}: not a Reach-to-Grasp movement name "
                f"'P<participant>_<S|M|L>_<take>' (the file name gives the cube)"
            )
        if rid not in table.index:
            raise ReachToGraspError(f"{onset_end}: no row for recording {rid!r} (Movement '{rid}.csv')")
        rec = ds.recordings[rid]
        participant = m["participant"]
        if rec.operator and rec.operator != participant:
            raise ReachToGraspError(
                f"recording {rid!r}: operator {rec.operator!r} is not its participant {participant!r}"
            )
        onset, end = (float(table.at[rid, k]) for k in ("onset", "end"))
        t = rec.table["time"].to_numpy(dtype=float)
        labels = phase_labels(t, onset, end, f"reach_{m['cube']}" if sized else "reach")
        n_reach = int(((t >= onset) & (t <= end)).sum())
        if n_reach == 0:
            raise ReachToGraspError(
                f"{onset_end}: line {table.at[rid, 'line']}: the reach of {rid!r} ({onset} to "
                f"{end} s) holds no frame of the recording ({t[0]} to {t[-1]} s)"
            )
        tables[rid] = rec.table.assign(label=labels, operator=participant)
        meta[rid] = {
            "participant": participant,
            "cube": m["cube"],
            "cube_size_cm": CUBE_SIZE_CM[m["cube"]],
            "take": int(m["take"]),
            "rtg_onset_s": onset,
            "rtg_end_s": end,
            "reach_frames": n_reach,
        }
    used = set(ds.recording_ids)
    extra = {
        "labeller": TASK,
        "onset_end": str(Path(onset_end).resolve()),
        "label_rule": (
            "rest: time < onset; reach: onset <= time <= end (the source's rule); transport: time > end"
            + ("; the reach named after the cube: reach_S / reach_M / reach_L" if sized else "")
        ),
        "background": "none: rest and transport are phases of the movement, scored like the reach",
        "operator": "participant (P1 ...), from the file name: --split operator is leave-one-participant-out",
        "onset_end_rows_unused": int(sum(1 for mv in table.index if mv not in used)),
        "recordings": meta,
        "import": ds.manifest.extra,
    }
    return write_dataset(
        out,
        task=f"{TASK}_sized" if sized else TASK,
        classes=classes(sized),
        fps=ds.manifest.fps,
        groups=ds.manifest.groups,
        tables=tables,
        image_size=ds.manifest.image_size,
        description=(
            f"Reach-to-Grasp ({len(tables)} movements), labelled "
            f"{' / '.join(classes(sized))} from {Path(onset_end).name}; " + ds.manifest.description
        ),
        extra=extra,
        overwrite=overwrite,
    )

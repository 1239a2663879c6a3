"""Read a CSV of OpenPose COCO-18 joints with one class label per row, and import it as a dataset.

The layout is the one of the public "stand / walk / squat / wave" training data
(LZQthePlane/Online-Realtime-Action-Recognition-based-on-OpenPose, Action/training/data.csv)::

    nose_x,nose_y,neck_x,neck_y,Rshoulder_x,...,Rwrist_x,RWrist_y,...,LEar_x,LEar_y,class
    0.55,0.46,0.54,0.52,...,stand

Documented choices
- Header names are matched to skeleton.COCO18_JOINTS by name, not position: case,
  separators and "right"/"left" spelled out are ignored (``Rwrist_x``, ``RWrist_y``,
  ``right_wrist.x`` all mean r_wrist). The label column is ``class``, ``label`` or ``action``.
- Coordinates are normalised to [0, 1] in the file; ``image_size`` = (width, height)
  scales them to pixels (the default (1, 1) keeps them normalised, and the manifest says so).
- A joint is missing when BOTH x and y are 0 (OpenPose writes 0,0 for a joint it did not
  find); it becomes NaN in x and y. A single 0 is a real coordinate on the image border.
  With the file's 2 decimals a joint within 0.005 of the top-left corner is
  indistinguishable from a missing one; that ambiguity is the source's.
- The file has no recordings, only rows in time order grouped by class. The importer cuts
  every run of one class into contiguous blocks of ``block_frames`` rows, each a
  recording (``<class>_<k>``), so splits by whole recording are possible. A remainder
  shorter than half a block is merged into the run's last block, so no recording is too
  short for a window model; blocks never span two runs. The frame number is the row's
  position in the file (file line = frame + 2), so every frame can be traced back.
- The source records neither frame rate nor operator: ``fps`` must be given, and the
  operator is "" (unknown).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.dataset import Dataset, frame_table, to_safe_name, write_dataset
from ..core.errors import HarError
from ..core.features import POSE2D, pose2d_columns
from ..core.outputs import DATASET, check_output
from ..core.skeleton import COCO18_JOINTS

TASK = "coco18_csv"
LABEL_HEADERS = ("class", "label", "action")


class Coco18CsvError(HarError, ValueError):
    """The CSV is malformed; the message names the file and the header or line."""


def _key(name: str) -> str:
    """'RShoulder', 'r_shoulder', 'Right-Shoulder' -> 'rshoulder'."""
    k = re.sub(r"[^a-z0-9]", "", name.lower())
    return re.sub(r"^(right|left)", lambda m: m[1][0], k)


_JOINT_KEYS = {_key(j): j for j in COCO18_JOINTS}


def map_header(header: list[str], source: str = "CSV") -> tuple[dict[str, int], int]:
    """({'pose2d.<joint>.<axis>': column index}, label column index) for a CSV header."""
    coords: dict[str, int] = {}
    label_at: int | None = None
    for i, raw in enumerate(header):
        name = raw.strip()
        if _key(name) in LABEL_HEADERS:
            if label_at is not None:
                raise Coco18CsvError(f"{source}: two label columns, {header[label_at]!r} and {raw!r}")
            label_at = i
            continue
        m = re.fullmatch(r"(.+?)[\s_.\-]+([xXyY])", name)
        joint = _JOINT_KEYS.get(_key(m[1])) if m else None
        if joint is None:
            raise Coco18CsvError(
                f"{source}: header {raw!r} (column {i + 1}) is not a COCO-18 joint coordinate "
                f"'<joint>_x'/'<joint>_y' nor a label column {list(LABEL_HEADERS)}"
            )
        col = f"{POSE2D}.{joint}.{m[2].lower()}"
        if col in coords:
            raise Coco18CsvError(f"{source}: headers {header[coords[col]]!r} and {raw!r} both mean {col}")
        coords[col] = i
    missing = [c for c in pose2d_columns() if c not in coords]
    if missing:
        raise Coco18CsvError(f"{source}: no column for {missing[:4]}{' ...' if len(missing) > 4 else ''}")
    if label_at is None:
        raise Coco18CsvError(f"{source}: no label column (one of {list(LABEL_HEADERS)})")
    return coords, label_at


def read_coco18_csv(path: str | os.PathLike, image_size: tuple[float, float] = (1, 1)) -> pd.DataFrame:
    """The file's frames: columns pose2d_columns() (scaled by image_size, NaN = missing) and 'label'.

    The index is the file line number (header = line 1), named 'line'.
    """
    path = Path(path)
    width, height = _check_size(image_size)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as e:
        raise Coco18CsvError(f"{path}: not UTF-8 text ({e})") from e
    while lines and not lines[-1].strip():
        lines.pop()
    if len(lines) < 2:
        raise Coco18CsvError(f"{path}: no data rows below the header")
    header = lines[0].split(",")
    coords, label_at = map_header(header, str(path))
    rows = pd.Series(lines[1:], index=pd.RangeIndex(2, len(lines) + 1, name="line"))
    n_fields = rows.str.count(",") + 1
    bad = n_fields != len(header)
    if bad.any():
        line = int(rows.index[np.argmax(bad.to_numpy())])
        raise Coco18CsvError(f"{path}: line {line} has {n_fields[line]} fields, the header has {len(header)}")
    cells = rows.str.split(",", expand=True)

    out = pd.DataFrame(index=rows.index)
    for col in pose2d_columns():
        text = cells[coords[col]].str.strip()
        values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)
        # 'nan' and 'inf' parse as numbers but are not coordinates; missing joints are written as 0
        for bad, what in (
            (~np.isfinite(values), "not a number"),
            ((values < 0) | (values > 1), "outside [0, 1] (coordinates must be normalised)"),
        ):
            if bad.any():
                i = int(np.argmax(bad))
                raise Coco18CsvError(
                    f"{path}: line {rows.index[i]}: column {header[coords[col]]!r} value {text.iloc[i]!r} is {what}"
                )
        out[col] = values
    labels = cells[label_at].str.strip()
    empty = (labels == "").to_numpy()
    if empty.any():
        raise Coco18CsvError(f"{path}: line {rows.index[int(np.argmax(empty))]}: empty label")

    xy = out.to_numpy().reshape(len(out), len(COCO18_JOINTS), 2)
    xy[(xy == 0).all(axis=2)] = np.nan
    xy *= np.array([width, height])
    out[:] = xy.reshape(len(out), -1)
    out["label"] = labels.astype(object)
    return out


def import_coco18_csv(
    path: str | os.PathLike,
    out: str | os.PathLike,
    block_frames: int = 100,
    *,
    fps: float,
    image_size: tuple[float, float] = (1, 1),
    overwrite: bool = False,
) -> Dataset:
    """Import the CSV as a dataset (group pose2d only, task 'coco18_csv'), one recording per block."""
    if isinstance(block_frames, bool) or not isinstance(block_frames, (int, np.integer)) or block_frames < 1:
        raise ValueError(f"block_frames must be a positive integer, got {block_frames!r}")
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    check_output(out, overwrite, DATASET)
    table = read_coco18_csv(path, image_size)
    labels = table["label"].to_numpy()
    frames = table.index.to_numpy() - 2
    blocks = block_ids(labels, block_frames)
    starts = np.flatnonzero(np.r_[True, blocks[1:] != blocks[:-1]])
    ends = np.r_[starts[1:], len(labels)]
    cols = pose2d_columns()
    values = table[cols].to_numpy()
    tables, per_class = {}, {}
    for s, e in zip(starts, ends):
        label = labels[s]
        k = per_class[label] = per_class.get(label, -1) + 1
        rid = to_safe_name(f"{label}_{k:03d}")  # a label such as "wave hand" makes no safe id as it is
        tables[rid] = frame_table(rid, "", frames[s:e], fps, dict(zip(cols, values[s:e].T)), labels[s:e])
    width, height = _check_size(image_size)
    normalised = (width, height) == (1, 1)
    return write_dataset(
        out,
        task=TASK,
        classes=list(pd.unique(labels)),
        fps=fps,
        groups={POSE2D: cols},
        tables=tables,
        image_size=[width, height],
        description=(
            f"OpenPose COCO-18 joints from {Path(path).name}, cut into blocks of {block_frames} rows per "
            f"class run" + ("; coordinates normalised to [0, 1]" if normalised else "")
        ),
        extra={
            "importer": TASK,
            "source": str(Path(path).resolve()),
            "block_frames": int(block_frames),
            "frame_to_line": "line = frame + 2",
            "missing_rule": "x == 0 and y == 0 -> NaN",
        },
        overwrite=overwrite,
    )


def block_ids(labels: np.ndarray, block_frames: int) -> np.ndarray:
    """Block number of every row: runs of equal labels cut into `block_frames` rows, short tail merged.

    A tail shorter than half a block joins the run's last block (a run shorter than half a
    block is one block of its own).
    """
    labels = np.asarray(labels)
    n = len(labels)
    run = np.r_[0, np.cumsum(labels[1:] != labels[:-1])]
    run_start = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    run_len = np.diff(np.r_[run_start, n])
    full, tail = np.divmod(run_len, block_frames)
    n_blocks = np.maximum(full + (2 * tail >= block_frames), 1)
    pos = np.arange(n) - run_start[run]
    block_in_run = np.minimum(pos // block_frames, n_blocks[run] - 1)
    first_block = np.r_[0, np.cumsum(n_blocks)[:-1]]
    return first_block[run] + block_in_run


def _check_size(image_size: tuple[float, float]) -> tuple[float, float]:
    try:
        width, height = (float(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (width, height), got {image_size!r}") from None
    if not (width > 0 and height > 0 and np.isfinite(width) and np.isfinite(height)):
        raise ValueError(f"image_size must be two positive numbers, got {image_size!r}")
    return (int(width) if width.is_integer() else width), (int(height) if height.is_integer() else height)

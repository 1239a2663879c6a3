"""Import pose CSVs, one file per recording, as a dataset: the layout pose tools and people's own scripts write.

    Time,Neck.x,Neck.y,Neck.prob,RShoulder.x,...,MidHip.x,...,RPalmBase.x,RThumb1CMC.x,...,LPinky4FingerTip.prob
    0,165.11592,20.477434,0.76054573,...

(e.g. ``../shared/data/reach_to_grasp``: OpenPose body and hands of people reaching for a cube.)

Documented choices (the manifest repeats the ones that shape the data)
- Columns are ``<joint>.x``, ``<joint>.y`` and optionally ``<joint>.prob`` (or ``_x``/``_y``/``_prob``;
  ``conf``, ``confidence``, ``score`` for the confidence). One file uses one spelling: a header mixing
  ``.x`` and ``_x`` is refused, it is more likely two headers pasted together than a choice. Either every
  joint has a confidence column or none has (then a found joint has confidence 1).
- Joints are matched by name (case, separators, "Right"/"R" ignored): COCO-18 body joints go to
  ``pose2d``/``pose2d_conf`` (joints the files do not have are NaN with confidence 0, and listed); hand
  points to ``hands2d``/``hands2d_conf`` in OpenPose's 21-point hand order, which MediaPipe Hands shares
  (``RThumb1CMC``, ``right_thumb_cmc`` and ``RThumbCMC`` are all r_thumb_cmc; see skeleton.HAND21_POINTS).
  Other joints (BODY_25's MidHip, the feet) are kept in ``pose2d_extra``/``pose2d_extra_conf`` under their
  own name in snake_case (``extra_joints="keep"``, the default: MidHip is the only hip point some layouts
  have, and centring needs it), or dropped with ``extra_joints="drop"``; the manifest says which.
- A confidence must be in [0, 1]; OpenPose's hand confidences overshoot it a little (heat-map values,
  -0.0002 to 1.09 in reach_to_grasp), so values within 0.5 of it are clipped into it and counted in the
  manifest; values further out (percent?) are refused.
- ``x == 0 and y == 0`` is a joint the estimator did not find (OpenPose writes ``0, 0, 0``): NaN in x and
  y, confidence 0, never a joint at the image corner. A file in which no joint is ever found is refused.
- An optional ``time`` column (``Time``, ``timestamp``, ``t``; seconds) keeps each frame's own time stamp:
  intervals vary in real recordings. The dataset's ``fps`` is then measured, 1 / the median interval over
  all files, and the manifest says so. A time stamp that does not increase is an error naming file, line
  and value; ``time_faults="drop"`` drops such rows instead (a repeated last stamp, a stamp from another
  clock) and lists every dropped line in the manifest. Without a time column ``fps`` must be given.
- ``frame`` is the row's position in its file (line = frame + 2), so a dropped row leaves a gap in the
  frame numbers and every frame can be traced back to its line.
- ``.csv.gz`` is read as it is; a folder is searched recursively for ``*.csv`` and ``*.csv.gz``. The
  recording id is the file name without its suffixes; the operator comes from ``operator_regex`` (one
  group) searched in that id, e.g. ``^(P\\d+)_`` for participant P3 of ``P3_S_07``.
- The recordings are unlabelled (a label step, such as reach_to_grasp.py's, writes a labelled copy).
"""

from __future__ import annotations

import os
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.dataset import Dataset, frame_table, to_safe_name, write_dataset
from ..core.errors import HarError
from ..core.features import (
    HANDS2D,
    HANDS2D_CONF,
    POSE2D,
    POSE2D_CONF,
    POSE2D_EXTRA,
    POSE2D_EXTRA_CONF,
    hands2d_columns,
    hands2d_conf_columns,
    pose2d_columns,
    pose2d_conf_columns,
)
from ..core.outputs import DATASET, check_output
from ..core.skeleton import COCO18_JOINTS, HAND21_POINTS, HAND_FINGER_PARTS, HAND_FINGERS, HAND_JOINTS, HAND_SIDES
from .coco18_csv import _JOINT_KEYS as COCO18_KEYS
from .coco18_csv import _key
from .tas import _operator_pattern

TASK = "pose_csv"
TIME_HEADERS = ("time", "timestamp", "t", "times")
CONF_AXES = ("prob", "conf", "confidence", "score")
SUFFIXES = (".csv", ".csv.gz")
EXTRA_JOINTS = ("keep", "drop")
# OpenPose's confidence is a heat-map peak and overshoots [0, 1] a little (hand points in reach_to_grasp:
# -0.0002 to 1.09): clipped into [0, 1] and counted. Beyond this margin it is another scale (percent?), refused.
CONF_OVERSHOOT = 0.5
TIME_FAULTS = ("error", "drop")
_COLUMN = re.compile(r"(?P<joint>.+)(?P<sep>[._])(?P<axis>x|y|" + "|".join(CONF_AXES) + r")", re.IGNORECASE)


class PoseCsvError(HarError, ValueError):
    """A pose CSV is malformed; the message names the file and the line, column or joint."""


# ----------------------------------------------------------------------------- joint names


def _hand_aliases() -> dict[str, str]:
    """Every spelling key (see coco18_csv._key) of a hand point -> its name in skeleton.HAND_JOINTS."""
    finger_names = {
        "thumb": ("thumb",),
        "index": ("index", "indexfinger"),
        "middle": ("middle", "middlefinger"),
        "ring": ("ring", "ringfinger"),
        "pinky": ("pinky", "pinkyfinger", "little", "littlefinger"),
    }
    part_names = {"mcp": ("mcp", "knuckles", "knuckle"), "tip": ("tip", "fingertip")}
    out = {}
    for side in HAND_SIDES:
        for hand in ("", "hand"):
            for alias in ("palmbase", "palm", "handwrist", "wrist0", "0"):
                if alias != "handwrist" or hand == "":
                    out[f"{side}{hand}{alias}"] = f"{side}_{HAND21_POINTS[0]}"
            for finger in HAND_FINGERS:
                for k, part in enumerate(HAND_FINGER_PARTS[finger], start=1):
                    for fname in finger_names[finger]:
                        for pname in part_names.get(part, (part,)):
                            for spelled in (f"{k}{pname}", pname, f"{k}"):
                                out[f"{side}{hand}{fname}{spelled}"] = f"{side}_{finger}_{part}"
    return out


HAND_KEYS = _hand_aliases()


def snake_case(name: str) -> str:
    """'MidHip' -> 'mid_hip', 'RBigToe' -> 'r_big_toe', 'mid hip' -> 'mid_hip' (an extra joint's name)."""
    s = re.sub(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", "_", name.strip())
    return re.sub(r"[^a-z0-9]+", "_", s.lower()).strip("_")


@dataclass(frozen=True)
class JointColumns:
    """Where one joint's values are in a file: its kind (pose2d, hands2d or extra), name and column indices."""

    kind: str
    name: str
    source: str  # the joint's name as the header spells it
    x: int
    y: int
    conf: int | None


@dataclass
class PoseHeader:
    joints: list[JointColumns]
    time: int | None
    spelling: str  # "." or "_"

    def names(self, kind: str) -> list[str]:
        return [j.name for j in self.joints if j.kind == kind]


def parse_header(header: list[str], source: str = "CSV") -> PoseHeader:
    """Map a header to joints; PoseCsvError naming `source` and the column for anything it cannot place."""
    time_at = None
    found: dict[str, dict[str, tuple[int, str]]] = {}  # joint as spelled -> {axis: (column, header)}
    first_sep: tuple[str, str] | None = None
    for i, raw in enumerate(header):
        name = raw.strip()
        if name.lower() in TIME_HEADERS:
            if time_at is not None:
                raise PoseCsvError(
                    f"{source}: two time columns, {header[time_at]!r} (column {time_at + 1}) and "
                    f"{raw!r} (column {i + 1})"
                )
            time_at = i
            continue
        m = _COLUMN.fullmatch(name)
        if m is None:
            raise PoseCsvError(
                f"{source}: column {i + 1} {raw!r} is neither a time column {list(TIME_HEADERS)} nor "
                f"a joint coordinate '<joint>.x', '<joint>.y', '<joint>.prob' (or '_x', '_y', '_prob'); "
                f"is this a pose CSV? (pass the pose files, or folders holding only them)"
            )
        if first_sep is None:
            first_sep = (m["sep"], name)
        elif m["sep"] != first_sep[0]:
            raise PoseCsvError(
                f"{source}: column {i + 1} {raw!r} spells its axis with {m['sep']!r} but column "
                f"{first_sep[1]!r} with {first_sep[0]!r}; one file uses one spelling ('.x' or '_x')"
            )
        axis = m["axis"].lower()
        axis = "conf" if axis in CONF_AXES else axis
        cols = found.setdefault(m["joint"], {})
        if axis in cols:
            raise PoseCsvError(
                f"{source}: columns {cols[axis][1]!r} and {raw!r} (columns {cols[axis][0] + 1} and "
                f"{i + 1}) are both the {axis} of joint {m['joint']!r}"
            )
        cols[axis] = (i, raw)
    if not found:
        raise PoseCsvError(f"{source}: no joint columns ('<joint>.x', '<joint>.y', '<joint>.prob') in the header")
    with_conf = [j for j, c in found.items() if "conf" in c]
    joints, seen = [], {}
    for joint, cols in found.items():
        for axis in ("x", "y"):
            if axis not in cols:
                have = ", ".join(repr(h) for _, h in cols.values())
                raise PoseCsvError(f"{source}: joint {joint!r} has {have} but no {axis} column")
        if with_conf and "conf" not in cols:
            raise PoseCsvError(
                f"{source}: joint {joint!r} has no confidence column ('{joint}{first_sep[0]}prob') "
                f"but {with_conf[0]!r} has one; give every joint one or none"
            )
        key = _key(joint)
        if key in COCO18_KEYS:
            kind, name = POSE2D, COCO18_KEYS[key]
        elif key in HAND_KEYS:
            kind, name = HANDS2D, HAND_KEYS[key]
        else:
            kind, name = POSE2D_EXTRA, snake_case(joint)
            if not name:
                raise PoseCsvError(
                    f"{source}: joint name {joint!r} (column {cols['x'][0] + 1}) has no letters or digits"
                )
        if (kind, name) in seen:
            raise PoseCsvError(f"{source}: joints {seen[kind, name]!r} and {joint!r} both mean {kind}.{name}")
        seen[kind, name] = joint
        joints.append(
            JointColumns(kind, name, joint, cols["x"][0], cols["y"][0], cols["conf"][0] if "conf" in cols else None)
        )
    return PoseHeader(joints, time_at, first_sep[0])


# ----------------------------------------------------------------------------- one file


@dataclass
class PoseCsv:
    """One file's frames. xy (T, J, 2) NaN where missing, conf (T, J) 0 where missing, J in header order."""

    path: Path
    header: PoseHeader
    frames: np.ndarray
    time: np.ndarray | None
    xy: np.ndarray
    conf: np.ndarray
    dropped: list[dict] = field(default_factory=list)  # rows time_faults="drop" removed: line, time, why
    conf_clipped: int = 0  # confidences a little outside [0, 1], clipped


def read_pose_csv(path: str | os.PathLike, time_faults: str = "error") -> PoseCsv:
    """Read and check one pose CSV (plain or gzipped); PoseCsvError naming file, line and column."""
    if time_faults not in TIME_FAULTS:
        raise ValueError(f"time_faults must be one of {list(TIME_FAULTS)}, got {time_faults!r}")
    path = Path(path)
    options = {"keep_default_na": False, "skipinitialspace": True, "encoding": "utf-8-sig"}
    try:
        # the header as written: pandas renames a repeated name ('x.prob' -> 'x.prob.1'), hiding the repeat
        names = [str(c) for c in pd.read_csv(path, header=None, nrows=1, dtype=str, **options).iloc[0]]
        # numbers parsed by pandas' C parser (fast); a column with any other cell comes back as text
        table = pd.read_csv(path, **options)
    except pd.errors.EmptyDataError:
        raise PoseCsvError(f"{path}: empty file (no header)") from None
    except pd.errors.ParserError as e:  # pandas names the line: "Expected 151 fields in line 7, saw 152"
        raise PoseCsvError(f"{path}: {' '.join(str(e).split())}") from None
    except (UnicodeDecodeError, OSError, EOFError, zlib.error) as e:  # a truncated or non-gzip .gz, binary data
        raise PoseCsvError(f"{path}: not a readable CSV ({e})") from None
    header = parse_header(names, str(path))
    if len(table) == 0:
        raise PoseCsvError(f"{path}: no data rows below the header")
    table.columns = names
    values = _numbers(table, path)
    lines = np.arange(len(table)) + 2
    time = None
    keep = np.ones(len(table), dtype=bool)
    dropped = []
    if header.time is not None:
        time = values[:, header.time]
        keep, dropped = _check_time(time, lines, path, names[header.time], time_faults)
    v = values[keep]
    xy = np.stack([v[:, [j.x for j in header.joints]], v[:, [j.y for j in header.joints]]], axis=2)
    conf = v[:, [j.conf for j in header.joints]] if header.joints[0].conf is not None else np.ones(xy.shape[:2])
    bad = (conf < -CONF_OVERSHOOT) | (conf > 1 + CONF_OVERSHOOT)
    if bad.any():
        r, j = np.argwhere(bad)[0]
        col = header.joints[j].conf
        raise PoseCsvError(
            f"{path}: line {lines[keep][r]}: column {names[col]!r} = {conf[r, j]:g} is not a "
            f"confidence in [0, 1] (in percent?)"
        )
    overshoot = int(((conf < 0) | (conf > 1)).sum())
    conf = np.clip(conf, 0.0, 1.0)
    missing = (xy == 0).all(axis=2)
    if missing.all():
        raise PoseCsvError(
            f"{path}: no joint is found in any of its {len(xy)} frames (every x, y is 0): "
            f"no person in view, or not the file meant"
        )
    xy[missing] = np.nan
    conf = np.where(missing, 0.0, conf)
    return PoseCsv(path, header, lines[keep] - 2, None if time is None else time[keep], xy, conf, dropped, overshoot)


def _numbers(table: pd.DataFrame, path: Path) -> np.ndarray:
    """The cells as floats; PoseCsvError naming line and column of the first empty or non-numeric cell."""
    out = np.empty(table.shape, dtype=float)
    for i, col in enumerate(table.columns):
        cells = table.iloc[:, i]
        numeric = pd.api.types.is_numeric_dtype(cells) and not pd.api.types.is_bool_dtype(cells)
        v = (cells if numeric else pd.to_numeric(cells, errors="coerce")).to_numpy(dtype=float)
        bad = ~np.isfinite(v)  # 'nan' and 'inf' parse but are no coordinates; a missing joint is 0, 0, 0
        if bad.any():
            r = int(np.argmax(bad))
            cell = str(cells.iloc[r])
            what = "empty" if cell.strip() == "" else f"{cell!r}, not a finite number"
            raise PoseCsvError(f"{path}: line {r + 2}: column {col!r} (column {i + 1}) is {what}")
        out[:, i] = v
    return out


def _check_time(
    time: np.ndarray, lines: np.ndarray, path: Path, column: str, time_faults: str
) -> tuple[np.ndarray, list[dict]]:
    """Rows to keep: each time stamp must be later than every kept one before it."""
    latest = np.maximum.accumulate(time)
    keep = np.r_[True, time[1:] > latest[:-1]]
    if keep.all():
        return keep, []
    r = int(np.argmin(keep))
    if time_faults == "error":
        now, before = float(time[r]), float(latest[r - 1])
        how = "repeats" if now == before else "goes back from"
        raise PoseCsvError(
            f"{path}: line {lines[r]}: column {column!r}: time {now!r} {how} {before!r} "
            f"(line {lines[r] - 1}); time stamps must increase (time_faults='drop' / --time-faults "
            f"drop drops such rows and lists them in the manifest)"
        )
    dropped = [
        {
            "line": int(lines[i]),
            "time": float(time[i]),
            "why": "repeats the time stamp before it"
            if time[i] == latest[i - 1]
            else f"earlier than the latest time stamp before it ({float(latest[i - 1])})",
        }
        for i in np.flatnonzero(~keep)
    ]
    return keep, dropped


# ----------------------------------------------------------------------------- a folder of files


def find_pose_csvs(sources: list[str | os.PathLike]) -> list[Path]:
    """The CSV files of `sources` (files, or folders searched recursively), in name order."""
    files = []
    for s in sources:
        s = Path(s)
        if s.is_dir():
            found = sorted(p for p in s.rglob("*") if p.is_file() and p.name.lower().endswith(SUFFIXES))
            if not found:
                raise FileNotFoundError(f"{s}: no *.csv or *.csv.gz file in this folder or below")
            files += found
        elif s.is_file():
            files.append(s)
        else:
            raise FileNotFoundError(f"{s}: no such file or folder")
    return files


def recording_id(path: Path) -> str:
    name = path.name
    for suffix in (".csv.gz", ".csv", ".gz"):
        if name.lower().endswith(suffix):
            return to_safe_name(name[: -len(suffix)])
    return to_safe_name(path.stem)


def import_pose_csv(
    sources: list[str | os.PathLike] | str | os.PathLike,
    out: str | os.PathLike,
    *,
    task: str = TASK,
    fps: float | None = None,
    operator_regex: str | None = None,
    extra_joints: str = "keep",
    time_faults: str = "error",
    overwrite: bool = False,
) -> Dataset:
    """Import pose CSVs (one per recording) as an unlabelled dataset; see the module docstring."""
    if extra_joints not in EXTRA_JOINTS:
        raise ValueError(f"extra_joints must be one of {list(EXTRA_JOINTS)}, got {extra_joints!r}")
    if fps is not None and (isinstance(fps, bool) or not np.isfinite(fps) or fps <= 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    check_output(out, overwrite, DATASET)
    pattern = _operator_pattern(operator_regex)
    sources = [sources] if isinstance(sources, (str, os.PathLike)) else list(sources)
    files = find_pose_csvs(sources)
    ids: dict[str, Path] = {}
    for f in files:
        rid = recording_id(f)
        if rid in ids:
            raise PoseCsvError(f"{f} and {ids[rid]} would both be recording {rid!r}; import them separately")
        ids[rid] = f
    reads = [read_pose_csv(f, time_faults) for f in files]

    first = reads[0]
    layout = {(j.kind, j.name) for j in first.header.joints}
    for r in reads[1:]:
        other = {(j.kind, j.name) for j in r.header.joints}
        if other != layout:
            lacks, more = sorted(layout - other), sorted(other - layout)
            raise PoseCsvError(
                f"{r.path}: its joints differ from {first.path}'s: "
                + "; ".join(
                    s
                    for s in (
                        f"lacks {[f'{k}.{n}' for k, n in lacks][:5]}" if lacks else "",
                        f"has {[f'{k}.{n}' for k, n in more][:5]} more" if more else "",
                    )
                    if s
                )
            )
        if (r.time is None) != (first.time is None):
            raise PoseCsvError(
                f"{r.path}: {'has no' if r.time is None else 'has a'} time column, "
                f"{first.path} {'has one' if r.time is None else 'has none'}"
            )
    timed = first.time is not None
    if not timed and fps is None:
        raise ValueError(
            f"{first.path}: the files have no time column, so their frame rate is unknown; pass fps "
            f"(--fps, the rate they were recorded at)"
        )
    intervals = np.concatenate([np.diff(r.time) for r in reads]) if timed else np.array([])
    if timed and len(intervals) == 0:
        raise PoseCsvError(f"{first.path}: one frame per file: no interval to measure the frame rate from")
    measured = float(1.0 / np.median(intervals)) if timed else None

    extras = first.header.names(POSE2D_EXTRA) if extra_joints == "keep" else []
    groups = {POSE2D: pose2d_columns(), POSE2D_CONF: pose2d_conf_columns()}
    hands = bool(first.header.names(HANDS2D))
    if hands:
        groups.update({HANDS2D: hands2d_columns(), HANDS2D_CONF: hands2d_conf_columns()})
    if extras:
        groups.update(
            {
                POSE2D_EXTRA: [f"{POSE2D_EXTRA}.{n}.{a}" for n in extras for a in ("x", "y")],
                POSE2D_EXTRA_CONF: [f"{POSE2D_EXTRA_CONF}.{n}" for n in extras],
            }
        )

    tables, dropped, missing_values, n_values = {}, {}, 0, 0
    for rid, r in zip(ids, reads, strict=True):
        features = _features(r, groups)
        operator = _operator_of(rid, pattern, operator_regex, r.path)
        tables[rid] = frame_table(rid, operator, r.frames, fps or measured, features, time=r.time)
        if r.dropped:
            dropped[rid] = r.dropped
        missing_values += int(np.isnan(r.xy).any(axis=2).sum())
        n_values += r.xy.shape[0] * r.xy.shape[1]

    found = {kind: first.header.names(kind) for kind in (POSE2D, HANDS2D)}
    absent_body = [j for j in COCO18_JOINTS if j not in found[POSE2D]]
    absent_hand = [j for j in HAND_JOINTS if j not in found[HANDS2D]] if hands else []
    rate = measured if timed and fps is None else fps
    extra = {
        "importer": TASK,
        "sources": [str(Path(s).resolve()) for s in sources],
        "files": len(files),
        "pose2d_units": "as in the files (pixels for OpenPose)",
        "missing_rule": "x == 0 and y == 0 -> NaN in x and y, confidence 0",
        # of the (frame, joint) pairs of the joints the files hold: how often the estimator missed
        "missing_joint_fraction": round(missing_values / n_values, 6),
        "joints": {
            j.source: f"{j.kind}.{j.name}" if j.kind != POSE2D_EXTRA or extras else "dropped"
            for j in first.header.joints
        },
        "absent_coco18_joints": absent_body,
        "absent_hand_points": absent_hand,
        "absent_rule": "a joint the files lack: NaN in x and y, confidence 0 in every frame",
        "extra_joints": (
            f"kept in {POSE2D_EXTRA}/{POSE2D_EXTRA_CONF} (not in COCO-18): {extras}"
            if extras
            else f"dropped (not in COCO-18): {first.header.names(POSE2D_EXTRA)}"
            if first.header.names(POSE2D_EXTRA)
            else "none"
        ),
        "confidence": (
            f"the files' confidence columns; {sum(r.conf_clipped for r in reads)} values within "
            f"{CONF_OVERSHOOT} outside [0, 1] clipped into it (OpenPose's heat-map values overshoot)"
            if first.header.joints[0].conf is not None
            else "no confidence columns in the files: 1 where a joint is found, 0 where missing"
        ),
        "frame_to_line": "line = frame + 2 (the row's position in its file)",
        "operator_regex": operator_regex or "",
    }
    if timed:
        extra["time"] = {
            "column": "the files' time column, seconds, kept as each frame's time stamp",
            "fps": (
                "measured: 1 / median frame interval over all files"
                if fps is None
                else "given (the files' time column is kept as each frame's time)"
            ),
            "fps_measured": round(measured, 4),
            "interval_s": {
                "min": float(intervals.min()),
                "median": float(np.median(intervals)),
                "max": float(intervals.max()),
            },
            "time_faults": time_faults,
            "dropped_rows": dropped,
            "n_dropped_rows": sum(len(d) for d in dropped.values()),
        }
    else:
        extra["time"] = {"column": "none: time = frame / fps", "fps": "given"}
    names = ", ".join(k for k in (POSE2D, HANDS2D if hands else "", POSE2D_EXTRA if extras else "") if k)
    description = f"pose CSVs ({len(files)} files) -> {names}; " + (
        f"fps {rate:.2f} measured from the time stamps" if timed and fps is None else f"fps {rate} given"
    )
    return write_dataset(
        out,
        task=task,
        classes=[],
        fps=rate,
        groups=groups,
        tables=tables,
        description=description,
        extra=extra,
        overwrite=overwrite,
    )


def _features(r: PoseCsv, groups: dict[str, list[str]]) -> dict[str, np.ndarray]:
    """{column: values} for every column of `groups`: NaN / confidence 0 for a joint the file lacks."""
    n = len(r.frames)
    index = {(j.kind, j.name): i for i, j in enumerate(r.header.joints)}
    out = {}
    for group, cols in groups.items():
        conf = group.endswith("_conf")
        kind = group.removesuffix("_conf")
        for col in cols:
            parts = col.split(".")
            i = index.get((kind, parts[1]))
            if conf:
                out[col] = r.conf[:, i] if i is not None else np.zeros(n)
            else:
                out[col] = r.xy[:, i, "xy".index(parts[2])] if i is not None else np.full(n, np.nan)
    return out


def _operator_of(rid: str, pattern: re.Pattern | None, source: str | None, path: Path) -> str:
    if pattern is None:
        return ""
    m = pattern.search(rid)
    op = (m.group("operator") if "operator" in pattern.groupindex else m.group(1)) if m else None
    if not op:
        raise PoseCsvError(
            f"{path}: recording id {rid!r} does not match operator_regex {source!r} (or matches an empty operator)"
        )
    return op

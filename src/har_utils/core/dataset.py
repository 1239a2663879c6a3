"""The labelled per-frame dataset: a folder of Parquet feature tables plus a manifest.

Layout on disk::

    <dataset>/manifest.yaml            task, classes in order, fps, feature groups, recordings
    <dataset>/recordings/<id>.parquet  one row per frame: recording, operator, frame, time,
                                       label, then the feature columns of every group

Every step that produces a dataset writes it through `write_dataset`, which builds
the folder under a temporary name and renames it into place, so a crash never
leaves a half-written dataset that looks complete. `read_dataset` validates
everything and names the file, column and frame of the first problem it finds.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from .atomic import atomic_dir
from .features import (
    NAN_ALLOWED_GROUPS,
    OBJECTS,
    POSE2D_CONF,
    group_of,
    resolve_feature_set,
)

FORMAT = "har-dataset/1"
MANIFEST = "manifest.yaml"
META_COLUMNS = ("recording", "operator", "frame", "time", "label")


class DatasetError(ValueError):
    """A dataset on disk is malformed; the message names file, column and frame."""


@dataclass
class RecordingInfo:
    id: str
    operator: str
    file: str
    frames: int


@dataclass
class Manifest:
    task: str
    classes: list[str]
    fps: float
    groups: dict[str, list[str]]
    recordings: list[RecordingInfo]
    image_size: list[int] | None = None      # [width, height] of the colour image the joints refer to
    simulated: bool = False
    description: str = ""
    splits: dict[str, dict[str, list[str]]] = field(default_factory=dict)  # e.g. {"tas:1": {"train": [...], "test": [...]}}
    extra: dict = field(default_factory=dict)  # provenance: generator seed, source folder, thresholds, ...
    format: str = FORMAT

    def to_dict(self) -> dict:
        d = asdict(self)
        d["recordings"] = [asdict(r) for r in self.recordings]
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = MANIFEST) -> "Manifest":
        if not isinstance(d, dict):
            raise DatasetError(f"{source}: expected a mapping, got {type(d).__name__}")
        if d.get("format") != FORMAT:
            raise DatasetError(f"{source}: field 'format' is {d.get('format')!r}, expected {FORMAT!r}")
        for key in ("task", "classes", "fps", "groups", "recordings"):
            if key not in d:
                raise DatasetError(f"{source}: missing field {key!r}")
        try:
            recs = [RecordingInfo(id=str(r["id"]), operator=str(r.get("operator", "")), file=str(r["file"]),
                                  frames=int(r["frames"])) for r in d["recordings"]]
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{source}: field 'recordings' entry is malformed ({e!r})") from None
        known = {f.name for f in cls.__dataclass_fields__.values()}
        unknown = sorted(set(d) - known)
        if unknown:
            raise DatasetError(f"{source}: unknown fields {unknown}")
        kw = {k: v for k, v in d.items() if k != "recordings"}
        m = cls(recordings=recs, **kw)
        if len(set(m.classes)) != len(m.classes):
            raise DatasetError(f"{source}: field 'classes' has duplicates: {m.classes}")
        ids = [r.id for r in recs]
        if len(set(ids)) != len(ids):
            raise DatasetError(f"{source}: duplicate recording ids in 'recordings'")
        return m

    @property
    def feature_columns(self) -> list[str]:
        return [c for cols in self.groups.values() for c in cols]


@dataclass
class Recording:
    """One recording's feature table (a DataFrame with the columns named above)."""
    id: str
    operator: str
    table: pd.DataFrame

    def __len__(self) -> int:
        return len(self.table)

    @property
    def frames(self) -> np.ndarray:
        return self.table["frame"].to_numpy()

    def matrix(self, columns: list[str]) -> np.ndarray:
        """(T, F) float32 feature matrix in the given column order; NaN stays NaN."""
        return self.table[columns].to_numpy(dtype=np.float32, na_value=np.nan)

    def label_ids(self, classes: list[str]) -> np.ndarray:
        """(T,) int64 class indices into `classes`."""
        index = {c: i for i, c in enumerate(classes)}
        ids = self.table["label"].map(index)
        if ids.isna().any():
            i = int(np.argmax(ids.isna().to_numpy()))
            raise DatasetError(f"recording {self.id!r}: label {self.table['label'].iloc[i]!r} at frame "
                               f"{self.table['frame'].iloc[i]} is not one of {classes}")
        return ids.to_numpy(dtype=np.int64)


class Dataset:
    def __init__(self, path: Path | None, manifest: Manifest, recordings: dict[str, Recording],
                 fingerprint: str = ""):
        self.path = Path(path) if path is not None else None
        self.manifest = manifest
        self.recordings = recordings
        self.fingerprint = fingerprint

    @property
    def classes(self) -> list[str]:
        return self.manifest.classes

    @property
    def task(self) -> str:
        return self.manifest.task

    @property
    def recording_ids(self) -> list[str]:
        return [r.id for r in self.manifest.recordings]

    def operator_of(self, rec_id: str) -> str:
        return self.recordings[rec_id].operator

    def feature_groups(self, feature_set) -> dict[str, list[str]]:
        """{group: columns} for a feature-set name such as '3d' (see features.FEATURE_SETS)."""
        return resolve_feature_set(feature_set, self.manifest.groups)

    def n_frames(self) -> int:
        return sum(len(r) for r in self.recordings.values())

    def __repr__(self) -> str:
        return (f"Dataset(task={self.task!r}, classes={len(self.classes)}, recordings={len(self.recordings)}, "
                f"frames={self.n_frames()}, groups={ {g: len(c) for g, c in self.manifest.groups.items()} })")


# ----------------------------------------------------------------------------- reading

def read_dataset(path: str | os.PathLike, require_labels: bool = True) -> Dataset:
    """Load and validate a dataset folder. Raises DatasetError naming file, column and frame."""
    root = Path(path)
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise DatasetError(f"{mpath}: no manifest (is {root} a dataset folder written by har_utils?)")
    try:
        raw = yaml.safe_load(mpath.read_text())
    except yaml.YAMLError as e:
        raise DatasetError(f"{mpath}: not valid YAML ({e})") from None
    manifest = Manifest.from_dict(raw, source=str(mpath))
    digest = hashlib.sha256(json.dumps(manifest.to_dict(), sort_keys=True, default=str).encode())
    recordings = {}
    for info in manifest.recordings:
        fpath = root / info.file
        if not fpath.is_file():
            raise DatasetError(f"{fpath}: recording {info.id!r} listed in {mpath} is missing")
        blob = fpath.read_bytes()
        digest.update(hashlib.sha256(blob).digest())
        try:
            table = pd.read_parquet(fpath)
        except Exception as e:  # pyarrow raises several types for corrupt files
            raise DatasetError(f"{fpath}: not a readable Parquet file ({e})") from None
        validate_table(table, manifest, info, source=str(fpath), require_labels=require_labels)
        recordings[info.id] = Recording(info.id, info.operator, table)
    return Dataset(root, manifest, recordings, fingerprint=digest.hexdigest()[:16])


def validate_table(table: pd.DataFrame, manifest: Manifest, info: RecordingInfo, source: str,
                   require_labels: bool = True) -> None:
    cols = list(table.columns)
    for c in META_COLUMNS:
        if c not in cols:
            raise DatasetError(f"{source}: missing column {c!r}")
    expected = set(manifest.feature_columns)
    missing = [c for c in manifest.feature_columns if c not in cols]
    if missing:
        raise DatasetError(f"{source}: missing feature columns {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    unknown = [c for c in cols if c not in expected and c not in META_COLUMNS]
    if unknown:
        raise DatasetError(f"{source}: unknown columns {unknown[:5]} (not in any group of the manifest)")
    if len(table) != info.frames:
        raise DatasetError(f"{source}: has {len(table)} rows but the manifest says recording {info.id!r} "
                           f"has {info.frames} frames")
    if len(table) == 0:
        raise DatasetError(f"{source}: recording {info.id!r} has no frames")
    bad_rec = table["recording"].astype(str) != info.id
    if bad_rec.any():
        i = int(np.argmax(bad_rec.to_numpy()))
        raise DatasetError(f"{source}: column 'recording' is {table['recording'].iloc[i]!r} at frame "
                           f"{table['frame'].iloc[i]}, expected {info.id!r}")
    frames = table["frame"].to_numpy()
    if not np.issubdtype(frames.dtype, np.integer):
        raise DatasetError(f"{source}: column 'frame' must be integer, got {frames.dtype}")
    steps = np.diff(frames)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0)) + 1
        raise DatasetError(f"{source}: column 'frame' is not increasing at row {i} (frame {frames[i - 1]} "
                           f"then {frames[i]})")
    time = table["time"].to_numpy(dtype=float)
    if np.isnan(time).any() or (np.diff(time) < 0).any():
        i = int(np.argmax(np.isnan(time))) if np.isnan(time).any() else int(np.argmax(np.diff(time) < 0)) + 1
        raise DatasetError(f"{source}: column 'time' is NaN or decreasing at frame {frames[i]}")
    for c in manifest.feature_columns:
        s = table[c]
        if not pd.api.types.is_numeric_dtype(s):
            raise DatasetError(f"{source}: column {c!r} is not numeric ({s.dtype})")
        v = s.to_numpy(dtype=float, na_value=np.nan)
        nan = np.isnan(v)
        if nan.any() and group_of(c) not in NAN_ALLOWED_GROUPS:
            raise DatasetError(f"{source}: column {c!r} is NaN at frame {frames[int(np.argmax(nan))]} "
                               f"(group {group_of(c)!r} does not allow missing values)")
        if np.isinf(v).any():
            raise DatasetError(f"{source}: column {c!r} is infinite at frame {frames[int(np.argmax(np.isinf(v)))]}")
        if group_of(c) in (OBJECTS, POSE2D_CONF):
            out = ~nan & ((v < 0) | (v > 1))
            if out.any():
                i = int(np.argmax(out))
                raise DatasetError(f"{source}: column {c!r} = {v[i]} at frame {frames[i]} is outside [0, 1]")
    labels = table["label"]
    null = labels.isna().to_numpy()
    if require_labels and null.all():
        raise DatasetError(f"{source}: recording {info.id!r} has no labels (imported without them?). Training "
                           f"needs one action per frame: import again with a segments file (`--labels "
                           f"segments.csv` for import-openpose, `--labels-dir` for extract; lines 'start,end,"
                           f"action', frame numbers, end inclusive; README 'Bring your own data')")
    if require_labels and null.any():
        raise DatasetError(f"{source}: column 'label' is empty at frame {frames[int(np.argmax(null))]}")
    known = labels[~null].astype(str).isin(manifest.classes).to_numpy()
    if not known.all():
        idx = np.flatnonzero(~null)[int(np.argmax(~known))]
        raise DatasetError(f"{source}: label {labels.iloc[idx]!r} at frame {frames[idx]} is not one of the "
                           f"manifest's classes {manifest.classes}")


# ----------------------------------------------------------------------------- writing

def write_dataset(path: str | os.PathLike, *, task: str, classes: list[str], fps: float,
                  groups: dict[str, list[str]], tables: dict[str, pd.DataFrame],
                  image_size: list[int] | None = None, simulated: bool = False, description: str = "",
                  splits: dict | None = None, extra: dict | None = None, overwrite: bool = False) -> Dataset:
    """Write a dataset folder atomically and return it re-read (so it is validated).

    `tables` maps recording id to a DataFrame holding META_COLUMNS and every column
    of `groups`. The folder is built under a temporary sibling name and renamed into
    place; an existing folder is only replaced when `overwrite` is true.
    """
    root = Path(path)
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root} exists; pass overwrite=True (or --overwrite) to replace it")
    infos = []
    for rid, t in tables.items():
        op = str(t["operator"].iloc[0]) if "operator" in t and len(t) else ""
        infos.append(RecordingInfo(id=rid, operator=op, file=f"recordings/{safe_name(rid)}.parquet", frames=len(t)))
    manifest = Manifest(task=task, classes=list(classes), fps=float(fps),
                        groups={g: list(c) for g, c in groups.items()}, recordings=infos,
                        image_size=list(image_size) if image_size is not None else None,
                        simulated=simulated, description=description, splits=splits or {}, extra=extra or {})
    with atomic_dir(root, overwrite=overwrite) as tmp:
        (tmp / "recordings").mkdir()
        order = list(META_COLUMNS) + manifest.feature_columns
        for info in infos:
            t = tables[info.id]
            extra_cols = [c for c in t.columns if c not in order]
            if extra_cols:
                raise DatasetError(f"recording {info.id!r}: columns {extra_cols[:5]} are in no group")
            missing = [c for c in order if c not in t.columns]
            if missing:
                raise DatasetError(f"recording {info.id!r}: missing columns {missing[:5]}")
            validate_table(t, manifest, info, source=f"recording {info.id!r}", require_labels=False)
            t[order].to_parquet(tmp / info.file, index=False)
        (tmp / MANIFEST).write_text(yaml.safe_dump(manifest.to_dict(), sort_keys=False))
    return read_dataset(root, require_labels=False)


def safe_name(rec_id: str) -> str:
    """A recording id as a file name (anything but letters, digits and -_. becomes _)."""
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in rec_id)


def frame_table(recording: str, operator: str, frames: np.ndarray, fps: float,
                features: dict[str, np.ndarray], labels: list[str] | np.ndarray | None = None,
                time: np.ndarray | None = None) -> pd.DataFrame:
    """Assemble one recording's table from arrays: the helper importers and the simulator share."""
    frames = np.asarray(frames, dtype=np.int64)
    n = len(frames)
    data = {
        "recording": np.full(n, recording, dtype=object),
        "operator": np.full(n, operator, dtype=object),
        "frame": frames,
        "time": np.asarray(time, dtype=float) if time is not None else frames / float(fps),
        "label": (np.asarray(labels, dtype=object) if labels is not None else np.full(n, None, dtype=object)),
    }
    for col, values in features.items():
        values = np.asarray(values)
        if values.shape != (n,):
            raise ValueError(f"recording {recording!r}: column {col!r} has shape {values.shape}, expected ({n},)")
        data[col] = values.astype(np.float32)
    return pd.DataFrame(data)

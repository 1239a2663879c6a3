"""The recording format's names and metadata, shared by its writer and reader (recording.py's module
docstring describes the format): file names, `RecordingMeta`, `RecordingError`, JSON files written
atomically. The underscore names are the recording modules' internals."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..core.atomic import write_text_atomic
from ..core.errors import HarError

FORMAT = "har-recording/1"
META, CAMERA, FRAMES, COMPLETE = "meta.json", "camera.json", "frames.csv", "complete.json"
COLOR_DIR, DEPTH_DIR = "color", "depth"
CSV_COLUMNS = ("index", "source_index", "time", "depth_time", "wall_time")
COLOR_FORMATS = ("jpg", "png")
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the IEND chunk every complete PNG ends with
_JPEG_END = b"\xff\xd9"  # JPEG end-of-image marker
_TAIL_CHECK = 64  # trailing frames inspected for torn files on open


class RecordingError(HarError, ValueError):
    """A recording folder is malformed or a frame cannot be read; the message names file and frame."""


def frame_file(index: int, ext: str) -> str:
    """File name of frame ``index`` in color/ or depth/ (6 digits, more beyond a million frames)."""
    return f"{index:06d}.{ext}"


# ----------------------------------------------------------------------------- metadata


@dataclass
class RecordingMeta:
    """What meta.json holds. Pass the first five when recording; the writer fills in the rest."""

    device: str = "unknown"
    task: str | None = None
    operator: str | None = None
    fps: float | None = None  # the source's nominal frame rate
    notes: str = ""
    source: str | None = None  # how the source was opened (an open_source spec)
    start_time: str | None = None  # ISO 8601 UTC when the writer opened the folder
    color_size: list[int] | None = None  # [width, height], known from the first frame
    depth_size: list[int] | None = None  # None for a colour-only recording
    color_format: str = "jpg"
    jpeg_quality: int | None = None
    depth_format: str = "png16-mm"
    extra: dict = field(default_factory=dict)
    writer: str = f"har_utils {__version__}"
    format: str = FORMAT

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def coerce(cls, meta: RecordingMeta | Mapping | None) -> RecordingMeta:
        """A RecordingMeta from itself, a mapping of its fields (unknown keys go to ``extra``) or None."""
        if meta is None:
            return cls()
        if isinstance(meta, RecordingMeta):
            return replace(meta)
        if not isinstance(meta, Mapping):
            raise TypeError(f"meta must be a RecordingMeta or a mapping, got {type(meta).__name__}")
        names = {f.name for f in fields(cls)}
        known = {k: v for k, v in meta.items() if k in names}
        extra = {**dict(known.pop("extra", {}) or {}), **{k: v for k, v in meta.items() if k not in names}}
        return cls(**known, extra=extra)

    @classmethod
    def from_file(cls, path: Path) -> RecordingMeta:
        d = _read_json(path)
        if d.get("format") != FORMAT:
            raise RecordingError(
                f"{path}: key 'format' is {d.get('format')!r}, expected {FORMAT!r} (not a har_utils recording?)"
            )
        checks = {"device": str, "notes": str, "color_format": str, "depth_format": str, "extra": dict}
        for key, kind in checks.items():
            if key in d and not isinstance(d[key], kind):
                raise RecordingError(f"{path}: key {key!r} must be a {kind.__name__}, got {d[key]!r}")
        if d.get("color_format", "jpg") not in COLOR_FORMATS:
            raise RecordingError(
                f"{path}: key 'color_format' is {d.get('color_format')!r}, expected one of {COLOR_FORMATS}"
            )
        for key in ("color_size", "depth_size"):
            v = d.get(key)
            if v is not None and not (
                isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and x > 0 for x in v)
            ):
                raise RecordingError(f"{path}: key {key!r} must be [width, height] in pixels or null, got {v!r}")
        fps = d.get("fps")
        if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0):
            raise RecordingError(f"{path}: key 'fps' must be a positive number or null, got {fps!r}")
        return cls.coerce(d)


def _read_json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise RecordingError(
            f"{path}: missing (not a recording folder, or the recorder died before its first write)"
        ) from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RecordingError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(d, dict):
        raise RecordingError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def _write_json(path: Path, obj: dict) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open a directory; rename durability is then the OS's
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)

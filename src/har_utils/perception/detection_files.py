"""The files around a work-piece detector: its class names (a Darknet .names file or an Ultralytics
data YAML) and detections it wrote beforehand (Darknet's result.json, YOLO txt folders), read as
`PrecomputedDetections` looked up by recording frame (objects.py's module docstring, item 2).
Errors name the file and line."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import yaml

from ..core.errors import HarError
from ..core.interfaces import Detection


class ObjectDetectorError(HarError, ValueError):
    """A detector model, names file or marker configuration cannot be used; the message names the file."""


class DetectionFileError(HarError, ValueError):
    """A detection file is malformed; the message names the file and line."""


def read_class_names(path: str | os.PathLike) -> list[str]:
    """Class names in class-id order from a Darknet .names/text file or an Ultralytics data YAML."""
    path = Path(path)
    if not path.is_file():
        raise ObjectDetectorError(f"{path}: class names file not found")
    text = path.read_text(encoding="utf-8-sig")
    if path.suffix.lower() in (".yaml", ".yml"):
        doc = yaml.safe_load(text)
        names = doc.get("names") if isinstance(doc, dict) else None
        if isinstance(names, dict):
            ids = sorted(names)
            if ids != list(range(len(ids))):
                raise ObjectDetectorError(f"{path}: 'names' ids must be 0..{len(ids) - 1}, got {ids}")
            names = [names[i] for i in ids]
        if not isinstance(names, list) or not names:
            raise ObjectDetectorError(f"{path}: expected a non-empty 'names' list or {{id: name}} mapping")
        return [str(n) for n in names]
    names = [line.strip() for line in text.splitlines() if line.strip()]
    if not names:
        raise ObjectDetectorError(f"{path}: no class names (one per line expected)")
    return names


class PrecomputedDetections:
    """Detections read from files, looked up by recording frame index (a FrameDetections)."""

    def __init__(self, by_frame: dict[int, list[Detection]], name: str, source: str, missing: str = "error"):
        if missing not in ("error", "empty"):
            raise ValueError(f"missing must be 'error' or 'empty', not {missing!r}")
        self.by_frame, self.name, self.source, self.missing = by_frame, name, source, missing

    @property
    def frames(self) -> list[int]:
        return sorted(self.by_frame)

    def detections_at(self, frame: int) -> list[Detection]:
        found = self.by_frame.get(int(frame))
        if found is not None:
            return found
        if self.missing == "empty":
            return []
        span = f"{min(self.by_frame)}..{max(self.by_frame)}" if self.by_frame else "none"
        raise DetectionFileError(
            f"{self.source}: no entry for recording frame {frame} (it has frames {span}; "
            f"check first_number / frame_from)"
        )


_LAST_NUMBER = re.compile(r"(\d+)\D*$")


def _number_in(name: str, where: str) -> int:
    m = _LAST_NUMBER.search(Path(name).stem)
    if m is None:
        raise DetectionFileError(f"{where}: no frame number in the name {name!r}")
    return int(m.group(1))


def _relative_box(cx: float, cy: float, w: float, h: float, image_size: tuple[int, int], where: str) -> tuple:
    values = (cx, cy, w, h)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in values):
        raise DetectionFileError(f"{where}: box {list(values)} must be finite numbers")
    if w <= 0 or h <= 0 or not (-0.5 <= cx <= 1.5 and -0.5 <= cy <= 1.5) or w > 1.5 or h > 1.5:
        raise DetectionFileError(f"{where}: box {list(values)} is not a normalised (cx, cy, w, h) in [0, 1]")
    W, H = image_size
    return ((cx - w / 2) * W, (cy - h / 2) * H, w * W, h * H)


def _score(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
        raise DetectionFileError(f"{where}: confidence {value!r} is not a number in [0, 1]")
    return float(value)


def _key_lines(text: str, key: str, count: int) -> list[int]:
    """Line numbers of the occurrences of "key" when there are exactly `count`, else []."""
    lines = [text.count("\n", 0, m.start()) + 1 for m in re.finditer(f'"{key}"', text)]
    return lines if len(lines) == count else []


def read_darknet_json(
    path: str | os.PathLike,
    image_size: tuple[int, int],
    class_map: Mapping[str, str] | None = None,
    frame_from: str = "frame_id",
    first_number: int | None = None,
    missing: str = "error",
) -> PrecomputedDetections:
    """Darknet's `-out result.json` as detections per recording frame (module docstring, item 2).

    `image_size` (width, height) turns its relative coordinates into pixels. Recording frame =
    frame_id - first_number (default 1), or with frame_from="filename" the last number of the
    image file name - first_number (default 0).
    """
    path = Path(path)
    if frame_from not in ("frame_id", "filename"):
        raise ValueError(f"frame_from must be 'frame_id' or 'filename', not {frame_from!r}")
    first = first_number if first_number is not None else (1 if frame_from == "frame_id" else 0)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError as e:
        raise DetectionFileError(f"{path}: detection file not found") from e
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise DetectionFileError(f"{path} line {e.lineno}: not valid JSON ({e.msg})") from e
    if not isinstance(doc, list):
        raise DetectionFileError(f"{path} line 1: expected a list of frames (Darknet -out result.json)")
    # Darknet writes each frame's keys and each object on a line of their own: the k-th "frame_id"
    # (else "objects") key is the k-th entry, which gives entries line numbers for error messages.
    frame_lines = _key_lines(text, "frame_id", len(doc)) or _key_lines(text, "objects", len(doc))
    object_lines = [text.count("\n", 0, m.start()) + 1 for m in re.finditer('"class_id"', text)]
    class_map = class_map or {}
    by_frame: dict[int, list[Detection]] = {}
    where_of: dict[int, str] = {}
    k_obj = 0
    for k, entry in enumerate(doc):
        where = f"{path} line {frame_lines[k] if k < len(frame_lines) else '?'} (frame entry {k})"
        if not isinstance(entry, dict) or not isinstance(entry.get("objects", None), list):
            raise DetectionFileError(f"{where}: expected {{frame_id, filename, objects: [...]}}")
        if frame_from == "frame_id":
            fid = entry.get("frame_id")
            if isinstance(fid, bool) or not isinstance(fid, int):
                raise DetectionFileError(f"{where}: 'frame_id' is {fid!r}, expected an integer")
            frame = fid - first
        else:
            frame = _number_in(str(entry.get("filename", "")), where) - first
        if frame in by_frame:
            raise DetectionFileError(f"{where}: recording frame {frame} already came from {where_of[frame]}")
        dets = []
        for j, obj in enumerate(entry["objects"]):
            line = object_lines[k_obj] if k_obj < len(object_lines) else "?"
            k_obj += 1
            owhere = f"{path} line {line} (frame entry {k}, object {j})"
            rel = obj.get("relative_coordinates") if isinstance(obj, dict) else None
            if not isinstance(rel, dict) or not isinstance(obj.get("name"), str):
                raise DetectionFileError(f"{owhere}: expected name, relative_coordinates and confidence")
            try:
                box = _relative_box(rel["center_x"], rel["center_y"], rel["width"], rel["height"], image_size, owhere)
            except KeyError as e:
                raise DetectionFileError(f"{owhere}: relative_coordinates lacks {e}") from e
            dets.append(Detection(class_map.get(obj["name"], obj["name"]), _score(obj.get("confidence"), owhere), box))
        by_frame[frame], where_of[frame] = dets, where
    if min(by_frame, default=0) < 0:
        raise DetectionFileError(f"{path}: frame numbers start below first_number={first} (frame {min(by_frame)})")
    return PrecomputedDetections(by_frame, name=f"darknet-json:{path.name}", source=str(path), missing=missing)


def read_yolo_txt(
    folder: str | os.PathLike,
    names: str | os.PathLike | Sequence[str],
    image_size: tuple[int, int],
    class_map: Mapping[str, str] | None = None,
    first_number: int = 0,
    missing: str = "empty",
) -> PrecomputedDetections:
    """A folder of YOLO txt files (`class cx cy w h [conf]`, one file per frame) as detections per frame.

    Recording frame = the last number in the file name - `first_number`. Frames without a file have
    no detections (`missing="empty"`, as Ultralytics writes no file then).
    """
    folder = Path(folder)
    names = read_class_names(names) if isinstance(names, (str, os.PathLike)) else [str(n) for n in names]
    if not folder.is_dir():
        raise DetectionFileError(f"{folder}: not a folder of YOLO txt files")
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise DetectionFileError(f"{folder}: no *.txt detection files")
    class_map = class_map or {}
    by_frame: dict[int, list[Detection]] = {}
    file_of: dict[int, Path] = {}
    for f in files:
        frame = _number_in(f.name, str(f)) - first_number
        if frame in by_frame:
            raise DetectionFileError(f"{f}: frame {frame} already came from {file_of[frame].name}")
        dets = []
        for n, line in enumerate(f.read_text().splitlines(), start=1):
            fields = line.split()
            if not fields:
                continue
            where = f"{f} line {n}"
            if len(fields) not in (5, 6):
                raise DetectionFileError(f"{where}: {len(fields)} fields, expected 'class cx cy w h [conf]'")
            try:
                cls = int(fields[0])
                values = [float(v) for v in fields[1:]]
            except ValueError as e:
                raise DetectionFileError(f"{where}: {line.strip()!r} is not 'class cx cy w h [conf]' numbers") from e
            if not 0 <= cls < len(names):
                raise DetectionFileError(f"{where}: class {cls} is not one of the {len(names)} class names")
            score = _score(values[4], where) if len(values) == 5 else 1.0
            label = class_map.get(names[cls], names[cls])
            dets.append(Detection(label, score, _relative_box(*values[:4], image_size, where)))
        by_frame[frame], file_of[frame] = dets, f
    if min(by_frame) < 0:
        raise DetectionFileError(f"{file_of[min(by_frame)]}: frame number below first_number={first_number}")
    return PrecomputedDetections(by_frame, name=f"yolo-txt:{folder.name}", source=str(folder), missing=missing)

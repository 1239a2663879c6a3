"""Colour-marker configurations (params/markers/<name>.yaml): which HSV ranges mark which work piece,
and the colour a renderer paints it. Read by the colour-marker detector and the synthetic scene.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .errors import HarError
from .paths import params_file


class MarkerConfigError(HarError, ValueError):
    """A marker configuration is malformed or missing; the message names the file and key."""


@dataclass(frozen=True)
class MarkerSpec:
    piece: str
    hsv_ranges: tuple[tuple[tuple[int, int, int], tuple[int, int, int]], ...]  # (low, high) pairs, OpenCV HSV
    bgr: tuple[int, int, int] | None = None  # the colour a renderer paints (the synthetic source)


def marker_file(name: str | os.PathLike[str]) -> Path:
    """params/markers/<name>.yaml for a bare name; a path (a folder part or a .yaml suffix) as is."""
    return params_file("markers", name)


def load_marker_config(name: str | os.PathLike[str] = "synthetic") -> dict[str, Any]:
    """Read and validate a colour-marker configuration; errors name the file and key."""
    path = marker_file(name)
    if not path.is_file():
        raise MarkerConfigError(f"{path}: marker configuration not found")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise MarkerConfigError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(doc, dict) or not isinstance(doc.get("pieces"), dict) or not doc["pieces"]:
        raise MarkerConfigError(f"{path}: expected a mapping with a non-empty 'pieces' mapping")
    for key in ("min_area", "full_area"):
        v = doc.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
            raise MarkerConfigError(f"{path}: key {key!r} must be a fraction of the image area in (0, 1), got {v!r}")
    if doc["full_area"] < doc["min_area"]:
        raise MarkerConfigError(f"{path}: key 'full_area' must be >= 'min_area'")
    most = doc.get("max_per_piece", 4)
    if isinstance(most, bool) or not isinstance(most, int) or most < 1:
        raise MarkerConfigError(f"{path}: key 'max_per_piece' must be an integer >= 1, got {most!r}")
    specs = []
    for piece, entry in doc["pieces"].items():
        key = f"pieces.{piece}"
        ranges = entry.get("hsv") if isinstance(entry, dict) else None
        if not isinstance(ranges, list) or not ranges:
            raise MarkerConfigError(f"{path}: key '{key}.hsv' must be a list of [[h, s, v], [h, s, v]] ranges")
        pairs = []
        for r in ranges:
            ok = (
                isinstance(r, list)
                and len(r) == 2
                and all(isinstance(b, list) and len(b) == 3 for b in r)
                and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for b in r for v in b)
            )
            if not ok or not all(lo <= hi for lo, hi in zip(*r)) or r[1][0] > 179:
                raise MarkerConfigError(
                    f"{path}: key '{key}.hsv' range {r!r} must be [[h, s, v] low, [h, s, v] "
                    f"high] with low <= high, H in 0..179, S and V in 0..255"
                )
            pairs.append((tuple(r[0]), tuple(r[1])))
        bgr = entry.get("bgr")
        if bgr is not None and not (
            isinstance(bgr, list) and len(bgr) == 3 and all(isinstance(v, int) and 0 <= v <= 255 for v in bgr)
        ):
            raise MarkerConfigError(f"{path}: key '{key}.bgr' must be [b, g, r] in 0..255")
        specs.append(MarkerSpec(str(piece), tuple(pairs), tuple(bgr) if bgr else None))
    return {
        "source": str(path),
        "min_area": float(doc["min_area"]),
        "full_area": float(doc["full_area"]),
        "max_per_piece": most,
        "markers": specs,
    }

"""The small interfaces between recording, extraction and live recognition.

Each concrete backend lives in its own module (recording sources in sources.py,
pose estimators in pose_*.py, object detectors in objects.py); this module only fixes
what they exchange, so any step can be replaced without touching the others.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class Frame:
    """One RGB-D frame as a source delivers it."""

    index: int  # 0-based position in the stream/recording
    time: float  # seconds since the start of the stream (colour timestamp)
    color: np.ndarray  # (H, W, 3) uint8, BGR (OpenCV order)
    depth: np.ndarray | None = None  # (h, w) uint16 millimetres, 0 = invalid; None for colour-only sources
    depth_time: float | None = None  # depth timestamp when the sensor gives one


@runtime_checkable
class Source(Protocol):
    """A camera, a file or a recording folder; iterate it for frames, close it when done."""

    def __iter__(self) -> Iterator[Frame]: ...
    def close(self) -> None: ...


@dataclass
class Detection:
    label: str  # work-piece name as in the task's work_pieces
    score: float  # detector confidence in [0, 1]
    box: tuple[float, float, float, float]  # x, y, w, h in colour-image pixels


@runtime_checkable
class PoseBackend(Protocol):
    """Estimates every person in a colour image as COCO-18 joints.

    A backend whose result depends on the frames before (a tracker, e.g. MediaPipe's video mode)
    says so with ``stateful = True`` and has ``reset()``, which forgets them (a new recording).
    Backends without the attribute are taken as stateless: each image alone gives its result.
    A backend opened to give hands too says ``hands = True``: each person then has 18 + 42 joints,
    COCO-18 followed by both hands' 21 points (skeleton.HAND_JOINTS, the right hand first).
    """

    name: str

    def estimate(self, image_bgr: np.ndarray) -> np.ndarray:
        """(P, 18, 3) array ((P, 60, 3) with `hands`): x, y in pixels of `image_bgr`, confidence in
        [0, 1]; NaN x/y (and 0 confidence) where a joint was not found; P = 0 when nobody is found."""
        ...


@runtime_checkable
class ObjectBackend(Protocol):
    """Finds work pieces in a colour image."""

    name: str

    def detect(self, image_bgr: np.ndarray) -> list[Detection]: ...

"""The per-frame checks of extraction: a recording's frames must keep their colour and depth sizes,
carry the image types the pose and depth steps read, and move forward in index and time; the first
failure is an ExtractError naming the recording and the frame."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..core.interfaces import Frame
from .extract_store import ExtractError


class FrameChecker:
    """Per-frame input checks; the first frame fixes the colour and depth sizes."""

    def __init__(self, rec_id: str, registration: str | None, first: pd.Series | None):
        self.rec_id, self.registration = rec_id, registration
        self.colour = (int(first["color_w"]), int(first["color_h"])) if first is not None else None
        self.depth = (int(first["depth_w"]), int(first["depth_h"])) if first is not None and first["depth_w"] else None
        self.index = int(first["frame"]) if first is not None else None
        self.time = float(first["time"]) if first is not None else None

    def __call__(self, frame: Frame) -> None:
        where = f"recording {self.rec_id!r} frame {getattr(frame, 'index', '?')}"
        c = frame.color
        if not isinstance(c, np.ndarray) or c.dtype != np.uint8 or c.ndim != 3 or c.shape[2] != 3:
            raise ExtractError(f"{where}: colour image is {_describe(c)}, expected (H, W, 3) uint8 BGR")
        size = (c.shape[1], c.shape[0])
        self.colour = _same_size(where, "colour image", size, self.colour)
        d = frame.depth
        if d is not None:
            if not isinstance(d, np.ndarray) or d.dtype != np.uint16 or d.ndim != 2:
                raise ExtractError(f"{where}: depth frame is {_describe(d)}, expected (h, w) uint16 millimetres")
            dsize = (d.shape[1], d.shape[0])
            self.depth = _same_size(where, "depth frame", dsize, self.depth)
            if self.registration == "aligned" and dsize != size:
                raise ExtractError(
                    f"{where}: depth frame is {dsize[0]}x{dsize[1]} but the recording says it is "
                    f"aligned to the {size[0]}x{size[1]} colour image"
                )
        if self.index is not None and frame.index <= self.index:
            raise ExtractError(f"{where}: frame index does not increase (previous frame {self.index})")
        t = float(frame.time)
        if not math.isfinite(t) or (self.time is not None and t < self.time):
            raise ExtractError(f"{where}: time {t} is not finite or goes back (previous {self.time})")
        self.index, self.time = int(frame.index), t


def _describe(a) -> str:
    return f"{a.dtype} of shape {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__


def _same_size(where: str, what: str, size: tuple[int, int], earlier: tuple[int, int] | None) -> tuple[int, int]:
    """Every frame of a recording has the size of its first one; say which frame breaks that."""
    if earlier is not None and size != earlier:
        raise ExtractError(f"{where}: {what} is {size[0]}x{size[1]}, earlier frames are {earlier[0]}x{earlier[1]}")
    return size

"""Colour/depth registration: which depth pixel lies under a colour pixel, and the camera model behind it.

An RGB-D camera has two sensors a few centimetres apart with different lenses and resolutions, so
a depth frame must be registered to the colour image before a colour pixel (an OpenPose joint) can
be given a depth. Documented choices:

- Use the SDK's registration where the camera has one. RealSense ``rs.align(rs.stream.color)`` and
  libfreenect2's ``Registration.apply(..., bigdepth=...)`` reproject every depth pixel into the
  colour camera with the factory calibration; their output has the colour image's size and is
  recorded as is, with ``registration = "aligned"`` in the recording's camera.json.
- Otherwise the thesis's approach (§5.3.3): the depth frame is resized to the colour size,
  ``registration = "resize"``. It is APPROXIMATE: it ignores the baseline between the sensors
  (parallax: near objects shift against far ones), their different fields of view and lens
  distortion, so around depth edges a joint may read the background or a neighbouring limb.
- Resizing uses nearest-neighbour sampling with pixel centres mapped to pixel centres
  (``cv2.INTER_NEAREST_EXACT``; plain INTER_NEAREST is shifted by up to a pixel): interpolating
  depth would invent values between a hand and the wall behind it (flying pixels), and 0 ("no
  measurement") must stay 0 instead of being averaged into a short distance.
- Depth is uint16 millimetres everywhere, 0 = invalid.

`CameraModel` is what a recording's camera.json holds: colour and depth intrinsics where the SDK
gives them, the registration method, and the depth-to-colour extrinsics when known.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import cv2
import numpy as np

from .errors import HarError

REGISTRATION_METHODS = ("aligned", "resize")


class CameraModelError(HarError, ValueError):
    """A camera description (camera.json) is malformed; the message names the key."""


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one sensor for images of ``width`` x ``height`` pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "none"  # distortion model as the SDK names it ("none" = ideal pinhole)
    distortion: tuple[float, ...] = ()  # its coefficients, in the SDK's order

    def __post_init__(self) -> None:
        if not (int(self.width) > 0 and int(self.height) > 0):
            raise CameraModelError(f"intrinsics: width and height must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise CameraModelError(f"intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @property
    def size(self) -> tuple[int, int]:
        return int(self.width), int(self.height)

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera for an image resized to ``width`` x ``height`` (pixel centres kept)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(
            int(width),
            int(height),
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.model,
            tuple(self.distortion),
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["distortion"] = [float(v) for v in self.distortion]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "intrinsics") -> Intrinsics:
        if not isinstance(d, dict):
            raise CameraModelError(f"{where}: expected a mapping, got {type(d).__name__}")
        values: dict[str, Any] = {}
        for key, kind in (("width", int), ("height", int), ("fx", float), ("fy", float), ("cx", float), ("cy", float)):
            v = d.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and int(v) != v):
                raise CameraModelError(
                    f"{where}.{key}: expected {'an integer' if kind is int else 'a number'}, got {v!r}"
                )
            values[key] = kind(v)
        dist = d.get("distortion", [])
        if not (isinstance(dist, list) and all(isinstance(v, (int, float)) for v in dist)):
            raise CameraModelError(f"{where}.distortion: expected a list of numbers, got {dist!r}")
        return cls(**values, model=str(d.get("model", "none")), distortion=tuple(float(v) for v in dist))


@dataclass(frozen=True)
class CameraModel:
    """How a recording's colour and depth images relate (camera.json)."""

    registration: str = "resize"  # one of REGISTRATION_METHODS
    color: Intrinsics | None = None
    depth: Intrinsics | None = None  # for "aligned": the colour camera's (the SDK reprojected the depth)
    depth_to_color: dict[str, Any] | None = None  # {"rotation": 3x3 rows, "translation_m": [x, y, z]} when known
    source: str = "unknown"  # where the numbers come from: "realsense-sdk", "libfreenect2", ...
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.registration not in REGISTRATION_METHODS:
            raise CameraModelError(f"registration: {self.registration!r} is not one of {REGISTRATION_METHODS}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "registration": self.registration,
            "source": self.source,
            "color": self.color.to_dict() if self.color else None,
            "depth": self.depth.to_dict() if self.depth else None,
            "depth_to_color": self.depth_to_color,
            "extra": dict(self.extra),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "camera") -> CameraModel:
        if not isinstance(d, dict):
            raise CameraModelError(f"{where}: expected a mapping, got {type(d).__name__}")
        method = d.get("registration", "resize")
        if method not in REGISTRATION_METHODS:
            raise CameraModelError(f"{where}.registration: {method!r} is not one of {REGISTRATION_METHODS}")
        ext = d.get("depth_to_color")
        if ext is not None:
            rot: Any
            trans: Any
            rot, trans = (ext.get("rotation"), ext.get("translation_m")) if isinstance(ext, dict) else (None, None)
            if np.shape(rot) != (3, 3) or np.shape(trans) != (3,):
                raise CameraModelError(
                    f"{where}.depth_to_color: expected rotation (3x3) and translation_m (3), got {ext!r}"
                )
        return cls(
            registration=method,
            color=Intrinsics.from_dict(d["color"], f"{where}.color") if d.get("color") else None,
            depth=Intrinsics.from_dict(d["depth"], f"{where}.depth") if d.get("depth") else None,
            depth_to_color=ext,
            source=str(d.get("source", "unknown")),
            extra=dict(d.get("extra") or {}),
        )


def depth_at_colour(depth: np.ndarray, colour_shape: tuple[int, ...], method: str = "resize") -> np.ndarray:
    """The depth frame (uint16 mm) on the colour image's pixel grid, shape ``colour_shape[:2]``.

    ``method`` "aligned": the depth is already registered to the colour image (SDK alignment);
    it is returned unchanged and must have the colour size. "resize": the thesis's approximation,
    nearest-neighbour resize to the colour size (see the module docstring for what it ignores).
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be a 2-D (height, width) array, got shape {depth.shape}")
    if depth.dtype != np.uint16:
        raise ValueError(f"depth must be uint16 millimetres, got dtype {depth.dtype}")
    h, w = (int(v) for v in colour_shape[:2])
    if method == "aligned":
        if depth.shape != (h, w):
            raise CameraModelError(
                f"registration 'aligned' needs a depth frame of the colour size {w}x{h}, got "
                f"{depth.shape[1]}x{depth.shape[0]} (was the depth really aligned by the SDK?)"
            )
        return depth
    if method == "resize":
        if depth.shape == (h, w):
            return depth
        return cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)
    raise CameraModelError(f"unknown registration method {method!r}; expected one of {REGISTRATION_METHODS}")


__all__ = ["REGISTRATION_METHODS", "CameraModel", "CameraModelError", "Intrinsics", "depth_at_colour"]

"""Depth per joint: millimetres read from the depth frame around each 2-D joint.

The thesis upscaled the Kinect's 512x424 depth frame to the 1920x1080 colour size with OpenCV and
read the pixel under each OpenPose joint (§5.3.3). This module does the same reading, robustly and
without resizing whole frames. Documented choices:

- Registration. A depth frame of the colour size is taken as registered to it (SDK alignment such
  as RealSense `rs.align` or libfreenect2's Registration, or `registration.depth_at_colour`) and is
  read at the joint's pixel as is. A depth frame of another size is read by SCALING the joint's
  coordinates, x by depth_width / colour_width and y by depth_height / colour_height, pixel
  centres to pixel centres: the pixel `registration.depth_at_colour(..., "resize")` (nearest-
  neighbour, INTER_NEAREST_EXACT) would put under the joint. That is the thesis's resize approach
  and as approximate: it ignores the baseline between the two sensors, their different fields of
  view and lens distortion, so it is off by a few pixels to centimetres at depth discontinuities.
  Scaling coordinates instead of the image costs 18 patch reads instead of a 2-megapixel resize.
- Patch median. The depth is the median of the VALID pixels of a square patch centred on the
  joint, its side `window` x the depth frame's width rounded to an odd number of pixels (default
  0.012: 7 px at 512 or 640 px wide, 23 px on a 1920-wide registered frame — the same patch of
  the scene at any resolution). A single pixel is what the thesis read; on time-of-flight depth it
  is often a hole or a flying pixel at a limb edge, which a median of the patch ignores.
- Valid pixels are non-zero (0 is every SDK's "no measurement") and inside `valid_range_mm`
  (default 100-10000 mm: wider than any RGB-D camera's working range, pass the sensor's own, e.g.
  (500, 4500) for the Kinect v2, to be stricter). Pixels outside the frame are not valid.
- Missing is NaN, never 0 mm: a joint with NaN x or y, a joint outside the depth frame, and a
  patch with fewer than `min_valid` (default a quarter) of its pixels valid give NaN. A patch that
  is mostly holes has a few stray valid pixels at the hole's rim, which are the least reliable ones.
- At a silhouette edge the median follows the majority of the patch (body or background); a
  smaller window narrows that band.

Everything is vectorised over people and joints: one gather of (joints, k, k) pixels and one sort.
"""

from __future__ import annotations

import numpy as np

DEFAULT_WINDOW = 0.012  # patch side as a fraction of the depth frame's width
VALID_RANGE_MM = (100.0, 10000.0)  # plausible depth for any RGB-D camera at a work place
DEFAULT_MIN_VALID = 0.25  # share of the patch that must be valid


def patch_size(depth_width: int, window: float = DEFAULT_WINDOW) -> int:
    """Side in pixels (odd, >= 1) of the patch for a depth frame `depth_width` pixels wide."""
    if not window >= 0:
        raise ValueError(f"window must be a fraction >= 0 of the depth frame's width, got {window!r}")
    return max(1, 2 * int(round((window * depth_width - 1) / 2)) + 1)  # the nearest odd number


def colour_to_depth_pixels(
    xy: np.ndarray, colour_size: tuple[int, int] | None, depth_size: tuple[int, int]
) -> np.ndarray:
    """Joint coordinates in colour pixels -> depth-frame pixels by scaling (the thesis's resize).

    Sizes are (width, height); `colour_size` None or equal to `depth_size` means the depth frame is
    registered to the colour image and the coordinates are returned unchanged.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if colour_size is None or tuple(colour_size) == tuple(depth_size):
        return xy
    scale = np.array([depth_size[0] / colour_size[0], depth_size[1] / colour_size[1]])
    return (xy + 0.5) * scale - 0.5


def depth_at_joints(
    depth: np.ndarray,
    xy: np.ndarray,
    colour_size: tuple[int, int] | None = None,
    window: float = DEFAULT_WINDOW,
    valid_range_mm: tuple[float, float] = VALID_RANGE_MM,
    min_valid: float = DEFAULT_MIN_VALID,
) -> np.ndarray:
    """Depth in mm at each joint: the median of the valid pixels of a patch around it (module docstring).

    `depth` is (h, w) uint16 millimetres (0 = invalid); `xy` is (..., 2) joint pixel coordinates of
    the colour image of `colour_size` (width, height), NaN for missing joints; None means `xy`
    already are depth-frame pixels. Returns float32 of shape xy.shape[:-1], NaN where missing.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth frame must be a 2-D (h, w) array of millimetres, got shape {depth.shape}")
    xy = np.asarray(xy, dtype=np.float64)
    if xy.shape[-1:] != (2,):
        raise ValueError(f"joint coordinates must have shape (..., 2), got {xy.shape}")
    lo, hi = (float(v) for v in valid_range_mm)
    if not 0 < lo < hi:
        raise ValueError(f"valid_range_mm must be (low, high) with 0 < low < high, got {valid_range_mm!r}")
    if not 0 <= min_valid <= 1:
        raise ValueError(f"min_valid must be a fraction in [0, 1], got {min_valid!r}")
    h, w = depth.shape
    lead = xy.shape[:-1]
    pts = colour_to_depth_pixels(xy.reshape(-1, 2), colour_size, (w, h))
    found = np.isfinite(pts).all(axis=1)
    # The pixel whose centre is nearest (centres at integers); absent joints go far outside, NaN-free.
    centre = np.floor(np.where(found[:, None], pts, -1e9) + 0.5).astype(np.int64)
    inside_frame = (centre[:, 0] >= 0) & (centre[:, 0] < w) & (centre[:, 1] >= 0) & (centre[:, 1] < h)

    k = patch_size(w, window)
    offsets = np.arange(k) - k // 2
    xx = centre[:, 0, None, None] + offsets[None, None, :]  # (M, 1, k)
    yy = centre[:, 1, None, None] + offsets[None, :, None]  # (M, k, 1)
    in_bounds = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)  # (M, k, k)
    values = depth[np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)].astype(np.float32)
    valid = in_bounds & (values >= lo) & (values <= hi)

    # Median of the valid pixels: invalid ones sort to the end as +inf, then the middle of the first n.
    flat = np.where(valid, values, np.inf).reshape(len(centre), k * k)
    flat.sort(axis=1)
    n = valid.reshape(len(centre), -1).sum(axis=1)
    rows = np.arange(len(centre))
    lower = flat[rows, np.maximum(n - 1, 0) // 2]
    upper = flat[rows, np.minimum(n // 2, k * k - 1)]
    median = 0.5 * (lower + upper)
    enough = (n >= max(1, int(np.ceil(min_valid * k * k)))) & found & inside_frame
    return np.where(enough, median, np.nan).astype(np.float32).reshape(lead)

"""Depth per joint: patch median of valid pixels, NaN for missing, coordinate scaling for unregistered frames."""

import numpy as np
import pytest

from har_utils.perception.depth import colour_to_depth_pixels, depth_at_joints, patch_size


def _reference(depth, pts, k, lo, hi, min_valid):
    """Per-joint loop over the same definition (pts already in depth pixels)."""
    h, w = depth.shape
    out = []
    for x, y in pts:
        if not (np.isfinite(x) and np.isfinite(y)):
            out.append(np.nan)
            continue
        cx, cy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        if not (0 <= cx < w and 0 <= cy < h):
            out.append(np.nan)
            continue
        r = k // 2
        vals = [
            float(depth[yy, xx])
            for yy in range(cy - r, cy + r + 1)
            for xx in range(cx - r, cx + r + 1)
            if 0 <= yy < h and 0 <= xx < w and lo <= depth[yy, xx] <= hi
        ]
        out.append(np.median(vals) if len(vals) >= max(1, int(np.ceil(min_valid * k * k))) else np.nan)
    return np.array(out)


def test_matches_a_per_joint_reference_on_random_frames_with_holes():
    rng = np.random.default_rng(0)
    depth = rng.integers(400, 5000, size=(240, 320)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.4] = 0  # ToF holes
    depth[rng.random(depth.shape) < 0.05] = 60000  # implausible (saturated) pixels
    pts = np.c_[rng.uniform(-10, 330, 500), rng.uniform(-10, 250, 500)]
    pts[::17] = np.nan
    got = depth_at_joints(depth, pts, None, window=0.03, valid_range_mm=(100, 10000), min_valid=0.25)
    want = _reference(depth, pts, patch_size(320, 0.03), 100, 10000, 0.25)
    assert got.dtype == np.float32 and got.shape == (500,)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=0, atol=0.5)
    assert np.isfinite(got).sum() > 300  # most joints inside the frame do get a depth


def test_holes_and_flying_pixels_are_ignored_and_never_read_as_zero():
    depth = np.full((100, 100), 1500, np.uint16)
    depth[48:53, 48:50] = 0  # a hole under the joint
    depth[50, 51] = 9000  # a flying pixel: valid range but an outlier
    got = depth_at_joints(depth, np.array([[50.0, 50.0]]), None, window=0.07)  # 7x7 patch
    assert got[0] == 1500

    empty = np.zeros((100, 100), np.uint16)
    assert np.isnan(depth_at_joints(empty, np.array([[50.0, 50.0]]), None)).all()
    mostly_holes = empty.copy()
    mostly_holes[50, 50] = 1200  # one valid pixel of 49 is below min_valid
    assert np.isnan(depth_at_joints(mostly_holes, np.array([[50.0, 50.0]]), None, window=0.07)[0])
    assert depth_at_joints(mostly_holes, np.array([[50.0, 50.0]]), None, window=0.07, min_valid=0)[0] == 1200


def test_out_of_range_pixels_are_invalid():
    depth = np.full((50, 50), 300, np.uint16)  # 0.3 m: closer than a Kinect v2 measures
    assert depth_at_joints(depth, np.array([[25.0, 25.0]]), None)[0] == 300
    assert np.isnan(depth_at_joints(depth, np.array([[25.0, 25.0]]), None, valid_range_mm=(500, 4500))[0])


def test_missing_joints_and_joints_outside_the_frame_are_nan_and_shape_is_kept():
    depth = np.full((60, 80), 2000, np.uint16)
    xy = np.array(
        [
            [[10.0, 10.0], [np.nan, 5.0], [-3.0, 10.0], [79.6, 59.4]],
            [[np.nan, np.nan], [200.0, 10.0], [40.0, 30.0], [0.0, 0.0]],
        ]
    )
    got = depth_at_joints(depth, xy, None)
    assert got.shape == (2, 4)
    np.testing.assert_array_equal(np.isnan(got), [[False, True, True, True], [True, True, False, False]])
    # (79.6, 59.4) rounds to pixel (80, 59): outside the 80-wide frame; (0, 0) is a corner pixel, inside


def test_patch_at_the_border_uses_the_pixels_inside():
    depth = np.full((40, 40), 1000, np.uint16)
    depth[:, :2] = 3000
    got = depth_at_joints(depth, np.array([[0.0, 20.0]]), None, window=0.125)  # 5x5 patch, 3 columns inside
    assert got[0] == 3000  # 2 of 3 columns are 3000


def test_unregistered_depth_is_read_by_scaling_like_the_resize_registration():
    registration = pytest.importorskip("har_utils.core.camera")
    rng = np.random.default_rng(1)
    depth = rng.integers(500, 4500, size=(424, 512)).astype(np.uint16)  # Kinect v2 depth
    colour_size = (1920, 1080)
    # Whole colour pixels: the resized frame holds one value per whole pixel (a sub-pixel joint is
    # mapped more precisely by scaling than by reading the resized frame at its rounded pixel).
    xy = np.c_[rng.integers(0, 1920, 300), rng.integers(0, 1080, 300)].astype(float)
    got = depth_at_joints(depth, xy, colour_size, window=0.0)  # a single pixel, as the thesis read
    resized = registration.depth_at_colour(depth, (1080, 1920), method="resize")
    cx, cy = xy.astype(int).T
    # Where a colour pixel's centre falls exactly on a depth-pixel border either neighbour is right
    # (OpenCV's fixed-point arithmetic takes the lower one): compare the others exactly.
    u, v = (cx + 0.5) * 512 / 1920, (cy + 0.5) * 424 / 1080
    tie = (np.abs(u - np.rint(u)) < 1e-9) | (np.abs(v - np.rint(v)) < 1e-9)
    assert 0 < tie.sum() < 100
    np.testing.assert_array_equal(got[~tie], resized[cy, cx][~tie].astype(np.float32))
    lower = depth[np.floor(v - 1e-6).astype(int), np.floor(u - 1e-6).astype(int)]
    upper = depth[np.floor(v).astype(int), np.floor(u).astype(int)]
    assert ((got[tie] == lower[tie]) | (got[tie] == upper[tie])).all()


def test_registered_depth_is_read_in_place_and_scaling_maps_pixel_centres():
    xy = np.array([[0.0, 0.0], [1919.0, 1079.0], [959.5, 539.5]])
    np.testing.assert_array_equal(colour_to_depth_pixels(xy, (1920, 1080), (1920, 1080)), xy)
    np.testing.assert_array_equal(colour_to_depth_pixels(xy, None, (512, 424)), xy)
    scaled = colour_to_depth_pixels(xy, (1920, 1080), (960, 540))
    np.testing.assert_allclose(scaled, [[-0.25, -0.25], [959.25, 539.25], [479.5, 269.5]])


def test_patch_size_scales_with_the_frame():
    assert patch_size(512) == patch_size(640) == 7 and patch_size(1920) == 23
    assert patch_size(100, 0.0) == 1 and patch_size(100, 0.05) == 5
    with pytest.raises(ValueError, match="window"):
        patch_size(100, -0.1)


def test_bad_arguments_are_refused():
    depth = np.zeros((10, 10), np.uint16)
    with pytest.raises(ValueError, match="2-D"):
        depth_at_joints(np.zeros((10, 10, 3), np.uint16), np.zeros((1, 2)))
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        depth_at_joints(depth, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="valid_range_mm"):
        depth_at_joints(depth, np.zeros((1, 2)), valid_range_mm=(500, 100))
    with pytest.raises(ValueError, match="min_valid"):
        depth_at_joints(depth, np.zeros((1, 2)), min_valid=2)

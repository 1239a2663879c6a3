"""MediaPipe Pose backend: the 33 -> COCO-18 mapping on constructed landmarks (always), and the real
model on the real photos in shared/data/images (skipped when the optional extra is not installed).

Expectations for the photos were read off the pictures by eye, then checked here by code: where
each visible person's head is, and which way the chosen person faces. A person facing the camera
shows the right shoulder at the smaller x; seen from behind (the umpire in 000192), at the larger x.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest

from har_utils.core.skeleton import COCO18_JOINTS, JOINT_INDEX
from har_utils.perception.pose_mediapipe import (
    MEDIAPIPE_TO_COCO18,
    N_LANDMARKS,
    MediaPipeUnavailable,
    coco18_from_landmarks,
)

J = JOINT_INDEX


def constructed_landmarks() -> np.ndarray:
    """(33, 4) landmarks whose x encodes the MediaPipe index: x = (i + 0.5) / 40, y = 0.5, z = 0, visible."""
    lm = np.zeros((N_LANDMARKS, 4))
    lm[:, 0] = (np.arange(N_LANDMARKS) + 0.5) / 40
    lm[:, 1] = 0.5
    lm[:, 3] = 0.9
    return lm


def test_mapping_takes_each_joint_from_its_landmark():
    out = coco18_from_landmarks(constructed_landmarks(), (400, 200))
    expected_index = {
        "nose": 0,
        "l_eye": 2,
        "r_eye": 5,
        "l_ear": 7,
        "r_ear": 8,
        "l_shoulder": 11,
        "r_shoulder": 12,
        "l_elbow": 13,
        "r_elbow": 14,
        "l_wrist": 15,
        "r_wrist": 16,
        "l_hip": 23,
        "r_hip": 24,
        "l_knee": 25,
        "r_knee": 26,
        "l_ankle": 27,
        "r_ankle": 28,
    }
    assert expected_index == MEDIAPIPE_TO_COCO18
    for name, i in expected_index.items():
        assert out[J[name]] == pytest.approx(((i + 0.5) * 10, 100, 0.9)), name
    # Neck: mid-point of the shoulders (11, 12).
    assert out[J["neck"]] == pytest.approx(((11.5 + 12.5) / 2 * 10, 100, 0.9))
    assert len(out) == len(COCO18_JOINTS)


def test_low_visibility_and_outside_image_are_missing():
    lm = constructed_landmarks()
    lm[16, 3] = 0.3  # right wrist barely visible
    lm[0, 0] = -0.01  # nose left of the image
    lm[27, 1] = 1.0  # left ankle on the bottom edge (y = height is outside)
    lm[11, 3] = 0.49  # left shoulder below 0.5 -> neck missing too
    lm[12, 3] = 0.7
    out = coco18_from_landmarks(lm, (400, 200))
    for name in ("r_wrist", "nose", "l_ankle", "l_shoulder", "neck"):
        assert np.isnan(out[J[name], :2]).all() and out[J[name], 2] == 0.0, name
    assert out[J["r_shoulder"], 2] == pytest.approx(0.7)
    lower = coco18_from_landmarks(lm, (400, 200), min_visibility=0.2)
    assert lower[J["r_wrist"], 2] == pytest.approx(0.3)
    assert lower[J["neck"], 2] == pytest.approx(0.49)  # the lower of the two shoulders


def test_three_columns_and_bad_shapes():
    lm = constructed_landmarks()
    np.testing.assert_array_equal(
        coco18_from_landmarks(lm[:, [0, 1, 3]], (400, 200)), coco18_from_landmarks(lm, (400, 200))
    )
    for bad in (np.zeros((33, 2)), np.zeros((25, 4)), np.zeros(33)):
        with pytest.raises(ValueError, match=r"\(33, 3\) or \(33, 4\)"):
            coco18_from_landmarks(bad, (400, 200))


def test_missing_mediapipe_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # makes `import mediapipe` fail
    from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

    with pytest.raises(MediaPipeUnavailable, match="optional extra 'mediapipe'.*environment-mediapipe.lock"):
        MediaPipePoseBackend()


# ----------------------------------------------------------------------------- the real model

needs_mediapipe = pytest.mark.skipif(
    importlib.util.find_spec("mediapipe") is None,
    reason="mediapipe (optional extra 'mediapipe', environment-mediapipe.lock) is not installed",
)

# (photo, crop x0, y0, x1, y1 or None, facing "front"/"back"/None = side view, heads of every person
# visible in the picture or crop (x, y in photo pixels, marked by eye)).
PHOTOS = [
    ("000241", None, "front", [(222, 75), (62, 290), (360, 290)]),
    ("000294", None, "front", [(145, 130)]),
    ("000338", None, None, [(385, 170), (480, 185)]),
    ("000459", None, "front", [(190, 185)]),
    ("000536", None, "front", [(133, 110), (222, 110), (352, 160)]),
    ("000192", (250, 160, 400, 430), "front", [(327, 205)]),  # the batter
    ("000192", (340, 240, 480, 480), "back", [(425, 275)]),  # the umpire, from behind
]
HEAD_TOLERANCE = 35  # pixels; the photos are at most 640 pixels wide


@pytest.fixture(scope="module")
def photo_backend():
    from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

    with MediaPipePoseBackend(static_image_mode=True) as backend:
        yield backend


def read_photo(shared_data, stem):
    import cv2

    path = shared_data / "images" / f"COCO_val2014_{int(stem):012d}.jpg"
    image = cv2.imread(str(path))
    assert image is not None, f"{path} is missing or not an image"
    return image


@needs_mediapipe
@pytest.mark.parametrize(
    "stem, crop, facing, heads", PHOTOS, ids=[f"{p[0]}{'-crop' if p[1] else ''}-{p[2] or 'side'}" for p in PHOTOS]
)
def test_finds_a_plausible_person_on_real_photos(shared_data, photo_backend, stem, crop, facing, heads):
    image = read_photo(shared_data, stem)
    x0, y0 = 0, 0
    if crop is not None:
        x0, y0, x1, y1 = crop
        image = np.ascontiguousarray(image[y0:y1, x0:x1])
    h, w = image.shape[:2]
    people = photo_backend.estimate(image)
    assert people.shape == (1, 18, 3)
    pose = people[0]
    present = pose[:, 2] > 0
    assert present.sum() >= 9
    xy = pose[present, :2]
    assert ((xy >= 0) & (xy < [w, h])).all()
    assert np.isnan(pose[~present, :2]).all()
    y = pose[:, 1]
    head = [J[n] for n in ("nose", "r_eye", "l_eye") if present[J[n]]]
    assert head and np.nanmax(y[head]) < y[J["neck"]]  # head above the shoulders
    hips = [J[n] for n in ("r_hip", "l_hip") if present[J[n]]]
    if hips:
        assert np.nanmax(y[head]) < np.nanmin(y[hips]) and y[J["neck"]] < np.nanmin(y[hips])
    # The head is on one of the people in the picture.
    nose = pose[J["nose"], :2] + [x0, y0]
    assert min(np.hypot(*(nose - np.array(hd))) for hd in heads) < HEAD_TOLERANCE
    # Left and right as seen from the camera.
    right, left = pose[J["r_shoulder"], 0], pose[J["l_shoulder"], 0]
    if facing == "front":
        assert right < left
        if present[J["r_eye"]] and present[J["l_eye"]]:
            assert pose[J["r_eye"], 0] < pose[J["l_eye"], 0]
    elif facing == "back":
        assert right > left


@needs_mediapipe
def test_nobody_found_is_an_empty_array(shared_data, photo_backend):
    # Full 000192: four small people on a baseball field, at distance / from behind; MediaPipe's
    # close-range detector finds none of them (its documented limit; their crops are found above).
    people = photo_backend.estimate(read_photo(shared_data, "000192"))
    assert people.shape == (0, 18, 3)


@needs_mediapipe
def test_video_mode_follows_the_person(shared_data):
    from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

    image = read_photo(shared_data, "000294")
    with MediaPipePoseBackend() as backend:
        poses = [backend.estimate(image) for _ in range(3)]
    assert all(p.shape == (1, 18, 3) for p in poses)
    np.testing.assert_allclose(poses[2][0, J["nose"], :2], poses[0][0, J["nose"], :2], atol=5)


@needs_mediapipe
def test_bad_input_is_refused(photo_backend):
    with pytest.raises(ValueError, match="BGR uint8"):
        photo_backend.estimate(np.zeros((10, 10), dtype=np.uint8))
    with pytest.raises(ValueError, match="model_complexity"):
        from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

        MediaPipePoseBackend(model_complexity=2)


@needs_mediapipe
def test_protobuf_too_new_is_named_before_mediapipe_fails(monkeypatch):
    # With protobuf >= 5, mediapipe 0.10.14 breaks deep inside Pose(); the backend says why up front.
    import google.protobuf

    from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

    monkeypatch.setattr(google.protobuf, "__version__", "7.37.0")
    with pytest.raises(MediaPipeUnavailable, match=r"protobuf<5, found protobuf 7.37.0.*environment-mediapipe"):
        MediaPipePoseBackend()


@needs_mediapipe
def test_threads_change_the_speed_not_the_landmarks(shared_data):
    # threads= sets XNNPACK's thread count in the graph's two InferenceCalculator nodes; the same images
    # in video mode (detector, then tracking) give the same landmarks with 1 and 2 threads.
    from har_utils.perception.pose_backends import open_pose_backend

    images = [read_photo(shared_data, stem) for stem in ("000294", "000294", "000459", "000459", "000192")]
    results = {}
    for threads in (1, 2):
        with open_pose_backend(f"mediapipe?threads={threads}") as backend:
            assert backend.threads == threads
            results[threads] = [backend.landmarks(image) for image in images]
    assert [lm is None for lm in results[1]] == [False, False, False, False, True]
    for one, two in zip(results[1], results[2]):
        if one is not None:
            np.testing.assert_allclose(two, one, atol=1e-5)
    with pytest.raises(ValueError, match="threads=0"):
        open_pose_backend("mediapipe?threads=0")


@needs_mediapipe
def test_a_graph_without_inference_nodes_is_named(monkeypatch):
    # the thread setting relies on 0.10.14's graph; a mediapipe whose graph has no InferenceCalculator says so
    from mediapipe.python import solution_base

    from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

    real = solution_base.SolutionBase._modify_calculator_options

    def without_inference(self, config, params):
        real(self, config, params)
        for node in config.node:
            if node.calculator.startswith("InferenceCalculator"):
                node.calculator = "PassThroughCalculator"

    monkeypatch.setattr(solution_base.SolutionBase, "_modify_calculator_options", without_inference)
    with pytest.raises(MediaPipeUnavailable, match="no InferenceCalculator"):
        MediaPipePoseBackend(threads=2)

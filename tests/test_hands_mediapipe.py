"""MediaPipe Hands in the MediaPipe pose backend (`hands=True`): the side and ownership rules on
constructed hands (always), and the real models on the real photos in shared/data/images (skipped
when the optional extra is not installed).

Which hand is which on the photos was read off the pictures and the body pose: in 000294 the man
raises his right hand to a pan (image x ~ 290, y ~ 200) and holds his left out low (x ~ 330-390,
y ~ 330); in 000459 the girl's left hand is up by her face (x ~ 475), her right is out of the picture;
in 000241 and 000536 MediaPipe Hands also finds a hand of another person in the picture.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from har_utils.core.skeleton import HAND21_POINTS, JOINT_INDEX
from har_utils.perception.hands_mediapipe import POSE_WRIST, WRIST_GATE, hands_of_person

needs_mediapipe = pytest.mark.skipif(
    importlib.util.find_spec("mediapipe") is None,
    reason="mediapipe (optional extra 'mediapipe', environment-mediapipe.lock) is not installed",
)
SIZE = (400, 300)
R, L = slice(0, 21), slice(21, 42)  # the right hand's rows, then the left's (skeleton.HAND_JOINTS)


def body_with_wrists(r_wrist, l_wrist) -> np.ndarray:
    """(33, 4) MediaPipe Pose landmarks (normalised) with the person's wrists at these pixels."""
    lm = np.full((33, 4), 0.5)
    lm[POSE_WRIST["r"], :2] = np.divide(r_wrist, SIZE)
    lm[POSE_WRIST["l"], :2] = np.divide(l_wrist, SIZE)
    return lm


def hand_at(wrist, size: float = 40.0) -> np.ndarray:
    """(21, 3) normalised landmarks of a hand whose wrist is at `wrist` (pixels), `size` pixels across."""
    xy = np.array(wrist, float) + np.c_[np.linspace(0, size / np.sqrt(2), 21), -np.linspace(0, size / np.sqrt(2), 21)]
    return np.c_[xy / SIZE, np.zeros(21)]


def test_mediapipes_selfie_labels_become_the_persons_sides():
    body = body_with_wrists((100, 200), (300, 200))  # facing the camera: the right wrist at the smaller x
    out = hands_of_person([(hand_at((305, 195)), "Right", 0.8), (hand_at((98, 204)), "Left", 0.95)], body, SIZE)
    assert out.shape == (42, 3)
    np.testing.assert_allclose(out[R][0, :2], [98, 204])
    np.testing.assert_allclose(out[L][0, :2], [305, 195])
    assert (out[R, 2] == 0.95).all() and (out[L, 2] == 0.8).all()  # the handedness score, for all 21 points


def test_a_hand_far_from_its_sides_wrist_is_someone_elses():
    body = body_with_wrists((100, 200), (300, 200))
    far = (100 + WRIST_GATE * 40 + 5, 200)  # just beyond the gate of a 40-pixel hand
    out = hands_of_person([(hand_at(far), "Left", 0.9), (hand_at((300, 200)), "Left", 0.9)], body, SIZE)
    assert np.isnan(out[R, :2]).all() and (out[R, 2] == 0).all()  # one labelled right, lying on the left wrist
    assert np.isnan(out[L, :2]).all()
    near = (100 + WRIST_GATE * 40 - 5, 200)
    assert np.isfinite(hands_of_person([(hand_at(near), "Left", 0.9)], body, SIZE)[R, :2]).all()


def test_two_hands_claiming_one_side_the_nearer_wins_and_nobody_has_no_hands():
    body = body_with_wrists((100, 200), (300, 200))
    out = hands_of_person([(hand_at((120, 200)), "Left", 0.99), (hand_at((104, 200)), "Left", 0.6)], body, SIZE)
    np.testing.assert_allclose(out[R][0, :2], [104, 200])
    assert np.isnan(hands_of_person([(hand_at((100, 200)), "Left", 0.9)], None, SIZE)[:, :2]).all()


def test_points_outside_the_image_are_missing_and_bad_labels_are_refused():
    body = body_with_wrists((390, 200), (300, 200))
    out = hands_of_person([(hand_at((390, 200), size=60), "Left", 0.9)], body, SIZE)  # the hand runs off the right edge
    outside = np.isnan(out[R, 0])
    assert outside.any() and not outside.all() and (out[R][outside, 2] == 0).all() and (out[R][~outside, 2] > 0).all()
    with pytest.raises(ValueError, match="'Left' or 'Right', got 'left'"):
        hands_of_person([(hand_at((100, 200)), "left", 0.9)], body, SIZE)
    with pytest.raises(ValueError, match=r"shape \(21, 2\) or \(21, 3\)"):
        hands_of_person([(hand_at((100, 200))[:20], "Left", 0.9)], body, SIZE)


@needs_mediapipe
def test_mediapipes_hand_landmarks_are_openposes_hand_order():
    import mediapipe as mp

    spelled = {"INDEX_FINGER": "index", "MIDDLE_FINGER": "middle", "RING_FINGER": "ring", "PINKY": "pinky"}
    names = []
    for landmark in sorted(mp.solutions.hands.HandLandmark, key=int):
        name = landmark.name
        for long, short in spelled.items():
            name = name.replace(long, short)
        names.append("hand_wrist" if name == "WRIST" else name.lower())
    assert names == list(HAND21_POINTS)


# ----------------------------------------------------------------------------- the real models


@pytest.fixture(scope="module")
def photos(shared_data):
    """The four photos with a person MediaPipe Pose finds and hands in view: people with hands, without."""
    import cv2

    from har_utils.perception.pose_mediapipe import MediaPipePoseBackend

    images = {}
    for stem in ("000294", "000459", "000241", "000536"):
        path = shared_data / "images" / f"COCO_val2014_{int(stem):012d}.jpg"
        images[stem] = cv2.imread(str(path))
        assert images[stem] is not None, f"{path} is missing or not an image"
    with MediaPipePoseBackend(static_image_mode=True, hands=True) as with_hands:
        found = {stem: with_hands.estimate(image) for stem, image in images.items()}
    with MediaPipePoseBackend(static_image_mode=True) as body_only:
        bodies = {stem: body_only.estimate(image) for stem, image in images.items()}
    return images, found, bodies


def _hand(people: np.ndarray, side: str) -> np.ndarray:
    return people[0, 18:][R if side == "r" else L]


@needs_mediapipe
def test_real_hands_are_at_the_bodys_wrists_on_their_side(photos):
    images, found, bodies = photos
    for stem, people in found.items():
        assert people.shape == (1, 18 + 42, 3), stem
        np.testing.assert_array_equal(people[:, :18], bodies[stem])  # hands change nothing of the body
    seen = {stem: {s for s in "rl" if np.isfinite(_hand(p, s)[0, :2]).all()} for stem, p in found.items()}
    assert seen == {"000294": {"r", "l"}, "000459": {"l"}, "000241": {"r"}, "000536": set()}
    for stem, sides in seen.items():
        h, w = images[stem].shape[:2]
        for side in sides:
            hand = _hand(found[stem], side)
            kept = hand[:, 2] > 0
            assert kept.sum() >= 18 and (hand[kept, 2] <= 1).all(), (stem, side)
            assert ((hand[kept, :2] >= 0) & (hand[kept, :2] < [w, h])).all()
            wrist = found[stem][0, JOINT_INDEX[f"{side}_wrist"]]
            if wrist[2] > 0:  # the body's own wrist of that side, where the pose kept it
                assert np.hypot(*(hand[0, :2] - wrist[:2])) < 15, (stem, side)
    # read off the photos: the man's raised right hand, his low left one; the girl's left by her face
    assert np.hypot(*(_hand(found["000294"], "r")[0, :2] - (290, 200))) < 20
    assert 320 < _hand(found["000294"], "l")[0, 0] < 400 and 310 < _hand(found["000294"], "l")[0, 1] < 350
    assert 440 < _hand(found["000459"], "l")[0, 0] < 500
    # a raised hand's fingertips above its wrist
    for stem, side in (("000294", "r"), ("000459", "l")):
        hand = _hand(found[stem], side)
        assert hand[HAND21_POINTS.index("middle_tip"), 1] < hand[0, 1] - 20, stem


@needs_mediapipe
def test_har_lives_camera_path_opens_mediapipe_with_hands_for_a_model_trained_with_them(tmp_path):
    from har_utils.core.features import FEATURE_SETS, hands2d_columns, pose2d_columns
    from har_utils.live.runner import LiveOptions, run_live
    from har_utils.live.sources import open_live_source
    from har_utils.live.streaming import LoadedModel
    from har_utils.models.train import build_classifier

    columns = pose2d_columns() + hands2d_columns()
    assert FEATURE_SETS["2d_hands"] == ("pose2d", "hands2d")
    groups = {"pose2d": slice(0, 36), "hands2d": slice(36, 36 + 84)}
    clf = build_classifier(
        "fnn", 2, groups, {"epochs": 1, "threads": 1}, seed=0, class_names=["a", "b"], feature_names=columns
    )
    rng = np.random.default_rng(0)
    clf.fit([(rng.normal(size=(20, len(columns))).astype(np.float32), rng.integers(0, 2, 20))], [], progress=False)
    loaded = LoadedModel(uri="test", predictor=clf.predictor, run_id=None, columns=columns, classes=["a", "b"])
    source, featurizer = open_live_source(
        "synthetic:ech?fps=13&size=320x240&scale=0.3", loaded, pose="mediapipe?static_image_mode=1"
    )
    try:
        assert featurizer.pose.hands and featurizer.pose.name == "mediapipe_pose+hands"
        assert set(columns) <= set(featurizer.columns)
        msgs: list[dict] = []
        summary = run_live(
            source,
            loaded,
            LiveOptions(realtime=False, max_frames=3, stall_periods=1000),
            features=featurizer,
            publish=False,
            on_message=msgs.append,
        )
    finally:
        featurizer.pose.close()
    assert summary.frames == 3 and len(msgs) == 3


def test_har_extract_with_hands2d_writes_the_group_and_refuses_a_backend_without_hands(tmp_path, capsys):
    from har_utils.cli import main as har
    from har_utils.core.dataset import read_manifest
    from har_utils.core.features import hands2d_columns, hands2d_conf_columns

    rec = tmp_path / "rec"
    assert har(["record", "synthetic:ech?size=64x48", str(rec), "--frames", "3"]) == 0
    code = har(
        ["extract", str(rec), "--out", str(tmp_path / "x"), "--pose", "openpose_dnn:models", "--with", "hands2d"]
    )
    err = capsys.readouterr().err
    assert code == 2 and "'openpose_dnn:models' gives body joints only" in err and "mediapipe" in err
    assert not (tmp_path / "x").exists()
    if importlib.util.find_spec("mediapipe") is None:
        return
    pose = "mediapipe?static_image_mode=1"
    out = tmp_path / "ds"
    assert har(["extract", str(rec), "--out", str(out), "--pose", pose, "--objects", "none", "--with", "hands2d"]) == 0
    groups = read_manifest(out).groups
    assert groups["hands2d"] == hands2d_columns() and groups["hands2d_conf"] == hands2d_conf_columns()


def test_the_body_wrists_the_hands_are_gated_on_are_the_pose_backends_wrists():
    from har_utils.perception.pose_mediapipe import MEDIAPIPE_TO_COCO18

    assert POSE_WRIST == {side: MEDIAPIPE_TO_COCO18[f"{side}_wrist"] for side in ("r", "l")}

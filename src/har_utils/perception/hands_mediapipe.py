"""MediaPipe Hands as the hand half of the MediaPipe pose backend: both hands' 21 points in the
`hands2d` slots (skeleton.HAND_JOINTS), for the one person MediaPipe Pose finds.

Why MediaPipe Hands (`mp.solutions.hands.Hands`): its palm detector and hand landmark models
(palm_detection_full, hand_landmark_full) ship in the mediapipe 0.10.14 wheel, so hands run offline
like the body. Holistic would tie the hands to the body too, but runs a 468-point face mesh on
every frame that nothing here uses; two graphs keep the body's joints exactly those of the pose
backend without hands (tests/test_hands_mediapipe.py).

Choices
- Point order: MediaPipe's 21 hand landmarks (WRIST, THUMB_CMC ... PINKY_TIP) are OpenPose's hand
  order, skeleton.HAND21_POINTS, index for index (checked against mediapipe's HandLandmark enum).
- Side: MediaPipe labels handedness as if the image were a mirrored selfie, so on a camera image
  (not mirrored, as every source here delivers it) its "Left" is the person's right hand: "Left" ->
  r_, "Right" -> l_. That is the body's convention (the person's own right is r_wrist, at the
  smaller x when they face the camera); on the photos, each labelled hand lies on the body's wrist
  of the side it is mapped to.
- Whose hand: MediaPipe Hands finds any two hands in the picture, a bystander's too. A hand is the
  person's only if its wrist lies within `WRIST_GATE` hand sizes (the diagonal of its 21 points'
  box) of the body's wrist of that side, taken from MediaPipe Pose's landmark even when that wrist's
  visibility is too low to keep as a joint (Pose still places it, and a hand in view is exactly when
  it is needed). No person, no hands. Two hands claiming one side: the nearer wins.
- Confidence: Hands gives no per-point score; a hand it returns has passed its presence threshold,
  and the confidence of its 21 points is its handedness score (how sure it is which hand it is).
  A point outside the image (Hands extrapolates a hand cut by the border) is missing, as a body
  joint is: NaN x/y, confidence 0; so is every point of a hand not found.
- Video mode (the pose backend's `static_image_mode=0`) tracks the hands from frame to frame, and
  the palm detector runs only while fewer than two hands are tracked; it is reset with the pose.
"""

from __future__ import annotations

import numpy as np

from ..core.skeleton import HAND21_POINTS, HAND_JOINTS, HAND_SIDES

N_HAND_POINTS = len(HAND21_POINTS)  # 21
# MediaPipe's (mirrored-selfie) handedness label -> the person's side on an unmirrored camera image
SIDE_OF_LABEL = {"Left": "r", "Right": "l"}
# MediaPipe Pose's wrist landmark of each side (the person's own right / left, as COCO-18 uses them)
POSE_WRIST = {"r": 16, "l": 15}
# A hand's wrist may be this many hand sizes from the body's wrist: on the photos the person's own hands
# were 0.1-1.0 hand sizes off (1.0: 000294's left, whose pose wrist is extrapolated, visibility 0.24),
# other people's hands 3.3 (000241) and 7.3 (000536).
WRIST_GATE = 1.5


def _checked(landmarks: np.ndarray) -> np.ndarray:
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] != N_HAND_POINTS or lm.shape[1] not in (2, 3):
        raise ValueError(f"MediaPipe Hands landmarks must have shape (21, 2) or (21, 3), got {lm.shape}")
    return lm


def hand_points_from_landmarks(landmarks: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(21, 2) pixel x, y of one hand from MediaPipe's (21, 2 or 3) normalised landmarks; points
    outside the image NaN."""
    lm = _checked(landmarks)
    width, height = image_size
    xy = lm[:, :2] * [width, height]
    inside = np.isfinite(xy).all(axis=1) & (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
    xy[~inside] = np.nan
    return xy


def hands_of_person(
    hands: list[tuple[np.ndarray, str, float]],
    pose_landmarks: np.ndarray | None,
    image_size: tuple[int, int],
    gate: float = WRIST_GATE,
) -> np.ndarray:
    """(42, 3) x, y in pixels and confidence of the person's hands in skeleton.HAND_JOINTS order (right
    hand first) from MediaPipe Hands' `hands` [(landmarks (21, 2|3) normalised, label "Left"|"Right",
    handedness score)] and the person's MediaPipe Pose landmarks (33, 3|4 normalised; None: nobody,
    so no hands). Rules: module docstring. Missing: NaN x/y, confidence 0."""
    out = np.full((len(HAND_JOINTS), 3), np.nan)
    out[:, 2] = 0.0
    if pose_landmarks is None:
        return out
    width, height = image_size
    body = np.asarray(pose_landmarks, dtype=np.float64)[:, :2] * [width, height]
    best: dict[str, tuple[float, np.ndarray, float]] = {}  # side -> (gap in hand sizes, points, score)
    for landmarks, label, score in hands:
        if label not in SIDE_OF_LABEL:
            raise ValueError(f"MediaPipe Hands handedness must be 'Left' or 'Right', got {label!r}")
        side = SIDE_OF_LABEL[label]
        # the box of the unclipped points: a hand cut by the border still has its size
        raw = _checked(landmarks)[:, :2] * [width, height]
        size = float(np.hypot(*(raw.max(axis=0) - raw.min(axis=0))))
        gap = float(np.hypot(*(raw[0] - body[POSE_WRIST[side]]))) / max(size, 1e-9)
        if np.isfinite(gap) and gap <= gate and (side not in best or gap < best[side][0]):
            best[side] = (gap, hand_points_from_landmarks(landmarks, image_size), float(score))
    for k, side in enumerate(HAND_SIDES):
        if side in best:
            _, xy, score = best[side]
            rows = slice(k * N_HAND_POINTS, (k + 1) * N_HAND_POINTS)
            out[rows, :2] = xy
            out[rows, 2] = np.where(np.isnan(xy[:, 0]), 0.0, np.clip(score, 0.0, 1.0))
    return out


def hands_found(result) -> list[tuple[np.ndarray, str, float]]:
    """[(landmarks (21, 3) normalised x, y, z, label, handedness score)] of a Hands.process result."""
    found = []
    for landmarks, handedness in zip(result.multi_hand_landmarks or [], result.multi_handedness or []):
        best = handedness.classification[0]
        found.append((np.array([(p.x, p.y, p.z) for p in landmarks.landmark]), best.label, float(best.score)))
    return found


__all__ = [
    "N_HAND_POINTS",
    "POSE_WRIST",
    "SIDE_OF_LABEL",
    "WRIST_GATE",
    "hand_points_from_landmarks",
    "hands_found",
    "hands_of_person",
]

"""The COCO-18 skeleton that OpenPose writes and every feature table uses.

Joint order, names and limbs are fixed here once; importers map other layouts
(BODY_25, MediaPipe's 33 landmarks) onto it.
"""
from __future__ import annotations

COCO18_JOINTS: tuple[str, ...] = (
    "nose", "neck",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_hip", "r_knee", "r_ankle",
    "l_hip", "l_knee", "l_ankle",
    "r_eye", "l_eye", "r_ear", "l_ear",
)
JOINT_INDEX = {name: i for i, name in enumerate(COCO18_JOINTS)}

# BODY_25 keeps the COCO-18 joints at these indices (drops MidHip=8 and the feet 19-24).
BODY25_TO_COCO18: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18)

# Limbs as OpenPose draws the COCO model (pairs of joint names).
COCO18_LIMBS: tuple[tuple[str, str], ...] = (
    ("neck", "r_shoulder"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_wrist"),
    ("neck", "l_shoulder"), ("l_shoulder", "l_elbow"), ("l_elbow", "l_wrist"),
    ("neck", "r_hip"), ("r_hip", "r_knee"), ("r_knee", "r_ankle"),
    ("neck", "l_hip"), ("l_hip", "l_knee"), ("l_knee", "l_ankle"),
    ("neck", "nose"), ("nose", "r_eye"), ("r_eye", "r_ear"),
    ("nose", "l_eye"), ("l_eye", "l_ear"),
)

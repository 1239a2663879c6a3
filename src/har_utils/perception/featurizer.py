"""One frame's features, computed the same way for extraction and for live recognition.

`FrameFeaturizer.observe(frame)` does the per-frame perception: every person's COCO-18 joints
from the pose input (`people_in_frame`), each person's depth per joint (depth.depth_at_joints
with `DepthSettings`), and the object source's detections and raw best score per work piece.
`operator_features(...)` turns the chosen operator's joints, depth and scores into the feature
columns (pose2d, pose2d_conf, depth, obj with the task's threshold applied; hands2d, hands2d_conf
when the pose input gives hands: `hands = True`, each person's 18 body joints followed by the 42
points of skeleton.HAND_JOINTS). Hands ride with their person through the same code: the operator is
chosen on the body joints alone and depth is read at the body joints only, so a pose input with
hands gives the same pose2d and depth as without.

Extraction (perception.extract) stores the observations and chooses the operator once over the
whole recording (operator.choose_operator, a recurrence that only looks back), then calls
`operator_features` for all frames at once. Live (`FrameFeaturizer.__call__`) steps the same
recurrence one frame at a time (operator.OperatorTracker) and calls it for one frame: the same code
between the two, so a frame gives the same row (tests/test_featurizer.py).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.features import (
    depth_columns,
    hands2d_columns,
    hands2d_conf_columns,
    object_columns,
    pose2d_columns,
    pose2d_conf_columns,
)
from ..core.interfaces import Detection, Frame, ObjectBackend, PoseBackend
from ..core.skeleton import COCO18_JOINTS, HAND_JOINTS
from .depth import DEFAULT_MIN_VALID, DEFAULT_WINDOW, VALID_RANGE_MM, depth_at_joints
from .objects import FrameDetections, apply_threshold, detections_for, max_scores
from .operator import OperatorRule, OperatorTracker
from .pose_backends import FramePoses, PoseInputError

_J = len(COCO18_JOINTS)
_H = len(HAND_JOINTS)


def gives_hands(pose: Any) -> bool:
    """Whether a pose input's people carry both hands after their body joints (`hands = True`)."""
    return bool(getattr(pose, "hands", False))


@dataclass(frozen=True)
class DepthSettings:
    """How depth is read at the joints (depth.depth_at_joints)."""

    window: float = DEFAULT_WINDOW
    valid_range_mm: tuple[float, float] = VALID_RANGE_MM
    min_valid: float = DEFAULT_MIN_VALID


@dataclass
class FrameObservation:
    """What perception found in one frame, before an operator is chosen."""

    index: int
    people: np.ndarray  # (P, 18 [+ 42 hand points], 3) x, y pixels (NaN = missing), confidence (0 = missing)
    depth: np.ndarray  # (P, 18) float32 mm, NaN where missing or invalid
    detections: list[Detection] = field(default_factory=list)
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))  # raw best score per piece


def people_in_frame(pose: PoseBackend | FramePoses, frame: Frame, where: str) -> np.ndarray:
    """(P, 18, 3) float64 from the pose input ((P, 60, 3) when it gives hands), missing joints NaN
    x/y and confidence 0."""
    found = pose.poses_at(frame.index) if isinstance(pose, FramePoses) else pose.estimate(frame.color)
    kp = np.asarray(found, dtype=np.float64)
    joints = _J + _H if gives_hands(pose) else _J
    if kp.ndim != 3 or kp.shape[1:] != (joints, 3):
        shape = "(P, 18 + 42 hand points, 3)" if joints > _J else "(P, 18, 3)"
        raise PoseInputError(f"{where}: pose backend {pose.name!r} returned shape {kp.shape}, expected {shape}")
    kp = kp.copy()
    missing = ~np.isfinite(kp[..., :2]).all(axis=-1)
    kp[missing, :2] = np.nan
    if isinstance(pose, FramePoses) and len(kp):
        # poses computed beforehand (OpenPose JSON) may be of another video size than this recording's
        h, w = frame.color.shape[:2]
        xy = kp[..., :2][~missing]
        outside = (xy[:, 0] < 0) | (xy[:, 0] > w) | (xy[:, 1] < 0) | (xy[:, 1] > h)
        if outside.any():
            x, y = xy[int(np.argmax(outside))]
            raise PoseInputError(
                f"{where}: pose input {pose.name!r} has a joint at ({x:.1f}, {y:.1f}), outside "
                f"the {w}x{h} colour image; were the poses computed on another video size?"
            )
    conf = np.nan_to_num(kp[..., 2], nan=0.0)
    kp[..., 2] = np.where(missing, 0.0, np.clip(conf, 0.0, 1.0))
    return kp


def feature_columns(pieces: Sequence[str] = (), hands: bool = False) -> list[str]:
    """The columns `operator_features` gives, in the order of the core feature groups."""
    return (
        pose2d_columns()
        + pose2d_conf_columns()
        + (hands2d_columns() + hands2d_conf_columns() if hands else [])
        + depth_columns()
        + (object_columns(list(pieces)) if pieces else [])
    )


def operator_features(
    pose: np.ndarray,
    depth: np.ndarray,
    scores: np.ndarray | None = None,
    pieces: Sequence[str] = (),
    threshold: float = 0.0,
    scale: tuple[float, float] | None = None,
) -> dict[str, np.ndarray]:
    """{column: (T,) values} for T frames of the chosen operator.

    pose (T, 18, 3) (NaN rows where no operator; (T, 60, 3) with both hands' points after the body's
    joints: then hands2d and hands2d_conf too), depth (T, 18), scores (T, len(pieces)) raw best
    scores (thresholded here, objects.apply_threshold), `scale` (sx, sy) maps the joints to the
    image size a model was trained on. A missing joint has confidence 0.
    """
    pose = np.asarray(pose, dtype=np.float64)
    n = len(pose)
    xy = pose[..., :2] * np.asarray(scale, dtype=np.float64) if scale is not None else pose[..., :2]
    conf = np.where(np.isnan(xy[..., 0]), 0.0, np.nan_to_num(pose[..., 2], nan=0.0))
    if pose.shape[1] not in (_J, _J + _H):
        raise ValueError(f"operator pose must have 18 or 18 + 42 joints, got shape {pose.shape}")
    out = dict(zip(pose2d_columns(), xy[:, :_J].reshape(n, -1).T))
    out.update(zip(pose2d_conf_columns(), conf[:, :_J].T))
    if pose.shape[1] > _J:
        out.update(zip(hands2d_columns(), xy[:, _J:].reshape(n, -1).T))
        out.update(zip(hands2d_conf_columns(), conf[:, _J:].T))
    out.update(zip(depth_columns(), np.asarray(depth, dtype=np.float32).reshape(n, _J).T))
    if pieces:
        raw = np.asarray(scores, dtype=np.float32).reshape(n, len(pieces))
        out.update(zip(object_columns(list(pieces)), apply_threshold(raw, threshold).T))
    return out


def _ms_since(t0: float) -> float:
    return 1000.0 * (time.perf_counter() - t0)


class FrameFeaturizer:
    """RGB-D `Frame` -> raw feature vector in `columns` order (module docstring).

    pose: a PoseBackend or a FramePoses; objects: an ObjectBackend or FrameDetections (None: no
    obj features), scored for `pieces` and thresholded at `threshold`; depth: DepthSettings.
    Calling it chooses the operator online with operator.OperatorTracker, one step per call: the
    whole-recording choice the extraction makes, at a constant cost per frame. image_size: the (width,
    height) a model's pose coordinates refer to (its training dataset's manifest `image_size`);
    joints are scaled to it when the camera's colour size differs. Per-stage milliseconds of the
    last call are in `last_stages_ms` (pose, depth, objects, operator). A pose input with hands
    (`gives_hands`) adds the hands2d and hands2d_conf columns.

    A call is `pose_of(frame)` then `features_from(frame, people)`: the live runner runs the two
    halves in two threads (the pose of frame k+1 overlaps the rest of frame k), with the same result,
    and computes the frame's `objects_of(frame)` in a third while its pose runs.
    """

    def __init__(
        self,
        pose: Any,
        objects: ObjectBackend | FrameDetections | None = None,
        pieces: Sequence[str] = (),
        threshold: float = 0.0,
        image_size: tuple[int, int] | None = None,
        rule: OperatorRule | None = None,
        depth: DepthSettings | None = None,
    ):
        self.pose, self.objects, self.pieces = pose, objects, list(pieces)
        if objects is None and self.pieces:
            raise ValueError(f"work pieces {self.pieces} given but no object backend to detect them")
        self.threshold = float(threshold)
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.rule = rule or OperatorRule()
        self.depth = depth or DepthSettings()
        self._operator = OperatorTracker(_J, self.rule)  # the operator is chosen on the body alone
        self.hands = gives_hands(pose)
        self._joints = _J + _H if self.hands else _J
        self.columns = feature_columns(self.pieces, self.hands)
        self.last_stages_ms: dict[str, float] = {}

    def pose_of(self, frame: Frame, where: str | None = None, stages: dict | None = None) -> np.ndarray:
        """Every person's joints in one frame (people_in_frame): the first half of a frame's features;
        its milliseconds go into `stages` (pose).

        It touches only the pose backend, so a live pipeline runs it in its own thread, one frame
        ahead of `features_from` (which touches everything else)."""
        t = time.perf_counter()
        people = people_in_frame(self.pose, frame, where or f"frame {frame.index}")
        if stages is not None:
            stages["pose"] = _ms_since(t)
        return people

    def objects_of(self, frame: Frame, stages: dict | None = None) -> tuple[list[Detection], np.ndarray]:
        """The object source's detections in `frame` and the raw best score of each work piece (no
        object source: none). They depend on the colour image alone, not on the pose, so a live
        pipeline computes them while the pose backend runs (live.runner); milliseconds: `objects`."""
        if self.objects is None:
            return [], np.zeros(0, np.float32)
        t = time.perf_counter()
        detections = detections_for(self.objects, frame.index, frame.color)
        scores = max_scores(detections, self.pieces)
        if stages is not None:
            stages["objects"] = _ms_since(t)
        return detections, scores

    def observe_people(
        self,
        frame: Frame,
        people: np.ndarray,
        stages: dict | None = None,
        objects: tuple[list[Detection], np.ndarray] | None = None,
    ) -> FrameObservation:
        """Depth per joint of every person in `people` (from `pose_of`), detections and raw scores
        (`objects`: this frame's `objects_of`, computed here when not given); the milliseconds of
        each part go into `stages` (depth, objects)."""
        stages = {} if stages is None else stages
        t = time.perf_counter()
        if frame.depth is not None and len(people):
            h, w = frame.color.shape[:2]
            depth = depth_at_joints(
                frame.depth,
                people[:, :_J, :2],  # the body's joints only: depth is a body feature
                (w, h),
                self.depth.window,
                self.depth.valid_range_mm,
                self.depth.min_valid,
            )
        else:
            depth = np.full((len(people), _J), np.nan, dtype=np.float32)
        stages["depth"] = _ms_since(t)
        obs = FrameObservation(int(frame.index), people, depth)
        if self.objects is not None:
            obs.detections, obs.scores = objects if objects is not None else self.objects_of(frame, stages)
        return obs

    def observe(self, frame: Frame, where: str | None = None) -> FrameObservation:
        """Pose, depth per joint of every person, detections and raw scores of one frame."""
        stages: dict = {}
        obs = self.observe_people(frame, self.pose_of(frame, where, stages), stages)
        self.last_stages_ms = stages
        return obs

    def reset(self) -> None:
        """Forget the operator-choice history (a new stream)."""
        self._operator.reset()

    def __call__(self, frame: Frame) -> np.ndarray:
        stages: dict = {}
        row = self.features_from(frame, self.pose_of(frame, stages=stages), stages)
        self.last_stages_ms = stages
        return row

    def features_from(
        self,
        frame: Frame,
        people: np.ndarray,
        stages: dict | None = None,
        objects: tuple[list[Detection], np.ndarray] | None = None,
    ) -> np.ndarray:
        """The feature row of `frame` given its `people` (from `pose_of`) and, when already computed,
        its `objects` (`objects_of`): depth, objects, the online operator choice (which advances the
        history: call it once per frame, in frame order). `self(frame)` is
        `features_from(frame, pose_of(frame))`; milliseconds go into `stages`."""
        stages = {} if stages is None else stages
        obs = self.observe_people(frame, people, stages, objects)
        t = time.perf_counter()
        k, _ = self._operator.step(obs.people[:, :_J])
        if k >= 0:
            pose, depth = obs.people[k][None], obs.depth[k][None]
        else:
            pose, depth = np.full((1, self._joints, 3), np.nan), np.full((1, _J), np.nan, dtype=np.float32)
        stages["operator"] = _ms_since(t)
        h, w = frame.color.shape[:2]
        scale = None
        if self.image_size is not None and self.image_size != (w, h):
            scale = (self.image_size[0] / w, self.image_size[1] / h)
        row = operator_features(
            pose, depth, obs.scores[None] if self.pieces else None, self.pieces, self.threshold, scale
        )
        return np.array([row[c][0] for c in self.columns], dtype=np.float32)


__all__ = [
    "DepthSettings",
    "FrameFeaturizer",
    "FrameObservation",
    "feature_columns",
    "gives_hands",
    "operator_features",
    "people_in_frame",
]

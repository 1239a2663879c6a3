"""Which of several detected people is the operator: acquire the largest, follow them, re-acquire
after a long absence (the rules are in perception.openpose_json's docstring, section 'Choosing the operator').
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ----------------------------------------------------------------------------- choosing the operator


@dataclass(frozen=True)
class OperatorRule:
    """Parameters of the operator choice (rules 1-3 of the module docstring)."""

    max_missing: int = 13  # frames (one second at the thesis's 13 fps) before falling back to the largest person
    max_step: float = 0.5  # largest mean joint move per frame, as a fraction of the body's box diagonal
    min_joints: int = 5  # present joints a person needs to be (re)acquired; drops 3-joint fragments

    def __post_init__(self):
        if self.max_missing < 0 or self.max_step <= 0 or self.min_joints < 1:
            raise ValueError(f"invalid OperatorRule {self}: need max_missing >= 0, max_step > 0, min_joints >= 1")


@dataclass(frozen=True)
class OperatorChoice:
    person: np.ndarray  # (T,) index into the keypoints of the operator in each frame row, -1 where absent
    acquired: np.ndarray  # (T,) True where the operator was (re)acquired by size instead of followed


_NEVER = np.iinfo(np.int64).min // 2  # the frame row of a joint the track has not seen


def _people_summary(kp: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per person of (N, J, >=2) keypoints: xy, NaN-free xy0, present (N, J), box area, summed
    confidence, present joints. Row by row, so a frame's people give the same values alone as among all."""
    xy = kp[..., :2]
    present = ~np.isnan(xy).any(axis=-1)  # (N, J)
    n_present = present.sum(axis=1)
    lo = np.where(present[..., None], xy, np.inf).min(axis=1)
    hi = np.where(present[..., None], xy, -np.inf).max(axis=1)
    extent = np.where(n_present[:, None] > 0, hi - lo, 0.0)  # (N, 2)
    area = extent[:, 0] * extent[:, 1]
    confidence = np.nansum(kp[..., 2], axis=1) if kp.shape[2] > 2 else n_present.astype(float)
    xy0 = np.where(present[..., None], xy, 0.0)  # NaN-free copy; `present` says which values count
    return xy, xy0, present, area, confidence, n_present


class OperatorTracker:
    """The operator choice one frame at a time (module docstring, rules 1-3): `step(people)` gives the
    row of the operator among that frame's people, or -1. The choice only looks back, so stepping
    through a recording gives exactly what `choose_operator` gives for it, at a constant cost per
    frame: the live featurizer steps it, extraction runs `choose_operator`."""

    def __init__(self, n_joints: int, rule: OperatorRule | None = None):
        self.rule = rule or OperatorRule()
        self.n_joints = int(n_joints)
        self.reset()

    def reset(self) -> None:
        """A new stream: no operator yet."""
        # The operator's pose: each joint's latest position in the track and the frame row it was seen in.
        self.ref_xy = np.zeros((self.n_joints, 2))
        self.seen = np.full(self.n_joints, _NEVER)
        self.last = -1  # frame row the operator was last seen in
        self.t = -1  # the current frame row

    def step(self, people: np.ndarray) -> tuple[int, bool]:
        """(row of the operator in `people` (P, J, 3) or -1, whether they were (re)acquired by size)."""
        kp = np.asarray(people, dtype=np.float64)
        if kp.ndim != 3 or kp.shape[1] != self.n_joints or kp.shape[2] < 2:
            raise ValueError(f"people {kp.shape} are not (P, {self.n_joints}, >=2) keypoints")
        return self._advance(_people_summary(kp), 0, len(kp))

    def _advance(self, summary: tuple[np.ndarray, ...], a: int, b: int) -> tuple[int, bool]:
        """One frame whose people are rows a:b of `summary` (`_people_summary`): (row - a or -1, acquired)."""
        self.t += 1
        if a == b:
            return -1, False
        rule, t = self.rule, self.t
        xy, xy0, present, area, confidence, n_present = summary
        pick, acquired = -1, False
        if self.last >= 0 and t - self.last <= rule.max_missing + 1:
            live = self.seen >= t - rule.max_missing - 1  # (J,) joints recent enough to compare
            ref = self.ref_xy[live]
            ref_extent = ref.max(axis=0) - ref.min(axis=0)
            gate = rule.max_step * float(np.hypot(ref_extent[0], ref_extent[1]))
            shared = present[a:b] & live  # (P, J)
            n_shared = shared.sum(axis=1)
            step = xy0[a:b] - self.ref_xy
            dist = np.where(shared, np.hypot(step[..., 0], step[..., 1]), np.inf)  # (P, J)
            ok = (n_shared > 0) & (dist.sum(axis=1, where=shared) <= gate * n_shared)  # mean shared distance <= G
            if ok.any():
                # Cost over the operator's live joints: each joint's distance, capped at the gate.
                capped = np.minimum(dist, gate).sum(axis=1, where=live)
                pick = a + int(np.argmin(np.where(ok, capped, np.inf)))
        eligible = n_present[a:b] >= rule.min_joints
        if pick < 0 and (self.last < 0 or t - self.last > rule.max_missing) and eligible.any():
            # lexsort's last key is primary: largest eligible box, then most confident.
            order = np.lexsort((confidence[a:b], area[a:b], eligible))
            pick = a + int(order[-1])
            acquired = True
            self.seen[:] = _NEVER  # a new track: forget the old operator's joints
        if pick < 0:
            return -1, False
        p = present[pick]
        self.ref_xy[p] = xy[pick, p]
        self.seen[p] = t
        self.last = t
        return pick - a, acquired


def choose_operator(keypoints: np.ndarray, offsets: np.ndarray, rule: OperatorRule | None = None) -> OperatorChoice:
    """Pick one person per frame that stays the same person over time (module docstring, rules 1-3).

    `keypoints` is (N, J, 3) with NaN for missing joints and `offsets` (T + 1,) splits it into frames.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    offsets = np.asarray(offsets, dtype=np.int64)
    if kp.ndim != 3 or kp.shape[2] < 2 or offsets.ndim != 1 or offsets[-1] != len(kp) or (np.diff(offsets) < 0).any():
        raise ValueError(f"keypoints {kp.shape} and offsets {offsets.shape} do not describe people per frame")
    summary = _people_summary(kp)  # everything per person at once, for the whole recording
    tracker = OperatorTracker(kp.shape[1], rule)
    n_frames = len(offsets) - 1
    person = np.full(n_frames, -1, dtype=np.int64)
    acquired = np.zeros(n_frames, dtype=bool)
    for t in range(n_frames):
        a = int(offsets[t])
        k, acquired[t] = tracker._advance(summary, a, int(offsets[t + 1]))
        if k >= 0:
            person[t] = a + k
    return OperatorChoice(person=person, acquired=acquired)


def _pose_of(kp: np.ndarray, choice: OperatorChoice) -> np.ndarray:
    """(T, J, 3) the chosen person's joints per frame row, NaN where nobody was chosen."""
    pose = np.full((len(choice.person), kp.shape[1], 3), np.nan)
    has = choice.person >= 0
    pose[has] = kp[choice.person[has]]
    return pose

"""A SIMULATOR of the thesis's two assembly tasks (ECH, CCD): the embedded default dataset.

The recordings it writes are generated, not the thesis's Kinect recordings, and every dataset says
so (manifest ``simulated: true`` and ``description``). They let the whole pipeline run, be tested
and be compared without the original data, on recordings shaped like the thesis's (§5.1, §6.1,
§6.2): the same classes, work pieces, fixed action order with handovers, 13 fps, 1920x1080 joints,
the same feature columns and about the same number of frames. It is deliberately NOT tuned to
reproduce the thesis's accuracy table; it is made hard in the ways the thesis describes (short
start/final poses, ~20-frame handovers, transitions, ECH's neighbouring labyrinth-hanger and
shunt-bracket locations, occluded small parts).

How one recording is made (all task geometry lives in params/tasks/<task>.yaml):

1. Schedule. Each step of the task's ``sequence`` lasts nominal frames x mean-preserving log-normal
   spread / operator speed x practice factor of the run (first runs slower) x ``scale``. A frame's
   label is the step it falls in.
2. Motion. A small body state (floor position and yaw, knee drop, trunk lean, gaze point, and per
   hand a world target with blend weights for "hang" and "carry") is keyframed and joined by
   minimum-jerk segments. The walk/turn between two steps straddles their label boundary, as a hand
   annotator's cut falls somewhere inside a transition. Work steps add task-typical hand motion:
   screwing circles, pressing, fetching screws from a tray, pushing and aligning a frame; handovers
   turn the operator to the handover side and reach with the dominant hand.
3. Body. A stick figure with anthropometric proportions (fractions of body height, Drillis & Contini
   as tabulated by Winter), arms and legs by two-bone IK, trunk and head turning to the gaze point,
   a simple gait while the floor position or yaw changes.
4. Camera. Pinhole model of the Kinect v2 colour camera (1920x1080) placed as in the thesis.
5. Sensors.
   OpenPose-like keypoints: confidence from joint type, occlusion by the torso or the scene (CCD's
   table hides the legs), face orientation (no nose/eyes seen from behind), motion blur and AR noise;
   below the detection threshold the joint is NaN (OpenPose's 0,0) with confidence 0; whole-person
   misses in bursts (more often seen from behind), left/right swaps seen from behind, pixel jitter
   that grows as confidence drops, joints outside the image -> NaN.
   ToF depth at the joint: camera z (mm) of the body surface, noise growing with z^2, slow wander,
   mixed ("flying") pixels at limb edges, invalid bursts (more on hair), NaN outside the depth
   camera's narrower field of view and range and wherever the 2-D joint is missing; where the table
   hides a joint the depth is the table's.
   YOLO-like work-piece scores: exactly 0 before the piece's handover, then a logit driven by
   visibility (size/reflectance, carried in the hand, laid aside, installed, covered by arms or
   torso, blur), AR noise and burst misses; below the task's threshold the score is set to 0.

Variant ``realistic`` (``variant="realistic"``, ``har synth --variant realistic``). The plain
simulator performs exactly the task's ``sequence``, the order the task-order decoder enforces, so
decoded numbers on it are an UPPER BOUND. The realistic variant edits every recording at the level
of its steps and sensors, with the rates of ``REALISTIC`` (overridable in the task YAML under
``simulator.realistic``): work steps skipped or repeated (redone), re-handovers (a handover
segment inserted again between two steps, a dropped piece handed over anew), confusable work
pieces (the detector reports the look-alike piece instead, in bursts), detector cross-talk
(bursts of spurious scores of pieces that are not there), and recordings that start or end
mid-task (cut inside a step). It defaults to 5 operators. Limitation, on purpose simple: a
skipped, repeated or inserted step reuses the simulated frames of that step, so the skeleton
jumps at the splice points like a tracking glitch would; the labels stay exact frame by frame.

Randomness comes only from the ``rng`` passed in; ``write_synthetic_dataset`` derives one generator
per recording from (seed, operator, run), so a recording does not change when others are added.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from .. import __version__
from ..core.dataset import Dataset, frame_table, write_dataset
from ..core.features import (
    DEPTH,
    OBJECTS,
    POSE2D,
    POSE2D_CONF,
    depth_columns,
    object_columns,
    pose2d_columns,
    pose2d_conf_columns,
)
from ..core.skeleton import COCO18_JOINTS, JOINT_INDEX
from ..core.tasks import load_task, validate_task

# Fractions of body height (Drillis & Contini; Winter, Biomechanics of Human Movement, Fig. 4.1).
_HIP_HEIGHT = 0.530 - 0.008      # a little knee bend: the legs are never locked straight
_SHOULDER_HEIGHT = 0.818
_UPPER_ARM, _FOREARM = 0.186, 0.146
_THIGH, _SHANK, _ANKLE_HEIGHT = 0.245, 0.246, 0.039
_HIP_WIDTH = 0.115               # between OpenPose's hip keypoints (wider than the joint centres)
_HEAD_UP, _NOSE_FWD, _EYE_SIDE, _EAR_SIDE = 0.100, 0.055, 0.018, 0.044
_STEP = 0.38                     # step length / height while walking
_SCREWDRIVER = 0.06              # a screwing wrist stands this much further off the work surface

_J = JOINT_INDEX
_N_J = len(COCO18_JOINTS)
_LR_PAIRS = [(_J[f"r_{p}"], _J[f"l_{p}"]) for p in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "eye", "ear")]
# Sensor parameters in the task YAML are given per joint type; this maps each COCO-18 joint to its type.
_JOINT_TYPE = [name.split("_", 1)[-1] for name in COCO18_JOINTS]
_HEAD = {"nose", "eye", "ear"}
_TORSO = {"neck", "shoulder", "hip"}


# ----------------------------------------------------------------------------- operators

@dataclass(frozen=True)
class Operator:
    """One simulated person: body size, tempo and working style."""
    id: str
    height_m: float = 1.75        # body scale: every limb length is a fixed fraction of it
    speed: float = 1.0            # > 1 works faster: durations are divided by it
    handedness: str = "right"     # the hand that receives, screws and presses
    shoulder_ratio: float = 0.235  # shoulder keypoint distance / height
    elbow_flare: float = 0.35     # 0..1: how far the elbows swing out while working
    lean_bias_deg: float = 3.0    # forward bend beyond what reaching needs
    screw_hz: float = 1.6         # hand circling frequency while screwing
    screw_amp_m: float = 0.025
    sway_m: float = 0.012         # standing sway of the body
    precision_m: float = 0.015    # spread of hand placement around a work location
    stance_m: float = 0.26        # ankle separation

    def __post_init__(self):
        limits = {"height_m": (1.2, 2.2), "speed": (0.3, 3.0), "shoulder_ratio": (0.15, 0.32),
                  "elbow_flare": (0.0, 1.0), "lean_bias_deg": (-10.0, 30.0), "screw_hz": (0.2, 5.0),
                  "screw_amp_m": (0.0, 0.1), "sway_m": (0.0, 0.1), "precision_m": (0.0, 0.1),
                  "stance_m": (0.05, 0.6)}
        for name, (lo, hi) in limits.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise ValueError(f"Operator {self.id!r}: field {name!r} = {v!r} is outside [{lo}, {hi}]")
        if self.handedness not in ("right", "left"):
            raise ValueError(f"Operator {self.id!r}: field 'handedness' must be 'right' or 'left', "
                             f"got {self.handedness!r}")


def default_operators(n: int, rng: np.random.Generator) -> list[Operator]:
    """``n`` distinct operators. Height and speed are stratified over their ranges (1.58-1.92 m,
    0.86-1.14) with each draw kept in the middle 40% of its stratum, so even two operators always
    differ clearly in size and tempo (two operators: heights at least 0.10 m apart). Shoulder
    breadth grows with height (broader relative shoulders in taller people); style is drawn freely."""
    if n < 1:
        raise ValueError(f"n_operators must be >= 1, got {n}")
    height_u = (np.arange(n) + 0.5 + 0.4 * (rng.random(n) - 0.5)) / n
    speed_u = (rng.permutation(n) + 0.5 + 0.4 * (rng.random(n) - 0.5)) / n
    ops = []
    for i in range(n):
        ops.append(Operator(
            id=f"op{i + 1}",
            height_m=round(1.58 + 0.34 * float(height_u[i]), 3),
            speed=round(0.86 + 0.28 * float(speed_u[i]), 3),
            handedness="right" if rng.random() < 0.88 else "left",
            shoulder_ratio=round(0.222 + 0.02 * float(height_u[i]) + float(rng.uniform(-0.003, 0.003)), 4),
            elbow_flare=round(0.15 + 0.5 * rng.random(), 3),
            lean_bias_deg=round(float(rng.uniform(0.0, 8.0)), 2),
            screw_hz=round(float(rng.uniform(1.1, 2.1)), 3),
            screw_amp_m=round(float(rng.uniform(0.015, 0.035)), 4),
            sway_m=round(float(rng.uniform(0.006, 0.02)), 4),
            precision_m=round(float(rng.uniform(0.008, 0.025)), 4),
            stance_m=round(float(rng.uniform(0.2, 0.32)), 3),
        ))
    return ops


# ----------------------------------------------------------------------------- small numeric helpers

def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _ar1(rng: np.random.Generator, n: int, shape: tuple, sd: float, corr: float) -> np.ndarray:
    """Stationary AR(1) noise of standard deviation ``sd`` and lag-1 correlation ``corr`` along axis 0."""
    e = rng.standard_normal((n,) + tuple(shape)) * sd * math.sqrt(1.0 - corr ** 2)
    e[0] /= math.sqrt(1.0 - corr ** 2)
    return lfilter([1.0], [1.0, -corr], e, axis=0)


def _bursts(rng: np.random.Generator, n: int, shape: tuple, rate, mean_frames: float) -> np.ndarray:
    """Boolean (n, *shape): events start with probability ``rate`` per frame and last a geometric
    number of frames with mean ``mean_frames`` (sensor dropouts come in runs, not single frames)."""
    starts = rng.random((n,) + tuple(shape)) < rate
    lengths = rng.geometric(1.0 / max(float(mean_frames), 1.0), size=starts.shape)
    delta = np.zeros((n + 1,) + tuple(shape), dtype=np.int32)
    idx = np.nonzero(starts)
    np.add.at(delta, idx, 1)
    np.add.at(delta, (np.minimum(idx[0] + lengths[idx], n),) + idx[1:], -1)
    return np.cumsum(delta[:-1], axis=0) > 0


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _two_bone(root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray):
    """Analytic two-bone IK: (middle joint, end point). Unreachable targets are approached along
    the line root->target; the middle joint bends towards ``pole``."""
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    n = d / np.maximum(dist, 1e-9)
    reach = np.clip(dist, abs(l1 - l2) + 1e-3, (l1 + l2) * 0.999)
    a = (l1 ** 2 - l2 ** 2 + reach ** 2) / (2.0 * reach)
    h = np.sqrt(np.maximum(l1 ** 2 - a ** 2, 0.0))
    p = pole - np.sum(pole * n, axis=-1, keepdims=True) * n
    # A pole parallel to the limb has no bending plane: fall back to world "down".
    degenerate = np.linalg.norm(p, axis=-1, keepdims=True) < 1e-6
    alt = np.array([0.0, 0.0, -1.0]) - n[..., 2:3] * n
    p = _unit(np.where(degenerate, alt, p))
    return root + n * a + p * h, root + n * reach


def _split(rng: np.random.Generator, t0: float, t1: float, weights, jitter: float = 0.3) -> np.ndarray:
    """Boundaries of consecutive phases filling [t0, t1], proportional to jittered ``weights``."""
    w = np.asarray(weights, dtype=float) * rng.uniform(1.0 - jitter, 1.0 + jitter, len(weights))
    w = w / max(w.sum(), 1e-12)
    return t0 + (t1 - t0) * np.concatenate([[0.0], np.cumsum(w)])


def _near_angle(target_deg: float, current_deg: float) -> float:
    """``target_deg`` shifted by whole turns to lie nearest ``current_deg`` (turn the short way)."""
    return target_deg + 360.0 * round((current_deg - target_deg) / 360.0)


# ----------------------------------------------------------------------------- keyframed body state

_CHANNELS = {"root": 2, "yaw": 1, "knee": 1, "lean": 1, "focus": 3, "screw": 1, "press": 1,
             "r_w": 1, "r_c": 1, "r_t": 3, "l_w": 1, "l_c": 1, "l_t": 3}


class _Keyframes:
    """Full-state keyframes joined by minimum-jerk segments; ``to`` moves every changed channel
    from the previous key to the new value, unchanged channels hold."""

    def __init__(self, **start):
        self.slices, k = {}, 0
        for name, width in _CHANNELS.items():
            self.slices[name] = slice(k, k + width)
            k += width
        self.state = np.zeros(k)
        self.times: list[float] = []
        self.values: list[np.ndarray] = []
        self.to(0.0, **start)

    def get(self, name: str) -> np.ndarray:
        v = self.state[self.slices[name]]
        return v.copy() if len(v) > 1 else v[0]

    @property
    def last(self) -> float:
        return self.times[-1] if self.times else -np.inf

    def to(self, t: float, **values) -> None:
        for name, v in values.items():
            self.state[self.slices[name]] = v
        if self.times and t <= self.times[-1]:
            if not values:
                return
            t = self.times[-1] + 1e-3   # a phase squeezed to nothing at tiny scales: near-instant move
        self.times.append(float(t))
        self.values.append(self.state.copy())

    def sample(self, n: int) -> dict[str, np.ndarray]:
        t = np.asarray(self.times)
        v = np.asarray(self.values)
        if len(t) == 1:
            out = np.repeat(v, n, axis=0)
        else:
            f = np.arange(n, dtype=float)
            i = np.clip(np.searchsorted(t, f, side="right") - 1, 0, len(t) - 2)
            s = np.clip((f - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
            b = s ** 3 * (10.0 - 15.0 * s + 6.0 * s ** 2)   # minimum-jerk profile
            out = v[i] + (v[i + 1] - v[i]) * b[:, None]
        return {name: out[:, sl] if sl.stop - sl.start > 1 else out[:, sl.start] for name, sl in self.slices.items()}


# ----------------------------------------------------------------------------- planning the steps

@dataclass
class _Stand:
    xy: np.ndarray
    yaw: float                     # degrees
    via: tuple = ()                # access points walked through (CCD table ends)

    @property
    def right(self) -> np.ndarray:
        a = math.radians(self.yaw)
        return np.array([math.sin(a), -math.cos(a)])

    @property
    def forward(self) -> np.ndarray:
        a = math.radians(self.yaw)
        return np.array([math.cos(a), math.sin(a)])


@dataclass
class _Step:
    index: int
    action: str
    kind: str
    spec: dict
    frames: int
    stands: list                   # stands visited in order (first = where the transition goes)
    targets: list = field(default_factory=list)   # wrist targets (world) per target
    locations: list = field(default_factory=list)  # work locations per target (where pieces end up)
    choices: dict = field(default_factory=dict)


class _Recorder:
    """Everything a recording needs while its keyframes are written: spec, operator, rng, events."""

    def __init__(self, spec: dict, op: Operator, rng: np.random.Generator):
        self.spec, self.sim, self.op, self.rng = spec, spec["simulator"], op, rng
        self.fps = float(spec["fps"])
        self.dom, self.non = ("r", "l") if op.handedness == "right" else ("l", "r")
        self.normal = _unit(np.asarray(self.sim["scene"]["surface_normal"], dtype=float))
        self.standoff = float(self.sim["scene"]["hand_standoff_m"])
        H = op.height_m
        self.arm = (_UPPER_ARM + _FOREARM) * H
        self.handed: list[float] = []              # frame of each handover's receipt
        self.content_start: dict[int, float] = {}  # step index -> frame its own motion starts after the walk
        self.pick_place: dict[tuple[int, int], tuple[float, float]] = {}

    # -- geometry helpers -------------------------------------------------------------------
    def stand(self, name: str) -> _Stand:
        s = self.sim["stands"][name]
        via = (np.asarray(s["via"], dtype=float),) if "via" in s else ()
        return _Stand(np.array([s["x"], s["y"]], dtype=float), float(s["yaw_deg"]), via)

    def follow(self, stand: _Stand, point, share: float) -> _Stand:
        """The stand shifted sideways towards ``point`` (people step towards where they work)."""
        lateral = float(np.dot(np.asarray(point[:2]) - stand.xy, stand.right))
        shift = float(np.clip(share * lateral, -0.45, 0.45)) + self.rng.normal(0.0, 0.02)
        return _Stand(stand.xy + stand.right * shift, stand.yaw + self.rng.normal(0.0, 3.0), stand.via)

    def tangent(self, stand: _Stand) -> np.ndarray:
        """The work surface's in-plane axis pointing to the operator's right."""
        r = np.array([*stand.right, 0.0])
        return _unit(r - np.dot(r, self.normal) * self.normal)

    def wrist_at(self, location, stand: _Stand, lateral: float = 0.0) -> np.ndarray:
        """Wrist position while the fingers work at ``location`` (standing off the surface by a hand)."""
        noise = self.rng.normal(0.0, self.op.precision_m, 3)
        noise -= np.dot(noise, self.normal) * self.normal
        return np.asarray(location, dtype=float) + self.normal * self.standoff + self.tangent(stand) * lateral + noise

    def lean_for(self, stand: _Stand, target: np.ndarray, side: str, knee: float) -> float:
        """Smallest trunk lean (deg) that brings the working shoulder within reach of ``target``."""
        H = self.op.height_m
        lean = np.radians(np.arange(0.0, 62.5, 2.5))
        f = np.array([*stand.forward, 0.0])
        r = np.array([*stand.right, 0.0]) * (1.0 if side == "r" else -1.0)
        pelvis = np.array([*stand.xy, _HIP_HEIGHT * H - knee])
        spine = np.cos(lean)[:, None] * np.array([0.0, 0.0, 1.0]) + np.sin(lean)[:, None] * f
        shoulder = pelvis + spine * (_SHOULDER_HEIGHT - _HIP_HEIGHT) * H + r * self.op.shoulder_ratio * H / 2
        ok = np.linalg.norm(shoulder - target, axis=1) <= 0.9 * self.arm
        need = float(np.degrees(lean[np.argmax(ok)])) if ok.any() else 60.0
        return need + self.op.lean_bias_deg

    def knee_for(self, target: np.ndarray) -> float:
        """Knee drop (m) when working low: bend the knees a little instead of only the back."""
        return float(np.clip((1.15 - target[2]) * 0.2, 0.0, 0.05)) + self.rng.uniform(0.0, 0.01)

    def focus_ahead(self, stand: _Stand) -> np.ndarray:
        return np.array([*(stand.xy + stand.forward * 1.5), 1.2])


def _plan(rec: _Recorder, index: int, action: str, frames: int) -> _Step:
    """Fix a step's random choices (stands, targets, fetches, adjust points) before any motion."""
    spec = rec.sim["actions"][action]
    kind, rng = spec["kind"], rec.rng
    base = rec.stand(spec["stand"])
    step = _Step(index, action, kind, spec, frames, [base])
    follow = float(rec.sim["motion"]["follow"])
    if kind == "rest" and spec.get("face") == "camera":
        cam = np.asarray(rec.sim["camera"]["position"], dtype=float)
        d = cam[:2] - base.xy
        step.stands = [_Stand(base.xy, math.degrees(math.atan2(d[1], d[0])), base.via)]
    elif kind == "handover":
        step.targets = [np.asarray(spec["reach"], dtype=float) + rng.normal(0.0, 0.04, 3)]
    elif kind in ("screw", "plug", "place"):
        step.locations = [np.asarray(rec.sim["locations"][t], dtype=float) for t in spec["targets"]]
        step.stands = [rec.follow(base, loc, follow) for loc in step.locations]
        step.choices["fetch"] = rng.random(len(step.locations)) < float(rec.sim["motion"]["fetch_probability"])
        step.choices["release"] = rng.random(len(step.locations)) < 0.8
        # Later screws of a target: now and then the hand goes back to the tray for the next screw.
        step.choices["refetch"] = rng.random((len(step.locations), int(spec.get("screws", 1)))) < 0.3
    elif kind == "pull":
        lo, hi = (int(v) for v in spec["adjust_points"])
        region = spec["adjust_region"]
        k = int(rng.integers(lo, hi + 1))
        pts = np.column_stack([rng.uniform(*region["x"], k), rng.uniform(*region["y"], k), np.full(k, region["z"])])
        step.locations = list(pts)
        step.stands = [base] + [rec.follow(base, p, 0.9) for p in pts]
    return step


def _path(a: _Stand, b: _Stand) -> list[np.ndarray]:
    pts = [a.xy] + [v for v in a.via] + [v for v in b.via] + [b.xy]
    out = [pts[0]]
    for p in pts[1:]:
        if np.linalg.norm(p - out[-1]) > 1e-6:
            out.append(p)
    if len(out) == 1:
        out.append(b.xy)
    return out


def _walk_plan(rec: _Recorder, a: _Stand, b: _Stand, yaw_now: float):
    """Way points with yaw and relative durations for walking from stand ``a`` to stand ``b``:
    long segments are walked facing the way, short ones side-stepped; turns take time too."""
    motion = rec.sim["motion"]
    pts = _path(a, b)
    keys, yaw, total = [], yaw_now, float(motion["settle_s"])
    for p0, p1 in zip(pts[:-1], pts[1:]):
        d = p1 - p0
        length = float(np.linalg.norm(d))
        new_yaw = _near_angle(math.degrees(math.atan2(d[1], d[0])), yaw) if length > 0.5 else yaw
        dt = length / float(motion["walk_mps"]) + abs(new_yaw - yaw) / float(motion["turn_dps"])
        keys.append((dt, p1, new_yaw))
        total += dt
        yaw = new_yaw
    final_yaw = _near_angle(b.yaw, yaw)
    dt = abs(final_yaw - yaw) / float(motion["turn_dps"])
    keys.append((dt, pts[-1], final_yaw))
    total += dt
    return keys, total * rec.fps / rec.op.speed


# ----------------------------------------------------------------------------- rendering the steps

def _walk(rec: _Recorder, keys: _Keyframes, way: list, t0: float, t1: float, goal: _Stand) -> None:
    rel = np.array([max(w[0], 1e-3) for w in way])
    bounds = t0 + (t1 - t0) * np.concatenate([[0.0], np.cumsum(rel)]) / rel.sum()
    lean = rec.op.lean_bias_deg
    carrying = {h: keys.get(f"{h}_c") for h in "rl"}
    for (_dt, p, yaw), tb in zip(way, bounds[1:]):
        keys.to(tb, root=p, yaw=yaw, knee=0.0, lean=lean, focus=rec.focus_ahead(goal), screw=0.0, press=0.0,
                r_w=0.0, l_w=0.0, r_c=carrying["r"], l_c=carrying["l"])


def _render_rest(rec, keys, step, t0, t1):
    stand = step.stands[0]
    face = step.spec.get("face")
    focus = np.asarray(rec.sim["camera"]["position"], float) if face == "camera" else rec.focus_ahead(stand)
    ph = _split(rec.rng, t0, t1, [1.0, 3.0])
    keys.to(ph[1], r_w=0.0, l_w=0.0, r_c=0.0, l_c=0.0, knee=0.0, lean=rec.op.lean_bias_deg * 0.5, focus=focus)
    keys.to(ph[2])


def _render_handover(rec, keys, step, t0, t1):
    d, stand = rec.dom, step.stands[0]
    reach = step.targets[0]
    ph = _split(rec.rng, t0, t1, [3.5, 2.5, 4.0])
    knee = 0.0
    lean = rec.lean_for(stand, reach, d, knee) * 0.6
    keys.to(ph[1], **{f"{d}_w": 1.0, f"{d}_t": reach, f"{d}_c": 0.0}, lean=lean, focus=reach)
    keys.to(ph[2], **{f"{d}_t": reach + rec.rng.normal(0.0, 0.015, 3)})
    rec.handed.append(0.5 * (ph[1] + ph[2]))
    keys.to(ph[3], **{f"{d}_w": 0.0, f"{d}_c": 1.0}, lean=rec.op.lean_bias_deg, focus=rec.focus_ahead(stand))


def _render_work(rec, keys, step, t0, t1):
    """screw / plug / place: for each target approach with the piece, work on it, withdraw."""
    rng, d, n = rec.rng, rec.dom, rec.non
    kind, spec = step.kind, step.spec
    per_target = {"screw": 1.0 + spec.get("screws", 1), "plug": 1.0 + 0.6 * spec.get("presses", 1), "place": 1.0}
    blocks = _split(rng, t0, t1, [per_target[kind]] * len(step.locations), jitter=0.2)
    tray = np.asarray(rec.sim["scene"]["tray"], float)
    for j, (loc, stand) in enumerate(zip(step.locations, step.stands)):
        n_work = int(spec.get("screws", spec.get("presses", 1)))
        fetch = kind == "screw" and bool(step.choices["fetch"][j])
        w = [0.5 if j > 0 else 0.0, 1.2 if fetch else 0.0, 0.9, 0.8 if kind != "place" else 0.3]
        w += [2.4 / max(n_work, 1) * (1.0 if kind != "place" else 0.5)] * n_work + [0.5]
        ph = _split(rng, blocks[j], blocks[j + 1], w)
        target = rec.wrist_at(loc, stand) + rec.normal * (_SCREWDRIVER if kind == "screw" else 0.0)
        hold = rec.wrist_at(loc, stand, lateral=(-0.1 if d == "r" else 0.1)) + rec.normal * 0.01
        knee = rec.knee_for(target)
        lean = rec.lean_for(stand, target, d, knee)
        if j > 0:
            keys.to(ph[1], root=stand.xy, yaw=_near_angle(stand.yaw, keys.get("yaw")), focus=loc,
                    **{f"{d}_w": 0.3, f"{n}_w": 0.0})
        if fetch:
            mid = 0.5 * (ph[1] + ph[2])
            keys.to(mid, **{f"{d}_w": 1.0, f"{d}_t": tray + rng.normal(0.0, 0.03, 3), f"{d}_c": 0.0},
                    focus=tray, lean=rec.lean_for(stand, tray, d, knee) * 0.7, knee=knee)
            keys.to(ph[2])
        # Approach: the dominant hand brings the piece, the other hand comes to hold it.
        keys.to(ph[3], **{f"{d}_w": 1.0, f"{d}_t": target, f"{d}_c": 0.0,
                          f"{n}_w": 1.0 if kind != "place" else 0.0, f"{n}_t": hold, f"{n}_c": 0.0},
                lean=lean, knee=knee, focus=loc)
        rec.pick_place[(step.index, j)] = (ph[2], ph[3])
        keys.to(ph[4], **{f"{d}_t": target + rng.normal(0.0, 0.008, 3)})
        tangent = rec.tangent(stand)
        for s in range(n_work):
            a, b = ph[5 + s], ph[6 + s]
            offset = (s - (n_work - 1) / 2.0) * 0.045 if kind == "screw" else 0.0
            point = target + tangent * offset
            channel = {"screw": "screw", "plug": "press", "place": "press"}[kind]
            level = 1.0 if kind != "place" else 0.6
            extra = {f"{n}_w": 0.0} if (s == 1 and bool(step.choices["release"][j])) else {}
            if kind == "screw" and s > 0 and bool(step.choices["refetch"][j, s]):
                keys.to(a + 0.15 * (b - a), **{f"{d}_t": tray + rng.normal(0.0, 0.03, 3)}, focus=tray)
                keys.to(a + 0.22 * (b - a))
                a = a + 0.3 * (b - a)
            keys.to(a + 0.2 * (b - a), **{f"{d}_t": point}, **{channel: level}, **extra, focus=loc)
            keys.to(a + 0.85 * (b - a))
            keys.to(b, **{channel: 0.0})
        keys.to(ph[-1], **{f"{d}_w": 0.0, f"{n}_w": 0.0}, screw=0.0, press=0.0, lean=rec.op.lean_bias_deg,
                knee=0.0)


def _render_pull(rec, keys, step, t0, t1):
    """Grip the frame at the near edge, push it over the plate, then align it at a few edge points."""
    rng = rec.rng
    spec, stand = step.spec, step.stands[0]
    grips = [np.asarray(g, float) + rng.normal(0.0, 0.02, 3) for g in spec["grips"]]
    # Grips are listed left to right: the right hand takes the right one.
    g_r, g_l = (grips[1], grips[0])
    pull = np.asarray(spec["pull"], float) * rng.uniform(0.85, 1.15)
    k = len(step.locations)
    ph = _split(rng, t0, t1, [1.8, 2.2, 0.5] + [7.0 / max(k, 1)] * k)
    centre = 0.5 * (g_r + g_l)
    knee = rec.knee_for(centre)
    lean = max(rec.lean_for(stand, g_r, "r", knee), rec.lean_for(stand, g_l, "l", knee))
    keys.to(ph[1], r_w=1.0, l_w=1.0, r_t=g_r, l_t=g_l, r_c=0.0, l_c=0.0, lean=lean, knee=knee, focus=centre)
    lean_far = max(rec.lean_for(stand, g_r + pull, "r", knee), rec.lean_for(stand, g_l + pull, "l", knee))
    keys.to(ph[2], r_t=g_r + pull, l_t=g_l + pull, lean=lean_far, focus=centre + pull)
    keys.to(ph[3], r_w=0.2, l_w=0.2)
    for j, (p, st) in enumerate(zip(step.locations, step.stands[1:])):
        a, b = ph[3 + j], ph[4 + j]
        t = rec.tangent(st)
        tr, tl = rec.wrist_at(p, st, 0.12), rec.wrist_at(p, st, -0.12)
        kn = rec.knee_for(tr)
        ln = max(rec.lean_for(st, tr, "r", kn), rec.lean_for(st, tl, "l", kn))
        keys.to(a + 0.3 * (b - a), root=st.xy, yaw=_near_angle(st.yaw, keys.get("yaw")), r_w=1.0, l_w=1.0,
                r_t=tr, l_t=tl, lean=ln, knee=kn, focus=p)
        keys.to(a + 0.45 * (b - a), press=0.5)
        keys.to(a + 0.85 * (b - a), r_t=tr + t * rng.normal(0.0, 0.05), l_t=tl + t * rng.normal(0.0, 0.05))
        keys.to(b, press=0.0, r_w=0.3, l_w=0.3)
    keys.to(max(t1, keys.last), r_w=0.0, l_w=0.0, lean=rec.op.lean_bias_deg, knee=0.0)


_RENDER = {"rest": _render_rest, "handover": _render_handover, "screw": _render_work, "plug": _render_work,
           "place": _render_work, "pull": _render_pull}


# ----------------------------------------------------------------------------- schedule

def _durations(spec: dict, op: Operator, run: int, rng: np.random.Generator, scale: float) -> np.ndarray:
    sim = spec["simulator"]
    learn = sim["learning"]
    practice = 1.0 + (float(learn["first_run_factor"]) - 1.0) * math.exp(-run / float(learn["tau_runs"]))
    out = []
    for action in spec["sequence"]:
        a = sim["actions"][action]
        cv = float(a["spread"])
        sigma = math.sqrt(math.log1p(cv ** 2))
        spread = rng.lognormal(-0.5 * sigma ** 2, sigma) if cv > 0 else 1.0
        out.append(float(a["frames"]) * spread / op.speed * practice * scale)
    return np.maximum(2, np.rint(out)).astype(int)


def _motion(rec: _Recorder, steps: list[_Step], bounds: np.ndarray) -> _Keyframes:
    """Keyframes of the whole recording: per step a walk straddling its label boundary, then its work."""
    first = steps[0].stands[0]
    keys = _Keyframes(root=first.xy, yaw=first.yaw, lean=rec.op.lean_bias_deg, focus=rec.focus_ahead(first),
                      r_t=np.zeros(3), l_t=np.zeros(3))
    # Transition i runs from the last stand of step i-1 to the first of step i; where the annotator's
    # cut falls inside it is random, but each side keeps at least 55% of its own frames.
    starts = np.zeros(len(steps) + 1)
    starts[-1] = bounds[-1]
    walks = [None]
    last = first
    yaw = first.yaw
    for i in range(1, len(steps)):
        plan = _walk_plan(rec, last, steps[i].stands[0], yaw)
        yaw = plan[0][-1][2]
        last = steps[i].stands[-1]
        d_prev, d_now = steps[i - 1].frames, steps[i].frames
        length = min(plan[1], 0.45 * (d_prev + d_now))
        before = float(np.clip(rec.rng.uniform(0.2, 0.6) * length, length - 0.45 * d_now, 0.45 * d_prev))
        starts[i] = bounds[i] - before
        walks.append((plan, length))
    for i, step in enumerate(steps):
        t = starts[i]
        if walks[i] is not None:
            (plan, length) = walks[i]
            _walk(rec, keys, plan[0], t, t + length, step.stands[0])
            t += length
        rec.content_start[i] = t
        _RENDER[step.kind](rec, keys, step, t, starts[i + 1])
    return keys


# ----------------------------------------------------------------------------- body and camera

def _body(rec: _Recorder, st: dict, n: int) -> dict:
    """3-D joints (n, 18, 3) and helper points from the sampled body state."""
    op, rng = rec.op, rec.rng
    H = op.height_m
    up = np.array([0.0, 0.0, 1.0])
    # Sway and small wanders on top of the planned motion.
    root = st["root"] + _ar1(rng, n, (2,), op.sway_m, 0.97)
    yaw = np.radians(st["yaw"] + _ar1(rng, n, (), 1.5, 0.95))
    lean = np.radians(st["lean"] + _ar1(rng, n, (), 1.5, 0.95))
    focus = st["focus"] + _ar1(rng, n, (3,), 0.06, 0.9)
    f = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(n)], 1)
    r = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros(n)], 1)
    root3 = np.column_stack([root, np.zeros(n)])

    # Gait: feet step while the floor position or yaw changes.
    speed = np.r_[0.0, np.linalg.norm(np.diff(root, axis=0), axis=1)]
    turn = np.r_[0.0, np.abs(np.diff(yaw))]
    step_len = _STEP * H
    phase = np.pi * np.cumsum(speed / step_len + turn / (np.pi / 2))
    moving = np.clip(speed * rec.fps / 0.25 + turn * rec.fps / 1.2, 0.0, 1.0)
    moving = np.convolve(moving, np.ones(5) / 5, mode="same")
    pelvis = root3 + up * (_HIP_HEIGHT * H - st["knee"] - 0.01 * moving * np.abs(np.sin(phase)))[:, None]

    to_focus = focus - (root3 + up * 0.93 * H)
    rel = np.angle(np.exp(1j * (np.arctan2(to_focus[:, 1], to_focus[:, 0]) - yaw)))
    twist = np.clip(0.35 * rel, -0.45, 0.45)
    head_yaw = yaw + twist + np.clip(rel - twist, -1.1, 1.1)
    ft = np.stack([np.cos(yaw + twist), np.sin(yaw + twist), np.zeros(n)], 1)
    rt = np.stack([np.sin(yaw + twist), -np.cos(yaw + twist), np.zeros(n)], 1)
    spine = np.cos(lean)[:, None] * up + np.sin(lean)[:, None] * ft
    neck = pelvis + spine * (_SHOULDER_HEIGHT - _HIP_HEIGHT) * H
    sw = op.shoulder_ratio * H
    sh = {"r": neck + rt * sw / 2 - spine * 0.012 * H, "l": neck - rt * sw / 2 - spine * 0.012 * H}
    hips = {"r": pelvis + r * _HIP_WIDTH * H / 2, "l": pelvis - r * _HIP_WIDTH * H / 2}

    head_c = neck + _unit(spine + up) * _HEAD_UP * H
    look = focus - head_c
    pitch = np.clip(np.arctan2(-look[:, 2], np.linalg.norm(look[:, :2], axis=1)), -0.5, 1.0) \
        + np.radians(_ar1(rng, n, (), 4.0, 0.9))
    fh = np.stack([np.cos(pitch) * np.cos(head_yaw), np.cos(pitch) * np.sin(head_yaw), -np.sin(pitch)], 1)
    rh = np.stack([np.sin(head_yaw), -np.cos(head_yaw), np.zeros(n)], 1)
    uh = np.cross(rh, fh)

    # Arms: world target (with the task's hand motion) blended with hanging/carrying poses.
    t = np.arange(n) / rec.fps
    screw_phase = 2 * np.pi * op.screw_hz * np.cumsum(1.0 + _ar1(rng, n, (), 0.12, 0.95)) / rec.fps
    l1, l2 = _UPPER_ARM * H, _FOREARM * H
    arms = {}
    for side, sign in (("r", 1.0), ("l", -1.0)):
        s, out = sh[side], rt * sign
        hang = s - spine * 0.95 * (l1 + l2) + ft * 0.06 + out * 0.05
        carry = s + ft * 0.5 * (l1 + l2) - up * 0.5 * (l1 + l2) - out * 0.3 * sw
        body = hang + st[f"{side}_c"][:, None] * (carry - hang)
        world = st[f"{side}_t"] + _ar1(rng, n, (3,), op.precision_m * 0.4, 0.9)
        if side == rec.dom:
            a = _unit(world - s)
            e1 = _unit(np.cross(a, up) + 1e-6)
            e2 = np.cross(e1, a)
            circle = np.cos(screw_phase)[:, None] * e1 + np.sin(screw_phase)[:, None] * e2
            world = world + (op.screw_amp_m * st["screw"])[:, None] * circle
            push = 0.5 * (1.0 - np.cos(2 * np.pi * 1.8 * t))
            world = world + (0.015 * st["press"] * push)[:, None] * a
        w = st[f"{side}_w"][:, None]
        wrist_t = body + w * (world - body)
        raised = np.clip((wrist_t[:, 2] - s[:, 2]) / (l1 + l2), 0.0, 1.0)[:, None]
        pole = -up + out * (op.elbow_flare * (1.0 + raised)) - ft * 0.3
        arms[side] = _two_bone(s, wrist_t, l1, l2, pole)

    amp = 0.5 * step_len * moving
    lift = 0.06 * H * moving * np.maximum(0.0, np.cos(phase))
    legs = {}
    for side, sign in (("r", 1.0), ("l", -1.0)):
        swing = sign * np.sin(phase)
        ankle = root3 + r * sign * op.stance_m / 2 + f * (amp * swing * 0.5)[:, None] \
            + up * (_ANKLE_HEIGHT * H + np.where(sign * np.cos(phase) > 0, lift, 0.0))[:, None]
        legs[side] = _two_bone(hips[side], ankle, _THIGH * H, _SHANK * H, f)

    J = np.empty((n, _N_J, 3))
    J[:, _J["neck"]] = neck
    J[:, _J["nose"]] = head_c + fh * _NOSE_FWD * H - uh * 0.01 * H
    for side, sign in (("r", 1.0), ("l", -1.0)):
        J[:, _J[f"{side}_shoulder"]] = sh[side]
        J[:, _J[f"{side}_elbow"]], J[:, _J[f"{side}_wrist"]] = arms[side]
        J[:, _J[f"{side}_hip"]] = hips[side]
        J[:, _J[f"{side}_knee"]], J[:, _J[f"{side}_ankle"]] = legs[side]
        J[:, _J[f"{side}_eye"]] = head_c + fh * 0.045 * H + uh * 0.012 * H + rh * sign * _EYE_SIDE * H
        J[:, _J[f"{side}_ear"]] = head_c - fh * 0.005 * H + rh * sign * _EAR_SIDE * H
    return {"joints": J, "head": head_c, "fh": fh, "rh": rh, "ft": ft, "mid_hip": pelvis, "shoulder_width": sw}


class _Camera:
    def __init__(self, cam: dict):
        self.pos = np.asarray(cam["position"], float)
        z = _unit(np.asarray(cam["look_at"], float) - self.pos)
        x = _unit(np.cross(z, [0.0, 0.0, 1.0]))
        self.R = np.stack([x, np.cross(z, x), z])       # OpenCV axes: x right, y down, z forward
        self.fx, self.fy, self.cx, self.cy = (float(cam[k]) for k in ("fx", "fy", "cx", "cy"))

    def to_cam(self, p: np.ndarray) -> np.ndarray:
        return (p - self.pos) @ self.R.T

    def project(self, p: np.ndarray):
        c = self.to_cam(p)
        z = c[..., 2]
        zs = np.where(z > 1e-3, z, np.nan)
        return self.fx * c[..., 0] / zs + self.cx, self.fy * c[..., 1] / zs + self.cy, z


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Distance from 2-D points p (..., 2) to segments a-b (..., 2) and the closest parameter."""
    ab = b - a
    s = np.clip(np.sum((p - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-9), 0.0, 1.0)
    return np.linalg.norm(p - (a + ab * s[..., None]), axis=-1), s


def _scene_occlusion(cam: _Camera, occluders: list, P: np.ndarray):
    """Per point: hidden behind a scene rectangle (table top) and the camera z of what hides it."""
    hidden = np.zeros(P.shape[:-1], bool)
    z_occ = np.full(P.shape[:-1], np.nan)
    for occ in occluders:
        o, e1, e2 = (np.asarray(occ[k], float) for k in ("origin", "edge1", "edge2"))
        normal = np.cross(e1, e2)
        ray = P - cam.pos
        denom = ray @ normal
        s = np.where(np.abs(denom) > 1e-9, ((o - cam.pos) @ normal) / np.where(denom == 0, 1, denom), -1.0)
        q = cam.pos + ray * s[..., None] - o
        a, b = q @ e1 / (e1 @ e1), q @ e2 / (e2 @ e2)
        hit = (s > 0) & (s < 0.995) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        zq = cam.to_cam(cam.pos + ray * s[..., None])[..., 2]
        better = hit & ~(hidden & (z_occ <= zq))
        z_occ = np.where(better, zq, z_occ)
        hidden |= hit
    return hidden, z_occ


# ----------------------------------------------------------------------------- sensors

def _pose_sensor(rec: _Recorder, cam: _Camera, body: dict, width: int, height: int):
    """OpenPose-like 2-D keypoints: (x, y) pixels with NaN for missed joints, confidence, and the
    occlusion masks the depth model reuses."""
    rng, pose = rec.rng, rec.sim["pose"]
    J = body["joints"]
    n = len(J)
    u, v, z = cam.project(J)
    # Torso occlusion: a joint behind the torso's axis and inside its silhouette is hidden.
    un, vn, zn = cam.project(body["joints"][:, _J["neck"]])
    uh, vh, zh = cam.project(body["mid_hip"])
    a, b = np.stack([un, vn], -1)[:, None], np.stack([uh, vh], -1)[:, None]
    dist, s = _segment_distance(np.stack([u, v], -1), a, b)
    z_axis = zn[:, None] + (zh - zn)[:, None] * s
    radius = 0.42 * body["shoulder_width"] * cam.fx / np.maximum(z_axis, 0.3)
    torso_hidden = (dist < radius) & (z > z_axis + 0.03)
    torso_hidden[:, _J["neck"]] = False
    scene_hidden, z_scene = _scene_occlusion(cam, rec.sim["scene"]["occluders"], J)
    hidden = torso_hidden | scene_hidden

    # Face keypoints need the face (nose, eyes) or that side of the head (ears, eyes) towards the camera.
    to_cam = _unit(cam.pos - body["head"])
    facing = np.sum(body["fh"] * to_cam, 1)
    side = np.sum(body["rh"] * to_cam, 1)
    vis = np.ones((n, _N_J))
    vis[:, _J["nose"]] = _sigmoid((facing + 0.25) / 0.1)
    vis[:, _J["r_eye"]] = _sigmoid((facing + 0.1) / 0.1) * _sigmoid((side + 0.45) / 0.1)
    vis[:, _J["l_eye"]] = _sigmoid((facing + 0.1) / 0.1) * _sigmoid((-side + 0.45) / 0.1)
    vis[:, _J["r_ear"]] = _sigmoid((side + 0.2) / 0.12)
    vis[:, _J["l_ear"]] = _sigmoid((-side + 0.2) / 0.12)
    body_facing = np.sum(body["ft"] * _unit(cam.pos - body["mid_hip"]), 1)
    away = body_facing < -0.3

    base = np.array([float(pose["base_confidence"][t]) for t in _JOINT_TYPE])
    occluded_factor = float(pose["occluded_factor"])
    speed_px = np.r_[np.zeros((1, _N_J)), np.hypot(np.diff(u, axis=0), np.diff(v, axis=0))]
    blur = float(pose["blur_px_per_frame"])
    blur_penalty = np.clip((np.nan_to_num(speed_px) - blur) / (4 * blur), 0.0, 0.35)
    border = np.minimum.reduce([u, v, width - u, height - v])
    border_penalty = np.where(np.nan_to_num(border, nan=-1) < 25, 0.25, 0.0)
    conf = base * vis * np.where(hidden, occluded_factor, 1.0) - blur_penalty - border_penalty \
        + _ar1(rng, n, (_N_J,), float(pose["confidence_noise"]), 0.8)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (z > 0.1)
    pm = pose["person_miss"]
    person_missed = _bursts(rng, n, (), float(pm["rate"]) * np.where(away, float(pm["facing_away_factor"]), 1.0),
                            float(pm["frames"]))
    joint_missed = _bursts(rng, n, (_N_J,), float(pose["joint_miss"]["rate"]), float(pose["joint_miss"]["frames"]))
    threshold = float(pose["detect_threshold"])
    detected = (conf >= threshold) & inside & ~joint_missed & ~person_missed[:, None]
    conf = np.where(detected, np.clip(conf, threshold, 1.0), 0.0)

    # Jitter grows as confidence drops; hidden joints are guessed with a slowly drifting error.
    sigma = float(pose["jitter_px"]) + float(pose["low_confidence_jitter_px"]) * (1.0 - conf)
    ox = rng.standard_normal((n, _N_J)) * sigma + _ar1(rng, n, (_N_J,), 12.0, 0.9) * hidden
    oy = rng.standard_normal((n, _N_J)) * sigma + _ar1(rng, n, (_N_J,), 12.0, 0.9) * hidden
    x, y = u + ox, v + oy
    # Seen from behind OpenPose often mixes up left and right: swap both sides for a few frames.
    sw = pose["left_right_swap"]
    swapped = _bursts(rng, n, (), float(sw["rate"]) * away, float(sw["frames"]))
    # What lies under a swapped keypoint is the other joint, so its depth and occlusion swap too.
    z, z_axis, z_scene = z.copy(), z_axis.copy(), z_scene.copy()
    for arr in (x, y, conf, z, torso_hidden, z_axis, scene_hidden, z_scene):
        for i_r, i_l in _LR_PAIRS:
            arr[swapped, i_r], arr[swapped, i_l] = arr[swapped, i_l].copy(), arr[swapped, i_r].copy()
    in_image = (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)
    ok = (conf > 0) & in_image
    x, y = np.where(ok, x, np.nan), np.where(ok, y, np.nan)
    conf = np.where(ok, conf, 0.0)
    return x, y, conf, {"z": z, "torso_hidden": torso_hidden, "z_axis": z_axis, "scene_hidden": scene_hidden,
                        "z_scene": z_scene, "swapped": swapped}


def _depth_sensor(rec: _Recorder, cam: _Camera, x: np.ndarray, y: np.ndarray, occ: dict) -> np.ndarray:
    """Kinect-v2-like depth (mm) read at each detected joint pixel; NaN = invalid."""
    rng, dep = rec.rng, rec.sim["depth"]
    n = len(x)
    offsets = dep["surface_offset_m"]
    surface = np.array([offsets["torso"] if t in _TORSO else offsets["head"] if t in _HEAD else offsets["limb"]
                        for t in _JOINT_TYPE])
    z = occ["z"] - surface
    z = np.where(occ["torso_hidden"], occ["z_axis"] - offsets["torso"], z)
    z = np.where(occ["scene_hidden"], occ["z_scene"], z)
    a, b = (float(v) / 1000.0 for v in dep["noise_mm"])
    z = z + rng.standard_normal(z.shape) * (a + b * z ** 2) + _ar1(rng, n, (_N_J,), float(dep["wander_mm"]) / 1000, 0.95)
    # Mixed pixels: a limb's edge pixel averages the body with what lies behind it.
    p_edge = dep["edge_pixel_probability"]
    p = np.array([float(p_edge.get(t, p_edge["other"])) for t in _JOINT_TYPE])
    edge = _bursts(rng, n, (_N_J,), p / 2.0, 2.0)
    behind = float(rec.sim["scene"]["background_m"]) * (1.0 + 0.05 * rng.standard_normal((n, _N_J)))
    z = np.where(edge, z + rng.uniform(0.15, 1.0, (n, _N_J)) * (behind - z), z)
    inv = dep["invalid"]
    rate = float(inv["rate"]) * np.array([float(inv["hair_factor"]) if t in ("eye", "ear") else 1.0
                                          for t in _JOINT_TYPE])
    invalid = _bursts(rng, n, (_N_J,), rate, float(inv["frames"]))
    hfov, vfov = (math.radians(float(v)) / 2 for v in dep["fov_deg"])
    in_fov = (np.abs(x - cam.cx) <= cam.fx * math.tan(hfov)) & (np.abs(y - cam.cy) <= cam.fy * math.tan(vfov))
    lo, hi = (float(v) for v in dep["range_m"])
    valid = np.isfinite(x) & in_fov & (z >= lo) & (z <= hi) & ~invalid
    return np.where(valid, z * 1000.0, np.nan)


def _piece_instances(spec: dict, steps: list[_Step]):
    """One instance per work location an installing step visits (ECH has two rollers)."""
    handover_of = {p: k for k, group in enumerate(spec["handovers"]) for p in group}
    out = []
    for step in steps:
        piece = spec["installs"].get(step.action)
        if piece is None:
            continue
        for j, loc in enumerate(step.locations):
            out.append({"piece": piece, "step": step.index, "j": j, "location": loc, "handover": handover_of[piece]})
    return out


def _object_sensor(rec: _Recorder, cam: _Camera, steps: list[_Step], body: dict, n: int, width: int, height: int):
    """Thresholded YOLO-like presence score per work piece (n, pieces); exactly 0 before its handover."""
    rng, det, spec = rec.rng, rec.sim["detector"], rec.spec
    pieces = spec["work_pieces"]
    J = body["joints"]
    f = np.arange(n, dtype=float)
    handover_steps = [s.index for s in steps if s.action == spec["handover_class"]]
    dom_wrist = J[:, _J[f"{rec.dom}_wrist"]]
    dom_elbow = J[:, _J[f"{rec.dom}_elbow"]]
    carried_pos = dom_wrist + _unit(dom_wrist - dom_elbow) * 0.05
    # Body segments that can cover a piece: (from, to, radius m); the carrying forearm and hand are
    # flagged so a carried piece is not "hidden" by the hand that holds it.
    segs = []
    for side in "rl":
        sh, el, wr = (J[:, _J[f"{side}_{p}"]] for p in ("shoulder", "elbow", "wrist"))
        segs += [(sh, el, 0.05, False), (el, wr, 0.04, side == rec.dom), (wr, wr + (wr - el) * 0.4, 0.04, side == rec.dom)]
    segs += [(J[:, _J["neck"]], body["mid_hip"], 0.16, False), (J[:, _J["nose"]], J[:, _J["nose"]], 0.1, False)]
    seg_a = np.stack([cam.project(s[0])[:2] for s in segs], -1).transpose(1, 2, 0)   # (n, S, 2)
    seg_b = np.stack([cam.project(s[1])[:2] for s in segs], -1).transpose(1, 2, 0)
    seg_za = np.stack([cam.to_cam(s[0])[:, 2] for s in segs], 1)
    seg_zb = np.stack([cam.to_cam(s[1])[:, 2] for s in segs], 1)
    seg_r = np.array([s[2] for s in segs])
    seg_carry = np.array([s[3] for s in segs])

    scores = np.zeros((n, len(pieces)))
    for inst in _piece_instances(spec, steps):
        t_hand = rec.handed[inst["handover"]]
        next_step = handover_steps[inst["handover"]] + 1
        t_next = rec.content_start.get(next_step, np.inf)
        t_pick, t_place = rec.pick_place[(inst["step"], inst["j"])]
        direct = inst["step"] == next_step and inst["j"] == 0
        carried = (f >= t_hand) & (f < t_place) & (direct | (f < t_next) | (f >= t_pick))
        aside = ~direct & (f >= t_next) & (f < t_pick)
        installed = f >= t_place
        aside_pos = np.asarray(rec.sim["scene"]["aside"], float) + np.array([0.09 * inst["j"], 0.0, 0.0])
        pos = np.where(carried[:, None], carried_pos, np.where(aside[:, None], aside_pos, inst["location"]))
        pu, pv, pz = cam.project(pos)
        size = float(spec["simulator"]["pieces"][inst["piece"]]["size_m"])
        r_px = size / 2 * cam.fx / np.maximum(pz, 0.3)
        d, s = _segment_distance(np.stack([pu, pv], -1)[:, None], seg_a, seg_b)
        seg_z = seg_za + (seg_zb - seg_za) * s      # depth of the segment where it comes nearest the piece
        seg_r_px = seg_r * cam.fx / np.maximum(seg_z, 0.3)
        in_front = seg_z < pz[:, None] - 0.02
        # Overlap of two discs, at most the smaller one's share of the piece: a hand can hide a small
        # bracket completely but only part of a large lock.
        share = np.minimum(1.0, (seg_r_px / r_px[:, None]) ** 2)
        cover = np.clip((seg_r_px + r_px[:, None] - d) / (2 * r_px[:, None]), 0.0, 1.0) * share * in_front
        cover = np.where(carried[:, None] & seg_carry, 0.0, cover)
        occlusion = 1.0 - np.prod(1.0 - cover, axis=1)
        speed_px = np.r_[0.0, np.hypot(np.diff(pu), np.diff(pv))]
        factor = np.where(carried, float(det["carried_visibility"]) / (1.0 + np.nan_to_num(speed_px) / 80.0),
                          np.where(aside, float(det["aside_visibility"]), 1.0))
        inside = (pu >= 0) & (pu < width) & (pv >= 0) & (pv < height)
        vis = float(spec["simulator"]["pieces"][inst["piece"]]["visibility"]) * factor * (1.0 - occlusion) * inside
        logit = float(det["logit_hidden"]) + (float(det["logit_visible"]) - float(det["logit_hidden"])) * vis \
            + _ar1(rng, n, (), float(det["noise_sd"]), float(det["noise_corr"]))
        miss = _bursts(rng, n, (), float(det["miss"]["rate"]), float(det["miss"]["frames"]))
        logit = logit - miss * rng.uniform(3.0, 8.0, n)
        present = carried | aside | installed
        k = pieces.index(inst["piece"])
        scores[:, k] = np.maximum(scores[:, k], np.where(present, _sigmoid(logit), 0.0))
    threshold = float(spec["object_threshold"])
    return np.where(scores >= threshold, scores, 0.0)


# ----------------------------------------------------------------------------- public API

@dataclass
class SimulatedMotion:
    """The simulated task execution before any sensor: the plan, the 3-D body and the labels.

    Shared by the feature simulator (simulate_recording) and the synthetic RGB-D renderer
    (sources.SyntheticRGBDSource), so both show the same motion for the same seed.
    """
    recorder: "_Recorder"
    steps: list            # one _Step per action of the sequence
    frames: np.ndarray     # frames per action
    n: int                 # total frames
    body: dict             # 3-D joints etc. per frame (see _body)
    labels: np.ndarray     # (n,) class ids


def simulate_motion(task_spec: dict, operator: Operator, run: int, rng: np.random.Generator, *,
                    scale: float = 1.0) -> SimulatedMotion:
    rec = _Recorder(task_spec, operator, rng)
    frames = _durations(task_spec, operator, run, rng, scale)
    bounds = np.concatenate([[0], np.cumsum(frames)])
    n = int(bounds[-1])
    steps = [_plan(rec, i, a, int(d)) for i, (a, d) in enumerate(zip(task_spec["sequence"], frames))]
    keys = _motion(rec, steps, bounds.astype(float))
    body = _body(rec, keys.sample(n), n)
    labels = np.repeat(np.asarray(task_spec["sequence"], dtype=object), frames)
    return SimulatedMotion(rec, steps, frames, n, body, labels)


def simulate_recording(task_spec: dict, operator: Operator, run: int, rng: np.random.Generator, *,
                       scale: float = 1.0, recording_id: str | None = None) -> pd.DataFrame:
    """One SIMULATED recording of the task as a feature table (see dataset.frame_table).

    ``task_spec`` is ``paths.load_task(name)``; ``run`` is the operator's 0-based run index (early
    runs are slower, see ``simulator.learning``); ``scale`` multiplies every duration. Columns:
    pose2d (pixels, NaN = missed), pose2d_conf, depth (mm, NaN = invalid), obj (thresholded scores).
    """
    if not (isinstance(scale, (int, float)) and scale > 0):
        raise ValueError(f"scale must be > 0, got {scale!r}")
    if not (isinstance(run, (int, np.integer)) and run >= 0):
        raise ValueError(f"run must be an integer >= 0, got {run!r}")
    if not isinstance(operator, Operator):
        raise TypeError(f"operator must be an Operator, got {type(operator).__name__}")
    if "source" not in task_spec:      # built by hand rather than by load_task: check it the same way
        validate_task(task_spec, "task_spec")
    m = simulate_motion(task_spec, operator, run, rng, scale=scale)
    rec, steps, body, n = m.recorder, m.steps, m.body, m.n
    width, height = (int(v) for v in task_spec["image_size"])
    cam = _Camera(rec.sim["camera"])
    x, y, conf, occ = _pose_sensor(rec, cam, body, width, height)
    depth = _depth_sensor(rec, cam, x, y, occ)
    objects = _object_sensor(rec, cam, steps, body, n, width, height)

    labels = m.labels
    features: dict[str, np.ndarray] = {}
    for j, name in enumerate(COCO18_JOINTS):
        features[f"{POSE2D}.{name}.x"] = x[:, j]
        features[f"{POSE2D}.{name}.y"] = y[:, j]
    features.update({c: conf[:, j] for j, c in enumerate(pose2d_conf_columns())})
    features.update({c: depth[:, j] for j, c in enumerate(depth_columns())})
    features.update({c: objects[:, k] for k, c in enumerate(object_columns(task_spec["work_pieces"]))})
    rid = recording_id or f"{task_spec['name']}_{operator.id}_run{run + 1:02d}"
    return frame_table(rid, operator.id, np.arange(n), float(task_spec["fps"]), features, labels=labels)


VARIANTS = ("plain", "realistic")
# Per-recording rates of the realistic variant (module docstring); simulator.realistic overrides.
REALISTIC = {
    "operators": 5,            # default operator count of the variant
    "skip": 0.15,              # probability that a work step is skipped (per work step)
    "repeat": 0.15,            # probability that a work step is redone after the next step (A B A)
    "rehandover": 0.15,        # probability of an extra handover after a work step
    "confusable": {"rate": 0.01, "frames": 15},   # bursts where a piece is reported as its look-alike
    "crosstalk": {"rate": 0.01, "frames": 6, "score": [0.86, 0.97]},  # spurious scores of absent pieces
    "truncate_start": 0.3,     # probability the recording starts inside its first 1-3 steps
    "truncate_end": 0.3,       # probability it ends inside its last 1-3 steps
}


def realistic_settings(spec: dict) -> dict:
    """REALISTIC with the task's ``simulator.realistic`` overrides (validated)."""
    given = (spec.get("simulator") or {}).get("realistic") or {}
    unknown = sorted(set(given) - set(REALISTIC))
    if unknown:
        raise ValueError(f"{spec.get('source', spec.get('name'))}: unknown keys {unknown} in simulator.realistic "
                         f"(known: {sorted(REALISTIC)})")
    out = {**REALISTIC, **given}
    for key in ("skip", "repeat", "rehandover", "truncate_start", "truncate_end"):
        if not 0.0 <= float(out[key]) <= 1.0:
            raise ValueError(f"simulator.realistic.{key} must be a probability, got {out[key]!r}")
    return out


def _segments(labels: np.ndarray) -> list[tuple[str, int, int]]:
    change = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(labels)]])
    return [(str(labels[a]), int(a), int(b)) for a, b in zip(starts, ends)]


def realistic_edit(table: pd.DataFrame, spec: dict, rng: np.random.Generator, settings: dict | None = None
                   ) -> tuple[pd.DataFrame, dict]:
    """A plain simulated recording made realistic (module docstring); returns the table and what was done."""
    cfg = settings or realistic_settings(spec)
    labels = table["label"].to_numpy(dtype=object)
    segs = _segments(labels)
    fixed = {spec["handover_class"], spec["sequence"][0], spec["sequence"][-1]}
    handovers = [s for s in segs if s[0] == spec["handover_class"]]
    plan, log = [], {"skipped": [], "repeated": [], "rehandovers": 0}
    redo = None                                   # a work step done again after the next step (A B A)
    for k, (label, a, b) in enumerate(segs):
        work = label not in fixed
        if work and rng.random() < cfg["skip"]:
            log["skipped"].append(label)
            continue
        plan.append((a, b))
        if redo is not None and label != redo[0] and label != spec["sequence"][-1]:
            plan.append(redo[1:])
            log["repeated"].append(redo[0])
            redo = None
        if work and redo is None and rng.random() < cfg["repeat"]:
            redo = (label, a, b)
        if work and handovers and k + 1 < len(segs) and rng.random() < cfg["rehandover"]:
            h = handovers[int(rng.integers(len(handovers)))]
            plan.append((h[1], h[2]))
            log["rehandovers"] += 1
    rows = np.concatenate([np.arange(a, b) for a, b in plan])
    # mid-task start/end: cut inside one of the first/last three kept segments
    bounds = np.cumsum([0] + [b - a for a, b in plan])
    lo, hi = 0, len(rows)
    if rng.random() < cfg["truncate_start"] and len(plan) > 4:
        j = int(rng.integers(1, 4))
        lo = int(rng.integers(bounds[j], bounds[j + 1]))
    if rng.random() < cfg["truncate_end"] and len(plan) > 4:
        j = len(plan) - int(rng.integers(1, 4))
        hi = int(rng.integers(bounds[j] + 1, bounds[j + 1] + 1))
    if hi - lo < 10:
        lo, hi = 0, len(rows)
    rows = rows[lo:hi]
    log.update(start_cut=bool(lo > 0), end_cut=bool(hi < bounds[-1]))
    out = table.iloc[rows].reset_index(drop=True)
    n = len(out)
    fps = float(spec["fps"])
    out["frame"] = np.arange(n, dtype=np.int64)
    out["time"] = out["frame"] / fps
    pieces = list(spec["work_pieces"])
    cols = [f"{OBJECTS}.{p}" for p in pieces]
    scores = out[cols].to_numpy(dtype=float).copy()
    threshold = float(spec["object_threshold"])
    # confusable pieces: in bursts the detector names a present piece as a look-alike (the next or
    # previous piece of the list: ECH's labyrinth hanger/shunt bracket, CCD's hinges)
    conf = _bursts(rng, n, (len(pieces),), float(cfg["confusable"]["rate"]), float(cfg["confusable"]["frames"]))
    for k in range(len(pieces)):
        other = k + 1 if k + 1 < len(pieces) else k - 1
        if other < 0:
            continue
        hit = conf[:, k] & (scores[:, k] > 0)
        scores[hit, other] = np.maximum(scores[hit, other], scores[hit, k])
        scores[hit, k] = 0.0
    # cross-talk: bursts of confident scores of a piece that is not there
    talk = _bursts(rng, n, (len(pieces),), float(cfg["crosstalk"]["rate"]), float(cfg["crosstalk"]["frames"]))
    lo_s, hi_s = (float(v) for v in cfg["crosstalk"]["score"])
    fake = rng.uniform(lo_s, hi_s, size=scores.shape)
    scores = np.where(talk & (scores == 0), fake, scores)
    scores = np.where(scores >= threshold, scores, 0.0)
    for k, c in enumerate(cols):
        out[c] = scores[:, k].astype(np.float32)
    log.update(confusable_frames=int(conf.any(axis=1).sum()), crosstalk_frames=int(talk.any(axis=1).sum()))
    return out, log


def write_synthetic_dataset(task: str, out: str | os.PathLike, seed: int = 0, n_operators: int | None = None,
                            runs_per_operator: int | None = None, scale: float = 1.0,
                            overwrite: bool = False, variant: str = "plain") -> Dataset:
    """Simulate ``n_operators`` x ``runs_per_operator`` recordings of ``task`` ("ech", "ccd" or a task
    YAML path) and write them atomically as a dataset marked ``simulated: true``.

    ``runs_per_operator`` defaults to the thesis's (ECH 10, CCD 7); ``scale`` multiplies durations
    (small values give quick test datasets). Deterministic given ``seed``. ``variant="realistic"``
    edits every recording (module docstring) and defaults to 5 operators; plain defaults to 2.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown simulator variant {variant!r}; choose one of {list(VARIANTS)}")
    spec = load_task(task)
    settings = realistic_settings(spec) if variant == "realistic" else None
    if n_operators is None:
        n_operators = int(settings["operators"]) if settings else 2
    if n_operators < 1:
        raise ValueError(f"n_operators must be >= 1, got {n_operators}")
    if runs_per_operator is None:
        runs_per_operator = int(spec.get("thesis", {}).get("runs_per_operator", 1))
    if runs_per_operator < 1:
        raise ValueError(f"runs_per_operator must be >= 1, got {runs_per_operator}")
    operators = default_operators(n_operators, np.random.default_rng([seed, 0]))
    tables, edits = {}, {}
    for i, op in enumerate(operators):
        for run in range(runs_per_operator):
            rng = np.random.default_rng([seed, 1 + i, run])
            t = simulate_recording(spec, op, run, rng, scale=scale)
            if settings is not None:
                t, edits[str(t["recording"].iloc[0])] = realistic_edit(t, spec, rng, settings)
            tables[str(t["recording"].iloc[0])] = t
    groups = {POSE2D: pose2d_columns(), POSE2D_CONF: pose2d_conf_columns(), DEPTH: depth_columns(),
              OBJECTS: object_columns(spec["work_pieces"])}
    description = (f"SIMULATED recordings of the thesis task '{spec['title']}' ({spec['name']}) made by "
                   f"har_utils.sim.simulator: a kinematic stick figure seen by a modelled Kinect v2 with OpenPose-, "
                   f"ToF- and YOLO-like sensor models. Not the thesis's recordings; not tuned to its accuracies.")
    # The task file by name and content hash, not by absolute path: the same seed and YAML give the
    # same manifest (and dataset fingerprint) on every machine.
    source = Path(spec["source"])
    extra = {"generator": f"har_utils.sim.simulator {__version__}", "seed": int(seed), "scale": float(scale),
             "runs_per_operator": int(runs_per_operator), "task_file": source.name,
             "task_sha256": hashlib.sha256(source.read_bytes()).hexdigest()[:16],
             "object_threshold": float(spec["object_threshold"]),
             "sequence": list(spec["sequence"]), "operators": [asdict(op) for op in operators],
             "variant": variant}
    if settings is not None:
        extra["realistic"] = {"settings": settings, "edits": edits}
        description += (" Variant 'realistic': skipped/repeated steps, re-handovers, confusable pieces, detector "
                        "cross-talk, recordings cut mid-task (the task order does not always hold).")
    return write_dataset(out, task=spec["name"], classes=list(spec["classes"]), fps=float(spec["fps"]),
                         groups=groups, tables=tables, image_size=list(spec["image_size"]), simulated=True,
                         description=description, extra=extra, overwrite=overwrite)


__all__ = ["Operator", "REALISTIC", "VARIANTS", "default_operators", "realistic_edit", "simulate_recording",
           "write_synthetic_dataset"]

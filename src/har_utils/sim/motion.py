"""The simulator's motion (simulator.py's steps 1-3): operators, the schedule of a recording's steps,
the keyframed body state and the stick figure's 3-D joints, before any sensor sees them.

`simulate_motion` is shared by the feature simulator (simulator.simulate_recording) and the synthetic
RGB-D renderer (sim.scene, capture.sources.SyntheticRGBDSource), so both show the same motion for the
same seed. The underscore names are the sim package's internals, shared by its modules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..core.skeleton import COCO18_JOINTS, JOINT_INDEX
from .numeric import _ar1, _unit
from .operators import Operator, default_operators  # noqa: F401 (callers import them from here too)

# Fractions of body height (Drillis & Contini; Winter, Biomechanics of Human Movement, Fig. 4.1).
_HIP_HEIGHT = 0.530 - 0.008  # a little knee bend: the legs are never locked straight
_SHOULDER_HEIGHT = 0.818
_UPPER_ARM, _FOREARM = 0.186, 0.146
_THIGH, _SHANK, _ANKLE_HEIGHT = 0.245, 0.246, 0.039
_HIP_WIDTH = 0.115  # between OpenPose's hip keypoints (wider than the joint centres)
_HEAD_UP, _NOSE_FWD, _EYE_SIDE, _EAR_SIDE = 0.100, 0.055, 0.018, 0.044
_STEP = 0.38  # step length / height while walking
_SCREWDRIVER = 0.06  # a screwing wrist stands this much further off the work surface

_J = JOINT_INDEX
_N_J = len(COCO18_JOINTS)


# ----------------------------------------------------------------------------- operators


def _two_bone(root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray):
    """Analytic two-bone IK: (middle joint, end point). Unreachable targets are approached along
    the line root->target; the middle joint bends towards ``pole``."""
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    n = d / np.maximum(dist, 1e-9)
    reach = np.clip(dist, abs(l1 - l2) + 1e-3, (l1 + l2) * 0.999)
    a = (l1**2 - l2**2 + reach**2) / (2.0 * reach)
    h = np.sqrt(np.maximum(l1**2 - a**2, 0.0))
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

_CHANNELS = {
    "root": 2,
    "yaw": 1,
    "knee": 1,
    "lean": 1,
    "focus": 3,
    "screw": 1,
    "press": 1,
    "r_w": 1,
    "r_c": 1,
    "r_t": 3,
    "l_w": 1,
    "l_c": 1,
    "l_t": 3,
}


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
            t = self.times[-1] + 1e-3  # a phase squeezed to nothing at tiny scales: near-instant move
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
            b = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)  # minimum-jerk profile
            out = v[i] + (v[i + 1] - v[i]) * b[:, None]
        return {name: out[:, sl] if sl.stop - sl.start > 1 else out[:, sl.start] for name, sl in self.slices.items()}


# ----------------------------------------------------------------------------- planning the steps


@dataclass
class _Stand:
    xy: np.ndarray
    yaw: float  # degrees
    via: tuple = ()  # access points walked through (CCD table ends)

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
    stands: list  # stands visited in order (first = where the transition goes)
    targets: list = field(default_factory=list)  # wrist targets (world) per target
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
        self.handed: list[float] = []  # frame of each handover's receipt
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
    for p0, p1 in zip(pts[:-1], pts[1:], strict=False):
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
    for (_dt, p, yaw), tb in zip(way, bounds[1:], strict=False):
        keys.to(
            tb,
            root=p,
            yaw=yaw,
            knee=0.0,
            lean=lean,
            focus=rec.focus_ahead(goal),
            screw=0.0,
            press=0.0,
            r_w=0.0,
            l_w=0.0,
            r_c=carrying["r"],
            l_c=carrying["l"],
        )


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
    for j, (loc, stand) in enumerate(zip(step.locations, step.stands, strict=False)):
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
            keys.to(
                ph[1],
                root=stand.xy,
                yaw=_near_angle(stand.yaw, keys.get("yaw")),
                focus=loc,
                **{f"{d}_w": 0.3, f"{n}_w": 0.0},
            )
        if fetch:
            mid = 0.5 * (ph[1] + ph[2])
            keys.to(
                mid,
                **{f"{d}_w": 1.0, f"{d}_t": tray + rng.normal(0.0, 0.03, 3), f"{d}_c": 0.0},
                focus=tray,
                lean=rec.lean_for(stand, tray, d, knee) * 0.7,
                knee=knee,
            )
            keys.to(ph[2])
        # Approach: the dominant hand brings the piece, the other hand comes to hold it.
        keys.to(
            ph[3],
            **{
                f"{d}_w": 1.0,
                f"{d}_t": target,
                f"{d}_c": 0.0,
                f"{n}_w": 1.0 if kind != "place" else 0.0,
                f"{n}_t": hold,
                f"{n}_c": 0.0,
            },
            lean=lean,
            knee=knee,
            focus=loc,
        )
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
        keys.to(ph[-1], **{f"{d}_w": 0.0, f"{n}_w": 0.0}, screw=0.0, press=0.0, lean=rec.op.lean_bias_deg, knee=0.0)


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
    for j, (p, st) in enumerate(zip(step.locations, step.stands[1:], strict=False)):
        a, b = ph[3 + j], ph[4 + j]
        t = rec.tangent(st)
        tr, tl = rec.wrist_at(p, st, 0.12), rec.wrist_at(p, st, -0.12)
        kn = rec.knee_for(tr)
        ln = max(rec.lean_for(st, tr, "r", kn), rec.lean_for(st, tl, "l", kn))
        keys.to(
            a + 0.3 * (b - a),
            root=st.xy,
            yaw=_near_angle(st.yaw, keys.get("yaw")),
            r_w=1.0,
            l_w=1.0,
            r_t=tr,
            l_t=tl,
            lean=ln,
            knee=kn,
            focus=p,
        )
        keys.to(a + 0.45 * (b - a), press=0.5)
        keys.to(a + 0.85 * (b - a), r_t=tr + t * rng.normal(0.0, 0.05), l_t=tl + t * rng.normal(0.0, 0.05))
        keys.to(b, press=0.0, r_w=0.3, l_w=0.3)
    keys.to(max(t1, keys.last), r_w=0.0, l_w=0.0, lean=rec.op.lean_bias_deg, knee=0.0)


_RENDER = {
    "rest": _render_rest,
    "handover": _render_handover,
    "screw": _render_work,
    "plug": _render_work,
    "place": _render_work,
    "pull": _render_pull,
}


# ----------------------------------------------------------------------------- schedule


def _durations(spec: dict, op: Operator, run: int, rng: np.random.Generator, scale: float) -> np.ndarray:
    sim = spec["simulator"]
    learn = sim["learning"]
    practice = 1.0 + (float(learn["first_run_factor"]) - 1.0) * math.exp(-run / float(learn["tau_runs"]))
    out = []
    for action in spec["sequence"]:
        a = sim["actions"][action]
        cv = float(a["spread"])
        sigma = math.sqrt(math.log1p(cv**2))
        spread = rng.lognormal(-0.5 * sigma**2, sigma) if cv > 0 else 1.0
        out.append(float(a["frames"]) * spread / op.speed * practice * scale)
    return np.maximum(2, np.rint(out)).astype(int)


def _motion(rec: _Recorder, steps: list[_Step], bounds: np.ndarray) -> _Keyframes:
    """Keyframes of the whole recording: per step a walk straddling its label boundary, then its work."""
    first = steps[0].stands[0]
    keys = _Keyframes(
        root=first.xy,
        yaw=first.yaw,
        lean=rec.op.lean_bias_deg,
        focus=rec.focus_ahead(first),
        r_t=np.zeros(3),
        l_t=np.zeros(3),
    )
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
    pitch = np.clip(np.arctan2(-look[:, 2], np.linalg.norm(look[:, :2], axis=1)), -0.5, 1.0) + np.radians(
        _ar1(rng, n, (), 4.0, 0.9)
    )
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
        ankle = (
            root3
            + r * sign * op.stance_m / 2
            + f * (amp * swing * 0.5)[:, None]
            + up * (_ANKLE_HEIGHT * H + np.where(sign * np.cos(phase) > 0, lift, 0.0))[:, None]
        )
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


@dataclass
class SimulatedMotion:
    """The simulated task execution before any sensor: the plan, the 3-D body and the labels.

    Shared by the feature simulator (simulate_recording) and the synthetic RGB-D renderer
    (sources.SyntheticRGBDSource), so both show the same motion for the same seed.
    """

    recorder: _Recorder
    steps: list  # one _Step per action of the sequence
    frames: np.ndarray  # frames per action
    n: int  # total frames
    body: dict  # 3-D joints etc. per frame (see _body)
    labels: np.ndarray  # (n,) class ids


def simulate_motion(
    task_spec: dict, operator: Operator, run: int, rng: np.random.Generator, *, scale: float = 1.0
) -> SimulatedMotion:
    rec = _Recorder(task_spec, operator, rng)
    frames = _durations(task_spec, operator, run, rng, scale)
    bounds = np.concatenate([[0], np.cumsum(frames)])
    n = int(bounds[-1])
    steps = [_plan(rec, i, a, int(d)) for i, (a, d) in enumerate(zip(task_spec["sequence"], frames, strict=False))]
    keys = _motion(rec, steps, bounds.astype(float))
    body = _body(rec, keys.sample(n), n)
    labels = np.repeat(np.asarray(task_spec["sequence"], dtype=object), frames)
    return SimulatedMotion(rec, steps, frames, n, body, labels)

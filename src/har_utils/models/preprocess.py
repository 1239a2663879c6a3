"""Skeleton preprocessing: named transforms between a model's raw feature columns and its net.

Configured by name in the hyper-parameter ``preprocess`` (a list of step specs, e.g.
``[center:neck, scale:shoulders, missing_mask, carry_forward, velocity, bones]`` in
params/models/*.yaml, ``--set 'preprocess=[center:neck,velocity]'`` or a grid axis), logged with the
run like every hyper-parameter, saved in the model file (the steps in ``hparams``; the input and output
columns in ``har_model.json``'s ``preprocess``) and applied by the predictor itself, so training,
evaluation and `har live` run the same code. An empty list (the default) is no pipeline at all: the
raw columns reach the net as they always did.

Each step is a scheme string (`core.scheme_strings`), registered in `STEPS`. Whatever order they are
listed in, they are applied in this order (each needs what the one before gives):

1. the missing-joint mask is taken from the RAW input (a joint is missing when its x or y is NaN;
   importers write NaN with confidence 0 for OpenPose's ``0, 0, 0``);
2. ``carry_forward`` (causal: a missing joint keeps its last seen position) or ``interpolate``
   (linear in time between the seen positions before and after: offline only, so `har live`
   refuses a model trained with it);
3. ``center:JOINT`` / ``center:J1+J2``: the origin is that joint (or the midpoint of two) in each frame,
   subtracted from every body and hand point; the origin itself is kept as the group ``root``
   (its pixel trajectory), so walking and carrying are not centred away;
4. ``scale:shoulders`` / ``scale:torso`` (needs ``center``): the centred points divided by the
   shoulder width (|r_shoulder - l_shoulder|) or torso length (|neck - mid-hip|), estimated causally
   as the median over the last ``window`` frames where it was seen (the same in training and live);
5. derived groups from the processed points: ``missing_mask`` (group ``mask``, 1 = missing),
   ``velocity`` (group ``vel``: backward difference over the real time stamps, the ``time`` column,
   of every processed point and of the root), ``bones`` (group ``bones``: child - parent of the COCO-18
   limbs and the 20 bones of each 21-point hand) and ``hand_shape`` (group ``handshape``: per hand the
   thumb-index aperture, the index-pinky spread and each fingertip's distance from the hand's wrist);
   ``hand_geometry`` (group ``handgeo``): per hand the distance between every two fingertips and from each
   fingertip to the hand's wrist, in the hand's own size: its palm length (wrist to middle-finger MCP),
   the causal median over the last ``window`` frames where it was seen. A ratio of one hand's distances
   does not depend on the person's distance from the camera, their body's proportions or the centring;
   on Reach-to-Grasp it named the cube better than the body-scaled ``hand_shape`` (see the README);
   ``operator_scale`` (needs ``hand_geometry`` and the input group ``opcal`` that ``har calibrate-operators``
   writes): each hand-geometry feature divided by the operator's own usual opening of it (the median, over
   the person's OTHER recordings, of each recording's 95th percentile): how wide a grip is for THIS
   person, whose hand opens wider or narrower than another's for the same cube. The calibration columns
   are consumed (not a net input); a feature without a reference (NaN: that hand was never seen) stays as
   it was. Done before the trailing window, so its maxima are calibrated too;
6. ``trailing:SECONDS`` (needs ``hand_shape`` or ``hand_geometry``; group ``trail``): over the frames whose
   time stamp is in (t - SECONDS, t], each hand-shape (and hand-geometry) feature's maximum
   (``trail.max.r_aperture``: how wide the grip
   opened lately), each body wrist's displacement from the window's oldest frame (``trail.disp.r_wrist.x``:
   the recent path relative to the body) and the window's actual duration (``trail.span``). Seconds of
   the real time stamps, so the window is the same at 30 and 60 fps; the stream keeps the window's frames.
7. ``active_hand[?move=0.5]`` (needs ``center``, ``scale`` and ``trailing``): each frame mirrored, when the
   LEFT hand is the active one, about the vertical through the origin: every sided column swapped with its
   mirror (``l_`` <-> ``r_``: points, mask, velocities, bones, hand shapes and geometry, the trailing window)
   and every x of the centred points, their velocities, bones and wrist displacements negated; the root and
   its velocity (where the body is in the image) stay. The active hand: the body wrist whose trailing
   displacement is at least twice the other's and at least ``move`` body sizes; otherwise (and at the
   start: the right) the one before stays, so neither a resting hand's jitter nor a jump of the whole
   skeleton flips it. The net then sees the working hand in the same columns whichever hand a person uses
   (a model trained on right-handed people meets a left-handed one as a mirrored right-handed one). Not
   for a task whose classes name the side (``x_left`` / ``x_right``): they would lose it.
8. ``drop:G1+G2``: these output groups are computed (later steps need them) but left out of the net's
   input. ``drop:pose2d+hands2d`` keeps only what is derived from the points (their velocities, the hand
   shapes, the trailing window): on Reach-to-Grasp's validation participants the cube was named better
   without the centred positions themselves, which differ from person to person (see the README).

Missing stays missing: wherever an input a value depends on is NaN (a joint never seen before, a
frame without shoulders for the scale, the first frame of a velocity), the output is NaN, which the
predictor's standardisation turns into the training mean (never the origin, never a pose); the mask
says which joints were not seen. Depth and object groups pass through unchanged.

`Pipeline.apply(X)` maps a recording (T, inputs) to (T, outputs) at once; `Pipeline.stream()` gives a
`PipelineStream` whose `step(x)` maps one frame given the frames before it, equal to `apply` row by row
(tests/test_preprocess.py) for a causal pipeline and refused for one that is not.
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import HarError
from ..core.features import HANDS2D, OPCAL, POSE2D, group_of
from ..core.scheme_strings import FLOAT, INT, Option, Registry, Spec, SpecError
from ..core.skeleton import COCO18_LIMBS, HAND_FINGER_PARTS, HAND_FINGERS, HAND_SIDES
from .augment import mirror_name

TIME_COLUMN = "time"  # the frame table's time stamp in seconds; an input column when a step needs it
POINT_GROUPS = (POSE2D, HANDS2D)  # groups of x, y points that the skeleton transforms act on
ROOT, MASK, VELOCITY, BONES, HAND_SHAPE, TRAIL = "root", "mask", "vel", "bones", "handshape", "trail"
HAND_GEOMETRY = "handgeo"
TRAIL_SECONDS = 0.67  # about the span in which a reach's grip opening and wrist path tell the cube apart
TRAIL_WRISTS = ("r_wrist", "l_wrist")  # the body's COCO-18 wrists (the hands' own is hand_wrist)


class PreprocessError(HarError, ValueError):
    """A preprocessing step that is unknown, malformed or does not fit the model's input columns."""


def _step(spec, **_):  # the registry's factory: the checked Spec itself is what the pipeline reads
    return spec


STEPS = Registry("preprocessing step")
STEPS.register(
    "center",
    _step,
    "body-centred coordinates: subtract the origin joint (or midpoint J1+J2) of each frame; keeps group root",
    arg="JOINT",
    arg_help="the origin: a COCO-18 joint, or two joined by + for their midpoint (default neck)",
)
STEPS.register(
    "scale",
    _step,
    "divide the centred points by the body's size, the causal median over the last `window` frames",
    arg="shoulders|torso",
    arg_help="shoulder width |r_shoulder - l_shoulder| or torso length |neck - mid(r_hip, l_hip)|",
    arg_required=True,
    options={"window": Option(INT, "frames in the running median (>= 1)", default=300)},
)
STEPS.register("missing_mask", _step, "group mask: 1 where the raw joint was missing (NaN), else 0")
STEPS.register(
    "carry_forward",
    _step,
    "causal: a missing joint keeps its last seen position",
    options={"max_gap": Option(INT, "frames after which it is missing again (default: no limit)")},
)
STEPS.register(
    "interpolate",
    _step,
    "OFFLINE ONLY: a missing joint is interpolated linearly in time between the seen positions around it",
    tags=frozenset({"noncausal"}),
)
STEPS.register("velocity", _step, "group vel: d(point)/dt from the real time stamps (backward difference)")
STEPS.register("bones", _step, "group bones: child - parent vectors of the COCO-18 limbs and both hands' 20 bones")
STEPS.register(
    "hand_shape", _step, "group handshape: thumb-index aperture, index-pinky spread, fingertip-wrist distances"
)
STEPS.register(
    "hand_geometry",
    _step,
    "group handgeo: per hand, fingertip-fingertip and fingertip-wrist distances in palm lengths "
    "(wrist to middle MCP, the causal median over the last `window` frames)",
    options={"window": Option(INT, "frames in the palm length's running median (>= 1)", default=300)},
)
STEPS.register(
    "operator_scale",
    _step,
    f"divide each hand-geometry feature by the operator's own usual opening of it, the input group {OPCAL} "
    "(har calibrate-operators; needs hand_geometry)",
)
STEPS.register(
    "trailing",
    _step,
    "group trail (needs hand_shape or hand_geometry): over the last SECONDS, each hand-shape maximum, "
    "each wrist's displacement "
    "and the window's duration",
    arg="SECONDS",
    arg_help=f"seconds of the time stamps, the frames with time in (t - SECONDS, t] (default {TRAIL_SECONDS})",
    arg_kind=FLOAT,
)
STEPS.register(
    "active_hand",
    _step,
    "mirror each frame whose active hand (the body wrist that moved at least twice as far as the other over "
    "the trailing window) is the left, so the working hand is always in the right-hand columns (needs center, "
    "scale and trailing)",
    options={
        "move": Option(FLOAT, "body sizes a wrist must move within the window to become the active one", default=0.5)
    },
)
STEPS.register(
    "drop",
    _step,
    "leave these output groups out of the net's input (after every other step has used them)",
    arg="GROUPS",
    arg_help="output group names joined by +, e.g. pose2d+hands2d: only what is derived from the points stays",
    arg_required=True,
)

SCALE_ENDS = {"shoulders": (("r_shoulder",), ("l_shoulder",)), "torso": (("neck",), ("r_hip", "l_hip"))}


def hand_bones(side: str) -> list[tuple[str, str]]:
    """(parent, child) of the 20 bones of one 21-point hand: wrist to each finger's base, then out."""
    out = []
    for f in HAND_FINGERS:
        chain = ["hand_wrist"] + [f"{f}_{p}" for p in HAND_FINGER_PARTS[f]]
        out += [(f"{side}_{a}", f"{side}_{b}") for a, b in zip(chain, chain[1:])]
    return out


def hand_shape_pairs(side: str) -> list[tuple[str, str, str]]:
    """(feature name, point a, point b) whose distance describes the hand's shape."""
    s = side
    pairs = [(f"{s}_aperture", f"{s}_thumb_tip", f"{s}_index_tip"), (f"{s}_spread", f"{s}_index_tip", f"{s}_pinky_tip")]
    pairs += [(f"{s}_{f}_reach", f"{s}_hand_wrist", f"{s}_{f}_tip") for f in HAND_FINGERS]
    return pairs


PALM = ("hand_wrist", "middle_mcp")  # a hand's size: the palm's length, nearly rigid


def hand_geometry_pairs(side: str) -> list[tuple[str, str, str]]:
    """(feature name, point a, point b): every two fingertips, then each fingertip and the wrist."""
    tips = [f"{f}_tip" for f in HAND_FINGERS]
    pairs = [(f"{side}_{a}-{b}", f"{side}_{a}", f"{side}_{b}") for i, a in enumerate(tips) for b in tips[i + 1 :]]
    return pairs + [(f"{side}_{t}-hand_wrist", f"{side}_{t}", f"{side}_hand_wrist") for t in tips]


def parse_steps(steps: Sequence[str] | str | None) -> dict[str, Spec]:
    """{step name: its typed Spec}; a comma-separated string is split. Duplicates and conflicts are refused."""
    if steps is None:
        return {}
    if isinstance(steps, str):
        steps = [s for s in (p.strip() for p in steps.strip("[] ").split(",")) if s]
    out: dict[str, Spec] = {}
    for text in steps:
        if not isinstance(text, str):
            raise PreprocessError(f"preprocess: each step must be a string such as 'center:neck', got {text!r}")
        try:
            entry, spec = STEPS.parse(text)
        except SpecError as e:
            raise PreprocessError(f"preprocess: {e}") from e
        if entry.name in out:
            raise PreprocessError(f"preprocess: step {entry.name!r} is listed twice")
        out[entry.name] = spec
    if "carry_forward" in out and "interpolate" in out:
        raise PreprocessError("preprocess: carry_forward and interpolate both fill missing joints; choose one")
    if "scale" in out and "center" not in out:
        raise PreprocessError("preprocess: scale divides centred coordinates; list center too")
    if "scale" in out and out["scale"].options.get("window", 300) < 1:
        raise PreprocessError(f"preprocess: {out['scale'].text!r}: window must be >= 1")
    if "trailing" in out and "hand_shape" not in out and "hand_geometry" not in out:
        raise PreprocessError(
            "preprocess: trailing takes the maximum of the hand_shape (or hand_geometry) features; list one of them"
        )
    if "hand_geometry" in out and out["hand_geometry"].options.get("window", 300) < 1:
        raise PreprocessError(f"preprocess: {out['hand_geometry'].text!r}: window must be >= 1")
    if "active_hand" in out:
        needed = [n for n in ("center", "scale", "trailing") if n not in out]
        if needed:
            raise PreprocessError(
                f"preprocess: active_hand mirrors centred points by the wrists' trailing displacement in body "
                f"sizes; list {' and '.join(needed)} too"
            )
        if not out["active_hand"].options.get("move", 0.5) > 0:
            raise PreprocessError(f"preprocess: {out['active_hand'].text!r}: move must be > 0")
    if "trailing" in out and not trail_seconds(out["trailing"]) > 0:
        raise PreprocessError(f"preprocess: {out['trailing'].text!r}: SECONDS must be > 0")
    return out


def trail_seconds(spec: Spec) -> float:
    return TRAIL_SECONDS if spec.arg is None else float(spec.arg)


def is_causal(steps: Sequence[str] | str | None) -> bool:
    return not any("noncausal" in STEPS.entry(name).tags for name in parse_steps(steps))


@dataclass
class _Points:
    """Where the x and y of each named point are in the input row."""

    names: list[str] = field(default_factory=list)
    x: list[int] = field(default_factory=list)
    y: list[int] = field(default_factory=list)
    group: list[str] = field(default_factory=list)

    def index(self, name: str) -> int | None:
        return self.names.index(name) if name in self.names else None


class Pipeline:
    """The preprocessing of one model: raw input columns -> the columns its net sees (module docstring)."""

    def __init__(self, steps: Sequence[str] | str | None, columns: Sequence[str]):
        self.specs = parse_steps(steps)
        if not self.specs:
            raise PreprocessError("preprocess: no steps given (an empty list means no pipeline)")
        self.steps = [self.specs[name].text for name in self.specs]
        raw = [c for c in columns if c != TIME_COLUMN]
        if len(set(raw)) != len(raw):
            raise PreprocessError("preprocess: the input columns have duplicates")
        self.causal = is_causal(self.steps)
        self.needs_time = "velocity" in self.specs or "trailing" in self.specs
        self.input_columns = raw + ([TIME_COLUMN] if self.needs_time else [])
        self._time = len(raw) if self.needs_time else None
        # the points: every (group, joint) with both .x and .y columns in a point group
        pts = _Points()
        pos = {c: i for i, c in enumerate(raw)}
        for c in raw:
            parts = c.split(".")
            if len(parts) == 3 and parts[0] in POINT_GROUPS and parts[2] == "x":
                ycol = f"{parts[0]}.{parts[1]}.y"
                if ycol in pos:
                    pts.names.append(parts[1])
                    pts.x.append(pos[c])
                    pts.y.append(pos[ycol])
                    pts.group.append(parts[0])
        if not pts.names:
            raise PreprocessError(
                f"preprocess {self.steps}: the input has no x, y points of {list(POINT_GROUPS)} to act on"
            )
        self.points = pts
        point_cols = {raw[i] for i in pts.x + pts.y}
        self._passthrough = [i for i, c in enumerate(raw) if c not in point_cols]
        self._origin = self._joints_of(self._center_arg()) if "center" in self.specs else None
        if "scale" in self.specs:
            which = self.specs["scale"].arg
            if which not in SCALE_ENDS:
                raise PreprocessError(f"preprocess: scale:{which}: choose scale:shoulders or scale:torso")
            a, b = SCALE_ENDS[which]
            self._scale_ends = (self._joints_of(a, f"scale:{which}"), self._joints_of(b, f"scale:{which}"))
            self._scale_window = int(self.specs["scale"].options.get("window", 300))
        max_gap = self.specs["carry_forward"].options.get("max_gap") if "carry_forward" in self.specs else None
        self._max_gap = None if max_gap is None else int(max_gap)
        self._bones = self._pairs([(a, b) for a, b in COCO18_LIMBS] + [p for s in HAND_SIDES for p in hand_bones(s)])
        shape = [t for s in HAND_SIDES for t in hand_shape_pairs(s)]
        found = [(n, self.points.index(a), self.points.index(b)) for n, a, b in shape]
        self._shape = [(n, a, b) for n, a, b in found if a is not None and b is not None]
        if "bones" in self.specs and not self._bones:
            raise PreprocessError("preprocess: bones: the input has no two joints that a bone joins")
        if "hand_shape" in self.specs and not self._shape:
            raise PreprocessError(
                f"preprocess: hand_shape needs the {HANDS2D} group (the input has none of its points)"
            )
        # hand_geometry: per hand side present, its palm's two ends; each pair with the side it belongs to
        self._palms: list[tuple[int, int]] = []
        self._geometry: list[tuple[str, int, int, int]] = []  # (name, a, b, palm number)
        if "hand_geometry" in self.specs:
            for side in HAND_SIDES:
                wrist, mcp = (self.points.index(f"{side}_{j}") for j in PALM)
                if wrist is None or mcp is None:
                    continue  # this hand is not in the input
                pairs: list[tuple[str, int, int, int]] = []
                for name, end_a, end_b in hand_geometry_pairs(side):
                    ka, kb = self.points.index(end_a), self.points.index(end_b)
                    if ka is not None and kb is not None:
                        pairs.append((name, ka, kb, len(self._palms)))
                if pairs:
                    self._palms.append((wrist, mcp))
                    self._geometry += pairs
            if not self._geometry:
                raise PreprocessError(
                    f"preprocess: hand_geometry needs the {HANDS2D} group's wrist, middle MCP and fingertips"
                )
            self._palm_window = int(self.specs["hand_geometry"].options.get("window", 300))
        # operator_scale: each geometry feature's column of the operator's calibration, consumed (not a net input)
        self._opcal: list[int] = []
        if "operator_scale" in self.specs:
            if "hand_geometry" not in self.specs:
                raise PreprocessError("preprocess: operator_scale divides hand_geometry's features: add hand_geometry")
            wanted = [f"{OPCAL}.{n}" for n, *_ in self._geometry]
            lacking = [c for c in wanted if c not in pos]
            if lacking:
                raise PreprocessError(
                    f"preprocess: operator_scale needs the operator's calibration columns {lacking[:3]} ... "
                    f"({len(lacking)} of {len(wanted)}): give the feature set 2d_hands_opcal of a dataset "
                    "written by `har calibrate-operators`"
                )
            self._opcal = [pos[c] for c in wanted]
            consumed = set(self._opcal)
            self._passthrough = [i for i in self._passthrough if i not in consumed]
        # the wrists the trailing window follows: those of the body the input has (hands-only input: none)
        wrists = [(w, self._pose_index(w)) for w in TRAIL_WRISTS]
        self._trail_wrists = [(w, k) for w, k in wrists if k is not None]
        self._trail_seconds = trail_seconds(self.specs["trailing"]) if "trailing" in self.specs else None
        self.groups, self.output_columns = self._layout(raw)
        if "active_hand" in self.specs:
            self._mirror_perm, self._mirror_sign, self._active_disp = self._mirror_map(self.output_columns)
            self._active_move = float(self.specs["active_hand"].options.get("move", 0.5))
        self._keep: np.ndarray | None = None  # drop: the computed columns the net sees, by position
        if "drop" in self.specs:
            text = self.specs["drop"].text
            dropped = [g.strip() for g in str(self.specs["drop"].arg).split("+") if g.strip()]
            unknown = [g for g in dropped if g not in self.groups]
            if unknown or not dropped:
                raise PreprocessError(
                    f"preprocess: {text!r}: no output group {unknown or dropped}; this pipeline's groups are "
                    f"{list(self.groups)}"
                )
            kept = {g: c for g, c in self.groups.items() if g not in dropped}
            if not kept:
                raise PreprocessError(f"preprocess: {text!r} leaves the net no input (groups {list(self.groups)})")
            position = {c: i for i, c in enumerate(self.output_columns)}
            self.groups = kept
            self.output_columns = [c for cols in kept.values() for c in cols]
            self._keep = np.array([position[c] for c in self.output_columns], dtype=np.int64)

    # ------------------------------------------------------------------ layout
    def _mirror_map(self, columns: list[str]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        """active_hand: (each output column's mirror column, the sign it takes: -1 for an x of the centred
        body, +1 else, and the columns of each body wrist's trailing displacement, right then left)."""
        if [w for w, _ in self._trail_wrists] != list(TRAIL_WRISTS):
            raise PreprocessError(
                f"preprocess: active_hand compares the two body wrists' movement; the input's {POSE2D} group "
                f"lacks {[w for w in TRAIL_WRISTS if w not in dict(self._trail_wrists)]}"
            )
        position = {c: i for i, c in enumerate(columns)}
        perm, sign = [], []
        for c in columns:
            parts = c.split(".")
            group, sided = parts[0], parts[1:-1] if parts[-1] in ("x", "y") else parts[1:]
            # a token is a joint (r_wrist), a feature (r_aperture) or a pair of them (r_thumb_tip-index_tip)
            mirrored = ["-".join(mirror_name(t) for t in token.split("-")) for token in sided]
            name = ".".join([group, *mirrored, *parts[1 + len(sided) :]])
            perm.append(position.get(name, position[c]))
            # the x of what is centred on the body (not the root's pixel path, nor an object's pixels)
            body_x = parts[-1] == "x" and (
                group in (POSE2D, HANDS2D, BONES, TRAIL) or (group == VELOCITY and parts[1] != ROOT)
            )
            sign.append(-1.0 if body_x else 1.0)
        disp = [np.array([position[f"{TRAIL}.disp.{w}.{a}"] for a in ("x", "y")]) for w in TRAIL_WRISTS]
        return np.array(perm, dtype=np.int64), np.array(sign), disp

    def _mirror_inactive(self, out: np.ndarray, side: int) -> tuple[np.ndarray, int]:
        """active_hand on (T, all outputs) rows: the frames whose active hand is the left mirrored; `side` is
        the active hand before the first row (0 right, 1 left); returns the rows and the last row's side."""
        moved = np.stack([np.linalg.norm(out[:, cols], axis=1) for cols in self._active_disp], axis=1)  # (T, 2)
        moved = np.nan_to_num(moved, nan=0.0)  # a wrist not seen in the window has not shown it moves
        left = np.empty(len(out), dtype=bool)
        for i, (right_moved, left_moved) in enumerate(moved):
            more, less = max(right_moved, left_moved), min(right_moved, left_moved)
            # a clear winner only: a one-frame jump of the whole skeleton moves both wrists alike
            if more >= self._active_move and more >= 2 * less:
                side = int(left_moved > right_moved)
            left[i] = side == 1
        if left.any():
            out = out.copy()
            out[left] = out[left][:, self._mirror_perm] * self._mirror_sign
        return out, side

    def _center_arg(self) -> tuple[str, ...]:
        arg = self.specs["center"].arg or "neck"
        return tuple(j.strip() for j in str(arg).split("+"))

    def _pose_index(self, name: str) -> int | None:
        pts = self.points
        return next((i for i, (g, j) in enumerate(zip(pts.group, pts.names)) if j == name and g == POSE2D), None)

    def _joints_of(self, names: Sequence[str], what: str = "center") -> list[int]:
        idx = []
        for n in names:
            k = self._pose_index(n)
            if k is None:
                raise PreprocessError(
                    f"preprocess: {what} needs the joint {n!r}, which the input's {POSE2D} columns do not have"
                )
            idx.append(k)
        return idx

    def _pairs(self, pairs: Sequence[tuple[str, str]]) -> list[tuple[str, int, int]]:
        out = []
        for a, b in pairs:
            ia, ib = self.points.index(a), self.points.index(b)
            if ia is not None and ib is not None:
                out.append((f"{a}-{b}", ia, ib))
        return out

    def _layout(self, raw: list[str]) -> tuple[dict[str, list[str]], list[str]]:
        groups: dict[str, list[str]] = {}
        for k, name in enumerate(self.points.names):
            g = self.points.group[k]
            groups.setdefault(g, []).extend([f"{g}.{name}.x", f"{g}.{name}.y"])
        for i in self._passthrough:
            groups.setdefault(group_of(raw[i]), []).append(raw[i])
        if self._origin is not None:
            groups[ROOT] = [f"{ROOT}.x", f"{ROOT}.y"]
        if "missing_mask" in self.specs:
            groups[MASK] = [f"{MASK}.{n}" for n in self.points.names]
        if "velocity" in self.specs:
            moving = list(self.points.names) + (["root"] if self._origin is not None else [])
            groups[VELOCITY] = [f"{VELOCITY}.{n}.{a}" for n in moving for a in ("x", "y")]
        if "bones" in self.specs:
            groups[BONES] = [f"{BONES}.{n}.{a}" for n, _, _ in self._bones for a in ("x", "y")]
        if "hand_shape" in self.specs:
            groups[HAND_SHAPE] = [f"{HAND_SHAPE}.{n}" for n, _, _ in self._shape]
        if "hand_geometry" in self.specs:
            groups[HAND_GEOMETRY] = [f"{HAND_GEOMETRY}.{n}" for n, *_ in self._geometry]
        if "trailing" in self.specs:
            groups[TRAIL] = (
                [f"{TRAIL}.max.{n}" for n in self._trail_shape_names()]
                + [f"{TRAIL}.disp.{w}.{a}" for w, _ in self._trail_wrists for a in ("x", "y")]
                + [f"{TRAIL}.span"]
            )
        return groups, [c for cols in groups.values() for c in cols]

    @property
    def n_inputs(self) -> int:
        return len(self.input_columns)

    @property
    def n_outputs(self) -> int:
        return len(self.output_columns)

    def describe(self) -> dict:
        """What the model file keeps beside the steps (readable; checked when the model is rebuilt)."""
        return {"steps": list(self.steps), "causal": self.causal, "output_columns": list(self.output_columns)}

    # ------------------------------------------------------------------ offline
    def _split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_inputs:
            raise PreprocessError(
                f"preprocess: expected (frames, {self.n_inputs}) raw inputs ({self.input_columns[:3]} ...), "
                f"got shape {X.shape}"
            )
        P = np.stack([X[:, self.points.x], X[:, self.points.y]], axis=-1)  # (T, J, 2)
        t = X[:, self._time] if self._time is not None else None
        return P, t

    def apply(self, X: np.ndarray) -> np.ndarray:
        """(T, inputs) raw frames of one recording -> (T, outputs) float32 net inputs."""
        P, t = self._split(X)
        missing = np.isnan(P).any(axis=-1)  # (T, J)
        P = np.where(missing[..., None], np.nan, P)
        if "carry_forward" in self.specs:
            P = _carry_forward(P, missing, self._max_gap)
        elif "interpolate" in self.specs:
            P = _interpolate(P, missing, t)
        origin = P[:, self._origin].mean(axis=1) if self._origin is not None else None  # (T, 2); NaN if any is
        scale = None
        if "scale" in self.specs:
            a, b = self._scale_ends
            size = np.linalg.norm(P[:, a].mean(axis=1) - P[:, b].mean(axis=1), axis=-1)  # (T,)
            scale = _running_median(size, self._scale_window)
        palm = None
        if "hand_geometry" in self.specs:
            sizes = self._palm_sizes(P)
            palm = np.stack([_running_median(sizes[:, k], self._palm_window) for k in range(sizes.shape[1])], axis=1)
        return self._derive(X, P, missing, origin, scale, t, None, palm=palm)[0]

    def _processed(self, P, origin, scale) -> np.ndarray:
        """The filled points centred on the origin and divided by the body's size, as configured."""
        Q = P if origin is None else P - origin[:, None, :]
        if scale is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                Q = Q / np.where(scale > 0, scale, np.nan)[:, None, None]
        return Q

    def _hand_shape(self, Q: np.ndarray) -> np.ndarray:
        ia = [a for _, a, _ in self._shape]
        ib = [b for _, _, b in self._shape]
        return np.linalg.norm(Q[:, ib] - Q[:, ia], axis=-1)

    def _palm_sizes(self, P: np.ndarray) -> np.ndarray:
        """(T, hands) each hand's palm length in this frame (NaN where an end is missing)."""
        return np.stack([np.linalg.norm(P[:, m] - P[:, w], axis=-1) for w, m in self._palms], axis=1)

    def _hand_geometry(self, P: np.ndarray, palm: np.ndarray) -> np.ndarray:
        """(T, pairs) each pair's distance over its hand's palm length (`palm`: (T, hands), running medians)."""
        ia = [a for _, a, _, _ in self._geometry]
        ib = [b for _, _, b, _ in self._geometry]
        per = palm[:, [k for *_, k in self._geometry]]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.linalg.norm(P[:, ib] - P[:, ia], axis=-1) / np.where(per > 0, per, np.nan)

    def _trail_shape_names(self) -> list[str]:
        """The features whose maximum the trailing window keeps: hand_shape's, then hand_geometry's."""
        names = [n for n, _, _ in self._shape] if "hand_shape" in self.specs else []
        return names + ([n for n, *_ in self._geometry] if "hand_geometry" in self.specs else [])

    def _trail_shape(self, Q: np.ndarray, geometry: np.ndarray | None) -> np.ndarray:
        parts = [self._hand_shape(Q)] if "hand_shape" in self.specs else []
        return np.concatenate(parts + ([geometry] if geometry is not None else []), axis=1)

    def _trail_wrist_points(self, Q: np.ndarray) -> np.ndarray:
        return Q[:, [k for _, k in self._trail_wrists]]  # (T, wrists, 2)

    def _derive(
        self, X, P, missing, origin, scale, t, prev, window=None, palm=None, side=0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, int]:
        """(output rows, processed points Q, these frames' trailing features or None, the active hand at
        the last row) from the filled points; the stream keeps the last three for the next frame. `prev` =
        (points, root, time) of the frame before (streaming) or None (offline: the frame before is the row
        above); `window` = the stream's (times, hand shapes, wrists) of the earlier frames still in the
        trailing window, or None offline; `palm` = (T, hands) palm lengths for hand_geometry; `side` = the
        active hand before the first row (active_hand: 0 right, 1 left)."""
        Q = self._processed(P, origin, scale)
        T = len(P)
        X = np.asarray(X, dtype=np.float64)
        parts = [Q.reshape(T, -1), X[:, self._passthrough]]
        if origin is not None:
            parts.append(origin)
        if "missing_mask" in self.specs:
            parts.append(missing.astype(np.float64))
        if "velocity" in self.specs:
            moving = Q if origin is None else np.concatenate([Q, origin[:, None, :]], axis=1)
            assert t is not None  # velocity puts the time column among the inputs
            if prev is None:
                before = np.concatenate([np.full_like(moving[:1], np.nan), moving[:-1]])
                t_before = np.concatenate([[np.nan], t[:-1]])
            else:
                before, t_before = prev[0][None], np.array([prev[1]])
            dt = t - t_before
            with np.errstate(invalid="ignore", divide="ignore"):
                vel = (moving - before) / np.where(dt > 0, dt, np.nan)[:, None, None]  # a repeated stamp: unknown
            parts.append(vel.reshape(T, -1))
        if "bones" in self.specs:
            ia = [a for _, a, _ in self._bones]
            ib = [b for _, _, b in self._bones]
            parts.append((Q[:, ib] - Q[:, ia]).reshape(T, -1))
        if "hand_shape" in self.specs:
            parts.append(self._hand_shape(Q))
        geometry = None
        if "hand_geometry" in self.specs:
            assert palm is not None
            geometry = self._hand_geometry(P, palm)
            if self._opcal:  # the operator's usual opening = 1; no reference (NaN): the feature as it was
                ref = X[:, self._opcal]
                geometry = geometry / np.where(np.isfinite(ref) & (ref > 0), ref, 1.0)
            parts.append(geometry)
        trail_now = None
        if "trailing" in self.specs:
            assert t is not None and self._trail_seconds is not None  # trailing puts the time column among the inputs
            trail_now = self._trail_shape(Q, geometry)
            shape, wrists, when = trail_now, self._trail_wrist_points(Q), t
            if window is not None:  # the stream: the window's earlier frames, then this one; only its row
                shape = np.concatenate([window[1], shape])
                wrists = np.concatenate([window[2], wrists])
                when = np.concatenate([window[0], t])
                # the window was trimmed at the frame before: drop what this frame's (t - SECONDS, t] leaves
                # out (the pointer rule of _window_starts), then one reduction for this row alone
                s = 0
                while when[s] <= when[-1] - self._trail_seconds:
                    s += 1
                highest = np.fmax.reduce(shape[s:], axis=0)[None]
                disp = (wrists[-1] - wrists[s]).reshape(1, -1)
                parts.append(np.concatenate([highest, disp, [[when[-1] - when[s]]]], axis=1))
            else:
                parts.append(_trailing(shape, wrists, when, self._trail_seconds))
        out = np.concatenate(parts, axis=1)
        if "active_hand" in self.specs:
            out, side = self._mirror_inactive(out, side)
        if self._keep is not None:
            out = out[:, self._keep]
        return out.astype(np.float32), Q, trail_now, side

    # ------------------------------------------------------------------ live
    def stream(self) -> PipelineStream:
        if not self.causal:
            raise PreprocessError(
                f"preprocess {self.steps}: interpolate fills a gap from positions after it, which a live stream "
                "has not seen yet; train with carry_forward to run live"
            )
        return PipelineStream(self)


class PipelineStream:
    """One frame at a time, equal to `Pipeline.apply` of the frames so far (causal steps only)."""

    def __init__(self, pipeline: Pipeline):
        self.p = pipeline
        self.reset()

    def reset(self) -> None:
        J = len(self.p.points.names)
        self.last = np.full((J, 2), np.nan)  # carry forward: last seen position
        self.age = np.zeros(J, dtype=np.int64)  # frames since it was seen
        # the causal running medians of `_running_median`: the body's size (scale), each hand's palm
        self.sizes = _CausalMedian(getattr(self.p, "_scale_window", 1), 1)
        self.palms = _CausalMedian(getattr(self.p, "_palm_window", 1), len(self.p._palms))
        self.prev: tuple[np.ndarray, float] | None = None
        # trailing: (time, hand shape, wrists) of each frame in the window so far, oldest first
        self.window: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self.side = 0  # active_hand: the active hand so far (0 right, 1 left)

    def step(self, x: np.ndarray) -> np.ndarray:
        p = self.p
        X = np.asarray(x, dtype=np.float64).reshape(1, -1)
        P, t = p._split(X)
        missing = np.isnan(P).any(axis=-1)
        P = np.where(missing[..., None], np.nan, P)
        if "carry_forward" in p.specs:
            seen = ~missing[0]
            self.age = np.where(seen, 0, self.age + 1)
            self.last[seen] = P[0, seen]
            filled = self.last.copy()
            if p._max_gap is not None:
                filled[self.age > p._max_gap] = np.nan
            P = filled[None]
        origin = P[:, p._origin].mean(axis=1) if p._origin is not None else None
        scale = None
        if "scale" in p.specs:
            a, b = p._scale_ends
            size = np.linalg.norm(P[0, a].mean(axis=0) - P[0, b].mean(axis=0))
            scale = self.sizes.push(np.array([size]))
        palm = self.palms.push(p._palm_sizes(P)[0])[None] if "hand_geometry" in p.specs else None
        prev = self.prev if self.prev is not None else (np.full((self._n_moving(), 2), np.nan), np.nan)
        out, Q, trail_now, self.side = p._derive(
            X, P, missing, origin, scale, t, prev, self._window_arrays(), palm=palm, side=self.side
        )
        if "trailing" in p.specs:
            assert t is not None and p._trail_seconds is not None and trail_now is not None
            now = float(t[0])
            self.window.append((now, trail_now[0], p._trail_wrist_points(Q)[0]))
            while self.window[0][0] <= now - p._trail_seconds:  # this frame itself always stays (SECONDS > 0)
                self.window.popleft()
        if "velocity" in p.specs:
            moving = Q if origin is None else np.concatenate([Q, origin[:, None, :]], axis=1)
            assert t is not None
            self.prev = (moving[0], float(t[0]))
        return out[0]

    def _window_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if "trailing" not in self.p.specs:
            return None
        n_shape, n_wrists = len(self.p._trail_shape_names()), len(self.p._trail_wrists)
        return (
            np.array([w[0] for w in self.window], dtype=np.float64),
            np.array([w[1] for w in self.window], dtype=np.float64).reshape(-1, n_shape),
            np.array([w[2] for w in self.window], dtype=np.float64).reshape(-1, n_wrists, 2),
        )

    def _n_moving(self) -> int:
        return len(self.p.points.names) + (1 if self.p._origin is not None else 0)


# ----------------------------------------------------------------------------- the transforms


class _CausalMedian:
    """The stream's `_running_median`: per column, the median of the non-NaN values among the last
    `window` pushed rows (the one pushed included), NaN if none; a preallocated ring of them."""

    def __init__(self, window: int, width: int):
        self.rows = np.full((window, width), np.nan)
        self.n = 0

    def push(self, row: np.ndarray) -> np.ndarray:
        self.rows[self.n % len(self.rows)] = row
        self.n += 1
        filled = self.rows[: min(self.n, len(self.rows))]
        if not np.isnan(filled).any():
            return np.median(filled, axis=0)  # the usual case, and several times faster than nanmedian
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a column never seen so far: NaN, meant
            return np.nanmedian(filled, axis=0)


def _carry_forward(P: np.ndarray, missing: np.ndarray, max_gap: int | None) -> np.ndarray:
    """Each missing (t, j) takes the last seen position of j (NaN before the first, or after max_gap frames)."""
    T = len(P)
    rows = np.where(~missing, np.arange(T)[:, None], -1)
    last = np.maximum.accumulate(rows, axis=0)  # (T, J): row of the last sighting, -1 = never
    J = P.shape[1]
    out = P[np.maximum(last, 0), np.arange(J)[None, :]]
    gone = last < 0
    if max_gap is not None:
        gone |= (np.arange(T)[:, None] - last) > max_gap
    out[gone] = np.nan
    return out


def _interpolate(P: np.ndarray, missing: np.ndarray, t: np.ndarray | None) -> np.ndarray:
    """Linear in time (the time stamps when there are, else frame numbers); ends keep the nearest sighting."""
    T, J = missing.shape
    when = t if t is not None else np.arange(T, dtype=np.float64)
    out = P.copy()
    for j in range(J):
        seen = ~missing[:, j]
        if seen.any() and not seen.all():
            for a in range(2):
                out[:, j, a] = np.interp(when, when[seen], P[seen, j, a])
    return out


def _window_starts(t: np.ndarray, seconds: float) -> np.ndarray:
    """Each frame's oldest frame with time in (t - seconds, t]. A pointer that only moves forward, as the
    stream pops its deque from the left, so the two agree even where the time stamps step back."""
    start = np.zeros(len(t), dtype=np.int64)
    s = 0
    for k, now in enumerate(t):
        while t[s] <= now - seconds:  # never past k: t[k] > t[k] - seconds; a NaN stamp pops nothing
            s += 1
        start[k] = s
    return start


def _trailing(shape: np.ndarray, wrists: np.ndarray, t: np.ndarray, seconds: float) -> np.ndarray:
    """(T, features) trail columns: each hand-shape maximum over the window (NaN ignored, NaN if all are),
    each wrist now minus at the window's oldest frame, and the window's duration (time now - oldest)."""
    start = _window_starts(t, seconds)
    # fmax ignores NaN (NaN only when all are); an empty window cannot occur, the frame itself is in it
    highest = np.stack([np.fmax.reduce(shape[s : k + 1], axis=0) for k, s in enumerate(start)])
    disp = (wrists - wrists[start]).reshape(len(t), -1)
    span = (t - t[start])[:, None]
    return np.concatenate([highest.reshape(len(t), -1), disp, span], axis=1)


def _running_median(size: np.ndarray, window: int) -> np.ndarray:
    """Median of the non-NaN values among the last `window` frames (the current one included); NaN if none."""
    T = len(size)
    padded = np.concatenate([np.full(window - 1, np.nan), size])
    view = np.lib.stride_tricks.sliding_window_view(padded, window)[:T]
    out = np.full(T, np.nan)
    ok = ~np.isnan(view).all(axis=1)
    if ok.any():
        out[ok] = np.nanmedian(view[ok], axis=1)
    return out


def build_pipeline(steps: Sequence[str] | str | None, columns: Sequence[str]) -> Pipeline | None:
    """The pipeline of these steps over these raw columns, or None for no steps."""
    return Pipeline(steps, columns) if parse_steps(steps) else None


def steps_help() -> str:
    return STEPS.describe()


__all__ = [
    "STEPS",
    "TIME_COLUMN",
    "HAND_GEOMETRY",
    "TRAIL",
    "Pipeline",
    "PipelineStream",
    "PreprocessError",
    "build_pipeline",
    "hand_geometry_pairs",
    "is_causal",
    "parse_steps",
    "steps_help",
]

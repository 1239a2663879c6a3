"""Task descriptions (params/tasks/<task>.yaml), the single source of a task's facts.

Classes in order, work pieces, the fixed action `sequence`, which handover brings which piece, which action
installs it, the detector threshold, and the simulator's geometry. `load_task` reads one and validates it
completely up front, so a typo fails with the file and dotted key instead of a KeyError deep inside the
simulator or the task-order decoder.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import yaml

from .errors import HarError
from .paths import params_file

# ----------------------------------------------------------------------------- task descriptions


class TaskSpecError(HarError, ValueError):
    """A task YAML (params/tasks/<task>.yaml) is malformed; the message names the file and key."""


def task_file(name: str | os.PathLike[str]) -> Path:
    """``params/tasks/<name>.yaml`` for a task name; a path to a YAML file is returned as is."""
    return params_file("tasks", name)


def load_task(name: str | os.PathLike[str]) -> dict[str, Any]:
    """Load and validate a task description (classes, sequence, work pieces, simulator geometry).

    ``name`` is a task name (``"ech"``, ``"ccd"``) looked up in ``params_dir()/tasks`` or a path to
    a YAML file. Returns the parsed mapping plus ``source`` (the file it came from). Any missing or
    ill-typed key, and any inconsistency between classes, sequence, handovers and installs, raises
    TaskSpecError naming the file and the dotted key.
    """
    path = task_file(name)
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml")) if path.parent.is_dir() else []
        raise TaskSpecError(f"{path}: task file not found (known tasks: {known})")
    try:
        spec = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise TaskSpecError(f"{path}: not valid YAML ({e})") from e
    validate_task(spec, str(path))
    spec["source"] = str(path)
    return cast("dict[str, Any]", spec)  # validate_task checked it is a mapping


_SCALAR = (int, float)


def _get(spec: dict[str, Any], key: str, kind: str, src: str) -> Any:
    """The value at dotted ``key``, checked against ``kind``; raises TaskSpecError naming the key."""
    node = spec
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise TaskSpecError(f"{src}: missing key {key!r}")
        node = node[part]
    ok: Callable[[Any], bool] = {
        "str": lambda v: isinstance(v, str) and v != "",
        "num": lambda v: isinstance(v, _SCALAR) and not isinstance(v, bool),
        "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "vec3": lambda v: isinstance(v, list) and len(v) == 3 and all(isinstance(x, _SCALAR) for x in v),
        "pair": lambda v: isinstance(v, list) and len(v) == 2 and all(isinstance(x, _SCALAR) for x in v),
        "strlist": lambda v: isinstance(v, list) and len(v) > 0 and all(isinstance(x, str) for x in v),
        "list": lambda v: isinstance(v, list),
        "dict": lambda v: isinstance(v, dict),
    }[kind]
    if not ok(node):
        raise TaskSpecError(f"{src}: key {key!r} must be {_KIND_TEXT[kind]}, got {node!r}")
    return node


_KIND_TEXT = {
    "str": "a non-empty string",
    "num": "a number",
    "int": "an integer",
    "vec3": "a list of 3 numbers",
    "pair": "a list of 2 numbers",
    "strlist": "a non-empty list of strings",
    "list": "a list",
    "dict": "a mapping",
}

_SIM_KEYS = {
    "camera": {"position": "vec3", "look_at": "vec3", "fx": "num", "fy": "num", "cx": "num", "cy": "num"},
    "scene": {
        "surface_normal": "vec3",
        "hand_standoff_m": "num",
        "tray": "vec3",
        "aside": "vec3",
        "background_m": "num",
        "occluders": "list",
    },
    "learning": {"first_run_factor": "num", "tau_runs": "num"},
    "motion": {"walk_mps": "num", "turn_dps": "num", "settle_s": "num", "follow": "num", "fetch_probability": "num"},
    "detector": {
        "logit_visible": "num",
        "logit_hidden": "num",
        "noise_sd": "num",
        "noise_corr": "num",
        "carried_visibility": "num",
        "aside_visibility": "num",
        "miss.rate": "num",
        "miss.frames": "num",
    },
    "pose": {
        "base_confidence": "dict",
        "confidence_noise": "num",
        "detect_threshold": "num",
        "occluded_factor": "num",
        "jitter_px": "num",
        "low_confidence_jitter_px": "num",
        "blur_px_per_frame": "num",
        "person_miss.rate": "num",
        "person_miss.frames": "num",
        "person_miss.facing_away_factor": "num",
        "joint_miss.rate": "num",
        "joint_miss.frames": "num",
        "left_right_swap.rate": "num",
        "left_right_swap.frames": "num",
    },
    "depth": {
        "noise_mm": "pair",
        "wander_mm": "num",
        "surface_offset_m.torso": "num",
        "surface_offset_m.head": "num",
        "surface_offset_m.limb": "num",
        "edge_pixel_probability": "dict",
        "invalid.rate": "num",
        "invalid.frames": "num",
        "invalid.hair_factor": "num",
        "fov_deg": "pair",
        "range_m": "pair",
    },
}
_JOINT_GROUPS = ("nose", "neck", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "eye", "ear")
_ACTION_KEYS = {
    "rest": {},
    "handover": {"reach": "vec3"},
    "screw": {"targets": "strlist", "screws": "int"},
    "plug": {"targets": "strlist", "presses": "int"},
    "place": {"targets": "strlist"},
    "pull": {
        "grips": "list",
        "pull": "vec3",
        "adjust_points": "pair",
        "adjust_region.x": "pair",
        "adjust_region.y": "pair",
        "adjust_region.z": "num",
    },
}


def validate_task(spec: object, src: str = "task") -> None:
    """Check a task mapping as load_task does; ``src`` names it in error messages."""
    if not isinstance(spec, dict):
        raise TaskSpecError(f"{src}: expected a mapping at the top level, got {type(spec).__name__}")
    _get(spec, "name", "str", src)
    _get(spec, "title", "str", src)
    if _get(spec, "fps", "num", src) <= 0:
        raise TaskSpecError(f"{src}: key 'fps' must be positive")
    size = _get(spec, "image_size", "pair", src)
    if not all(isinstance(v, int) and v > 0 for v in size):
        raise TaskSpecError(f"{src}: key 'image_size' must be two positive integers [width, height], got {size}")
    if not 0 < _get(spec, "object_threshold", "num", src) < 1:
        raise TaskSpecError(f"{src}: key 'object_threshold' must lie in (0, 1)")
    classes = _get(spec, "classes", "strlist", src)
    pieces = _get(spec, "work_pieces", "strlist", src)
    for key, values in (("classes", classes), ("work_pieces", pieces)):
        if len(set(values)) != len(values):
            raise TaskSpecError(f"{src}: key {key!r} has duplicates: {values}")
    handover = _get(spec, "handover_class", "str", src)
    sequence = _get(spec, "sequence", "strlist", src)
    handovers = _get(spec, "handovers", "list", src)
    installs = _get(spec, "installs", "dict", src)
    if handover not in classes:
        raise TaskSpecError(f"{src}: key 'handover_class' {handover!r} is not one of the classes {classes}")
    for i, a in enumerate(sequence):
        if a not in classes:
            raise TaskSpecError(f"{src}: key 'sequence[{i}]' {a!r} is not one of the classes {classes}")
    unused = [c for c in classes if c not in sequence]
    if unused:
        raise TaskSpecError(f"{src}: key 'sequence' never contains the classes {unused}")
    if sequence.count(handover) != len(handovers):
        raise TaskSpecError(
            f"{src}: key 'handovers' lists {len(handovers)} handovers but 'sequence' has "
            f"{sequence.count(handover)} {handover!r} steps"
        )
    handed: dict[str, int] = {}
    for k, group in enumerate(handovers):
        if not (isinstance(group, list) and group and all(isinstance(p, str) for p in group)):
            raise TaskSpecError(f"{src}: key 'handovers[{k}]' must be a non-empty list of work pieces, got {group!r}")
        for p in group:
            if p not in pieces:
                raise TaskSpecError(f"{src}: key 'handovers[{k}]' names {p!r}, not one of the work_pieces {pieces}")
            if p in handed:
                raise TaskSpecError(f"{src}: key 'handovers[{k}]' hands over {p!r} a second time")
            handed[p] = k
    for action, piece in installs.items():
        if action not in classes:
            raise TaskSpecError(f"{src}: key 'installs.{action}' is not one of the classes {classes}")
        if piece not in pieces:
            raise TaskSpecError(f"{src}: key 'installs.{action}' names {piece!r}, not one of the work_pieces")
    missing = [p for p in pieces if p not in installs.values()]
    if missing:
        raise TaskSpecError(f"{src}: key 'installs' installs none of the work pieces {missing}")
    missing = [p for p in pieces if p not in handed]
    if missing:
        raise TaskSpecError(f"{src}: key 'handovers' never hands over the work pieces {missing}")
    # A piece is installed only after the handover that brings it.
    handover_pos = [i for i, a in enumerate(sequence) if a == handover]
    for action, piece in installs.items():
        first = sequence.index(action)
        if first < handover_pos[handed[piece]]:
            raise TaskSpecError(
                f"{src}: key 'sequence' installs {piece!r} ({action!r}) before handover {handed[piece] + 1} brings it"
            )
    _validate_simulator(spec, classes, pieces, installs, src)


def _validate_simulator(
    spec: dict[str, Any], classes: list[str], pieces: list[str], installs: dict[str, Any], src: str
) -> None:
    _get(spec, "simulator", "dict", src)
    for section, keys in _SIM_KEYS.items():
        for key, kind in keys.items():
            _get(spec, f"simulator.{section}.{key}", kind, src)
    sim = spec["simulator"]
    for g in _JOINT_GROUPS:
        _get(spec, f"simulator.pose.base_confidence.{g}", "num", src)
    for i, occ in enumerate(sim["scene"]["occluders"]):
        for key in ("origin", "edge1", "edge2"):
            if not isinstance(occ, dict) or key not in occ:
                raise TaskSpecError(f"{src}: missing key 'simulator.scene.occluders[{i}].{key}'")
    stands = _get(spec, "simulator.stands", "dict", src)
    for name in stands:
        for key in ("x", "y", "yaw_deg"):
            _get(spec, f"simulator.stands.{name}.{key}", "num", src)
        if "via" in stands[name]:
            _get(spec, f"simulator.stands.{name}.via", "pair", src)
    locations = _get(spec, "simulator.locations", "dict", src)
    for name in locations:
        _get(spec, f"simulator.locations.{name}", "vec3", src)
    for p in pieces:
        _get(spec, f"simulator.pieces.{p}.visibility", "num", src)
        _get(spec, f"simulator.pieces.{p}.size_m", "num", src)
    for c in classes:
        base = f"simulator.actions.{c}"
        kind = _get(spec, f"{base}.kind", "str", src)
        if kind not in _ACTION_KEYS:
            raise TaskSpecError(f"{src}: key '{base}.kind' is {kind!r}, expected one of {sorted(_ACTION_KEYS)}")
        if _get(spec, f"{base}.frames", "num", src) <= 0:
            raise TaskSpecError(f"{src}: key '{base}.frames' must be positive")
        if _get(spec, f"{base}.spread", "num", src) < 0:
            raise TaskSpecError(f"{src}: key '{base}.spread' must be >= 0")
        stand = _get(spec, f"{base}.stand", "str", src)
        if stand not in stands:
            raise TaskSpecError(f"{src}: key '{base}.stand' {stand!r} is not one of the stands {sorted(stands)}")
        for key, kind_ in _ACTION_KEYS[kind].items():
            _get(spec, f"{base}.{key}", kind_, src)
        if sim["actions"][c].get("face", "camera") != "camera":
            raise TaskSpecError(f"{src}: key '{base}.face' may only be 'camera' (else the stand's yaw is used)")
        for t in sim["actions"][c].get("targets", []):
            if t not in locations:
                raise TaskSpecError(f"{src}: key '{base}.targets' names {t!r}, not one of the locations")
        if c in installs and "targets" not in sim["actions"][c]:
            raise TaskSpecError(
                f"{src}: key '{base}' installs {installs[c]!r} but has no 'targets' "
                f"(kind {kind!r} cannot install a work piece)"
            )
        if kind == "pull":
            grips = sim["actions"][c]["grips"]
            if len(grips) != 2 or not all(isinstance(g, list) and len(g) == 3 for g in grips):
                raise TaskSpecError(f"{src}: key '{base}.grips' must be two points [[x, y, z], [x, y, z]]")

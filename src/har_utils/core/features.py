"""Feature groups and feature sets, selected by name.

A feature table's columns are named `<group>.<item>[.<axis>]`:
`pose2d.r_wrist.x`, `depth.r_wrist`, `obj.roller`, `pose2d_conf.r_wrist`.
`hands2d.r_index_tip.x`, `hands2d_conf.r_index_tip`.
A feature set (`2d`, `3d`, `2d_obj`, `all`, `hands2d`, `2d_hands`, `2d_hands_opcal`) is an ordered list of groups;
models receive the concatenated columns plus the slice of each group.
"""

from __future__ import annotations

from .errors import HarError
from .skeleton import COCO18_JOINTS, HAND_JOINTS

POSE2D = "pose2d"  # x, y in image pixels; NaN where the pose estimator missed the joint
POSE2D_CONF = "pose2d_conf"  # per-joint confidence in [0, 1]; never a model input by default
DEPTH = "depth"  # millimetres at the joint; NaN where the depth pixel is invalid
OBJECTS = "obj"  # per work piece presence probability in [0, 1], already thresholded
HANDS2D = "hands2d"  # x, y in image pixels of both hands' 21 points (skeleton.HAND_JOINTS); NaN = missed
HANDS2D_CONF = "hands2d_conf"  # their confidence in [0, 1], 0 where missed; like pose2d_conf not an input by default
# body joints an importer found that COCO-18 lacks (e.g. BODY_25's MidHip): kept, named as in the source, so
# nothing the pose estimator saw is lost, but in a group of their own: live sources give COCO-18 only
POSE2D_EXTRA = "pose2d_extra"
POSE2D_EXTRA_CONF = "pose2d_extra_conf"
# an operator's calibration (models.operator_calibration): per hand-geometry feature, how wide that person's
# hand usually opens, the same value on every frame of a recording; NaN where their other recordings never showed it
OPCAL = "opcal"

FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "2d": (POSE2D,),
    "3d": (POSE2D, DEPTH),  # "2D + depth" in the thesis
    "2d_obj": (POSE2D, OBJECTS),
    "all": (POSE2D, DEPTH, OBJECTS),
    "hands2d": (HANDS2D,),
    "2d_hands": (POSE2D, HANDS2D),
    "2d_hands_opcal": (POSE2D, HANDS2D, OPCAL),  # a dataset written by `har calibrate-operators`
}

# Groups whose values may be missing (NaN) in a valid table.
NAN_ALLOWED_GROUPS = frozenset(
    {POSE2D, POSE2D_CONF, DEPTH, HANDS2D, HANDS2D_CONF, POSE2D_EXTRA, POSE2D_EXTRA_CONF, OPCAL}
)
# Groups whose values are probabilities in [0, 1].
UNIT_INTERVAL_GROUPS = frozenset({OBJECTS, POSE2D_CONF, HANDS2D_CONF, POSE2D_EXTRA_CONF})


def pose2d_columns() -> list[str]:
    return [f"{POSE2D}.{j}.{axis}" for j in COCO18_JOINTS for axis in ("x", "y")]


def pose2d_conf_columns() -> list[str]:
    return [f"{POSE2D_CONF}.{j}" for j in COCO18_JOINTS]


def hands2d_columns() -> list[str]:
    return [f"{HANDS2D}.{j}.{axis}" for j in HAND_JOINTS for axis in ("x", "y")]


def hands2d_conf_columns() -> list[str]:
    return [f"{HANDS2D_CONF}.{j}" for j in HAND_JOINTS]


def depth_columns() -> list[str]:
    return [f"{DEPTH}.{j}" for j in COCO18_JOINTS]


def object_columns(pieces: list[str] | tuple[str, ...]) -> list[str]:
    return [f"{OBJECTS}.{p}" for p in pieces]


def group_of(column: str) -> str:
    return column.split(".", 1)[0]


def joint_of(column: str) -> str | None:
    """The COCO-18 joint or hand point a pose/depth/hands column belongs to, else None (objects)."""
    parts = column.split(".")
    return parts[1] if len(parts) >= 2 and (parts[1] in COCO18_JOINTS or parts[1] in HAND_JOINTS) else None


class FeatureSetError(HarError, ValueError):
    """A feature set or group name that is unknown or needs groups the dataset lacks."""


def resolve_feature_set(
    feature_set: str | list[str] | tuple[str, ...], available: dict[str, list[str]]
) -> dict[str, list[str]]:
    """Map a feature-set name (or an explicit list of group names) to {group: columns}.

    `available` is the dataset's {group: columns}. Unknown names and groups the
    dataset lacks raise ValueError naming them, so a typo never trains on the wrong input.
    """
    if isinstance(feature_set, str):
        if feature_set not in FEATURE_SETS:
            raise FeatureSetError(f"unknown feature set {feature_set!r}; choose one of {sorted(FEATURE_SETS)}")
        groups = FEATURE_SETS[feature_set]
    else:
        groups = tuple(feature_set)
    missing = [g for g in groups if g not in available or not available[g]]
    if missing:
        raise FeatureSetError(
            f"feature set {feature_set!r} needs groups {missing} that the dataset does not have "
            f"(it has {sorted(available)})"
        )
    return {g: list(available[g]) for g in groups}


def group_slices(groups: dict[str, list[str]]) -> dict[str, slice]:
    """Column slice of each group inside the concatenated feature matrix."""
    out, start = {}, 0
    for g, cols in groups.items():
        out[g] = slice(start, start + len(cols))
        start += len(cols)
    return out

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

The parts: motion.py (steps 1-3), sensors.py (steps 4-5), realistic.py (the variant); this module
makes a recording's feature table from them and writes the dataset.

Randomness comes only from the ``rng`` passed in; ``write_synthetic_dataset`` derives one generator
per recording from (seed, operator, run), so a recording does not change when others are added.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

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
from ..core.skeleton import COCO18_JOINTS
from ..core.tasks import load_task, validate_task
from .errors import SimulatorError
from .motion import Operator, SimulatedMotion, default_operators, simulate_motion
from .realistic import REALISTIC, VARIANTS, realistic_edit, realistic_settings
from .sensors import _Camera, _depth_sensor, _object_sensor, _pose_sensor


def simulate_recording(
    task_spec: dict,
    operator: Operator,
    run: int,
    rng: np.random.Generator,
    *,
    scale: float = 1.0,
    recording_id: str | None = None,
) -> pd.DataFrame:
    """One SIMULATED recording of the task as a feature table (see dataset.frame_table).

    ``task_spec`` is ``paths.load_task(name)``; ``run`` is the operator's 0-based run index (early
    runs are slower, see ``simulator.learning``); ``scale`` multiplies every duration. Columns:
    pose2d (pixels, NaN = missed), pose2d_conf, depth (mm, NaN = invalid), obj (thresholded scores).
    """
    if not (isinstance(scale, (int, float)) and scale > 0):
        raise SimulatorError(f"scale must be > 0, got {scale!r}")
    if not (isinstance(run, (int, np.integer)) and run >= 0):
        raise SimulatorError(f"run must be an integer >= 0, got {run!r}")
    if not isinstance(operator, Operator):
        raise TypeError(f"operator must be an Operator, got {type(operator).__name__}")
    if "source" not in task_spec:  # built by hand rather than by load_task: check it the same way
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


def write_synthetic_dataset(
    task: str,
    out: str | os.PathLike,
    seed: int = 0,
    n_operators: int | None = None,
    runs_per_operator: int | None = None,
    scale: float = 1.0,
    overwrite: bool = False,
    variant: str = "plain",
) -> Dataset:
    """Simulate ``n_operators`` x ``runs_per_operator`` recordings of ``task`` ("ech", "ccd" or a task
    YAML path) and write them atomically as a dataset marked ``simulated: true``.

    ``runs_per_operator`` defaults to the thesis's (ECH 10, CCD 7); ``scale`` multiplies durations
    (small values give quick test datasets). Deterministic given ``seed``. ``variant="realistic"``
    edits every recording (module docstring) and defaults to 5 operators; plain defaults to 2.
    """
    if variant not in VARIANTS:
        raise SimulatorError(f"unknown simulator variant {variant!r}; choose one of {list(VARIANTS)}")
    spec = load_task(task)
    settings = realistic_settings(spec) if variant == "realistic" else None
    if n_operators is None:
        n_operators = int(settings["operators"]) if settings else 2
    if n_operators < 1:
        raise SimulatorError(f"n_operators must be >= 1, got {n_operators}")
    if runs_per_operator is None:
        runs_per_operator = int(spec.get("thesis", {}).get("runs_per_operator", 1))
    if runs_per_operator < 1:
        raise SimulatorError(f"runs_per_operator must be >= 1, got {runs_per_operator}")
    operators = default_operators(n_operators, np.random.default_rng([seed, 0]))
    tables, edits = {}, {}
    for i, op in enumerate(operators):
        for run in range(runs_per_operator):
            rng = np.random.default_rng([seed, 1 + i, run])
            t = simulate_recording(spec, op, run, rng, scale=scale)
            if settings is not None:
                t, edits[str(t["recording"].iloc[0])] = realistic_edit(t, spec, rng, settings)
            tables[str(t["recording"].iloc[0])] = t
    groups = {
        POSE2D: pose2d_columns(),
        POSE2D_CONF: pose2d_conf_columns(),
        DEPTH: depth_columns(),
        OBJECTS: object_columns(spec["work_pieces"]),
    }
    description = (
        f"SIMULATED recordings of the thesis task '{spec['title']}' ({spec['name']}) made by "
        f"har_utils.sim.simulator: a kinematic stick figure seen by a modelled Kinect v2 with OpenPose-, "
        f"ToF- and YOLO-like sensor models. Not the thesis's recordings; not tuned to its accuracies."
    )
    # The task file by name and content hash, not by absolute path: the same seed and YAML give the
    # same manifest (and dataset fingerprint) on every machine.
    source = Path(spec["source"])
    extra = {
        "generator": f"har_utils.sim.simulator {__version__}",
        "seed": int(seed),
        "scale": float(scale),
        "runs_per_operator": int(runs_per_operator),
        "task_file": source.name,
        "task_sha256": hashlib.sha256(source.read_bytes()).hexdigest()[:16],
        "object_threshold": float(spec["object_threshold"]),
        "sequence": list(spec["sequence"]),
        "operators": [asdict(op) for op in operators],
        "variant": variant,
    }
    if settings is not None:
        extra["realistic"] = {"settings": settings, "edits": edits}
        description += (
            " Variant 'realistic': skipped/repeated steps, re-handovers, confusable pieces, detector "
            "cross-talk, recordings cut mid-task (the task order does not always hold)."
        )
    return write_dataset(
        out,
        task=spec["name"],
        classes=list(spec["classes"]),
        fps=float(spec["fps"]),
        groups=groups,
        tables=tables,
        image_size=list(spec["image_size"]),
        simulated=True,
        description=description,
        extra=extra,
        overwrite=overwrite,
    )


# The names callers import from here (motion, sensors and the realistic variant live in their own modules).
__all__ = [
    "Operator",
    "REALISTIC",
    "VARIANTS",
    "SimulatedMotion",
    "default_operators",
    "realistic_edit",
    "realistic_settings",
    "simulate_motion",
    "simulate_recording",
    "write_synthetic_dataset",
]

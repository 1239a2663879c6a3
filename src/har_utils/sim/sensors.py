"""The simulator's camera and sensors (simulator.py's steps 4-5): the Kinect v2 colour camera's pinhole
model, OpenPose-like keypoints, ToF depth at the joints and YOLO-like work-piece scores, each
computed from a recording's simulated motion (motion.py). The underscore names are the sim
package's internals, shared by its modules (sim.scene renders with the same camera).
"""

from __future__ import annotations

import math

import numpy as np

from ..core.skeleton import COCO18_JOINTS, JOINT_INDEX
from .motion import _Recorder, _Step
from .numeric import _ar1, _bursts, _sigmoid, _unit

_J = JOINT_INDEX
_N_J = len(COCO18_JOINTS)
_LR_PAIRS = [(_J[f"r_{p}"], _J[f"l_{p}"]) for p in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "eye", "ear")]
# Sensor parameters in the task YAML are given per joint type; this maps each COCO-18 joint to its type.
_JOINT_TYPE = [name.split("_", 1)[-1] for name in COCO18_JOINTS]
_HEAD = {"nose", "eye", "ear"}
_TORSO = {"neck", "shoulder", "hip"}


class _Camera:
    def __init__(self, cam: dict):
        self.pos = np.asarray(cam["position"], float)
        z = _unit(np.asarray(cam["look_at"], float) - self.pos)
        x = _unit(np.cross(z, [0.0, 0.0, 1.0]))
        self.R = np.stack([x, np.cross(z, x), z])  # OpenCV axes: x right, y down, z forward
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
    conf = (
        base * vis * np.where(hidden, occluded_factor, 1.0)
        - blur_penalty
        - border_penalty
        + _ar1(rng, n, (_N_J,), float(pose["confidence_noise"]), 0.8)
    )
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height) & (z > 0.1)
    pm = pose["person_miss"]
    person_missed = _bursts(
        rng, n, (), float(pm["rate"]) * np.where(away, float(pm["facing_away_factor"]), 1.0), float(pm["frames"])
    )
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
    return (
        x,
        y,
        conf,
        {
            "z": z,
            "torso_hidden": torso_hidden,
            "z_axis": z_axis,
            "scene_hidden": scene_hidden,
            "z_scene": z_scene,
            "swapped": swapped,
        },
    )


def _depth_sensor(rec: _Recorder, cam: _Camera, x: np.ndarray, y: np.ndarray, occ: dict) -> np.ndarray:
    """Kinect-v2-like depth (mm) read at each detected joint pixel; NaN = invalid."""
    rng, dep = rec.rng, rec.sim["depth"]
    n = len(x)
    offsets = dep["surface_offset_m"]
    surface = np.array(
        [offsets["torso"] if t in _TORSO else offsets["head"] if t in _HEAD else offsets["limb"] for t in _JOINT_TYPE]
    )
    z = occ["z"] - surface
    z = np.where(occ["torso_hidden"], occ["z_axis"] - offsets["torso"], z)
    z = np.where(occ["scene_hidden"], occ["z_scene"], z)
    a, b = (float(v) / 1000.0 for v in dep["noise_mm"])
    z = z + rng.standard_normal(z.shape) * (a + b * z**2) + _ar1(rng, n, (_N_J,), float(dep["wander_mm"]) / 1000, 0.95)
    # Mixed pixels: a limb's edge pixel averages the body with what lies behind it.
    p_edge = dep["edge_pixel_probability"]
    p = np.array([float(p_edge.get(t, p_edge["other"])) for t in _JOINT_TYPE])
    edge = _bursts(rng, n, (_N_J,), p / 2.0, 2.0)
    behind = float(rec.sim["scene"]["background_m"]) * (1.0 + 0.05 * rng.standard_normal((n, _N_J)))
    z = np.where(edge, z + rng.uniform(0.15, 1.0, (n, _N_J)) * (behind - z), z)
    inv = dep["invalid"]
    rate = float(inv["rate"]) * np.array(
        [float(inv["hair_factor"]) if t in ("eye", "ear") else 1.0 for t in _JOINT_TYPE]
    )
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
        segs += [
            (sh, el, 0.05, False),
            (el, wr, 0.04, side == rec.dom),
            (wr, wr + (wr - el) * 0.4, 0.04, side == rec.dom),
        ]
    segs += [(J[:, _J["neck"]], body["mid_hip"], 0.16, False), (J[:, _J["nose"]], J[:, _J["nose"]], 0.1, False)]
    seg_a = np.stack([cam.project(s[0])[:2] for s in segs], -1).transpose(1, 2, 0)  # (n, S, 2)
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
        seg_z = seg_za + (seg_zb - seg_za) * s  # depth of the segment where it comes nearest the piece
        seg_r_px = seg_r * cam.fx / np.maximum(seg_z, 0.3)
        in_front = seg_z < pz[:, None] - 0.02
        # Overlap of two discs, at most the smaller one's share of the piece: a hand can hide a small
        # bracket completely but only part of a large lock.
        share = np.minimum(1.0, (seg_r_px / r_px[:, None]) ** 2)
        cover = np.clip((seg_r_px + r_px[:, None] - d) / (2 * r_px[:, None]), 0.0, 1.0) * share * in_front
        cover = np.where(carried[:, None] & seg_carry, 0.0, cover)
        occlusion = 1.0 - np.prod(1.0 - cover, axis=1)
        speed_px = np.r_[0.0, np.hypot(np.diff(pu), np.diff(pv))]
        factor = np.where(
            carried,
            float(det["carried_visibility"]) / (1.0 + np.nan_to_num(speed_px) / 80.0),
            np.where(aside, float(det["aside_visibility"]), 1.0),
        )
        inside = (pu >= 0) & (pu < width) & (pv >= 0) & (pv < height)
        vis = float(spec["simulator"]["pieces"][inst["piece"]]["visibility"]) * factor * (1.0 - occlusion) * inside
        logit = (
            float(det["logit_hidden"])
            + (float(det["logit_visible"]) - float(det["logit_hidden"])) * vis
            + _ar1(rng, n, (), float(det["noise_sd"]), float(det["noise_corr"]))
        )
        miss = _bursts(rng, n, (), float(det["miss"]["rate"]), float(det["miss"]["frames"]))
        logit = logit - miss * rng.uniform(3.0, 8.0, n)
        present = carried | aside | installed
        k = pieces.index(inst["piece"])
        scores[:, k] = np.maximum(scores[:, k], np.where(present, _sigmoid(logit), 0.0))
    threshold = float(spec["object_threshold"])
    return np.where(scores >= threshold, scores, 0.0)

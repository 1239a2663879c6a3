"""The synthetic RGB-D scene: the simulator's motion rendered as colour and depth images
(capture.sources.SyntheticRGBDSource serves it as a camera; see that module's docstring).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from ..core.camera import Intrinsics
from ..core.markers import load_marker_config
from ..core.paths import params_dir
from ..core.skeleton import JOINT_INDEX
from .motion import Operator, simulate_motion
from .numeric import _unit
from .sensors import _Camera, _piece_instances

# ----------------------------------------------------------------------------- synthetic scene

_LIMBS = (  # (from joint, to joint, radius m, part): the body drawn as thick segments
    ("r_shoulder", "r_elbow", 0.045, "shirt"),
    ("r_elbow", "r_wrist", 0.037, "skin"),
    ("l_shoulder", "l_elbow", 0.045, "shirt"),
    ("l_elbow", "l_wrist", 0.037, "skin"),
    ("r_hip", "r_knee", 0.07, "trousers"),
    ("r_knee", "r_ankle", 0.055, "trousers"),
    ("l_hip", "l_knee", 0.07, "trousers"),
    ("l_knee", "l_ankle", 0.055, "trousers"),
)
_BODY_BGR = {
    "shirt": (120, 110, 100),
    "skin": (150, 170, 200),
    "trousers": (70, 65, 60),
    "hair": (40, 45, 55),
    "hand": (140, 160, 190),
}
_HEAD_RADIUS, _HAND_RADIUS, _NECK_RADIUS = 0.1, 0.045, 0.05
_SURFACE_BGR, _TABLE_BGR = (122, 126, 130), (105, 110, 115)
_NOISE_POOL = 8
_STATIC_ROWS = 64  # rows of the static scene traced at a time
_COLOR_NOISE_POOL = 4  # colour noise fields cycled per frame (each JPEG is coded alone, so 4 suffice)


def piece_colors(pieces: Sequence[str]) -> dict[str, tuple[int, int, int]]:
    """BGR paint of each work piece: params/markers/synthetic.yaml ``pieces.<name>.bgr`` where given,
    else saturated colours with hues spread evenly round the colour wheel."""
    painted: dict[str, tuple[int, int, int]] = {}
    path = params_dir() / "markers" / "synthetic.yaml"
    if path.is_file():
        painted = {m.piece: m.bgr for m in load_marker_config(path)["markers"] if m.bgr is not None}
    out = {}
    for i, p in enumerate(pieces):
        if p in painted:
            out[p] = tuple(int(v) for v in painted[p])
        else:
            hsv = np.uint8([[[int(180 * i / len(pieces)), 255, 230]]])
            out[p] = tuple(int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
    return out


class _Run:
    """One simulated task execution at the source's fps: 3-D body joints, work-piece tracks, labels."""

    def __init__(self, spec: dict, operator: Operator, run: int, rng: np.random.Generator, fps: float, scale: float):
        spec = dict(spec, fps=fps)  # the simulator times gait, screwing and walking by spec["fps"]
        m = simulate_motion(spec, operator, run, rng, scale=scale)
        self.n, self.body, self.labels = m.n, m.body, m.labels
        self.pieces = self._piece_tracks(spec, m.recorder, m.steps)

    def _piece_tracks(self, spec: dict, rec, steps) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Per piece instance: (name, world position (n, 3), shown (n,)). A piece appears at its
        handover in the dominant hand, may wait on the ledge (`aside`) until it is picked up, and
        stays where it was placed; before its handover it is off-scene (with the co-worker)."""
        J = self.body["joints"]
        wrist, elbow = J[:, JOINT_INDEX[f"{rec.dom}_wrist"]], J[:, JOINT_INDEX[f"{rec.dom}_elbow"]]
        in_hand = wrist + _unit(wrist - elbow) * 0.05
        handover_steps = [s.index for s in steps if s.action == spec["handover_class"]]
        f = np.arange(self.n, dtype=float)
        tracks = []
        for inst in _piece_instances(spec, steps):
            received = rec.handed[inst["handover"]]
            first_after = handover_steps[inst["handover"]] + 1  # the step right after its handover
            laid_down = rec.content_start.get(first_after, np.inf)
            picked, placed = rec.pick_place[(inst["step"], inst["j"])]
            waits = not (inst["step"] == first_after and inst["j"] == 0)
            ledge = np.asarray(rec.sim["scene"]["aside"], float) + np.array([0.09 * inst["j"], 0.0, 0.0])
            state = np.select(
                [f < received, f >= placed, waits & (f >= laid_down) & (f < picked)], [0, 3, 2], default=1
            )  # 0 off-scene, 1 in hand, 2 aside, 3 installed
            pos = np.where((state == 1)[:, None], in_hand, np.where((state == 2)[:, None], ledge, inst["location"]))
            tracks.append((inst["piece"], pos, state > 0))
        return tracks


class _Renderer:
    """Draws a run's frame k as colour and depth images with one camera model."""

    def __init__(self, spec: dict, size: tuple[int, int], seed: int, noise: bool, color_noise: float = 0.0):
        sim = spec["simulator"]
        w, h = size
        s = w / float(spec["image_size"][0])  # keep the task camera's horizontal field of view
        cam = dict(
            sim["camera"], fx=sim["camera"]["fx"] * s, fy=sim["camera"]["fy"] * s, cx=(w - 1) / 2.0, cy=(h - 1) / 2.0
        )
        self.cam = _Camera(cam)
        self.intrinsics = Intrinsics(w, h, self.cam.fx, self.cam.fy, self.cam.cx, self.cam.cy)
        self.size = (int(w), int(h))
        self.range_mm = tuple(1000.0 * float(v) for v in sim["depth"]["range_m"])
        self.noise_ab = tuple(float(v) for v in sim["depth"]["noise_mm"])
        self.sizes = {p: float(v["size_m"]) for p, v in sim["pieces"].items()}
        self.colors = piece_colors(spec["work_pieces"])
        self.static_color, self._static_z = self._static_scene(spec)  # noise-free z (mm) for the depth test
        rng = np.random.default_rng([seed, 7])
        self._noise = rng.standard_normal((_NOISE_POOL, h, w)).astype(np.float32) if noise else None
        self._static_depth = [self._sensor_depth(self._static_z, i) for i in range(_NOISE_POOL if noise else 1)]
        self._color_noise = self._color_noise_pool(float(color_noise), seed) if color_noise else None
        self._dyn_color = np.zeros((h, w, 3), np.uint8)
        self._dyn_depth = np.zeros((h, w), np.uint16)
        self._drawn: tuple[slice, slice] | None = None  # the dynamic layer's box of the last frame

    def _color_noise_pool(self, sigma: float, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Gaussian sensor noise (sd ``sigma`` grey levels) as (positive, negative) uint8 parts, so that
        adding it is two saturating OpenCV passes (~1.5 ms at 1920x1080) instead of an int16 round trip."""
        w, h = self.size
        rng = np.random.default_rng([seed, 8])
        pool = []
        for _ in range(_COLOR_NOISE_POOL):
            n = np.rint(rng.standard_normal((h, w, 3), np.float32) * np.float32(sigma))
            pool.append((np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8)))
        return pool

    # -- the static scene: wall, floor, work surface, occluders ---------------------------------
    def _static_scene(self, spec: dict) -> tuple[np.ndarray, np.ndarray]:
        sim = spec["simulator"]
        w, h = self.size
        color = np.empty((h, w, 3), np.uint8)
        z = np.empty((h, w), np.uint16)
        quads = self._quads(sim)
        # In bands of rows: every pixel is traced alone, and at 1920x1080 the whole image's float64
        # rays and hit points would take ~400 MB at once (the recorder's peak memory).
        for y0 in range(0, h, _STATIC_ROWS):
            rows = slice(y0, min(h, y0 + _STATIC_ROWS))
            color[rows], z[rows] = self._trace(sim, quads, rows)
        return color, z

    def _trace(self, sim: dict, quads, rows: slice) -> tuple[np.ndarray, np.ndarray]:
        """Colour and noise-free z (mm) of the static scene in image rows ``rows``."""
        w, h = self.size
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)[rows])
        ray_cam = np.stack([(u - self.cam.cx) / self.cam.fx, (v - self.cam.cy) / self.cam.fy, np.ones_like(u)], -1)
        ray = ray_cam @ self.cam.R  # world direction whose camera z-component is 1
        pos = self.cam.pos
        wall_z = float(sim["scene"]["background_m"])
        z = np.full(u.shape, wall_z)
        shade = np.clip(0.85 + 0.15 * (v / h), 0, 1)
        color = np.stack([175 * shade, 172 * shade, 168 * shade], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -pos[2] / ray[..., 2]  # floor plane z = 0
        hit = (s > 0) & (s < z)
        p = pos + ray * np.where(hit, s, 0)[..., None]
        tile = ((np.floor(p[..., 0] / 0.5) + np.floor(p[..., 1] / 0.5)) % 2)[..., None]
        color = np.where(hit[..., None], 95 + 12 * tile, color)
        z = np.where(hit, s, z)
        for origin, e1, e2, bgr in quads:
            normal = np.cross(e1, e2)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = ((origin - pos) @ normal) / (ray @ normal)
            q = pos + ray * np.where(np.isfinite(s), s, 0)[..., None] - origin
            a, b = q @ e1 / (e1 @ e1), q @ e2 / (e2 @ e2)
            hit = np.isfinite(s) & (s > 0) & (s < z) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
            color = np.where(hit[..., None], np.asarray(bgr, float), color)
            z = np.where(hit, s, z)
        return np.clip(color, 0, 255).astype(np.uint8), np.rint(z * 1000).astype(np.uint16)

    @staticmethod
    def _quads(sim: dict):
        """The work surface (bounding rectangle of the work locations, 0.15 m margin) and the occluders."""
        normal = _unit(np.asarray(sim["scene"]["surface_normal"], float))
        locs = np.asarray(list(sim["locations"].values()), float)
        e1 = np.cross(normal, [0.0, 0.0, 1.0])
        e1 = _unit(e1 if np.linalg.norm(e1) > 1e-6 else np.array([1.0, 0.0, 0.0]))
        e2 = np.cross(normal, e1)
        centre = locs.mean(0)
        a, b = (locs - centre) @ e1, (locs - centre) @ e2
        margin = 0.15
        origin = centre + e1 * (a.min() - margin) + e2 * (b.min() - margin) + normal * 0.005
        quads = [(origin, e1 * (np.ptp(a) + 2 * margin), e2 * (np.ptp(b) + 2 * margin), _SURFACE_BGR)]
        for occ in sim["scene"]["occluders"]:
            quads.append(tuple(np.asarray(occ[k], float) for k in ("origin", "edge1", "edge2")) + (_TABLE_BGR,))
        return quads

    def _sensor_depth(self, depth: np.ndarray, k: int, region=(slice(None), slice(None))) -> np.ndarray:
        """ToF noise (pool field ``k``) and range limits on (a region of) a rendered depth image; 0 = none."""
        d = depth.astype(np.float32)
        if self._noise is not None:
            a, b = self.noise_ab
            zm = d / 1000.0
            d += self._noise[k % _NOISE_POOL][region] * (a + b * zm * zm)
        lo, hi = self.range_mm
        return np.where((depth > 0) & (d >= lo) & (d <= hi), np.rint(d), 0).astype(np.uint16)

    # -- the moving parts -----------------------------------------------------------------------
    def render(self, run: _Run, k: int, frame_number: int) -> tuple[np.ndarray, np.ndarray]:
        J = run.body["joints"][k]
        prims = []  # (camera z, draw function args)
        u, v, z = self.cam.project(J)
        px = {name: (u[i], v[i], z[i]) for name, i in JOINT_INDEX.items()}
        for a, b, r, part in _LIMBS:
            prims.append((0.5 * (px[a][2] + px[b][2]), "line", (px[a], px[b], r, _BODY_BGR[part])))
        for side in "rl":
            prims.append((px[f"{side}_wrist"][2], "disc", (px[f"{side}_wrist"], _HAND_RADIUS, _BODY_BGR["hand"])))
        torso = [px[n] for n in ("r_shoulder", "l_shoulder", "l_hip", "r_hip")]
        prims.append((float(np.mean([p[2] for p in torso])), "poly", (torso, 0.1, _BODY_BGR["shirt"])))
        hu, hv, hz = self.cam.project(run.body["head"][k])
        head = (float(hu), float(hv), float(hz))
        prims.append((0.5 * (px["neck"][2] + head[2]), "line", (px["neck"], head, _NECK_RADIUS, _BODY_BGR["skin"])))
        prims.append((head[2], "disc", (head, _HEAD_RADIUS, _BODY_BGR["hair"])))
        prims.append((px["nose"][2], "disc", (px["nose"], 0.035, _BODY_BGR["skin"])))
        for piece, pos, shown in run.pieces:
            if shown[k]:
                pu, pv, pz = self.cam.project(pos[k])
                prims.append(
                    (
                        float(pz) - 0.01,
                        "box",
                        ((float(pu), float(pv), float(pz)), self.sizes[piece] / 2, self.colors[piece]),
                    )
                )
        color = self.static_color.copy()
        depth = self._static_depth[frame_number % len(self._static_depth)].copy()
        box = self._draw(sorted(prims, key=lambda p: -p[0]))
        if box is not None:
            x0, y0, x1, y1 = box
            region = (slice(y0, y1), slice(x0, x1))
            dyn_d = self._dyn_depth[region]
            front = (dyn_d > 0) & (dyn_d < self._static_z[region])
            # copyto(where=): the same pixels as boolean indexing, ~4x faster on a 1080p body region.
            np.copyto(color[region], self._dyn_color[region], where=front[..., None])
            np.copyto(depth[region], self._sensor_depth(dyn_d, frame_number, region), where=front)
        if self._color_noise is not None:
            up, down = self._color_noise[frame_number % _COLOR_NOISE_POOL]
            cv2.add(color, up, dst=color)
            cv2.subtract(color, down, dst=color)
        return color, depth

    def _draw(self, prims) -> tuple[int, int, int, int] | None:
        """Paint the primitives far to near into the dynamic layer; returns its bounding box."""
        w, h = self.size
        if self._drawn is not None:  # every pixel drawn lies in the last box: clear that, not the image
            self._dyn_depth[self._drawn].fill(0)
        f = self.cam.fx
        xs, ys = [], []
        for z, kind, args in prims:
            if not z > 0.1:
                continue  # behind or at the camera
            zmm = int(np.clip(1000.0 * z, 1, 65534))
            if kind == "line":
                (ua, va, za), (ub, vb, zb), r, bgr = args
                if not (za > 0.1 and zb > 0.1):
                    continue
                t = max(1, int(round(2 * r * f / z)))
                pa, pb = (int(round(ua * 16)), int(round(va * 16))), (int(round(ub * 16)), int(round(vb * 16)))
                cv2.line(self._dyn_color, pa, pb, bgr, t, cv2.LINE_8, 4)
                cv2.line(self._dyn_depth, pa, pb, max(1, zmm - int(1000 * r)), t, cv2.LINE_8, 4)
                xs += [ua - t, ua + t, ub - t, ub + t]
                ys += [va - t, va + t, vb - t, vb + t]
            elif kind in ("disc", "box"):
                (uc, vc, zc), r, bgr = args
                rp = max(1, int(round(r * f / zc)))
                c = (int(round(uc)), int(round(vc)))
                if kind == "disc":
                    cv2.circle(self._dyn_color, c, rp, bgr, -1)
                    cv2.circle(self._dyn_depth, c, rp, max(1, zmm - int(1000 * r)), -1)
                else:
                    cv2.rectangle(self._dyn_color, (c[0] - rp, c[1] - rp), (c[0] + rp, c[1] + rp), bgr, -1)
                    cv2.rectangle(self._dyn_depth, (c[0] - rp, c[1] - rp), (c[0] + rp, c[1] + rp), zmm, -1)
                xs += [uc - rp, uc + rp]
                ys += [vc - rp, vc + rp]
            else:  # poly
                pts, r, bgr = args
                if not all(p[2] > 0.1 for p in pts):
                    continue
                poly = np.array([[int(round(p[0] * 16)), int(round(p[1] * 16))] for p in pts], np.int32)
                cv2.fillPoly(self._dyn_color, [poly], bgr, cv2.LINE_8, 4)
                cv2.fillPoly(self._dyn_depth, [poly], max(1, zmm - int(1000 * r)), cv2.LINE_8, 4)
                xs += [p[0] for p in pts]
                ys += [p[1] for p in pts]
        if not xs:
            self._drawn = None
            return None
        x0, x1 = int(np.clip(np.floor(min(xs)) - 2, 0, w)), int(np.clip(np.ceil(max(xs)) + 2, 0, w))
        y0, y1 = int(np.clip(np.floor(min(ys)) - 2, 0, h)), int(np.clip(np.ceil(max(ys)) + 2, 0, h))
        self._drawn = (slice(y0, y1), slice(x0, x1))
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

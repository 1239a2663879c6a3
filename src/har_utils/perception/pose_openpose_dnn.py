"""OpenPose's COCO body model run by OpenCV DNN, people assembled from part affinity fields.

The thesis ran OpenPose with its COCO-18 model. This backend runs the same Caffe network
(`pose_deploy_linevec.prototxt` + `pose_iter_440000.caffemodel`, which the user supplies:
weights cannot be downloaded here) through `cv2.dnn.readNetFromCaffe`, and groups the network's
maps into people with the bottom-up algorithm of Cao et al., "Realtime Multi-Person 2D Pose
Estimation using Part Affinity Fields" (CVPR 2017; CMU's reference demo and OpenPose's
bodyPartConnector). The grouping is a pure function, `parse_openpose_output`, so it is tested on
generated maps without the weights.

Network call (`OpenPoseDnnBackend`)
- Input: the image resized to `input_height` (368, OpenPose's default net resolution) with the
  width keeping the aspect ratio, rounded to a multiple of 8 (the network's stride); no padding,
  x and y are rescaled separately. Pixels are normalised as OpenPose itself does for this VGG
  model, x / 256 - 0.5 (`scale=1/256, mean=128`); OpenCV's openpose.py sample uses 1/255 without
  a mean, which the parameters also allow.
- Output: (1, 57, H/8, W/8) = 18 joint heat maps, the background map, 38 PAF channels (x, y for
  each of the 19 limbs below). Another channel count means another model (MPI 44, BODY_25 78) and
  is refused. The maps are upsampled x8 (bicubic) to the network-input resolution before
  grouping, as OpenPose does, so peaks are found on a finer grid than the 46-row output.

Grouping (`parse_openpose_output`, parameters in `PafParams`, defaults from CMU's demo)
1. Peaks: each joint's heat map is smoothed (Gaussian, sigma 3 map pixels) and a pixel is a
   candidate when it exceeds `peak_threshold` and its 8 neighbours (ties broken towards the later
   pixel so a flat top gives one peak). Its position is refined per axis to the vertex of the
   parabola through the logs of the peak and its two neighbours (exact for a Gaussian peak, which a
   smoothed heat map is close to; a plain 3x3 centroid is biased towards the pixel centre); its
   confidence is the unsmoothed heat-map value at the peak pixel. At most `max_peaks` (64, as
   OpenPose) of the strongest peaks per joint are kept, which bounds the pairs scored in step 2.
2. Limb scores: for every candidate pair (A, B) of a limb, `n_samples` points on the segment AB
   are read from the limb's PAF (nearest pixel) and projected on the unit vector A->B. The pair is
   a candidate connection when more than `min_above_fraction` of the samples exceed
   `paf_threshold` and the mean projection plus the distance prior
   min(0.5 * map height / |AB| - 1, 0) is positive (the prior penalises limbs longer than half the
   map height). Vectorised over all pairs and samples.
3. Matching: per limb, greedy bipartite matching in decreasing score: a pair is kept when neither
   end is used yet (the paper's relaxation of the k-partite matching to one bipartite matching per
   limb of a spanning tree).
4. Assembly: limbs are visited in OpenPose's COCO PAF order (from the neck outwards). A kept
   connection joins the person that already holds one of its ends, merges two people that hold one
   end each when they share no joint, and otherwise starts a new person. The last two limbs
   (shoulder->ear) are redundant: they only complete people, never start one. Departures from the
   CMU demo, so that a candidate never ends up in two people and a joint is never overwritten: a
   person that already has a different candidate for a joint keeps it; two people holding one end
   each that overlap are left as they are (the demo gives end B to both); a person found through
   end B gets end A when it lacks it.
5. Filter: people with fewer than `min_parts` joints or a mean score (joint confidences plus
   connection scores, divided by the joint count) below `min_mean_score` are dropped. People are
   returned by decreasing total score.

Output: (P, 18, 3) COCO-18 (skeleton.COCO18_JOINTS order) x, y in pixels of the image, map pixel
centres mapped to image pixel centres; confidence clipped to [0, 1]; a joint not found is NaN x/y
with confidence 0 (backends.PoseBackend).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import HarError
from ..core.skeleton import COCO18_JOINTS, JOINT_INDEX

N_JOINTS = len(COCO18_JOINTS)
N_MAPS = 57  # heat maps + 19 limbs x (x, y) PAF channels
STRIDE = 8  # network output = input / 8
PROTOTXT = "pose_deploy_linevec.prototxt"
CAFFEMODEL = "pose_iter_440000.caffemodel"
WHERE_TO_GET = (
    f"both files come with OpenPose: {PROTOTXT} is in the OpenPose repository under models/pose/coco/, "
    f"{CAFFEMODEL} (~200 MB) is fetched by OpenPose's models/getModels.sh into models/pose/coco/"
)


@dataclass(frozen=True)
class PafLimb:
    """One limb of the COCO PAF model: joint indices and the two PAF channels of the 57 maps."""

    a: int
    b: int
    paf_x: int
    paf_y: int
    redundant: bool = False  # only completes people (shoulder->ear), never starts one


def _limb(a: str, b: str, paf_x: int, redundant: bool = False) -> PafLimb:
    return PafLimb(JOINT_INDEX[a], JOINT_INDEX[b], paf_x, paf_x + 1, redundant)


# OpenPose's COCO PAF order (tree from the neck outwards) and each limb's PAF channels.
PAF_LIMBS: tuple[PafLimb, ...] = (
    _limb("neck", "r_shoulder", 31),
    _limb("neck", "l_shoulder", 39),
    _limb("r_shoulder", "r_elbow", 33),
    _limb("r_elbow", "r_wrist", 35),
    _limb("l_shoulder", "l_elbow", 41),
    _limb("l_elbow", "l_wrist", 43),
    _limb("neck", "r_hip", 19),
    _limb("r_hip", "r_knee", 21),
    _limb("r_knee", "r_ankle", 23),
    _limb("neck", "l_hip", 25),
    _limb("l_hip", "l_knee", 27),
    _limb("l_knee", "l_ankle", 29),
    _limb("neck", "nose", 47),
    _limb("nose", "r_eye", 49),
    _limb("r_eye", "r_ear", 53),
    _limb("nose", "l_eye", 51),
    _limb("l_eye", "l_ear", 55),
    _limb("r_shoulder", "r_ear", 37, redundant=True),
    _limb("l_shoulder", "l_ear", 45, redundant=True),
)


@dataclass(frozen=True)
class PafParams:
    """Thresholds of the grouping; defaults from CMU's reference demo."""

    peak_threshold: float = 0.1  # heat-map value a peak must exceed
    peak_sigma: float = 3.0  # Gaussian smoothing before peak finding, in map pixels (0 = none)
    max_peaks: int = 64  # strongest peaks kept per joint (OpenPose: 64), bounds the pair count
    paf_threshold: float = 0.05  # PAF projection a sample must exceed
    min_above_fraction: float = 0.8  # fraction of samples above paf_threshold
    n_samples: int = 10  # points read along a candidate limb
    min_parts: int = 4  # a person needs at least this many joints
    min_mean_score: float = 0.4  # and at least this total score per joint


class OpenPoseDnnError(HarError, ValueError):
    """The network files or maps cannot be used; the message names the file or array."""


class OpenPoseModelMissing(HarError, FileNotFoundError):
    """A model file the user must supply is absent; the message names the path and where to get it."""


# ----------------------------------------------------------------------------- grouping


def find_peaks(heatmaps: np.ndarray, params: PafParams = PafParams()) -> list[np.ndarray]:
    """Per joint, an (n, 3) array of peaks (x, y in map pixels, confidence), strongest first,
    at most `params.max_peaks`."""
    heatmaps = np.asarray(heatmaps, dtype=np.float32)
    c, h, w = heatmaps.shape
    smooth = heatmaps
    if params.peak_sigma > 0:
        smooth = np.stack(
            [cv2.GaussianBlur(m, (0, 0), params.peak_sigma, borderType=cv2.BORDER_REFLECT) for m in heatmaps]
        )
    # Only pixels above the threshold can be peaks: compare those with their 8 neighbours (outside = -inf).
    joint, ys, xs = np.unravel_index(np.flatnonzero(smooth > params.peak_threshold), smooth.shape)
    value = smooth[joint, ys, xs]

    def neighbour(dy: int, dx: int) -> np.ndarray:
        ny, nx = ys + dy, xs + dx
        inside = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
        return np.where(inside, smooth[joint, np.clip(ny, 0, h - 1), np.clip(nx, 0, w - 1)], -np.inf)

    is_peak = np.ones(len(value), dtype=bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                # Strict against earlier neighbours, >= against later ones: one pixel of a flat top survives.
                is_peak &= (value >= neighbour(dy, dx)) if (dy, dx) > (0, 0) else (value > neighbour(dy, dx))
    joint, ys, xs, value = joint[is_peak], ys[is_peak], xs[is_peak], value[is_peak]
    dx = _vertex_offset(neighbour(0, -1), neighbour(0, 1), value)  # neighbour() now sees the peaks only
    dy = _vertex_offset(neighbour(-1, 0), neighbour(1, 0), value)
    points = np.column_stack([xs + dx, ys + dy, heatmaps[joint, ys, xs]]).astype(np.float64)
    peaks = []
    for j in range(c):
        own = points[joint == j]
        peaks.append(own[np.argsort(-own[:, 2], kind="stable")[: params.max_peaks]])
    return peaks


def _vertex_offset(before: np.ndarray, after: np.ndarray, peak: np.ndarray) -> np.ndarray:
    """Sub-pixel offset of a peak along one axis: vertex of the parabola through the logs of the three
    values (exact for a Gaussian peak); 0 where a neighbour is outside the map or not positive."""
    ok = np.isfinite(before) & np.isfinite(after) & (before > 0) & (after > 0) & (peak > 0)
    lb, la, lp = (np.log(np.where(ok, v, 1.0).astype(np.float64)) for v in (before, after, peak))
    curvature = lb - 2 * lp + la
    offset = np.divide(lb - la, 2 * curvature, out=np.zeros_like(lp), where=ok & (curvature < 0))
    return np.clip(offset, -0.5, 0.5)


def score_limb(
    cand_a: np.ndarray, cand_b: np.ndarray, paf_x: np.ndarray, paf_y: np.ndarray, params: PafParams = PafParams()
) -> np.ndarray:
    """(n_a, n_b) connection scores (mean PAF projection + distance prior); -inf where not a candidate."""
    h, w = paf_x.shape
    delta = cand_b[None, :, :2] - cand_a[:, None, :2]  # (na, nb, 2)
    norm = np.linalg.norm(delta, axis=-1)
    unit = delta / np.where(norm > 1e-6, norm, 1.0)[..., None]
    t = np.linspace(0.0, 1.0, params.n_samples)
    samples = cand_a[:, None, None, :2] + t[None, None, :, None] * delta[:, :, None, :]  # (na, nb, S, 2)
    xs = np.clip(np.rint(samples[..., 0]).astype(np.intp), 0, w - 1)
    ys = np.clip(np.rint(samples[..., 1]).astype(np.intp), 0, h - 1)
    projection = paf_x[ys, xs] * unit[..., None, 0] + paf_y[ys, xs] * unit[..., None, 1]  # (na, nb, S)
    prior = np.minimum(0.5 * h / np.where(norm > 1e-6, norm, 1.0) - 1.0, 0.0)
    score = projection.mean(axis=-1) + prior
    above = (projection > params.paf_threshold).mean(axis=-1) > params.min_above_fraction
    ok = above & (score > 0) & (norm > 1e-6)
    return np.where(ok, score, -np.inf)


def match_limb(scores: np.ndarray) -> np.ndarray:
    """Greedy bipartite matching: (m, 3) rows (index in A, index in B, score) by decreasing score."""
    ia, ib = np.nonzero(np.isfinite(scores))
    order = np.lexsort((ib, ia, -scores[ia, ib]))  # score descending, ties by index: deterministic
    used_a: set[int] = set()
    used_b: set[int] = set()
    kept = []
    for k in order:
        a, b = int(ia[k]), int(ib[k])
        if a in used_a or b in used_b:
            continue
        kept.append((a, b, scores[a, b]))
        used_a.add(a)
        used_b.add(b)
        if len(used_a) == min(scores.shape):
            break
    return np.array(kept, dtype=np.float64).reshape(-1, 3)


@dataclass(eq=False)  # people are compared by identity (list.remove)
class _Person:
    parts: np.ndarray  # (18,) global candidate id, -1 = none
    score: float  # joint confidences + connection scores

    @property
    def count(self) -> int:
        return int((self.parts >= 0).sum())


def assemble_people(peaks: list[np.ndarray], maps: np.ndarray, params: PafParams = PafParams()) -> np.ndarray:
    """(P, 18, 3) people in map pixels from per-joint peaks and the 57 maps; NaN / 0 where missing."""
    offsets = np.cumsum([0] + [len(p) for p in peaks])
    candidates = np.concatenate(peaks, axis=0) if offsets[-1] else np.zeros((0, 3))
    people: list[_Person] = []
    for limb in PAF_LIMBS:
        cand_a, cand_b = peaks[limb.a], peaks[limb.b]
        if len(cand_a) == 0 or len(cand_b) == 0:
            continue
        kept = match_limb(score_limb(cand_a, cand_b, maps[limb.paf_x], maps[limb.paf_y], params))
        for a, b, conn in kept:
            ga, gb = offsets[limb.a] + int(a), offsets[limb.b] + int(b)
            # A candidate belongs to at most one person, so at most two people hold an end.
            holders = [p for p in people if p.parts[limb.a] == ga or p.parts[limb.b] == gb]
            if len(holders) == 2:
                first, second = holders
                if not ((first.parts >= 0) & (second.parts >= 0)).any():  # disjoint halves of one person
                    first.parts = np.where(second.parts >= 0, second.parts, first.parts)
                    first.score += second.score + conn
                    people.remove(second)
            elif holders:
                person = holders[0]
                for joint, gid in ((limb.a, ga), (limb.b, gb)):
                    if person.parts[joint] < 0:
                        person.parts[joint] = gid
                        person.score += candidates[gid, 2] + conn
            elif not limb.redundant:
                parts = np.full(N_JOINTS, -1, dtype=np.intp)
                parts[limb.a], parts[limb.b] = ga, gb
                people.append(_Person(parts, candidates[ga, 2] + candidates[gb, 2] + conn))
    people = [p for p in people if p.count >= params.min_parts and p.score / p.count >= params.min_mean_score]
    people.sort(key=lambda p: -p.score)
    out = np.full((len(people), N_JOINTS, 3), np.nan)
    out[..., 2] = 0.0
    for k, person in enumerate(people):
        have = person.parts >= 0
        out[k, have] = candidates[person.parts[have]]
    return out


def parse_openpose_output(maps: np.ndarray, image_size: tuple[int, int], params: PafParams = PafParams()) -> np.ndarray:
    """Every person in OpenPose COCO maps (57, h, w) as (P, 18, 3) x, y in pixels of an image of
    `image_size` = (width, height), confidence in [0, 1]; missing joints NaN x/y and confidence 0."""
    maps = np.asarray(maps)
    if maps.ndim != 3 or maps.shape[0] != N_MAPS:
        raise OpenPoseDnnError(
            f"OpenPose COCO maps must have shape ({N_MAPS}, h, w) (18 heat maps, background, "
            f"38 PAF channels), got {maps.shape}"
        )
    if maps.shape[1] < 2 or maps.shape[2] < 2:
        raise OpenPoseDnnError(f"OpenPose maps of shape {maps.shape} are too small to hold a person")
    if not np.isfinite(maps).all():
        raise OpenPoseDnnError("OpenPose maps contain NaN or infinite values")
    width, height = (int(v) for v in image_size)
    if width <= 0 or height <= 0:
        raise OpenPoseDnnError(f"image_size must be (width, height) > 0, got {image_size}")
    maps = maps.astype(np.float32, copy=False)
    people = assemble_people(find_peaks(maps[:N_JOINTS], params), maps, params)
    h, w = maps.shape[1:]
    # Map pixel centres onto image pixel centres.
    people[..., 0] = (people[..., 0] + 0.5) * (width / w) - 0.5
    people[..., 1] = (people[..., 1] + 0.5) * (height / h) - 0.5
    people[..., 2] = np.clip(people[..., 2], 0.0, 1.0)
    return people


# ----------------------------------------------------------------------------- network


def _require_file(path: Path, what: str) -> Path:
    if not path.is_file():
        raise OpenPoseModelMissing(
            f"OpenPose {what} not found: {path}. The COCO body model must be supplied by "
            f"the user ({WHERE_TO_GET}); pass their paths or the folder holding them."
        )
    return path


class OpenPoseDnnBackend:
    """backends.PoseBackend: the OpenPose COCO Caffe model via OpenCV DNN plus PAF grouping."""

    name = "openpose_dnn"

    def __init__(
        self,
        prototxt: str | os.PathLike,
        caffemodel: str | os.PathLike,
        input_height: int = 368,
        params: PafParams = PafParams(),
        scale: float = 1.0 / 256.0,
        mean: float = 128.0,
    ) -> None:
        self.prototxt = _require_file(Path(prototxt), "network description (prototxt)")
        self.caffemodel = _require_file(Path(caffemodel), "weights (caffemodel)")
        if input_height < STRIDE or input_height % STRIDE:
            raise OpenPoseDnnError(f"input_height must be a positive multiple of {STRIDE}, got {input_height}")
        if not hasattr(cv2.dnn, "readNetFromCaffe"):
            raise OpenPoseDnnError(
                f"OpenCV {cv2.__version__} has no Caffe importer (OpenCV 5 removed it); the "
                f"project pins opencv-python-headless 4.14.0.94 (environment.lock)"
            )
        try:
            self._net = cv2.dnn.readNetFromCaffe(str(self.prototxt), str(self.caffemodel))
        except cv2.error as err:
            raise OpenPoseDnnError(
                f"OpenCV cannot read the Caffe model {self.prototxt} + {self.caffemodel}: "
                f"{str(err).strip().splitlines()[-1]}"
            ) from err
        # OpenCV reads a file that is no NetParameter as an empty one and fails only at forward.
        unweighted = [
            n
            for n in self._net.getLayerNames()
            if self._net.getLayer(n).type == "Convolution" and not self._net.getLayer(n).blobs
        ]
        if unweighted:
            raise OpenPoseDnnError(
                f"{self.caffemodel} holds no weights for layer(s) {unweighted[:3]} of "
                f"{self.prototxt}: not the weights of this network, or an empty/damaged file"
            )
        self.input_height = int(input_height)
        self.params = params
        self.scale = float(scale)
        self.mean = float(mean)

    @classmethod
    def from_folder(cls, folder: str | os.PathLike, **kwargs) -> OpenPoseDnnBackend:
        """The model from a folder holding pose_deploy_linevec.prototxt and pose_iter_440000.caffemodel
        (OpenPose's models/pose/coco/)."""
        folder = Path(folder)
        return cls(folder / PROTOTXT, folder / CAFFEMODEL, **kwargs)

    def input_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        """(width, height) of the network input for an image of (width, height)."""
        width, height = image_size
        in_w = max(STRIDE, int(round(width * self.input_height / height / STRIDE)) * STRIDE)
        return in_w, self.input_height

    def net_maps(self, image_bgr: np.ndarray) -> np.ndarray:
        """The network's 57 maps upsampled to the network-input resolution: (57, in_h, in_w) float32."""
        image = np.asarray(image_bgr)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 1:
            raise OpenPoseDnnError(f"expected a BGR uint8 image (H, W, 3), got {image.dtype} of shape {image.shape}")
        in_w, in_h = self.input_size((image.shape[1], image.shape[0]))
        blob = cv2.dnn.blobFromImage(image, self.scale, (in_w, in_h), (self.mean,) * 3, swapRB=False, crop=False)
        self._net.setInput(blob)
        out = self._net.forward()
        if out.ndim != 4 or out.shape[0] != 1 or out.shape[1] != N_MAPS:
            raise OpenPoseDnnError(
                f"{self.prototxt}: the network outputs {out.shape}; OpenPose's COCO model gives "
                f"(1, {N_MAPS}, h, w) (MPI gives 44 and BODY_25 78 channels: other models)"
            )
        # cv2.resize works on (h, w, channels); cubic as OpenPose's resize-and-merge.
        maps = cv2.resize(np.ascontiguousarray(out[0].transpose(1, 2, 0)), (in_w, in_h), interpolation=cv2.INTER_CUBIC)
        return maps.reshape(in_h, in_w, N_MAPS).transpose(2, 0, 1)

    def estimate(self, image_bgr: np.ndarray) -> np.ndarray:
        maps = self.net_maps(image_bgr)
        height, width = np.asarray(image_bgr).shape[:2]
        return parse_openpose_output(maps, (width, height), self.params)

"""MediaPipe Pose as a pose backend (the optional extra `mediapipe`), mapped to COCO-18.

Why MediaPipe: its pose model ships inside the wheel, so a pose estimator runs here and on a user's
laptop offline, without the OpenPose weights. Only mediapipe 0.10.14 fits: the 1.x wheels ship no
models, and 0.10.14 ships `pose_landmark_full.tflite` (+ the pose detector) for the legacy
`mp.solutions.pose` API. The Tasks API (`PoseLandmarker`) needs a `.task` bundle that no wheel
ships, i.e. a download, so it is not used. The extra's pins (protobuf<5, opencv-contrib-python at
the same version as opencv-python-headless) are in environment-mediapipe.lock; mediapipe is
imported lazily, and a missing or unusable install is a `MediaPipeUnavailable` naming the extra.

Choices
- `model_complexity=1` is pose_landmark_full (0 = lite and 2 = heavy are not in the wheel).
- `static_image_mode=False` (default) is video mode: the person detector runs only until a pose
  is tracked, then the landmark model follows it frame to frame (what a 13 fps recording wants);
  `True` runs the detector on every image (photos, shuffled frames).
- MediaPipe Pose finds ONE person: P is 0 or 1. It is meant for a person at close range (selfie to
  a few metres); small people far away are often not found at all.
- 33 landmarks -> COCO-18 (`MEDIAPIPE_TO_COCO18`): nose 0, eyes 5 (right) / 2 (left, the centre
  points, not the inner/outer corners), ears 8 / 7, shoulders 12 / 11, elbows 14 / 13, wrists
  16 / 15, hips 24 / 23, knees 26 / 25, ankles 28 / 27 (MediaPipe's "left" is the person's left, as
  in COCO). The neck, which MediaPipe lacks, is the shoulders' mid-point, with the lower of their
  visibilities, and only when both shoulders are kept.
- Video mode keeps state (the tracked region, landmark smoothing): a frame's result depends on
  every frame before it. So the backend says `stateful` (video mode only) and `reset()` starts a
  fresh graph; extraction resets it at the start of each recording and restarts a recording's
  pose pass rather than resume it mid-way (perception.extract).
- `hands=True` adds both hands' 21 points from MediaPipe Hands (perception.hands_mediapipe: its own
  graph on the same image, the hands given to the person by their wrists): `estimate` then gives
  (P, 18 + 42, 3), COCO-18 then skeleton.HAND_JOINTS, and the body's 18 joints are those without hands.
- Confidence is MediaPipe's visibility. A landmark below `min_visibility` (0.5) or outside the
  image (MediaPipe extrapolates occluded and out-of-frame body parts) is missing: NaN x/y,
  confidence 0 (backends.PoseBackend). Pixels: normalised x * width, y * height.
"""

from __future__ import annotations

import contextlib
import os
import warnings

import cv2
import numpy as np

from ..core.errors import HarError
from ..core.quiet import MEDIAPIPE_STARTUP, native_stderr_filtered
from ..core.skeleton import COCO18_JOINTS, HAND_JOINTS, JOINT_INDEX
from .hands_mediapipe import hands_found, hands_of_person

N_LANDMARKS = 33
EXTRA_HINT = (
    "MediaPipe Pose is the optional extra 'mediapipe': install mediapipe==0.10.14 with its pins by "
    "`.venv/bin/python -m pip install -r environment-mediapipe.lock` (after environment.lock)"
)

# COCO-18 joint -> MediaPipe Pose landmark index (the neck is derived from both shoulders).
MEDIAPIPE_TO_COCO18: dict[str, int] = {
    "nose": 0,
    "r_shoulder": 12,
    "r_elbow": 14,
    "r_wrist": 16,
    "l_shoulder": 11,
    "l_elbow": 13,
    "l_wrist": 15,
    "r_hip": 24,
    "r_knee": 26,
    "r_ankle": 28,
    "l_hip": 23,
    "l_knee": 25,
    "l_ankle": 27,
    "r_eye": 5,
    "l_eye": 2,
    "r_ear": 8,
    "l_ear": 7,
}
_DIRECT = np.array([JOINT_INDEX[name] for name in MEDIAPIPE_TO_COCO18])
_SOURCE = np.array(list(MEDIAPIPE_TO_COCO18.values()))
_NECK = JOINT_INDEX["neck"]
_SHOULDERS = (JOINT_INDEX["r_shoulder"], JOINT_INDEX["l_shoulder"])


MAX_AUTO_THREADS = 4


def auto_threads(cores: int | None = None, load: float | None = None) -> int:
    """XNNPACK threads for MediaPipe chosen from the cores free: the cores this process may run on minus
    the 1-minute load average, minus one core left to the rest of the live path (features, model,
    publishing run in Python beside the pose), at least 1 and at most MAX_AUTO_THREADS.

    Why not more: the two models are small (a 256x256 landmark net), so a second thread helps only
    when a core is idle for it, and costs much when none is. Measured with
    `benchmarks/bench_mediapipe.py --threads 1,2 --video-only --frames 30 --repeat 2` (640x480, video mode,
    the 4 photos with a person) on this project's 2-core machine while shared, load average 22.8: 1 thread
    1.7 frames/s best (572 ms a frame), 2 threads 0.3 frames/s (3.4 s a frame), 6x slower: an XNNPACK
    thread that must wait for a core stalls the other at every layer. So 1 thread unless whole cores
    are free beyond the one the live path's last stage needs. (Issue 26's idle 2-core figures, 54.9
    and 29.8 frames/s, are 1 thread; an idle machine of 3 or more cores was not measured here.)
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if load is None:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    free = int(cores - load)  # whole cores nobody else wants
    return max(1, min(MAX_AUTO_THREADS, free - 1))


class MediaPipeUnavailable(HarError, ImportError):
    """mediapipe is missing or not the usable 0.10.14 install; the message names the extra."""


def coco18_from_landmarks(
    landmarks: np.ndarray, image_size: tuple[int, int], min_visibility: float = 0.5
) -> np.ndarray:
    """(18, 3) COCO-18 x, y in pixels and confidence from MediaPipe's (33, 3 or 4) landmarks
    (normalised x, y, [z,] visibility; the last column is the visibility) for an image of
    `image_size` = (width, height). Missing joints: NaN x/y, confidence 0."""
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] != N_LANDMARKS or lm.shape[1] not in (3, 4):
        raise ValueError(
            f"MediaPipe Pose landmarks must have shape (33, 3) or (33, 4) (x, y, [z,] visibility), got {lm.shape}"
        )
    width, height = image_size
    x, y, visibility = lm[:, 0] * width, lm[:, 1] * height, lm[:, -1]
    kept = (
        (visibility >= min_visibility)
        & np.isfinite(x)
        & np.isfinite(y)
        & (x >= 0)
        & (x < width)
        & (y >= 0)
        & (y < height)
    )
    out = np.full((len(COCO18_JOINTS), 3), np.nan)
    out[:, 2] = 0.0
    src = _SOURCE[kept[_SOURCE]]
    dst = _DIRECT[kept[_SOURCE]]
    out[dst] = np.column_stack([x[src], y[src], np.clip(visibility[src], 0.0, 1.0)])
    rs, ls = _SHOULDERS
    if out[rs, 2] > 0 and out[ls, 2] > 0:
        out[_NECK] = [(out[rs, 0] + out[ls, 0]) / 2, (out[rs, 1] + out[ls, 1]) / 2, min(out[rs, 2], out[ls, 2])]
    return out


def _import_mediapipe():
    try:
        import mediapipe as mp
    except ImportError as err:
        raise MediaPipeUnavailable(f"mediapipe is not installed. {EXTRA_HINT}.") from err
    solutions = getattr(mp, "solutions", None)
    if solutions is None or not hasattr(solutions, "pose"):
        raise MediaPipeUnavailable(
            f"mediapipe {getattr(mp, '__version__', '?')} has no bundled pose model "
            f"(mp.solutions.pose; 1.x wheels ship no models). {EXTRA_HINT}."
        )
    import google.protobuf

    if int(google.protobuf.__version__.split(".")[0]) >= 5:
        # mediapipe 0.10.14's solution graphs break on protobuf >= 5 (AttributeError deep inside).
        raise MediaPipeUnavailable(
            f"mediapipe {mp.__version__} needs protobuf<5, found protobuf {google.protobuf.__version__}. {EXTRA_HINT}."
        )
    return mp


def _with_threads(mp, solution, threads: int):
    """A subclass of the MediaPipe `solution` (mp.solutions.pose.Pose, mp.solutions.hands.Hands) whose
    TFLite models (detector, landmarks) run on `threads` XNNPACK threads. MediaPipe's desktop default is
    1 and 0.10.14's Python API has no setting for it, so the InferenceCalculator nodes of the expanded
    graph get delegate.xnnpack.num_threads here; the results do not depend on it (the same landmarks,
    tests/test_pose_mediapipe.py)."""
    from mediapipe.calculators.tensor import inference_calculator_pb2 as inference

    class WithThreads(solution):
        def _modify_calculator_options(self, config, calculator_params):
            super()._modify_calculator_options(config, calculator_params)
            nodes = [n for n in config.node if n.calculator.startswith("InferenceCalculator")]
            if not nodes:
                raise MediaPipeUnavailable(
                    f"mediapipe {mp.__version__}: no InferenceCalculator in the {solution.__name__} graph "
                    f"to give {threads} threads. {EXTRA_HINT}."
                )
            for node in nodes:
                node.options.Extensions[inference.InferenceCalculatorOptions.ext].delegate.xnnpack.num_threads = threads

    return WithThreads


class MediaPipePoseBackend:
    """backends.PoseBackend with MediaPipe Pose (pose_landmark_full); one person per image; with
    `hands=True` also MediaPipe Hands (hand_landmark_full), the person's hands in the HAND_JOINTS slots."""

    def __init__(
        self,
        static_image_mode: bool = False,
        model_complexity: int = 1,
        min_visibility: float = 0.5,
        min_detection_confidence: float = 0.5,
        min_tracking_confidence: float = 0.5,
        threads: int | None = None,
        hands: bool = False,
    ) -> None:
        mp = _import_mediapipe()
        if threads is None:
            threads = auto_threads()  # chosen at start-up from the cores free (auto_threads)
        if int(threads) < 1:
            raise ValueError(f"threads={threads!r}: MediaPipe's inference needs at least 1 thread")
        self.threads = int(threads)
        if model_complexity != 1:
            raise ValueError(
                f"model_complexity={model_complexity}: only 1 (pose_landmark_full) ships in the "
                f"mediapipe wheel; 0 and 2 would be downloaded at run time"
            )
        self.min_visibility = float(min_visibility)
        self.stateful = not static_image_mode
        self.hands = bool(hands)  # estimate gives (P, 18 + 42, 3): COCO-18, then skeleton.HAND_JOINTS
        self.name = "mediapipe_pose+hands" if self.hands else "mediapipe_pose"
        # what the results depend on (an extraction's work folder is resumed only with the same)
        self.settings = {
            "static_image_mode": bool(static_image_mode),
            "model_complexity": int(model_complexity),
            "min_visibility": self.min_visibility,
            "min_detection_confidence": float(min_detection_confidence),
            "min_tracking_confidence": float(min_tracking_confidence),
            "hands": self.hands,
        }
        pose_class = _with_threads(mp, mp.solutions.pose.Pose, self.threads)
        hands_class = _with_threads(mp, mp.solutions.hands.Hands, self.threads) if self.hands else None

        def make():
            pose = pose_class(
                static_image_mode=static_image_mode,
                model_complexity=model_complexity,
                min_detection_confidence=min_detection_confidence,
                min_tracking_confidence=min_tracking_confidence,
            )
            if hands_class is None:
                return pose, None
            # model_complexity 1: palm_detection_full + hand_landmark_full, both in the wheel
            return pose, hands_class(
                static_image_mode=static_image_mode,
                max_num_hands=2,
                model_complexity=1,
                min_detection_confidence=min_detection_confidence,
                min_tracking_confidence=min_tracking_confidence,
            )

        self._make = make
        self._pose, self._hands = self._open()
        self._fresh = True  # a new graph prints its C++ start-up lines on its first frame

    def _open(self):
        """New graphs, their start-up lines filtered: MediaPipe opens a graph's calculators (the TFLite
        interpreters, which print them) on its own threads after the constructor returns, so the graphs
        are waited for until idle here, inside the filter; the first frame is filtered as well."""
        with native_stderr_filtered(MEDIAPIPE_STARTUP):
            pose, hands = self._make()
            for solution in (pose, hands):
                graph = getattr(solution, "_graph", None)  # mediapipe.python.solution_base.SolutionBase's
                if graph is not None:
                    graph.wait_until_idle()
        return pose, hands

    def reset(self) -> None:
        """Forget the frames seen so far (video mode's trackers and smoothing): fresh graphs."""
        self.close()
        self._pose, self._hands = self._open()
        self._fresh = True

    def _process(self, rgb: np.ndarray, with_hands: bool):
        """The pose graph's result and the hands graph's (None without hands) on one RGB image."""
        with warnings.catch_warnings():
            # mediapipe 0.10.14 calls a protobuf 4 API deprecated in 4.25 on every frame.
            warnings.filterwarnings("ignore", message="SymbolDatabase.GetPrototype", category=UserWarning)
            with native_stderr_filtered(MEDIAPIPE_STARTUP) if self._fresh else contextlib.nullcontext():
                pose = self._pose.process(rgb)
                hands = self._hands.process(rgb) if with_hands and self._hands is not None else None
        self._fresh = False
        return pose, hands

    def _rgb(self, image_bgr: np.ndarray) -> np.ndarray:
        image = np.asarray(image_bgr)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 1:
            raise ValueError(f"expected a BGR uint8 image (H, W, 3), got {image.dtype} of shape {image.shape}")
        # the same bytes as np.ascontiguousarray(image[:, :, ::-1]) in 0.03 ms instead of 2 ms (640x480), and
        # without the GIL: at 30 fps that is 6 % of a frame period given back to the live pipeline
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    @staticmethod
    def _landmarks_of(result) -> np.ndarray | None:
        if result.pose_landmarks is None:
            return None
        return np.array([(p.x, p.y, p.z, p.visibility) for p in result.pose_landmarks.landmark], dtype=np.float64)

    def landmarks(self, image_bgr: np.ndarray) -> np.ndarray | None:
        """MediaPipe's raw (33, 4) landmarks (normalised x, y, z, visibility), None when nobody is found."""
        return self._landmarks_of(self._process(self._rgb(image_bgr), with_hands=False)[0])

    def estimate(self, image_bgr: np.ndarray) -> np.ndarray:
        rgb = self._rgb(image_bgr)
        # the hands graph sees every frame, a person or not: its tracker follows the same video as the pose's
        pose, hands = self._process(rgb, with_hands=True)
        lm = self._landmarks_of(pose)
        found = hands_found(hands) if hands is not None else []
        joints = len(COCO18_JOINTS) + (len(HAND_JOINTS) if self.hands else 0)
        if lm is None:
            return np.zeros((0, joints, 3))
        height, width = rgb.shape[:2]
        body = coco18_from_landmarks(lm, (width, height), self.min_visibility)
        if not self.hands:
            return body[None]
        return np.concatenate([body, hands_of_person(found, lm, (width, height))])[None]

    def close(self) -> None:
        self._pose.close()
        if self._hands is not None:
            self._hands.close()

    def __enter__(self) -> MediaPipePoseBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

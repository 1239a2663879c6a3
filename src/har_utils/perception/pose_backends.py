"""Pose inputs by name: the registry `POSE_BACKENDS` and `open_pose_backend(spec, **options)`.

A pose input is either a backends.PoseBackend run on each colour image (`mediapipe`,
`openpose_dnn`) or poses computed beforehand and looked up by frame index (`FramePoses`, e.g.
`openpose_json`: the OpenPose binary's --write_json output for the recording's colour video, as
the thesis ran it). Specs follow core.scheme_strings (``POSE_BACKENDS.describe()`` lists them):

    mediapipe[?static_image_mode=0|1&min_visibility=0.5&threads=N&hands=0|1&...]  (threads: default from the cores free)
    openpose_dnn[:FOLDER][?prototxt=PATH&caffemodel=PATH&input_height=368]
    openpose_json:FOLDER[?image_size=WxH]

Keyword options of `open_pose_backend` are passed to the backend as well (they win over the
spec's), for what a string cannot carry (e.g. openpose_dnn's ``params=PafParams(...)``).
`hands=True` asks for both hands' 21 points too (the `hands2d` group: a model trained with hands,
an extraction asked for them): only a backend registered with the tag "hands" gives them (its
`estimate` is then (P, 18 + 42, 3), core.interfaces.PoseBackend); any other is a PoseInputError
naming the backends that can.
Adding a backend: its module, one `POSE_BACKENDS.register(...)` line here.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from ..core.errors import HarError
from ..core.scheme_strings import BOOL, FLOAT, INT, PATH, SIZE, Option, Registry, Spec, SpecError

if TYPE_CHECKING:  # the CLI builds its help from POSE_BACKENDS: the backends (numpy, OpenCV) load when opened
    import numpy as np

    from ..core.interfaces import PoseBackend
    from .pose_mediapipe import MediaPipePoseBackend
    from .pose_openpose_dnn import OpenPoseDnnBackend


HANDS = "hands"  # the registry tag of a backend that can give hands2d (`hands=True`)


class PoseInputError(HarError, ValueError):
    """A pose input cannot give a frame's poses; the message names the folder or backend and the frame."""


@runtime_checkable
class FramePoses(Protocol):
    """Poses computed beforehand, looked up by the recording's frame index."""

    name: str

    def poses_at(self, frame: int) -> np.ndarray: ...


class OpenPoseJsonPoses:
    """The OpenPose binary's JSON output (--write_json) of a recording's colour video, by frame index.

    File numbers are frame indices (OpenPose numbers a video's frames from 0); read with
    openpose.read_openpose_folder (BODY_25 -> COCO-18, missing joints NaN). Normalised coordinates
    are scaled to `image_size`. A frame without a file is an error naming it.
    """

    def __init__(self, folder: str | os.PathLike, image_size: tuple[int, int] | None = None):
        from .openpose_json import read_openpose_folder

        self.sequence = read_openpose_folder(folder, image_size=image_size)
        if self.sequence.units != "pixels":
            raise PoseInputError(
                f"{folder}: normalised OpenPose coordinates need the colour image size "
                f"(image_size=, or openpose_json:FOLDER?image_size=WxH)"
            )
        self.row = {int(f): t for t, f in enumerate(self.sequence.frames)}
        self.people = self.sequence.coco18()
        self.name = f"openpose_json:{Path(folder).name}"

    def poses_at(self, frame: int) -> np.ndarray:
        t = self.row.get(int(frame))
        if t is None:
            raise PoseInputError(
                f"{self.sequence.folder}: no keypoints file for frame {frame} (it has frames "
                f"{int(self.sequence.frames[0])}..{int(self.sequence.frames[-1])})"
            )
        a, b = self.sequence.offsets[t], self.sequence.offsets[t + 1]
        return self.people[a:b]


def _mediapipe(spec: Spec, **options) -> MediaPipePoseBackend:
    from .pose_mediapipe import MediaPipePoseBackend

    return MediaPipePoseBackend(**options)


def _openpose_dnn(spec: Spec, **options) -> OpenPoseDnnBackend:
    from .pose_openpose_dnn import OpenPoseDnnBackend

    folder = spec.arg or options.pop("folder", None)
    if folder:
        return OpenPoseDnnBackend.from_folder(folder, **options)
    if "prototxt" not in options or "caffemodel" not in options:
        raise SpecError(
            f"pose backend {spec.text!r}: give the model, openpose_dnn:FOLDER (OpenPose's "
            f"models/pose/coco) or openpose_dnn?prototxt=PATH&caffemodel=PATH"
        )
    return OpenPoseDnnBackend(**options)


POSE_BACKENDS = Registry("pose backend")
POSE_BACKENDS.register(
    "mediapipe",
    _mediapipe,
    "MediaPipe Pose (one person per image)",
    options={
        "static_image_mode": Option(BOOL, "1: detect on every image (photographs), 0: track (video)", default=0),
        "min_visibility": Option(FLOAT, "landmark visibility below which a joint is missing", default=0.5),
        "min_detection_confidence": Option(FLOAT, "person detection threshold", default=0.5),
        "min_tracking_confidence": Option(FLOAT, "tracking threshold", default=0.5),
        "threads": Option(INT, "threads of its TFLite models (XNNPACK); default: from the cores free (auto_threads)"),
        "hands": Option(BOOL, "1: also both hands' 21 points (MediaPipe Hands), the hands2d group", default=0),
    },
    tags=frozenset({HANDS}),
)
POSE_BACKENDS.register(
    "openpose_dnn",
    _openpose_dnn,
    "OpenPose's COCO Caffe model through OpenCV DNN, every person",
    arg="FOLDER",
    arg_help="folder with pose_deploy_linevec.prototxt and pose_iter_440000.caffemodel",
    arg_kind=PATH,
    options={
        "prototxt": Option(PATH, "network description (instead of FOLDER)"),
        "caffemodel": Option(PATH, "weights (instead of FOLDER)"),
        "input_height": Option(INT, "network input height, a multiple of 8", default=368),
    },
)
POSE_BACKENDS.register(
    "openpose_json",
    lambda s, **kw: OpenPoseJsonPoses(s.arg, **kw),
    "the OpenPose binary's --write_json output of the recording's video, by frame number",
    arg="FOLDER",
    arg_help="folder of *_keypoints.json",
    arg_kind=PATH,
    arg_required=True,
    options={"image_size": Option(SIZE, "colour size, for normalised coordinates")},
)


def backends_with_hands() -> list[str]:
    return [name for name in POSE_BACKENDS.names if HANDS in POSE_BACKENDS.entry(name).tags]


def require_hands(spec: str) -> None:
    """Refuse (PoseInputError) a pose backend spec that cannot give the hands2d group, before anything opens."""
    entry, _ = POSE_BACKENDS.parse(spec)
    if HANDS not in entry.tags:
        raise PoseInputError(
            f"pose backend {spec!r} gives body joints only, not the hands2d group asked for (by a model "
            f"trained with hands, or an extraction --with hands2d); a backend that gives hands: "
            f"{', '.join(backends_with_hands())}"
        )


def open_pose_backend(spec: str, hands: bool | None = None, **options) -> PoseBackend | FramePoses:
    """A pose input from a spec (module docstring), e.g. "mediapipe" or "openpose_json:<folder>";
    keyword `options` go to the backend too and win over the spec's. `hands=True`: the backend must
    give both hands' points as well (hands2d); None: as the spec says."""
    entry, parsed = POSE_BACKENDS.parse(spec)
    if hands is not None:
        if hands:
            require_hands(spec)
        options = {**options, HANDS: bool(hands)} if HANDS in entry.tags else options
    return entry.factory(parsed, **{**parsed.options, **options})


__all__ = [
    "HANDS",
    "POSE_BACKENDS",
    "FramePoses",
    "OpenPoseJsonPoses",
    "PoseInputError",
    "backends_with_hands",
    "open_pose_backend",
    "require_hands",
]

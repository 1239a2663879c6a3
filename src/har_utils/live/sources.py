"""`har live`'s sources: every capture source plus the replay of a dataset's feature rows
(`LIVE_SOURCES`), and opening one, with the featurizer an image source needs, for a loaded model."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from ..capture.source_registry import SOURCES
from ..core.features import HANDS2D, HANDS2D_CONF, OBJECTS, OPCAL, group_of
from ..core.scheme_strings import PATH
from ..perception.object_registry import OBJECT_SOURCES, open_object_source, parse_object_source
from ..perception.pose_backends import POSE_BACKENDS, open_pose_backend, require_hands
from .options import CALIBRATION_HINT, LiveError

if TYPE_CHECKING:  # the CLI's parser reads LIVE_SOURCES at every call: what opens a source loads when it does
    from ..core.dataset import Manifest
    from .streaming import LoadedModel


def _replay(s, recording=None, realtime=True, speed=1.0):
    from .replay import FeatureReplaySource  # pandas

    return FeatureReplaySource(s.arg, recording, realtime=realtime, speed=speed)


LIVE_SOURCES = SOURCES.extended()
LIVE_SOURCES.register(
    "replay",
    _replay,
    "a dataset recording's feature rows at its fps (no camera; see --recording, --speed)",
    arg="DATASET",
    arg_help="dataset folder",
    arg_kind=PATH,
    arg_required=True,
)


def _test_recording(loaded: LoadedModel) -> str | None:
    """The first test recording of the model's run (its logged split), or None when the run does not say."""
    if loaded.run_id is None:
        return None
    from mlflow.tracking import MlflowClient

    try:
        params = MlflowClient().get_run(loaded.run_id).data.params
    except Exception:  # a models:/ URI on a server without the run: fall back to the dataset's first
        return None
    tests = [r for r in params.get("test_recordings", "").split(",") if r]
    return tests[0] if tests else None


def _replay_fits(path: str, loaded: LoadedModel, provided: Sequence[str] = ()) -> Manifest:
    """The manifest of a dataset to replay through `loaded`, refused (naming what differs) when it lacks
    the model's feature columns: most often a dataset of another task or feature set. The frame's time
    stamp (the runner fills it) and `provided` (an operator's calibration) need not be in it."""
    from ..core.dataset import read_manifest  # pandas: not at import (`har --help` stays quick)
    from ..models.preprocess import TIME_COLUMN

    manifest = read_manifest(path)
    have = {*manifest.feature_columns, TIME_COLUMN, *provided}
    missing = [c for c in loaded.columns if c not in have]
    other_task = loaded.task is not None and manifest.task != loaded.task
    task = f"is a dataset of task {manifest.task!r}, the model's is {loaded.task!r}, and it " if other_task else ""
    if missing:
        raise LiveError(
            f"{path}: {task}lacks {len(missing)} of the model's {len(loaded.columns)} feature columns "
            f"(e.g. {missing[:3]}; it has the groups {list(manifest.groups)}): replay a dataset with the "
            "model's features"
            + (f"; the {OPCAL} ones: {CALIBRATION_HINT}" if any(group_of(c) == OPCAL for c in missing) else "")
        )
    if other_task:
        print(
            f"har live: {path} is a dataset of task {manifest.task!r}, the model was trained on {loaded.task!r} "
            f"(classes {loaded.classes}); its labels are not the model's",
            file=sys.stderr,
        )
    return manifest


def open_live_source(
    source: str,
    loaded: LoadedModel,
    *,
    recording: str | None = None,
    realtime: bool = True,
    speed: float = 1.0,
    pose: str = "mediapipe",
    objects: str = "none",
    calibration: Sequence[str] = (),
) -> tuple[Any, Any]:
    """(source, featurizer or None) from `har live`'s specs for `loaded`. Every spec is checked before
    anything is opened, the source's first, so a bad --source is answered about the source. `recording`,
    `realtime` and `speed` are for a replay; `pose` and `objects` for an image source. A model with
    hands2d features gets the pose backend opened with hands (the same points extraction writes); a
    backend that cannot give them is refused, naming those that can. `calibration`: the columns an
    operator's calibration gives (LiveOptions.calibration), which a replayed dataset need not have."""
    _, source_spec = LIVE_SOURCES.parse(source)
    if source_spec.scheme == "replay":
        manifest = _replay_fits(source_spec.arg, loaded, calibration)
        # by default a recording the model never trained on: the first test recording of its run
        chosen = recording or _test_recording(loaded)
        why = (
            "given by --recording"
            if recording
            else (
                "a test recording of the model's run" if chosen else "the dataset's first; the run logs no test split"
            )
        )
        if not recording and chosen and chosen not in {r.id for r in manifest.recordings}:
            why = f"the dataset's first; the model's test recording {chosen!r} is not in it"
            chosen = None
        replay = LIVE_SOURCES.open(source, recording=chosen, realtime=realtime, speed=speed)
        print(f"har live: replaying {replay.recording_id} ({why})", file=sys.stderr)
        return replay, None
    from ..core.tasks import load_task

    POSE_BACKENDS.parse(pose)
    hands = any(group_of(c) in (HANDS2D, HANDS2D_CONF) for c in loaded.columns)
    if hands:
        require_hands(pose)
    _, objects_spec = parse_object_source(objects)
    pieces = [c.split(".", 1)[1] for c in loaded.columns if group_of(c) == OBJECTS]
    if pieces and objects_spec.scheme == "none":
        raise LiveError(f"the model uses work-piece features {pieces}: give --objects ({OBJECT_SOURCES.choices()})")
    threshold = 0.0
    if pieces and loaded.task:
        threshold = float(load_task(loaded.task)["object_threshold"])
    image_size = loaded.info.get("image_size")
    if image_size is None and loaded.task:
        image_size = load_task(loaded.task)["image_size"]
        print(
            f"har live: the run does not say which image size its pose coordinates refer to; assuming the "
            f"task's {image_size[0]}x{image_size[1]}",
            file=sys.stderr,
        )
    from ..perception.featurizer import FrameFeaturizer

    # A model without obj features needs no detector, whatever --objects says.
    detector = open_object_source(objects, pieces) if pieces else None
    backend = open_pose_backend(pose, hands=True) if hands else open_pose_backend(pose)
    featurizer = FrameFeaturizer(backend, detector, pieces, threshold, image_size=image_size)
    return SOURCES.open(source), featurizer

"""Recording -> dataset: pose, depth per joint and work-piece presence for every frame, resumably.

`extract_recording` (one recording) and `extract_recordings` (several, one dataset) run a
PoseBackend on every colour frame, read each person's joints' depth (depth.depth_at_joints), run
an object source (objects.py: an ObjectBackend on the image, or detections read from files), and
write the core dataset format (groups pose2d, pose2d_conf, depth, obj) with dataset.write_dataset.
Documented choices:

- Input: any iterable of backends.Frame plus a meta dict (a recording.RecordingReader is one and
  carries its own `.meta`). Readers with `len()` and `[i]` are resumed by index; other iterables
  are re-read from the start and the frames already done are skipped (and checked to be the same
  frames). Recording id, operator and fps come from the arguments, else the meta (`id`, `operator`,
  `fps`), else the reader's folder name and the source's nominal fps or the task's.
- Registration: a depth frame of the colour size is read in place; another size by scaling the
  joints' coordinates (depth.py, the thesis's resize). A recording whose camera.json says
  "aligned" must have colour-sized depth frames (else an error naming the frame).
- Chunks: frames are processed in chunks of `chunk_frames`; each finished chunk is written
  atomically (temporary name, then rename) as `chunk_<first row>+<rows>.parquet` into the work
  folder (default `<out parent>/.<out name>.extract/<recording>/`), one row per person seen
  (person -1 when nobody was), holding every person's joints and depth and the frame's raw
  per-piece scores and detections. An interruption loses at most the chunk in progress;
  `resume=True` continues after the last complete chunk when the work folder was made with the
  same pose input, object source, pieces, depth settings and recording (else an error says what
  differs; `resume=False` starts afresh). `done.json` marks a recording whose frames are all done.
- Exact resume with a stateful pose backend (one with `stateful = True`, e.g. MediaPipe's video
  mode, whose tracker and landmark smoothing carry every earlier frame): its state cannot be
  rebuilt from the chunks, and re-running an overlap before the boundary would only approximate it
  (the smoothing never forgets the earliest frames exactly). So such a backend is `reset()` at the
  start of every recording, and an interrupted recording's pose pass is restarted from its first
  frame (its partial chunks are discarded, a warning says so, `pose_pass_restarted` in the
  manifest's per-recording summary); recordings already done are kept. A resumed extraction then
  equals an uninterrupted one (tests/test_extract_resume.py, with kill -9). Stateless backends
  (OpenPose DNN, MediaPipe with static_image_mode, poses from files) resume after the last chunk.
- Operator and thresholds are decided at assembly, from the chunks: openpose.choose_operator picks
  one person per frame over the whole recording (it is a recurrence over time, so it is not split
  by chunks), and objects.apply_threshold sets scores below the task's `object_threshold` to 0.
  Changing the threshold, the operator rule or the labels therefore needs no re-extraction.
- Hands: a pose input that gives hands (`hands = True`, e.g. `open_pose_backend("mediapipe",
  hands=True)`; `har extract --with hands2d`) adds the groups hands2d and hands2d_conf: the
  operator's hand points, chosen with the operator (on the body joints alone), NaN / 0 where a hand
  was not found. Any other pose input gives no hands groups.
- Missing values: a joint the pose backend did not find, and every joint of a frame without the
  operator, is NaN in pose2d and depth and 0 in pose2d_conf ("not found", as backends.PoseBackend
  gives it); depth is NaN where the patch is invalid (never 0 mm). A recording without any depth
  frame gets no depth group; no object source, no obj group.
- Pose input: a PoseBackend run on each colour image, or poses computed beforehand and looked up
  by frame index (`FramePoses`, e.g. `OpenPoseJsonPoses`: the OpenPose binary's --write_json
  output for the recording's colour video, as the thesis ran it; its frame numbers are the
  recording's frame indices). `open_pose_backend("openpose_dnn:<folder>" | "mediapipe" |
  "openpose_json:<folder>", **options)` (perception.pose_backends) builds one from a spec.
- Per frame, perception is featurizer.FrameFeaturizer.observe (the same code the live runner
  uses): every person's joints, depth per joint and the raw per-piece scores; the feature columns
  are featurizer.operator_features of the chosen operator.
- Labels: a segments file (or DataFrame) per recording through labels.labels_from_segments, classes
  in the task's order; without labels every frame's label is empty (the dataset is still valid).
- Errors name the recording and frame: an unreadable frame (the reader's error is kept as the
  cause), a colour image that is not (H, W, 3) uint8 or changes size, a depth frame that is not 2-D
  uint16, changes size, or is not the colour size although the recording says it is aligned, frame
  indices or times going backwards, a pose backend returning another shape than (P, 18, 3).
- Output: the dataset folder is written atomically at the end (dataset.write_dataset); then QA
  files go to `<out>/qa/`: `<recording>_strip.png`, every `qa_every`-th frame (default: about 12 over
  the recording) with the operator's skeleton (green), other people (grey) and the detection boxes
  (solid when accepted by the threshold, thin when not), and with `qa_video=True` a
  `<recording>_qa.avi` of every frame (Motion-JPEG in AVI, the codec opencv-python-headless writes
  everywhere; "mp4" gives MPEG-4 part 2 in MP4; H.264 is not in the wheel). The video needs a
  second pass over the frames, so it is made only for re-readable inputs (readers, lists).
  The work folder is removed after success unless `keep_work=True`.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import (
    Any,
)

import cv2
import numpy as np
import pandas as pd

from ..capture.recording import RecordingReader
from ..core.dataset import SAFE_NAME_RULE, Dataset, frame_table, is_safe_name, safe_name, write_dataset
from ..core.features import (
    DEPTH,
    HANDS2D,
    HANDS2D_CONF,
    OBJECTS,
    POSE2D,
    POSE2D_CONF,
    depth_columns,
    hands2d_columns,
    hands2d_conf_columns,
    object_columns,
    pose2d_columns,
    pose2d_conf_columns,
)
from ..core.interfaces import Frame, ObjectBackend, PoseBackend
from ..core.labels import labels_from_segments
from ..core.outputs import DATASET, EXTRACT_WORK, check_output, remove_output
from ..core.tasks import load_task
from .extract_qa import (  # draw_overlay, qa_files, qa_strip, write_qa_video: callers import them from here
    QA_STRIP_FRAMES,
    QA_VIDEO_CODECS,
    THUMB_WIDTH,
    _length,
    _Overlay,
    _publish_qa,
    _write_qa,
    draw_overlay,
    qa_files,
    qa_strip,
    write_qa_video,
)
from .extract_store import (
    _C,
    _D,
    _HC,
    _HX,
    _HY,
    _J,
    _X,
    _Y,
    ExtractError,
    _atomic_imwrite,
    _chunk_table,
    _ChunkStore,
)
from .featurizer import DepthSettings, FrameFeaturizer, gives_hands, operator_features
from .frame_checks import FrameChecker
from .objects import FrameDetections
from .operator import OperatorRule, choose_operator
from .pose_backends import FramePoses, OpenPoseJsonPoses, PoseInputError, open_pose_backend

log = logging.getLogger(__name__)


@dataclass
class RecordingSummary:
    """What extraction found in one recording (also stored in the manifest's `extra`)."""

    id: str
    frames: int
    frames_with_people: int
    frames_with_several_people: int
    frames_with_operator: int
    operator_acquisitions: int
    frames_with_depth: int
    depth_valid_fraction: float  # of the operator's found joints
    frames_with_detections: int
    resumed_from_row: int = 0
    pose_pass_restarted: bool = False  # a stateful pose backend's partial pass was started again
    qa: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- public API


def extract_recording(
    frames_or_reader: Iterable[Frame],
    meta: Mapping[str, Any] | None,
    out: str | os.PathLike,
    pose: PoseBackend | FramePoses,
    objects: ObjectBackend | FrameDetections | None = None,
    task: str | os.PathLike = "ech",
    pieces: Sequence[str] | None = None,
    threshold: float | None = None,
    labels: str | os.PathLike | pd.DataFrame | None = None,
    chunk_frames: int = 256,
    resume: bool = True,
    progress: bool = True,
    *,
    recording_id: str | None = None,
    operator: str | None = None,
    fps: float | None = None,
    **options,
) -> Dataset:
    """Extract one recording into a one-recording dataset at `out` (module docstring).

    Further keyword options (shared with `extract_recordings`): gaps, background (labels),
    depth (DepthSettings), rule (openpose.OperatorRule), qa_every, qa_video ("avi"/"mp4"/True/False),
    work_dir, overwrite, keep_work.
    """
    if isinstance(frames_or_reader, (str, os.PathLike)):
        frames_or_reader = _open_recording(Path(frames_or_reader))
    item = _Item(
        frames_or_reader,
        _meta_dict(meta if meta is not None else getattr(frames_or_reader, "meta", None)),
        labels,
        recording_id,
        operator,
        fps,
    )
    return _extract([item], out, pose, objects, task, pieces, threshold, chunk_frames, resume, progress, **options)


def extract_recordings(
    recordings: Sequence[Any],
    out: str | os.PathLike,
    pose: PoseBackend | FramePoses | Sequence[FramePoses],
    objects: ObjectBackend | FrameDetections | Sequence[FrameDetections] | None = None,
    task: str | os.PathLike = "ech",
    pieces: Sequence[str] | None = None,
    threshold: float | None = None,
    labels: Mapping[str, Any] | None = None,
    chunk_frames: int = 256,
    resume: bool = True,
    progress: bool = True,
    **options,
) -> Dataset:
    """Extract several recordings into one dataset (splits by recording need several).

    Each item of `recordings` is a recording folder (opened with recording.RecordingReader), a
    reader with `.meta`, or a (frames, meta) pair. `labels` maps recording id -> segments file. An
    `objects` (or `pose`) sequence gives one per recording, e.g. one detection file (FrameDetections)
    or OpenPose JSON folder (FramePoses) each. Resuming skips the
    recordings already done without reading their frames.
    """
    items = []
    for rec in recordings:
        if isinstance(rec, (str, os.PathLike)):
            frames, meta = _open_recording(Path(rec)), None
        elif isinstance(rec, tuple) and len(rec) == 2:
            frames, meta = rec
        else:
            frames, meta = rec, None
        items.append(_Item(frames, _meta_dict(meta if meta is not None else getattr(frames, "meta", None)), None))
    ids = [it.rec_id for it in items]
    if len(set(ids)) != len(ids):
        raise ExtractError(f"recording ids are not unique: {ids} (give each recording its own 'id' in its meta)")
    for it in items:
        it.labels = (labels or {}).get(it.rec_id)
    unknown = sorted(set(labels or {}) - set(ids))
    if unknown:
        raise ExtractError(f"labels given for unknown recordings {unknown} (recordings: {ids})")
    return _extract(items, out, pose, objects, task, pieces, threshold, chunk_frames, resume, progress, **options)


# ----------------------------------------------------------------------------- one recording's inputs


class _Item:
    def __init__(
        self,
        frames,
        meta: dict,
        labels,
        rec_id: str | None = None,
        operator: str | None = None,
        fps: float | None = None,
    ):
        self.frames, self.meta, self.labels = frames, meta, labels
        path = meta.get("path") or getattr(frames, "path", None)
        self.rec_id = str(
            rec_id or meta.get("id") or meta.get("recording") or (Path(path).name if path else "") or "recording"
        )
        self.operator = str(operator if operator is not None else meta.get("operator", "") or "")
        self.fps = fps if fps is not None else meta.get("fps") or getattr(frames, "nominal_fps", None)
        self.registration = _registration_of(frames, meta)


def _meta_dict(meta) -> dict:
    """A plain dict from a mapping or a recording.RecordingMeta; its `extra` entries fill in unset keys."""
    if meta is None:
        return {}
    d = dict(meta.to_dict() if hasattr(meta, "to_dict") else meta)
    extra = d.get("extra") if isinstance(d.get("extra"), Mapping) else {}
    return {**extra, **{k: v for k, v in d.items() if v is not None}}


def _registration_of(frames, meta: dict) -> str | None:
    """'aligned' / 'resize' as the recording's camera description says, None when unknown."""
    camera = meta.get("camera") or getattr(frames, "camera", None)
    method = getattr(camera, "registration", None) or (camera.get("registration") if isinstance(camera, dict) else None)
    return method or meta.get("registration")


def _open_recording(path: Path):
    return RecordingReader(path)


# ----------------------------------------------------------------------------- the driver


def _extract(
    items: list[_Item],
    out,
    pose,
    objects,
    task,
    pieces,
    threshold,
    chunk_frames: int,
    resume: bool,
    progress: bool,
    *,
    gaps: str = "error",
    background: str = "transition",
    depth: DepthSettings | None = None,
    rule: OperatorRule | None = None,
    qa_every: int | None = None,
    qa_video: bool | str = False,
    work_dir: str | os.PathLike | None = None,
    overwrite: bool = False,
    keep_work: bool = False,
) -> Dataset:
    out = Path(out)
    check_output(out, overwrite, DATASET)  # checked before extracting
    if chunk_frames < 1:
        raise ExtractError(f"chunk_frames must be >= 1, got {chunk_frames}")
    unsafe = [it.rec_id for it in items if not is_safe_name(it.rec_id)]
    if unsafe:  # checked before extracting: the dataset would refuse them at the end
        raise ExtractError(
            f"recording ids {unsafe} are not safe names ({SAFE_NAME_RULE}); give each recording a "
            f"safe 'id' in its meta (or rename its folder)"
        )
    video_kind = {True: "avi", False: None}.get(qa_video, qa_video)
    if video_kind is not None and video_kind not in QA_VIDEO_CODECS:
        raise ExtractError(f"qa_video must be False, True, 'avi' or 'mp4', not {qa_video!r}")
    spec = load_task(task)
    pieces = list(spec["work_pieces"] if pieces is None else pieces)
    threshold = float(spec["object_threshold"] if threshold is None else threshold)
    rule = rule or OperatorRule()
    depth = depth or DepthSettings()
    sources = _per_recording(objects, len(items), "object sources")
    poses = _per_recording(pose, len(items), "pose inputs")
    if len({s is None for s in sources}) > 1:
        raise ExtractError("give every recording an object source, or none (one dataset has one set of groups)")
    hands = {gives_hands(p) for p in poses}
    if len(hands) > 1:
        raise ExtractError("give every recording a pose input with hands, or none (one dataset has one set of groups)")
    with_hands = hands.pop()
    rates = {float(it.fps or spec["fps"]) for it in items}
    if len(rates) > 1:
        raise ExtractError(f"recordings have different frame rates {sorted(rates)}; one dataset has one fps")
    work = Path(work_dir) if work_dir is not None else out.parent / f".{out.name}.extract"

    tables, summaries, class_list = {}, [], None
    for item, pose, source in zip(items, poses, sources):
        folder = work / safe_name(item.rec_id)
        settings = {
            "recording": item.rec_id,
            "pose": pose.name,
            "pose_settings": getattr(pose, "settings", None),
            "objects": source.name if source else None,
            "pieces": pieces if source else [],
            "depth": _jsonable(asdict(depth)),
            "source": _source_identity(item),
            **({"hands": True} if with_hands else {}),
        }
        store = _ChunkStore(folder, settings, resume)
        start, restarted = store.rows_done(), False
        stateful = bool(getattr(pose, "stateful", False))
        if not store.done and start and stateful:
            log.warning(
                "recording %r: the pose backend %r keeps state across frames, which the %d frames done "
                "cannot restore exactly; its pose pass starts again from the first frame",
                item.rec_id,
                pose.name,
                start,
            )
            store.restart()
            start, restarted = 0, True
        if not store.done:
            if stateful:
                pose.reset()  # every recording's pass starts fresh: the same whether resumed or not
            _process(item, start, store, pose, source, pieces, depth, chunk_frames, qa_every, progress)
        rows = store.load()
        fps = float(item.fps or spec["fps"])
        table, summary, overlay = _assemble(
            rows, item, fps, pieces if source else None, threshold, rule, spec["classes"], gaps, background
        )
        classes = summary.pop("classes")
        if class_list is not None and classes != class_list:
            raise ExtractError(
                f"recording {item.rec_id!r}: its labels give the classes {classes}, the first "
                f"recording's give {class_list} (use the same gaps/background for all)"
            )
        class_list = classes
        rec_summary = RecordingSummary(resumed_from_row=start, pose_pass_restarted=restarted, **summary)
        rec_summary.qa = _write_qa(item, store, overlay, threshold, fps, video_kind)
        tables[item.rec_id] = table
        summaries.append(rec_summary)

    groups = {POSE2D: pose2d_columns(), POSE2D_CONF: pose2d_conf_columns()}
    if with_hands:
        groups.update({HANDS2D: hands2d_columns(), HANDS2D_CONF: hands2d_conf_columns()})
    if any(s.frames_with_depth for s in summaries):
        groups[DEPTH] = depth_columns()
    else:
        for rec_id, t in tables.items():  # drop() keeps attrs (image_size) on the new frame
            tables[rec_id] = t.drop(columns=depth_columns())
    if sources[0] is not None:
        groups[OBJECTS] = object_columns(pieces)
    sizes = {tuple(t.attrs["image_size"]) for t in tables.values()}
    if len(sizes) > 1:
        raise ExtractError(
            f"recordings have different colour sizes {sorted(sizes)}; one dataset needs one size "
            f"(joints are pixels of it)"
        )
    extra = {
        # dataset_recording: which dataset recording each source became (figures draw on its frames)
        "source": {
            "kind": "rgbd_extraction",
            "recordings": [{"dataset_recording": it.rec_id, **_source_identity(it)} for it in items],
        },
        "pose_backend": [p.name for p in poses] if len({p.name for p in poses}) > 1 else poses[0].name,
        "object_backend": [s.name for s in sources] if sources[0] is not None else None,
        "object_threshold": threshold if sources[0] is not None else None,
        "pieces": pieces if sources[0] is not None else [],
        "depth": {
            **_jsonable(asdict(depth)),
            "registration": {it.rec_id: it.registration or "size-based" for it in items},
        },
        "operator_rule": asdict(rule),
        "pose2d_units": "pixels",
        "recordings": {
            s.id: _jsonable({k: v for k, v in asdict(s).items() if k not in ("id", "qa")}) for s in summaries
        },
    }
    for t in tables.values():
        t.attrs.clear()
    description = (
        f"Extracted from {len(items)} RGB-D recording(s) with pose input {poses[0].name!r}"
        + (f" and object source {sources[0].name!r}" if sources[0] is not None else "")
        + "."
    )
    ds = write_dataset(
        out,
        task=spec["name"],
        classes=class_list,
        fps=rates.pop(),
        groups=groups,
        tables=tables,
        image_size=list(sizes.pop()),
        simulated=any(bool(it.meta.get("simulated", False)) for it in items),
        description=description,
        extra=extra,
        overwrite=overwrite,
        # the gap class labels frames no segment covers: not an action to segment
        background=[background] if gaps == "background" and background in class_list else [],
    )
    _publish_qa(summaries, out / "qa")
    if not keep_work:  # only the recordings' work folders made here, and `work` itself once it is empty
        for item in items:
            remove_output(work / safe_name(item.rec_id), EXTRACT_WORK)
        try:
            work.rmdir()
        except OSError:
            pass  # holds something else (a work_dir given by the caller): left as it is
    return ds


def _per_recording(value, n: int, what: str) -> list:
    """One pose input / object source per recording: a sequence of them, or one shared by all."""
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ExtractError(f"got {len(value)} {what} for {n} recordings")
        return list(value)
    return [value] * n


def _source_identity(item: _Item) -> dict:
    """What names the input in the work state and the manifest (never the frames themselves)."""
    keys = ("path", "id", "device", "source", "start_time", "task", "operator", "fps", "simulated", "seed")
    ident = {k: item.meta[k] for k in keys if k in item.meta}
    path = getattr(item.frames, "path", None)
    if path is not None and "path" not in ident:
        ident["path"] = str(path)
    return _jsonable(ident)


def _jsonable(value):
    return json.loads(json.dumps(value, default=str))


# ----------------------------------------------------------------------------- processing frames


def _frames_from(item: _Item, start: int, last_index: int | None) -> Iterator[tuple[int, Frame]]:
    """(row, frame) from row `start` on; a frame the reader cannot read raises ExtractError naming it."""
    frames, rid = item.frames, item.rec_id
    if hasattr(frames, "__getitem__") and hasattr(frames, "__len__"):
        if start and last_index is not None and _read(frames, start - 1, rid).index != last_index:
            raise ExtractError(
                f"recording {rid!r}: frame at row {start - 1} is no longer frame {last_index}; the "
                f"recording changed since the partial extraction (pass resume=False)"
            )
        if not hasattr(frames, "iter_frames"):
            for row in range(start, len(frames)):
                yield row, _read(frames, row, rid)
            return
        it, row = frames.iter_frames(start), start  # recording.RecordingReader: decodes ahead in a thread
        while True:
            try:
                frame = next(it)
            except StopIteration:
                return
            except Exception as e:
                raise ExtractError(f"recording {rid!r}: frame {row} cannot be read: {e}") from e
            yield row, frame
            row += 1
    it = iter(frames)
    row, previous = 0, None
    while True:
        try:
            frame = next(it)
        except StopIteration:
            return
        except Exception as e:
            after = f"after frame {previous.index}" if previous is not None else "at the start"
            raise ExtractError(f"recording {rid!r}: the frame at row {row} ({after}) cannot be read: {e}") from e
        if row == start - 1 and last_index is not None and frame.index != last_index:
            raise ExtractError(
                f"recording {rid!r}: frame at row {row} is frame {frame.index}, the partial extraction "
                f"had frame {last_index}; the input changed (pass resume=False)"
            )
        if row >= start:
            yield row, frame
        previous, row = frame, row + 1


def _read(frames, row: int, rid: str) -> Frame:
    try:
        return frames[row]
    except Exception as e:
        raise ExtractError(f"recording {rid!r}: frame {row} cannot be read: {e}") from e


def _process(
    item: _Item,
    start: int,
    store: _ChunkStore,
    pose: PoseBackend | FramePoses,
    source,
    pieces: list[str],
    depth: DepthSettings,
    chunk_frames: int,
    qa_every: int | None,
    progress: bool,
) -> None:
    from tqdm.auto import tqdm

    last = store.chunk_files()
    first_row = pd.read_parquet(last[0][2]).iloc[0] if last else None
    check = FrameChecker(item.rec_id, item.registration, first_row)
    if last:
        tail = pd.read_parquet(last[-1][2], columns=["frame", "time"]).iloc[-1]
        check.index, check.time = int(tail["frame"]), float(tail["time"])
    total = _length(item.frames)
    every = qa_every or max(1, (total or 600) // QA_STRIP_FRAMES)
    buffer: list[dict] = []
    row = start
    featurizer = FrameFeaturizer(pose, source, pieces if source is not None else (), depth=depth)
    bar = tqdm(total=total, initial=start, desc=f"extract {item.rec_id}", unit="frame", disable=not progress)
    try:
        for row, frame in _frames_from(item, start, store.last_frame_index()):
            check(frame)
            try:
                obs = featurizer.observe(frame, f"recording {item.rec_id!r} frame {frame.index}")
            except PoseInputError as e:
                raise ExtractError(str(e)) from e
            buffer.append(
                {
                    "row": row,
                    "frame": frame,
                    "people": obs.people,
                    "depth": obs.depth,
                    "dets": obs.detections,
                    "scores": obs.scores,
                }
            )
            if row % every == 0:
                h, w = frame.color.shape[:2]
                thumb = cv2.resize(
                    frame.color, (THUMB_WIDTH, max(1, round(h * THUMB_WIDTH / w))), interpolation=cv2.INTER_AREA
                )
                _atomic_imwrite(store.thumb_path(row), thumb)
            if len(buffer) == chunk_frames:
                store.write_chunk(_chunk_table(buffer, pieces, featurizer.hands), buffer[0]["row"], len(buffer))
                buffer = []
            bar.update(1)
        if buffer:
            store.write_chunk(_chunk_table(buffer, pieces, featurizer.hands), buffer[0]["row"], len(buffer))
        store.mark_done(store.rows_done())
    finally:
        bar.close()


# ----------------------------------------------------------------------------- assembly


def _assemble(
    rows: pd.DataFrame,
    item: _Item,
    fps: float,
    pieces: list[str] | None,
    threshold: float,
    rule: OperatorRule,
    classes: list[str],
    gaps: str,
    background: str,
):
    """The recording's feature table from its chunks: operator choice, thresholds, labels."""
    first = np.r_[True, rows["row"].to_numpy()[1:] != rows["row"].to_numpy()[:-1]]
    per_frame = rows[first].reset_index(drop=True)
    n = len(per_frame)
    is_person = rows["person"].to_numpy() >= 0
    people = rows[is_person]
    counts = np.bincount(np.searchsorted(per_frame["row"].to_numpy(), people["row"].to_numpy()), minlength=n)
    offsets = np.r_[0, np.cumsum(counts)]
    kp = np.stack(
        [people[_X].to_numpy(np.float64), people[_Y].to_numpy(np.float64), people[_C].to_numpy(np.float64)], axis=-1
    )
    hands = None  # (N, 42, 3) each person's hand points, from a pose input with hands
    if _HX[0] in rows.columns:
        hands = np.stack([people[c].to_numpy(np.float64) for c in (_HX, _HY, _HC)], axis=-1)
    kp_for_choice = kp.copy()
    kp_for_choice[..., 2] = np.where(np.isnan(kp[..., 0]), np.nan, kp[..., 2])
    choice = choose_operator(kp_for_choice, offsets, rule)
    has = choice.person >= 0
    pose = np.full((n, _J, 3), np.nan)
    pose[has] = kp[choice.person[has]]
    pose[..., 2] = np.nan_to_num(pose[..., 2], nan=0.0)
    dp = np.full((n, _J), np.nan, dtype=np.float32)
    dp[has] = people[_D].to_numpy(np.float32)[choice.person[has]]
    operator = pose
    if hands is not None:  # the operator's hands: those of the person chosen on the body
        hand = np.full((n, hands.shape[1], 3), np.nan)
        hand[has] = hands[choice.person[has]]
        hand[..., 2] = np.nan_to_num(hand[..., 2], nan=0.0)
        operator = np.concatenate([pose, hand], axis=1)

    frames = per_frame["frame"].to_numpy(np.int64)
    raw = per_frame[[f"score.{p}" for p in pieces]].to_numpy(np.float32) if pieces is not None else None
    features = operator_features(operator, dp, raw, pieces or (), threshold)
    frame_labels, class_list = None, list(classes)
    if item.labels is not None:
        frame_labels, class_list = labels_from_segments(item.labels, frames, classes, gaps=gaps, background=background)
    table = frame_table(
        item.rec_id,
        item.operator,
        frames,
        fps,
        features,
        labels=frame_labels,
        time=per_frame["time"].to_numpy(np.float64),
    )
    table.attrs["image_size"] = [int(per_frame["color_w"].iloc[0]), int(per_frame["color_h"].iloc[0])]

    found = ~np.isnan(pose[has][..., 0])
    detections = per_frame["detections"].map(json.loads).tolist()
    summary = dict(
        id=item.rec_id,
        frames=n,
        frames_with_people=int((counts > 0).sum()),
        frames_with_several_people=int((counts > 1).sum()),
        frames_with_operator=int(has.sum()),
        operator_acquisitions=int(choice.acquired.sum()),
        frames_with_depth=int((per_frame["depth_w"].to_numpy() > 0).sum()),
        depth_valid_fraction=float((~np.isnan(dp[has]) & found).sum() / max(int(found.sum()), 1)),
        frames_with_detections=int(sum(1 for d in detections if d)),
        classes=class_list,
    )
    overlay = _Overlay(
        rows=per_frame["row"].to_numpy(np.int64),
        frames=frames,
        pose=pose,
        people=kp,
        offsets=offsets,
        chosen=choice.person,
        detections=detections,
        labels=frame_labels,
        image_size=tuple(table.attrs["image_size"]),
    )
    return table, summary, overlay


__all__ = [
    "DepthSettings",
    "ExtractError",
    "FramePoses",
    "OpenPoseJsonPoses",
    "RecordingSummary",
    "draw_overlay",
    "extract_recording",
    "extract_recordings",
    "open_pose_backend",
    "qa_files",
    "qa_strip",
    "write_qa_video",
]

"""The extraction's QA output: the operator's skeleton, the other people and the detection boxes drawn
on thumbnails (a strip per recording) and, on request, on every frame (a video), into `<dataset>/qa/`
(extract.py's module docstring: "Output")."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core.atomic import atomic_file
from ..core.dataset import safe_name
from ..core.interfaces import Detection, Frame
from ..core.skeleton import COCO18_LIMBS, JOINT_INDEX
from .extract_store import ExtractError, _atomic_imwrite, _ChunkStore

THUMB_WIDTH = 320  # QA thumbnails are kept this wide
QA_STRIP_FRAMES = 12
QA_VIDEO_CODECS = {"avi": ("MJPG", ".avi"), "mp4": ("mp4v", ".mp4")}


@dataclass
class _Overlay:
    """What the QA drawings show per frame row."""

    rows: np.ndarray
    frames: np.ndarray
    pose: np.ndarray  # (T, 18, 3) the operator
    people: np.ndarray  # (N, 18, 3) everyone
    offsets: np.ndarray
    chosen: np.ndarray
    detections: list[list]
    labels: np.ndarray | None
    image_size: tuple[int, int]


_PALETTE = [
    (60, 180, 255),
    (255, 120, 60),
    (80, 220, 80),
    (220, 80, 220),
    (60, 220, 220),
    (200, 200, 60),
    (140, 90, 255),
    (255, 200, 140),
]


def draw_overlay(
    image: np.ndarray,
    operator: np.ndarray | None,
    detections: Sequence[Detection | Sequence],
    threshold: float = 0.0,
    scale: float = 1.0,
    others: Sequence[np.ndarray] = (),
    caption: str = "",
) -> np.ndarray:
    """A copy of `image` with the operator's skeleton (green), other people (grey), detection boxes
    (solid and labelled when the score passes `threshold`, thin otherwise) and a caption.
    Coordinates are pixels of the original image; `scale` maps them onto `image`."""
    out = image.copy()
    thick = max(1, round(2 * min(out.shape[:2]) / 480))
    for kp, colour, width in [(p, (160, 160, 160), 1) for p in others] + (
        [(operator, (40, 220, 40), thick)] if operator is not None else []
    ):
        xy = kp[:, :2] * scale
        for a, b in COCO18_LIMBS:
            pa, pb = xy[JOINT_INDEX[a]], xy[JOINT_INDEX[b]]
            if np.isfinite(pa).all() and np.isfinite(pb).all():
                cv2.line(out, tuple(int(v) for v in pa), tuple(int(v) for v in pb), colour, width, cv2.LINE_AA)
        for p in xy[np.isfinite(xy).all(axis=1)]:
            cv2.circle(out, (int(p[0]), int(p[1])), width + 1, colour, -1, cv2.LINE_AA)
    for d in detections:
        label, score, box = (d.label, d.score, d.box) if isinstance(d, Detection) else (d[0], d[1], d[2:6])
        x, y, w, h = (float(v) * scale for v in box)
        colour = _PALETTE[sum(map(ord, label)) % len(_PALETTE)]
        accepted = score >= threshold
        cv2.rectangle(out, (int(x), int(y)), (int(x + w), int(y + h)), colour, thick if accepted else 1)
        if accepted:
            cv2.putText(
                out,
                f"{label} {score:.2f}",
                (int(x), max(10, int(y) - 3)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.35 * thick,
                colour,
                1,
                cv2.LINE_AA,
            )
    if caption:
        cv2.putText(
            out, caption, (4, 14 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick, (255, 255, 255), thick, cv2.LINE_AA
        )
    return out


def _caption(ov: _Overlay, t: int) -> str:
    label = ov.labels[t] if ov.labels is not None and ov.labels[t] is not None else ""
    return f"frame {ov.frames[t]} {label}".strip()


def _others(ov: _Overlay, t: int) -> list[np.ndarray]:
    a, b = ov.offsets[t], ov.offsets[t + 1]
    return [ov.people[i] for i in range(a, b) if i != ov.chosen[t]]


def qa_strip(thumbs: Mapping[int, Path], ov: _Overlay, threshold: float, columns: int = 4) -> np.ndarray | None:
    """Up to QA_STRIP_FRAMES thumbnails, evenly spread, drawn and tiled into one image."""
    position = {int(r): t for t, r in enumerate(ov.rows)}
    rows = [r for r in sorted(thumbs) if r in position]
    if not rows:
        return None
    pick = [
        rows[i] for i in np.unique(np.linspace(0, len(rows) - 1, min(QA_STRIP_FRAMES, len(rows))).round().astype(int))
    ]
    tiles = []
    for r in pick:
        img = cv2.imread(str(thumbs[r]))
        if img is None:
            continue
        t = position[r]
        scale = img.shape[1] / ov.image_size[0]
        operator = ov.pose[t] if ov.chosen[t] >= 0 else None
        tiles.append(draw_overlay(img, operator, ov.detections[t], threshold, scale, _others(ov, t), _caption(ov, t)))
    if not tiles:
        return None
    h, w = tiles[0].shape[:2]
    tiles = [cv2.resize(t, (w, h)) if t.shape[:2] != (h, w) else t for t in tiles]
    tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % columns)
    grid = [np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)]
    return np.vstack(grid)


def write_qa_video(
    frames: Iterable[Frame],
    ov: _Overlay,
    path: Path,
    fps: float,
    threshold: float,
    kind: str = "avi",
    max_width: int = 960,
) -> Path:
    """Every frame drawn (operator, boxes, caption) into a video; written under a temporary name."""
    codec, suffix = QA_VIDEO_CODECS[kind]
    path = path.with_suffix(suffix)
    w0, h0 = ov.image_size
    scale = min(1.0, max_width / w0)
    size = (int(round(w0 * scale)), int(round(h0 * scale)))
    position = {int(f): t for t, f in enumerate(ov.frames)}
    with atomic_file(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codec), float(fps), size)
        if not writer.isOpened():
            raise ExtractError(f"{path}: OpenCV cannot write {codec} video here (try qa_video='avi')")
        try:
            for frame in frames:
                t = position.get(int(frame.index))
                if t is None:
                    continue
                img = cv2.resize(frame.color, size, interpolation=cv2.INTER_AREA) if scale != 1.0 else frame.color
                operator = ov.pose[t] if ov.chosen[t] >= 0 else None
                writer.write(
                    draw_overlay(img, operator, ov.detections[t], threshold, scale, _others(ov, t), _caption(ov, t))
                )
        finally:
            writer.release()
    return path


def _write_qa(item, store: _ChunkStore, ov: _Overlay, threshold: float, fps: float, video_kind: str | None) -> dict:
    """QA files of one extract._Item into the work folder (moved into the dataset by _publish_qa)."""
    qa = {}
    strip = qa_strip(store.thumbs(), ov, threshold)
    if strip is not None:
        path = store.folder / f"{safe_name(item.rec_id)}_strip.png"
        _atomic_imwrite(path, strip)
        qa["strip"] = path
    if video_kind is not None and _rereadable(item.frames):
        qa["video"] = write_qa_video(
            item.frames, ov, store.folder / f"{safe_name(item.rec_id)}_qa", fps, threshold, video_kind
        )
    return qa


def _length(frames) -> int | None:
    try:
        return len(frames)
    except TypeError:  # a generator, a camera, an endless synthetic source
        return None


def _rereadable(frames) -> bool:
    return _length(frames) is not None and iter(frames) is not frames


def _publish_qa(summaries: list, qa_dir: Path) -> None:
    """Each RecordingSummary's QA files copied into the dataset's qa folder (and its paths pointed there)."""
    qa_dir.mkdir(parents=True, exist_ok=True)
    for s in summaries:
        for key, path in list(s.qa.items()):
            with atomic_file(qa_dir / Path(path).name) as tmp:
                shutil.copyfile(path, tmp)
            s.qa[key] = qa_dir / Path(path).name


def qa_files(dataset_path: str | os.PathLike) -> dict[str, list[Path]]:
    """The QA files an extraction left in `<dataset>/qa/`: {'strip': [...], 'video': [...]}."""
    qa = Path(dataset_path) / "qa"
    return {"strip": sorted(qa.glob("*_strip.png")), "video": sorted(qa.glob("*_qa.*"))}

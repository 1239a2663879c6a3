"""The resumable writer of an extraction: one recording's work folder (settings, complete chunks of
per-person rows, thumbnails, done marker), each chunk written atomically, so an interruption loses
at most the chunk in progress (extract.py's module docstring: "Chunks").

The underscore names are the extraction's internals, shared by extract.py and extract_qa.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ..core.atomic import atomic_file, write_text_atomic
from ..core.errors import HarError
from ..core.outputs import EXTRACT_WORK, check_replaceable, remove_output, write_marker
from ..core.skeleton import COCO18_JOINTS, HAND_JOINTS

STATE_FILE = "state.json"
DONE_FILE = "done.json"
# a chunk's per-person columns: x, y, confidence and depth of every joint
_J = len(COCO18_JOINTS)
_X = [f"x.{j}" for j in COCO18_JOINTS]
_Y = [f"y.{j}" for j in COCO18_JOINTS]
_C = [f"c.{j}" for j in COCO18_JOINTS]
_D = [f"d.{j}" for j in COCO18_JOINTS]
# and, from a pose input with hands, x, y and confidence of both hands' points (no depth: a body feature)
_HX = [f"hx.{j}" for j in HAND_JOINTS]
_HY = [f"hy.{j}" for j in HAND_JOINTS]
_HC = [f"hc.{j}" for j in HAND_JOINTS]


class ExtractError(HarError, ValueError):
    """A recording cannot be extracted; the message names the recording and frame."""


class _ChunkStore:
    """The work folder of one recording: settings, complete chunks, thumbnails, done marker."""

    def __init__(self, folder: Path, settings: dict, resume: bool):
        self.folder = folder
        state = folder / STATE_FILE
        if folder.exists() and (not resume or not state.is_file()):
            remove_output(folder, EXTRACT_WORK)  # refuses a folder extraction did not make
        elif folder.exists():
            check_replaceable(folder, EXTRACT_WORK)  # resuming writes into it: it must be ours
        if state.is_file():
            old = json.loads(state.read_text())
            if old != settings:
                differ = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
                raise ExtractError(
                    f"{folder}: holds a partial extraction made with other settings (differs in "
                    f"{differ}); delete the folder or pass resume=False to start afresh"
                )
        folder.mkdir(parents=True, exist_ok=True)
        write_marker(folder, EXTRACT_WORK)
        (folder / "thumbs").mkdir(exist_ok=True)
        write_text_atomic(state, json.dumps(settings, indent=1, sort_keys=True))

    @property
    def done(self) -> bool:
        return (self.folder / DONE_FILE).is_file()

    def chunk_files(self) -> list[tuple[int, int, Path]]:
        """(first row, rows, path) of the complete chunks, in order; a gap between them is an error."""
        found = []
        for p in self.folder.glob("chunk_*.parquet"):
            first, rows = p.stem[len("chunk_") :].split("+")
            found.append((int(first), int(rows), p))
        found.sort()
        expected = 0
        for first, rows, p in found:
            if first != expected:
                raise ExtractError(
                    f"{p}: chunk starts at row {first} but the chunks before end at row {expected} "
                    f"(work folder damaged; pass resume=False)"
                )
            expected = first + rows
        return found

    def rows_done(self) -> int:
        chunks = self.chunk_files()
        return chunks[-1][0] + chunks[-1][1] if chunks else 0

    def last_frame_index(self) -> int | None:
        chunks = self.chunk_files()
        if not chunks:
            return None
        return int(pd.read_parquet(chunks[-1][2], columns=["frame"])["frame"].iloc[-1])

    def write_chunk(self, table: pd.DataFrame, first: int, rows: int) -> None:
        path = self.folder / f"chunk_{first:08d}+{rows:05d}.parquet"
        try:
            with atomic_file(path) as tmp:
                table.to_parquet(tmp, index=False)
        except OSError as e:  # e.g. disk full: name the chunk; the chunks before it stay, for a resume
            raise OSError(
                e.errno,
                f"could not be written ({e.strerror or e}); the extraction resumes from "
                f"the chunks before it when re-run",
                str(path),
            ) from e

    def restart(self) -> None:
        """Discard the chunks and thumbnails (a pass that cannot be resumed starts again)."""
        for _, _, p in self.chunk_files():
            p.unlink()
        for p in self.thumbs().values():
            p.unlink()

    def mark_done(self, rows: int) -> None:
        write_text_atomic(self.folder / DONE_FILE, json.dumps({"rows": rows}))

    def load(self) -> pd.DataFrame:
        chunks = self.chunk_files()
        if not chunks:
            raise ExtractError(f"{self.folder}: the recording has no frames")
        return pd.concat([pd.read_parquet(p) for _, _, p in chunks], ignore_index=True)

    def thumb_path(self, row: int) -> Path:
        return self.folder / "thumbs" / f"row_{row:08d}.png"

    def thumbs(self) -> dict[int, Path]:
        return {int(p.stem[4:]): p for p in (self.folder / "thumbs").glob("row_*.png")}


def _atomic_imwrite(path: Path, image: np.ndarray) -> None:
    with atomic_file(path) as tmp:  # the temporary keeps the suffix: cv2 picks the format from it
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"{path}: OpenCV could not write the image")


def _chunk_table(buffer: list[dict], pieces: list[str], hands: bool = False) -> pd.DataFrame:
    """One row per person (person -1 for a frame without people); frame-level values repeat. With
    `hands` each person's 18 joints are followed by the 42 hand points (hx., hy., hc. columns)."""
    counts = np.array([max(1, len(b["people"])) for b in buffer])
    n = int(counts.sum())
    kp = np.full((n, _J + (len(HAND_JOINTS) if hands else 0), 3), np.nan)
    dp = np.full((n, _J), np.nan, dtype=np.float32)
    person = np.full(n, -1, dtype=np.int16)
    pos = 0
    for b, c in zip(buffer, counts, strict=False):
        p = len(b["people"])
        if p:
            kp[pos : pos + p], dp[pos : pos + p], person[pos : pos + p] = b["people"], b["depth"], np.arange(p)
        pos += c
    frames = [b["frame"] for b in buffer]
    rep = lambda values, dtype=None: np.repeat(np.asarray(values, dtype=dtype), counts)  # noqa: E731
    data = {
        "row": rep([b["row"] for b in buffer], np.int64),
        "frame": rep([f.index for f in frames], np.int64),
        "time": rep([f.time for f in frames], np.float64),
        "depth_time": rep([np.nan if f.depth_time is None else f.depth_time for f in frames], np.float64),
        "person": person,
        "color_w": rep([f.color.shape[1] for f in frames], np.int32),
        "color_h": rep([f.color.shape[0] for f in frames], np.int32),
        "depth_w": rep([0 if f.depth is None else f.depth.shape[1] for f in frames], np.int32),
        "depth_h": rep([0 if f.depth is None else f.depth.shape[0] for f in frames], np.int32),
    }
    body, hand = kp[:, :_J], kp[:, _J:]
    for names, values in ((_X, body[..., 0]), (_Y, body[..., 1]), (_C, body[..., 2]), (_D, dp)):
        data.update(zip(names, values.astype(np.float32).T, strict=True))
    if hands:
        for names, values in ((_HX, hand[..., 0]), (_HY, hand[..., 1]), (_HC, hand[..., 2])):
            data.update(zip(names, values.astype(np.float32).T, strict=True))
    scores = np.stack([b["scores"] for b in buffer]) if pieces else np.zeros((len(buffer), 0))
    for k, piece in enumerate(pieces if scores.shape[1] else []):
        data[f"score.{piece}"] = rep(scores[:, k], np.float32)
    data["detections"] = rep(
        [
            json.dumps([[d.label, round(float(d.score), 6), *[round(float(v), 2) for v in d.box]] for d in b["dets"]])
            for b in buffer
        ],
        object,
    )
    return pd.DataFrame(data)

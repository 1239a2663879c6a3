"""Reading a recording: `RecordingReader`, which validates the structure on opening, reports a torn
tail of an incomplete recording and decodes and checks each frame when it is read (recording.py's
module docstring: "Reading an incomplete recording")."""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from ..core.camera import CameraModel, CameraModelError
from ..core.interfaces import Frame
from .recording_format import (
    _JPEG_END,
    _PNG_END,
    _TAIL_CHECK,
    CAMERA,
    COLOR_DIR,
    COMPLETE,
    CSV_COLUMNS,
    DEPTH_DIR,
    FRAMES,
    META,
    RecordingError,
    RecordingMeta,
    _read_json,
    frame_file,
)


def _truncation(path: Path, k: int, ext: str, tail: bytes, size: int) -> str | None:
    """A frame file that does not end as a complete JPEG/PNG does was cut short (a torn write)."""
    if tail.endswith(_JPEG_END if ext == "jpg" else _PNG_END):
        return None
    return f"{path} (frame {k}): truncated ({size} bytes, no {'JPEG end marker' if ext == 'jpg' else 'PNG IEND chunk'})"


# ----------------------------------------------------------------------------- reading


class RecordingReader:
    """A recording folder opened for reading: ``len(r)``, ``r[i] -> Frame``, ``for frame in r``.

    Opening validates the structure (meta.json, camera.json, frames.csv, the frame files present)
    and, for an incomplete recording, drops and reports a torn tail (``issues``). Images are
    decoded when read; errors name the file and the frame.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_dir():
            raise RecordingError(f"{self.path}: recording folder not found")
        self.meta = RecordingMeta.from_file(self.path / META)
        self.camera = self._read_camera()
        self.issues: list[str] = []
        self.completion: dict | None = _read_json(self.path / COMPLETE) if (self.path / COMPLETE).is_file() else None
        self.complete = self.completion is not None
        self.stopped_early = bool(self.completion and self.completion.get("stopped_early"))
        self._color_ext = self.meta.color_format
        self._has_depth = self.meta.depth_size is not None
        table = self._read_frames_csv()
        if len(table["index"]) and self.meta.color_size is None:
            raise RecordingError(
                f"{self.path / META}: key 'color_size' is null but {FRAMES} lists "
                f"{len(table['index'])} frames (the writer sets it at the first frame)"
            )
        n = self._check_files(len(table["index"]))
        self._table = {k: v[:n] for k, v in table.items()}
        if self.complete and self.completion.get("frames") != n:
            raise RecordingError(
                f"{self.path / COMPLETE}: says {self.completion.get('frames')} frames but {FRAMES} lists {n}"
            )

    # -- structure ---------------------------------------------------------------------------
    def _read_camera(self) -> CameraModel | None:
        path = self.path / CAMERA
        if not path.is_file():
            return None  # the recorder died before its first frame
        try:
            return CameraModel.from_dict(_read_json(path))
        except CameraModelError as e:
            raise RecordingError(f"{path}: {e}") from e

    def _torn(self, message: str) -> None:
        """A problem that an interrupted recording explains: fatal if the recording claims completeness."""
        if self.complete:
            raise RecordingError(message)
        self.issues.append(message)

    def _read_frames_csv(self) -> dict[str, np.ndarray]:
        path = self.path / FRAMES
        try:
            text = path.read_bytes().decode("ascii", errors="replace")
        except FileNotFoundError as e:
            raise RecordingError(f"{path}: missing") from e
        lines = text.split("\n")
        if lines and lines[-1] == "":
            lines.pop()
        elif lines:
            lines.pop()  # a last line without its newline: the write was cut off
            if len(lines) == 0:
                raise RecordingError(f"{path}: line 1 (the header) is incomplete")
            self._torn(f"{path}: line {len(lines) + 1} (frame {len(lines) - 1}) is cut off (torn write); ignored")
        if not lines or lines[0].strip() != ",".join(CSV_COLUMNS):
            raise RecordingError(
                f"{path}: line 1 must be the header {','.join(CSV_COLUMNS)!r}, got {(lines[0] if lines else '')!r}"
            )
        rows = lines[1:]
        n = len(rows)
        index = np.empty(n, np.int64)
        source = np.empty(n, np.int64)
        times = np.empty(n, np.float64)
        depth_times = np.full(n, np.nan)
        wall = np.empty(n, np.float64)
        for k, line in enumerate(rows):
            where = f"{path}: line {k + 2} (frame {k})"
            parts = line.split(",")
            if len(parts) != len(CSV_COLUMNS):
                if k == n - 1 and not self.complete:
                    self._torn(f"{where}: has {len(parts)} fields, not {len(CSV_COLUMNS)} (torn write); ignored")
                    n -= 1
                    break
                raise RecordingError(f"{where}: has {len(parts)} fields, expected {len(CSV_COLUMNS)} ({line!r})")
            try:
                index[k], source[k] = int(parts[0]), int(parts[1])
                times[k], wall[k] = float(parts[2]), float(parts[4])
                if parts[3]:
                    depth_times[k] = float(parts[3])
            except ValueError as e:
                raise RecordingError(f"{where}: not numbers ({line!r})") from e
            if index[k] != k:
                raise RecordingError(f"{where}: index is {index[k]}, expected {k} (lines out of order or missing)")
            if not math.isfinite(times[k]):
                raise RecordingError(f"{where}: time {parts[2]!r} is not a finite number")
        table = {
            "index": index[:n],
            "source_index": source[:n],
            "time": times[:n],
            "depth_time": depth_times[:n],
            "wall_time": wall[:n],
        }
        self._check_timestamps(path, table)
        return table

    @staticmethod
    def _check_timestamps(path: Path, table: dict[str, np.ndarray]) -> None:
        t, d, s = table["time"], table["depth_time"], table["source_index"]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise RecordingError(
                f"{path}: line {k + 2} (frame {k}): time {t[k]:.6f} s is not after the previous "
                f"frame's {t[k - 1]:.6f} s (timestamps must increase)"
            )
        valid = np.flatnonzero(~np.isnan(d))
        back = np.flatnonzero(np.diff(d[valid]) < 0)
        if back.size:
            k = int(valid[back[0] + 1])
            raise RecordingError(
                f"{path}: line {k + 2} (frame {k}): depth time {d[k]:.6f} s goes back from {d[valid[back[0]]]:.6f} s"
            )
        bad = np.flatnonzero(np.diff(s) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise RecordingError(f"{path}: line {k + 2} (frame {k}): source_index {s[k]} does not follow {s[k - 1]}")

    def _streams(self) -> list[tuple[str, str]]:
        return [(COLOR_DIR, self._color_ext)] + ([(DEPTH_DIR, "png")] if self._has_depth else [])

    def _check_files(self, n: int) -> int:
        """Compare the frame files on disk with frames.csv; returns the number of usable frames."""
        for folder, ext in self._streams():
            d = self.path / folder
            present: set[int] = set()
            if d.is_dir():
                for entry in os.scandir(d):
                    stem, dot, suffix = entry.name.partition(".")
                    if entry.name.startswith("."):
                        self.issues.append(
                            f"{d / entry.name}: left-over temporary file of an interrupted write; ignored"
                        )
                    elif suffix == ext and stem.isdigit():
                        present.add(int(stem))
                    else:
                        self.issues.append(f"{d / entry.name}: not a frame file of this recording; ignored")
            elif n:
                raise RecordingError(f"{d}: missing, but {FRAMES} lists {n} frames")
            extra = sorted(k for k in present if k >= n)
            if extra and self.complete:
                raise RecordingError(
                    f"{d}: holds {len(present)} frame files but {FRAMES} lists {n} frames; "
                    f"{d / frame_file(extra[0], ext)} (frame {extra[0]}) has no line there"
                )
            if extra:
                self.issues.append(
                    f"{d}: {len(extra)} frame file(s) from {frame_file(extra[0], ext)} on have no "
                    f"line in {FRAMES} (frames in flight when the recorder stopped); ignored"
                )
            missing = [k for k in range(n) if k not in present]
            if missing:
                first = missing[0]
                torn_tail = missing == list(range(first, n)) and first >= n - _TAIL_CHECK
                if self.complete or not torn_tail:
                    raise RecordingError(
                        f"{d}: holds {n - len(missing)} of the {n} frames {FRAMES} lists; first "
                        f"missing: {d / frame_file(first, ext)} (frame {first})"
                    )
                self._torn(
                    f"{d / frame_file(first, ext)} (frame {first}): missing at the end of an interrupted "
                    f"recording; frames {first}..{n - 1} ignored"
                )
                n = first
        # Trailing frames whose files were cut short (only an interrupted recording may have them).
        if not self.complete:
            last_good = n
            for k in range(n - 1, max(n - 1 - _TAIL_CHECK, -1), -1):
                problem = next((p for p in (self._file_problem(k, f, e) for f, e in self._streams()) if p), None)
                if problem is None:
                    break
                self._torn(f"{problem}; ignored (the recording was interrupted)")
                last_good = k
            n = last_good
        return n

    def _file_problem(self, k: int, folder: str, ext: str) -> str | None:
        """Why frame ``k``'s file in ``folder`` is unusable (missing, cut short), else None; reads its end only."""
        path = self.path / folder / frame_file(k, ext)
        try:
            with open(path, "rb") as fh:
                size = fh.seek(0, os.SEEK_END)
                fh.seek(max(0, size - len(_PNG_END)))
                return _truncation(path, k, ext, fh.read(), size)
        except FileNotFoundError:
            return f"{path} (frame {k}): missing"

    # -- frames ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._table["index"])

    def _index(self, i: int) -> int:
        n = len(self)
        k = int(i) + n if int(i) < 0 else int(i)
        if not 0 <= k < n:
            raise IndexError(f"frame {i} out of range for a recording of {n} frames ({self.path})")
        return k

    def _decode(self, k: int, folder: str, ext: str) -> np.ndarray:
        path = self.path / folder / frame_file(k, ext)
        try:
            data = path.read_bytes()
        except FileNotFoundError as e:
            raise RecordingError(f"{path} (frame {k}): missing") from e
        problem = _truncation(path, k, ext, data[-len(_PNG_END) :], len(data))
        if problem:
            raise RecordingError(problem)
        is_depth = folder == DEPTH_DIR
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED if is_depth else cv2.IMREAD_COLOR)
        if img is None:
            raise RecordingError(f"{path} (frame {k}): unreadable, not a decodable {ext.upper()} image")
        want = self.meta.depth_size if is_depth else self.meta.color_size
        if [img.shape[1], img.shape[0]] != want or (is_depth and (img.dtype != np.uint16 or img.ndim != 2)):
            raise RecordingError(
                f"{path} (frame {k}): {img.dtype} image of {img.shape[1]}x{img.shape[0]}, expected "
                f"{'uint16 depth' if is_depth else 'uint8 colour'} of {want[0]}x{want[1]} "
                f"(meta.json)"
            )
        return img

    def color(self, i: int) -> np.ndarray:
        """Colour image of frame ``i`` (BGR uint8)."""
        return self._decode(self._index(i), COLOR_DIR, self._color_ext)

    def depth(self, i: int) -> np.ndarray | None:
        """Depth image of frame ``i`` (uint16 mm), None for a colour-only recording."""
        return self._decode(self._index(i), DEPTH_DIR, "png") if self._has_depth else None

    def __getitem__(self, i: int) -> Frame:
        k = self._index(i)
        d = self._table["depth_time"][k]
        return Frame(
            index=k,
            time=float(self._table["time"][k]),
            color=self.color(k),
            depth=self.depth(k),
            depth_time=None if np.isnan(d) else float(d),
        )

    def __iter__(self) -> Iterator[Frame]:
        return self.iter_frames()

    def iter_frames(self, start: int = 0, stop: int | None = None, prefetch: int = 4) -> Iterator[Frame]:
        """Frames ``start..stop-1`` in order, decoded ``prefetch`` frames ahead in a thread."""
        stop = len(self) if stop is None else min(int(stop), len(self))
        if prefetch <= 0:
            for k in range(start, stop):
                yield self[k]
            return
        with ThreadPoolExecutor(1, thread_name_prefix="recording-read") as pool:
            ahead: deque[Future] = deque()
            k = start
            while k < stop or ahead:
                while k < stop and len(ahead) < prefetch:
                    ahead.append(pool.submit(self.__getitem__, k))
                    k += 1
                yield ahead.popleft().result()

    @property
    def times(self) -> np.ndarray:
        """Colour timestamps (s) of every frame."""
        return self._table["time"].copy()

    def frames_table(self):
        """frames.csv as read (only the usable frames), as a pandas DataFrame."""
        import pandas as pd  # only here: keeps the recorder process light

        return pd.DataFrame(self._table)

    def validate(self) -> None:
        """Decode every frame; raises RecordingError naming the first bad file and frame."""
        for k in range(len(self)):
            for folder, ext in self._streams():
                self._decode(k, folder, ext)

    def summary(self) -> dict:
        """Frames, duration, achieved fps, dropped frames (source-number gaps), size, completeness."""
        n, t, s = len(self), self._table["time"], self._table["source_index"]
        duration = float(t[-1] - t[0]) if n > 1 else 0.0
        dt = np.diff(t)
        size = sum(
            e.stat().st_size for f, _ in self._streams() if (self.path / f).is_dir() for e in os.scandir(self.path / f)
        )
        return {
            "path": str(self.path),
            "frames": n,
            "duration_s": round(duration, 3),
            "fps_nominal": self.meta.fps,
            "fps_achieved": round((n - 1) / duration, 2) if duration > 0 else None,
            "dropped_frames": int(np.sum(np.maximum(np.diff(s) - 1, 0))) if n > 1 else 0,
            "max_gap_s": round(float(dt.max()), 4) if n > 1 else None,
            "color_size": self.meta.color_size,
            "depth_size": self.meta.depth_size,
            "registration": self.camera.registration if self.camera else None,
            "device": self.meta.device,
            "task": self.meta.task,
            "operator": self.meta.operator,
            "start_time": self.meta.start_time,
            "megabytes": round(size / 1e6, 2),
            "complete": self.complete,
            "stopped_early": self.stopped_early,
            "issues": len(self.issues),
        }

    def __repr__(self) -> str:
        state = "complete" if self.complete else "INCOMPLETE"
        return f"RecordingReader({str(self.path)!r}, {len(self)} frames, {state})"

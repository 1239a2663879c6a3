"""A recording: one RGB-D take as a folder that stays readable when the recorder crashes.

Layout (format ``har-recording/1``)::

    <recording>/meta.json       device, task, operator, nominal fps, start time, sizes, formats
    <recording>/camera.json     intrinsics and colour/depth registration (registration.CameraModel)
    <recording>/frames.csv      index,source_index,time,depth_time,wall_time - one line per frame
                                (times in s; wall_time = Unix time the writer received the frame)
    <recording>/color/000000.jpg   colour frame 0 (JPEG, or PNG with color_format="png")
    <recording>/depth/000000.png   depth frame 0: 16-bit PNG, millimetres, 0 = no measurement
    <recording>/complete.json   written last, only by a clean close: frame count and summary
    <recording>/.har_output.json   written first: marks the folder as a har_utils recording, so that
                                   `overwrite=True` replaces only such folders (core.outputs)

Documented choices:

- One file per frame and stream, not a video container. A container cut by a crash is often
  unreadable as a whole (its index is written at the end); a per-frame file is either complete or
  it is the one torn frame. Each file is written under a temporary dot-name and renamed into place
  (atomic on one file system), so a frame file is never half-written under its final name.
- JPEG colour by default (quality 95; one thread, quiet machine, colour with sensor noise sd 2-3:
  0.8 ms and 66 kB at 640x480, 6 ms and 410 kB at 1920x1080; q90 saves 20% of the time and half
  the bytes); PNG when colour must be lossless. Depth is always lossless PNG-16: `png_compression`
  1 with the "up" filter and zlib's RLE strategy by default (noisy ToF depth: 4 ms at 512x424,
  6 ms at 640x480, 17 ms at 1280x720, 39 ms at 1920x1080, ~60% of raw; other filters, strategies
  and levels 2, TIFF-LZW are no faster); 0 stores it uncompressed (~10x faster, 1.7x larger):
  the choice for registered 1920x1080 depth at 30 fps on two cores (124 MB/s of disk).
- Commit order: colour file, depth file, then the frame's line in frames.csv (flushed at once).
  A frame exists only once its line is there; frames.csv is append-only, so a crash can only
  leave its LAST line torn. Frame files without a line (frames in flight when the process died)
  are ignored. frames.csv is fsync'ed every `fsync_interval_s` and at close; frame files are not
  fsync'ed (too slow per frame), so a process crash loses nothing committed, a power cut may lose
  the last second.
- Encoding runs in `workers` threads, 2 by default (OpenCV releases the GIL while it encodes, so
  threads use both cores). Measured at 1920x1080 + 512x424 while rendering (bench_recording.py,
  load 6-8, three runs): 2 threads 25-31 frames/s encoded, 2 processes 16-28 (each 6 MB frame
  pickled across) and never ahead on encoding + rendering together; 3 threads encode no more than
  2 but slow the renderer by a third. Lines are still committed in frame order. At most `max_pending`
  frames wait (default: as many as fit in `max_pending_mb`, 256 MB, at most 64); beyond that
  `write` blocks, which a live source turns into dropped frames, counted, rather than unbounded
  memory. complete.json's ``streams`` gives per stream the bytes, the writer threads' CPU seconds
  and the store milliseconds per frame (mean, p50, p99). While two frames per worker (or half of a
  smaller queue) are waiting (`adaptive_compression`), depth frames are stored as uncompressed PNG
  (a valid PNG-16 all the same, ~10x cheaper), so a busy machine costs disk space before it costs
  frames; complete.json counts them (`depth_stored_uncompressed`).
- Timestamps: ``time`` (colour, seconds) must increase strictly from frame to frame;
  ``depth_time`` may repeat (a depth frame reused by two colour frames) but never go back.
  ``source_index`` is the source's frame number, so gaps are frames the source dropped.
- Ending. ``close()`` (or leaving the ``with`` block normally) writes complete.json. Ctrl-C
  (KeyboardInterrupt) inside the block = stopped by the user: the frames in flight are finished
  and the recording is complete with ``stopped_early: true``. Any other exception, or a killed
  process = a crash: not complete, but readable up to its last committed frame.
- Reading an incomplete recording ignores, and reports in ``RecordingReader.issues``, a torn last
  line of frames.csv, uncommitted frame files and trailing frames whose files are missing or
  truncated. Anything else out of order (count mismatches in the middle, timestamps going back, a
  complete recording with missing files) raises RecordingError naming the file and frame. Images
  are decoded and checked (truncation, size, dtype) when a frame is read; `validate()` reads all.
"""
from __future__ import annotations

import json
import math
import os
import threading
import time
from array import array
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterator, Mapping

import cv2
import numpy as np

from .. import __version__
from ..core.atomic import atomic_file, write_text_atomic
from ..core.camera import CameraModel, CameraModelError
from ..core.errors import HarError
from ..core.outputs import RECORDING, remove_output, write_marker
from ..core.interfaces import Frame

FORMAT = "har-recording/1"
META, CAMERA, FRAMES, COMPLETE = "meta.json", "camera.json", "frames.csv", "complete.json"
COLOR_DIR, DEPTH_DIR = "color", "depth"
CSV_COLUMNS = ("index", "source_index", "time", "depth_time", "wall_time")
COLOR_FORMATS = ("jpg", "png")
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"    # the IEND chunk every complete PNG ends with
_JPEG_END = b"\xff\xd9"                          # JPEG end-of-image marker
_TAIL_CHECK = 64                                 # trailing frames inspected for torn files on open


class RecordingError(HarError, ValueError):
    """A recording folder is malformed or a frame cannot be read; the message names file and frame."""


def frame_file(index: int, ext: str) -> str:
    """File name of frame ``index`` in color/ or depth/ (6 digits, more beyond a million frames)."""
    return f"{index:06d}.{ext}"


# ----------------------------------------------------------------------------- metadata

@dataclass
class RecordingMeta:
    """What meta.json holds. Pass the first five when recording; the writer fills in the rest."""
    device: str = "unknown"
    task: str | None = None
    operator: str | None = None
    fps: float | None = None             # the source's nominal frame rate
    notes: str = ""
    source: str | None = None            # how the source was opened (an open_source spec)
    start_time: str | None = None        # ISO 8601 UTC when the writer opened the folder
    color_size: list[int] | None = None  # [width, height], known from the first frame
    depth_size: list[int] | None = None  # None for a colour-only recording
    color_format: str = "jpg"
    jpeg_quality: int | None = None
    depth_format: str = "png16-mm"
    extra: dict = field(default_factory=dict)
    writer: str = f"har_utils {__version__}"
    format: str = FORMAT

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def coerce(cls, meta: "RecordingMeta | Mapping | None") -> "RecordingMeta":
        """A RecordingMeta from itself, a mapping of its fields (unknown keys go to ``extra``) or None."""
        if meta is None:
            return cls()
        if isinstance(meta, RecordingMeta):
            return replace(meta)
        if not isinstance(meta, Mapping):
            raise TypeError(f"meta must be a RecordingMeta or a mapping, got {type(meta).__name__}")
        names = {f.name for f in fields(cls)}
        known = {k: v for k, v in meta.items() if k in names}
        extra = {**dict(known.pop("extra", {}) or {}), **{k: v for k, v in meta.items() if k not in names}}
        return cls(**known, extra=extra)

    @classmethod
    def from_file(cls, path: Path) -> "RecordingMeta":
        d = _read_json(path)
        if d.get("format") != FORMAT:
            raise RecordingError(f"{path}: key 'format' is {d.get('format')!r}, expected {FORMAT!r} "
                                 f"(not a har_utils recording?)")
        checks = {"device": str, "notes": str, "color_format": str, "depth_format": str, "extra": dict}
        for key, kind in checks.items():
            if key in d and not isinstance(d[key], kind):
                raise RecordingError(f"{path}: key {key!r} must be a {kind.__name__}, got {d[key]!r}")
        if d.get("color_format", "jpg") not in COLOR_FORMATS:
            raise RecordingError(f"{path}: key 'color_format' is {d.get('color_format')!r}, expected one of "
                                 f"{COLOR_FORMATS}")
        for key in ("color_size", "depth_size"):
            v = d.get(key)
            if v is not None and not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and x > 0 for x in v)):
                raise RecordingError(f"{path}: key {key!r} must be [width, height] in pixels or null, got {v!r}")
        fps = d.get("fps")
        if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float)) or not fps > 0):
            raise RecordingError(f"{path}: key 'fps' must be a positive number or null, got {fps!r}")
        return cls.coerce(d)


def _read_json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise RecordingError(f"{path}: missing (not a recording folder, or the recorder died before its "
                             f"first write)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RecordingError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(d, dict):
        raise RecordingError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


def _write_json(path: Path, obj: dict) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:          # e.g. Windows cannot open a directory; rename durability is then the OS's
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- writing

@dataclass
class _Job:
    index: int
    line: str
    source_index: int
    time: float
    future: Future | None = None


class RecordingWriter:
    """Write frames into a new recording folder (module docstring: format and crash behaviour).

    ``with RecordingWriter(path, {"task": "ech", "operator": "op1"}, camera=source.camera) as w:
    w.write(frame)``. `camera` (registration.CameraModel) is written to camera.json; without one,
    camera.json records the sizes and the "resize" registration.
    """

    def __init__(self, path: str | os.PathLike, meta: RecordingMeta | Mapping | None = None,
                 camera: CameraModel | None = None, *, color_format: str = "jpg", jpeg_quality: int = 95,
                 png_compression: int = 1, workers: int = 2, max_pending: int | None = None,
                 max_pending_mb: float = 256.0, overwrite: bool = False, fsync_interval_s: float = 1.0,
                 adaptive_compression: bool = True):
        if color_format not in COLOR_FORMATS:
            raise ValueError(f"color_format must be one of {COLOR_FORMATS}, got {color_format!r}")
        if not 0 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must lie in 0..100, got {jpeg_quality}")
        if not 0 <= int(png_compression) <= 9:
            raise ValueError(f"png_compression must lie in 0..9, got {png_compression}")
        if workers < 0 or (max_pending is not None and max_pending < 1) or not max_pending_mb > 0:
            raise ValueError(f"need workers >= 0, max_pending >= 1 (or None) and max_pending_mb > 0, got {workers}, "
                             f"{max_pending}, {max_pending_mb}")
        self.path = Path(path)
        self._prepare_folder(overwrite)
        self.meta = replace(RecordingMeta.coerce(meta), color_format=color_format,
                            jpeg_quality=int(jpeg_quality) if color_format == "jpg" else None,
                            start_time=datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                            color_size=None, depth_size=None, format=FORMAT)
        self.camera = camera
        self._color_params = ([cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if color_format == "jpg" else
                              [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)])
        # The "up" filter with zlib's run-length strategy: on noisy ToF depth as small as zlib's default
        # with adaptive filters, at a third of the time (~10 ms for 640x480, measured).
        self._depth_params = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression), cv2.IMWRITE_PNG_FILTER,
                              cv2.IMWRITE_PNG_FILTER_UP if png_compression else cv2.IMWRITE_PNG_FILTER_NONE,
                              cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
        self._depth_params_stored = [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
        self._adaptive = bool(adaptive_compression)
        self.stored_frames = 0                  # depth frames stored uncompressed because the writer was behind
        _write_json(self.path / META, self.meta.to_dict())
        self._csv = open(self.path / FRAMES, "w", encoding="ascii", newline="\n")
        self._csv.write(",".join(CSV_COLUMNS) + "\n")
        self._csv.flush()
        self._fsync_interval = float(fsync_interval_s)
        self._last_fsync = time.monotonic()
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="recording") if workers else None
        self._workers = int(workers)
        self._max_pending = None if max_pending is None else int(max_pending)    # None: set by the first frame
        self._max_pending_mb = float(max_pending_mb)
        self._slots: threading.BoundedSemaphore | None = None
        self._lock = threading.Lock()
        self._pending: deque[_Job] = deque()
        self._error: BaseException | None = None
        self._closed = False
        self._next = 0                          # recording index of the next frame
        self._last: tuple[int, float, float | None] | None = None   # source index, time, depth time
        self.committed = 0
        self.bytes_written = 0
        self.dropped = 0                        # gaps in the source's frame numbers
        self._first_time: float | None = None
        self._last_committed_time: float | None = None
        self._store_seconds = 0.0
        # Per stream: store (encode + write) milliseconds of every committed frame, CPU seconds, bytes.
        self._stream_ms: dict[str, array] = {COLOR_DIR: array("f"), DEPTH_DIR: array("f")}
        self._stream_cpu = {COLOR_DIR: 0.0, DEPTH_DIR: 0.0}
        self._stream_bytes = {COLOR_DIR: 0, DEPTH_DIR: 0}

    def _prepare_folder(self, overwrite: bool) -> None:
        p = self.path
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            if not overwrite:
                raise FileExistsError(f"{p} exists and is not empty; pass overwrite=True to replace a recording")
            remove_output(p, RECORDING)   # only a recording har_utils wrote (core.outputs), else a clear refusal
        p.mkdir(parents=True, exist_ok=True)
        write_marker(p, RECORDING)

    # -- public API -----------------------------------------------------------------------
    @property
    def max_pending(self) -> int | None:
        """Frames that may be in flight before `write` blocks (None until the first frame sets it)."""
        return self._max_pending

    @property
    def queued(self) -> int:
        """Frames accepted by `write` so far (committed or in flight)."""
        return self._next

    def write(self, frame: Frame) -> int:
        """Queue ``frame`` for writing; returns its index in the recording. Blocks while
        ``max_pending`` frames are in flight; raises RecordingError if an earlier frame failed."""
        if self._closed:
            raise RecordingError(f"{self.path}: the writer is closed")
        self._raise_error()
        color, depth, dropped = self._check(frame)
        if self._pool is not None:     # copies: the source may reuse its buffers for the next frame
            color, depth = color.copy(), None if depth is None else depth.copy()
        if self._slots is None:
            self._slots = threading.BoundedSemaphore(self._max_pending)
            # "Behind": more frames waiting than two per worker (or half a small queue). Not half of the deep
            # queue: the writer should turn cheap long before the queue is full and frames drop.
            self._behind = max(1, min(self._max_pending // 2, 2 * max(1, self._workers)))
        self._slots.acquire()
        i = self._next
        depth_time = "" if frame.depth_time is None else f"{float(frame.depth_time):.6f}"
        job = _Job(i, f"{i},{int(frame.index)},{float(frame.time):.6f},{depth_time},{time.time():.6f}\n",
                   int(frame.index), float(frame.time))
        with self._lock:
            # Falling behind (self._behind frames waiting): store this depth frame uncompressed, ~10x cheaper.
            behind = self._adaptive and self._pool is not None and len(self._pending) >= self._behind
            self._pending.append(job)
        self.stored_frames += behind and depth is not None
        self._next += 1
        self._last = (int(frame.index), float(frame.time), frame.depth_time)
        self.dropped += dropped
        job.future = (self._pool.submit(self._store, i, color, depth, behind) if self._pool else
                      _run_now(self._store, i, color, depth, False))
        job.future.add_done_callback(self._on_done)
        if self._pool is None:
            self._raise_error()
        return i

    def close(self, stopped_early: bool = False, reason: str | None = None) -> dict:
        """Finish the frames in flight and mark the recording complete; returns complete.json's content."""
        if self._closed:
            return _read_json(self.path / COMPLETE) if (self.path / COMPLETE).is_file() else {}
        self._finish()
        if self._error is not None:
            raise RecordingError(f"{self.path}: not marked complete because {self._error}") from self._error
        summary = self.summary(stopped_early, reason)
        _write_json(self.path / COMPLETE, summary)
        _fsync_dir(self.path)
        return summary

    def abort(self) -> None:
        """End without marking complete (a crash): the frames already on disk stay readable."""
        if not self._closed:
            self._finish()

    def summary(self, stopped_early: bool = False, reason: str | None = None) -> dict:
        n = self.committed
        duration = (self._last_committed_time - self._first_time) if n > 1 else 0.0
        return {"format": FORMAT, "frames": n, "stopped_early": bool(stopped_early), "reason": reason,
                "end_time": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
                "duration_s": round(duration, 6), "fps_achieved": round((n - 1) / duration, 3) if duration > 0 else None,
                "dropped_frames": int(self.dropped), "bytes": int(self.bytes_written),
                "depth_stored_uncompressed": int(self.stored_frames),
                "mean_store_ms": round(1000 * self._store_seconds / n, 3) if n else None,
                "max_pending": self._max_pending, "streams": self.stream_stats()}

    def stream_stats(self) -> dict:
        """Per stream (color, depth) of the committed frames: bytes, CPU seconds of the writer threads,
        and store (encode + write) milliseconds per frame: mean, median and 99th percentile."""
        out = {}
        for name, ms in self._stream_ms.items():
            if len(ms):
                v = np.frombuffer(ms, np.float32)
                out[name] = {"frames": len(ms), "bytes": int(self._stream_bytes[name]),
                             "cpu_s": round(self._stream_cpu[name], 3), "ms_mean": round(float(v.mean()), 3),
                             "ms_p50": round(float(np.percentile(v, 50)), 3),
                             "ms_p99": round(float(np.percentile(v, 99)), 3)}
        return out

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close(stopped_early=True, reason="KeyboardInterrupt")
        else:
            self.abort()
        return False

    # -- internals --------------------------------------------------------------------------
    def _check(self, frame: Frame) -> tuple[np.ndarray, np.ndarray | None, int]:
        """The frame's arrays and the source frames dropped before it; ValueError naming a bad frame."""
        i = self._next
        color, depth = frame.color, frame.depth
        if not (isinstance(color, np.ndarray) and color.dtype == np.uint8 and color.ndim == 3 and color.shape[2] == 3):
            raise ValueError(f"frame {i} (source frame {frame.index}): colour must be a (H, W, 3) uint8 BGR "
                             f"array, got {getattr(color, 'dtype', type(color).__name__)} {getattr(color, 'shape', '')}")
        if depth is not None and not (isinstance(depth, np.ndarray) and depth.dtype == np.uint16 and depth.ndim == 2):
            raise ValueError(f"frame {i} (source frame {frame.index}): depth must be a (H, W) uint16 array of "
                             f"millimetres, got {getattr(depth, 'dtype', type(depth).__name__)} "
                             f"{getattr(depth, 'shape', '')}")
        if not math.isfinite(frame.time) or (frame.depth_time is not None and not math.isfinite(frame.depth_time)):
            raise ValueError(f"frame {i} (source frame {frame.index}): timestamps must be finite, got "
                             f"time={frame.time}, depth_time={frame.depth_time}")
        color_size = [int(color.shape[1]), int(color.shape[0])]
        depth_size = None if depth is None else [int(depth.shape[1]), int(depth.shape[0])]
        if self._last is None:
            self._start(frame, color_size, depth_size)
            return color, depth, 0
        if color_size != self.meta.color_size or depth_size != self.meta.depth_size:
            raise ValueError(f"frame {i} (source frame {frame.index}): colour {color_size} / depth {depth_size} "
                             f"differ from the recording's {self.meta.color_size} / {self.meta.depth_size}")
        last_index, last_time, last_depth_time = self._last
        if frame.index <= last_index:
            raise ValueError(f"frame {i}: source frame number {frame.index} does not follow {last_index}")
        if frame.time <= last_time:
            raise ValueError(f"frame {i} (source frame {frame.index}): time {frame.time:.6f} s is not after "
                             f"the previous frame's {last_time:.6f} s")
        if frame.depth_time is not None and last_depth_time is not None and frame.depth_time < last_depth_time:
            raise ValueError(f"frame {i} (source frame {frame.index}): depth time {frame.depth_time:.6f} s "
                             f"goes back from {last_depth_time:.6f} s")
        return color, depth, int(frame.index) - last_index - 1

    def _start(self, frame: Frame, color_size: list[int], depth_size: list[int] | None) -> None:
        """At the first frame: the sizes go into meta.json, the camera model into camera.json."""
        cam = self.camera or CameraModel(registration="resize", source="unknown")
        for name, intr, size in (("colour", cam.color, color_size), ("depth", cam.depth, depth_size)):
            if intr is not None and size is not None and list(intr.size) != size:
                raise ValueError(f"frame 0: the camera model's {name} intrinsics are {intr.width}x{intr.height} but "
                                 f"the frame's {name} image is {size[0]}x{size[1]}")
        self.meta.color_size, self.meta.depth_size = color_size, depth_size
        if self._max_pending is None:
            # Bound the queue by memory, not frames: 256 MB hold 55 frames of 1280x720 RGB-D, 38 of 1920x1080
            # colour + 512x424 depth, 24 with 1920x1080 depth. At most 64 (2 s at 30 fps; 98 MB of 640x480):
            # a crash loses the frames in flight, and close() has to finish them.
            frame_bytes = 3 * color_size[0] * color_size[1] + (2 * depth_size[0] * depth_size[1] if depth_size else 0)
            self._max_pending = int(min(64, max(4, self._max_pending_mb * 1e6 // frame_bytes)))
        self._first_time = float(frame.time)
        (self.path / COLOR_DIR).mkdir(exist_ok=True)
        if depth_size is not None:
            (self.path / DEPTH_DIR).mkdir(exist_ok=True)
        _write_json(self.path / CAMERA, cam.to_dict())
        _write_json(self.path / META, self.meta.to_dict())

    def _store(self, i: int, color: np.ndarray, depth: np.ndarray | None,
               stored: bool) -> list[tuple[str, int, float, float]]:
        """Encode and write one frame's files (in a worker thread); per file (stream, bytes, seconds, CPU seconds
        of this thread: cv2 encodes in the calling thread, so thread_time is the file's own cost)."""
        jobs = [(COLOR_DIR, frame_file(i, self.meta.color_format), color, self._color_params)]
        if depth is not None:
            jobs.append((DEPTH_DIR, frame_file(i, "png"), depth,
                         self._depth_params_stored if stored else self._depth_params))
        out = []
        for stream, name, image, params in jobs:
            t0, c0 = time.perf_counter(), time.thread_time()
            nbytes = _write_image(self.path / stream / name, image, params)
            out.append((stream, nbytes, time.perf_counter() - t0, time.thread_time() - c0))
        return out

    def _on_done(self, _future: Future) -> None:
        """Commit every finished frame at the head of the queue, in frame order."""
        with self._lock:
            while self._pending and self._pending[0].future is not None and self._pending[0].future.done():
                job = self._pending.popleft()
                exc = job.future.exception()
                if exc is not None and self._error is None:
                    self._error = RecordingError(f"writing frame {job.index} failed: {exc!r}")
                if self._error is None:
                    self._csv.write(job.line)
                    self._csv.flush()
                    self.committed += 1
                    for stream, nbytes, seconds, cpu in job.future.result():
                        self.bytes_written += nbytes
                        self._store_seconds += seconds
                        self._stream_ms[stream].append(1000 * seconds)
                        self._stream_cpu[stream] += cpu
                        self._stream_bytes[stream] += nbytes
                    self._last_committed_time = job.time
                    if time.monotonic() - self._last_fsync >= self._fsync_interval:
                        os.fsync(self._csv.fileno())
                        self._last_fsync = time.monotonic()
                self._slots.release()

    def _raise_error(self) -> None:
        if self._error is not None:
            raise RecordingError(f"{self.path}: {self._error}") from self._error

    def _finish(self) -> None:
        self._closed = True
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        with self._lock:
            self._csv.flush()
            os.fsync(self._csv.fileno())
            self._csv.close()


def _truncation(path: Path, k: int, ext: str, tail: bytes, size: int) -> str | None:
    """A frame file that does not end as a complete JPEG/PNG does was cut short (a torn write)."""
    if tail.endswith(_JPEG_END if ext == "jpg" else _PNG_END):
        return None
    return f"{path} (frame {k}): truncated ({size} bytes, no {'JPEG end marker' if ext == 'jpg' else 'PNG IEND chunk'})"


def _run_now(fn, *args) -> Future:
    """``fn(*args)`` run in this thread, as a finished Future (the writer without worker threads)."""
    future: Future = Future()
    try:
        future.set_result(fn(*args))
    except Exception as e:      # reported through the future, like a worker thread's failure
        future.set_exception(e)
    return future


def _write_image(path: Path, image: np.ndarray, params: list[int]) -> int:
    ok, buf = cv2.imencode(path.suffix, image, params)
    if not ok:
        raise RecordingError(f"{path}: OpenCV could not encode the image")
    with atomic_file(path) as tmp:
        buf.tofile(tmp)
    return int(buf.size)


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
            raise RecordingError(f"{self.path / META}: key 'color_size' is null but {FRAMES} lists "
                                 f"{len(table['index'])} frames (the writer sets it at the first frame)")
        n = self._check_files(len(table["index"]))
        self._table = {k: v[:n] for k, v in table.items()}
        if self.complete and self.completion.get("frames") != n:
            raise RecordingError(f"{self.path / COMPLETE}: says {self.completion.get('frames')} frames but "
                                 f"{FRAMES} lists {n}")

    # -- structure ---------------------------------------------------------------------------
    def _read_camera(self) -> CameraModel | None:
        path = self.path / CAMERA
        if not path.is_file():
            return None               # the recorder died before its first frame
        try:
            return CameraModel.from_dict(_read_json(path))
        except CameraModelError as e:
            raise RecordingError(f"{path}: {e}") from None

    def _torn(self, message: str) -> None:
        """A problem that an interrupted recording explains: fatal if the recording claims completeness."""
        if self.complete:
            raise RecordingError(message)
        self.issues.append(message)

    def _read_frames_csv(self) -> dict[str, np.ndarray]:
        path = self.path / FRAMES
        try:
            text = path.read_bytes().decode("ascii", errors="replace")
        except FileNotFoundError:
            raise RecordingError(f"{path}: missing") from None
        lines = text.split("\n")
        if lines and lines[-1] == "":
            lines.pop()
        elif lines:
            lines.pop()                 # a last line without its newline: the write was cut off
            if len(lines) == 0:
                raise RecordingError(f"{path}: line 1 (the header) is incomplete")
            self._torn(f"{path}: line {len(lines) + 1} (frame {len(lines) - 1}) is cut off (torn write); ignored")
        if not lines or lines[0].strip() != ",".join(CSV_COLUMNS):
            raise RecordingError(f"{path}: line 1 must be the header {','.join(CSV_COLUMNS)!r}, got "
                                 f"{(lines[0] if lines else '')!r}")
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
            except ValueError:
                raise RecordingError(f"{where}: not numbers ({line!r})") from None
            if index[k] != k:
                raise RecordingError(f"{where}: index is {index[k]}, expected {k} (lines out of order or missing)")
            if not math.isfinite(times[k]):
                raise RecordingError(f"{where}: time {parts[2]!r} is not a finite number")
        table = {"index": index[:n], "source_index": source[:n], "time": times[:n], "depth_time": depth_times[:n],
                 "wall_time": wall[:n]}
        self._check_timestamps(path, table)
        return table

    @staticmethod
    def _check_timestamps(path: Path, table: dict[str, np.ndarray]) -> None:
        t, d, s = table["time"], table["depth_time"], table["source_index"]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise RecordingError(f"{path}: line {k + 2} (frame {k}): time {t[k]:.6f} s is not after the previous "
                                 f"frame's {t[k - 1]:.6f} s (timestamps must increase)")
        valid = np.flatnonzero(~np.isnan(d))
        back = np.flatnonzero(np.diff(d[valid]) < 0)
        if back.size:
            k = int(valid[back[0] + 1])
            raise RecordingError(f"{path}: line {k + 2} (frame {k}): depth time {d[k]:.6f} s goes back from "
                                 f"{d[valid[back[0]]]:.6f} s")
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
                        self.issues.append(f"{d / entry.name}: left-over temporary file of an interrupted write; "
                                           f"ignored")
                    elif suffix == ext and stem.isdigit():
                        present.add(int(stem))
                    else:
                        self.issues.append(f"{d / entry.name}: not a frame file of this recording; ignored")
            elif n:
                raise RecordingError(f"{d}: missing, but {FRAMES} lists {n} frames")
            extra = sorted(k for k in present if k >= n)
            if extra and self.complete:
                raise RecordingError(f"{d}: holds {len(present)} frame files but {FRAMES} lists {n} frames; "
                                     f"{d / frame_file(extra[0], ext)} (frame {extra[0]}) has no line there")
            if extra:
                self.issues.append(f"{d}: {len(extra)} frame file(s) from {frame_file(extra[0], ext)} on have no "
                                   f"line in {FRAMES} (frames in flight when the recorder stopped); ignored")
            missing = [k for k in range(n) if k not in present]
            if missing:
                first = missing[0]
                torn_tail = missing == list(range(first, n)) and first >= n - _TAIL_CHECK
                if self.complete or not torn_tail:
                    raise RecordingError(f"{d}: holds {n - len(missing)} of the {n} frames {FRAMES} lists; first "
                                         f"missing: {d / frame_file(first, ext)} (frame {first})")
                self._torn(f"{d / frame_file(first, ext)} (frame {first}): missing at the end of an interrupted "
                           f"recording; frames {first}..{n - 1} ignored")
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
        except FileNotFoundError:
            raise RecordingError(f"{path} (frame {k}): missing") from None
        problem = _truncation(path, k, ext, data[-len(_PNG_END):], len(data))
        if problem:
            raise RecordingError(problem)
        is_depth = folder == DEPTH_DIR
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED if is_depth else cv2.IMREAD_COLOR)
        if img is None:
            raise RecordingError(f"{path} (frame {k}): unreadable, not a decodable {ext.upper()} image")
        want = self.meta.depth_size if is_depth else self.meta.color_size
        if [img.shape[1], img.shape[0]] != want or (is_depth and (img.dtype != np.uint16 or img.ndim != 2)):
            raise RecordingError(f"{path} (frame {k}): {img.dtype} image of {img.shape[1]}x{img.shape[0]}, expected "
                                 f"{'uint16 depth' if is_depth else 'uint8 colour'} of {want[0]}x{want[1]} "
                                 f"(meta.json)")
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
        return Frame(index=k, time=float(self._table["time"][k]), color=self.color(k), depth=self.depth(k),
                     depth_time=None if np.isnan(d) else float(d))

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
        size = sum(e.stat().st_size for f, _ in self._streams() if (self.path / f).is_dir()
                   for e in os.scandir(self.path / f))
        return {"path": str(self.path), "frames": n, "duration_s": round(duration, 3),
                "fps_nominal": self.meta.fps, "fps_achieved": round((n - 1) / duration, 2) if duration > 0 else None,
                "dropped_frames": int(np.sum(np.maximum(np.diff(s) - 1, 0))) if n > 1 else 0,
                "max_gap_s": round(float(dt.max()), 4) if n > 1 else None,
                "color_size": self.meta.color_size, "depth_size": self.meta.depth_size,
                "registration": self.camera.registration if self.camera else None,
                "device": self.meta.device, "task": self.meta.task, "operator": self.meta.operator,
                "start_time": self.meta.start_time, "megabytes": round(size / 1e6, 2),
                "complete": self.complete, "stopped_early": self.stopped_early, "issues": len(self.issues)}

    def __repr__(self) -> str:
        state = "complete" if self.complete else "INCOMPLETE"
        return f"RecordingReader({str(self.path)!r}, {len(self)} frames, {state})"

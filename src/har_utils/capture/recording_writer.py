"""Writing a recording: `RecordingWriter`, frames encoded in worker threads and committed in order
(recording.py's module docstring: commit order, encoding, ending)."""

from __future__ import annotations

import math
import os
import threading
import time
from array import array
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np

from ..core.atomic import atomic_file
from ..core.camera import CameraModel
from ..core.interfaces import Frame
from ..core.outputs import RECORDING, remove_output, write_marker
from .recording_format import (
    CAMERA,
    COLOR_DIR,
    COLOR_FORMATS,
    COMPLETE,
    CSV_COLUMNS,
    DEPTH_DIR,
    FORMAT,
    FRAMES,
    META,
    RecordingError,
    RecordingMeta,
    _fsync_dir,
    _read_json,
    _write_json,
    frame_file,
)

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

    def __init__(
        self,
        path: str | os.PathLike,
        meta: RecordingMeta | Mapping | None = None,
        camera: CameraModel | None = None,
        *,
        color_format: str = "jpg",
        jpeg_quality: int = 95,
        png_compression: int = 1,
        workers: int = 2,
        max_pending: int | None = None,
        max_pending_mb: float = 256.0,
        overwrite: bool = False,
        fsync_interval_s: float = 1.0,
        adaptive_compression: bool = True,
    ):
        if color_format not in COLOR_FORMATS:
            raise RecordingError(f"color_format must be one of {COLOR_FORMATS}, got {color_format!r}")
        if not 0 <= int(jpeg_quality) <= 100:
            raise RecordingError(f"jpeg_quality must lie in 0..100, got {jpeg_quality}")
        if not 0 <= int(png_compression) <= 9:
            raise RecordingError(f"png_compression must lie in 0..9, got {png_compression}")
        if workers < 0 or (max_pending is not None and max_pending < 1) or not max_pending_mb > 0:
            raise RecordingError(
                f"need workers >= 0, max_pending >= 1 (or None) and max_pending_mb > 0, got {workers}, "
                f"{max_pending}, {max_pending_mb}"
            )
        self.path = Path(path)
        self._prepare_folder(overwrite)
        self.meta = replace(
            RecordingMeta.coerce(meta),
            color_format=color_format,
            jpeg_quality=int(jpeg_quality) if color_format == "jpg" else None,
            start_time=datetime.now(UTC).isoformat(timespec="milliseconds"),
            color_size=None,
            depth_size=None,
            format=FORMAT,
        )
        self.camera = camera
        self._color_params = (
            [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
            if color_format == "jpg"
            else [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)]
        )
        # The "up" filter with zlib's run-length strategy: on noisy ToF depth as small as zlib's default
        # with adaptive filters, at a third of the time (~10 ms for 640x480, measured).
        self._depth_params = [
            cv2.IMWRITE_PNG_COMPRESSION,
            int(png_compression),
            cv2.IMWRITE_PNG_FILTER,
            cv2.IMWRITE_PNG_FILTER_UP if png_compression else cv2.IMWRITE_PNG_FILTER_NONE,
            cv2.IMWRITE_PNG_STRATEGY,
            cv2.IMWRITE_PNG_STRATEGY_RLE,
        ]
        self._depth_params_stored = [
            cv2.IMWRITE_PNG_COMPRESSION,
            0,
            cv2.IMWRITE_PNG_FILTER,
            cv2.IMWRITE_PNG_FILTER_NONE,
        ]
        self._adaptive = bool(adaptive_compression)
        self.stored_frames = 0  # depth frames stored uncompressed because the writer was behind
        _write_json(self.path / META, self.meta.to_dict())
        self._csv = open(self.path / FRAMES, "w", encoding="ascii", newline="\n")
        self._csv.write(",".join(CSV_COLUMNS) + "\n")
        self._csv.flush()
        self._fsync_interval = float(fsync_interval_s)
        self._last_fsync = time.monotonic()
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="recording") if workers else None
        self._workers = int(workers)
        self._max_pending = None if max_pending is None else int(max_pending)  # None: set by the first frame
        self._max_pending_mb = float(max_pending_mb)
        self._slots: threading.BoundedSemaphore | None = None
        self._lock = threading.Lock()
        self._pending: deque[_Job] = deque()
        self._error: BaseException | None = None
        self._closed = False
        self._next = 0  # recording index of the next frame
        self._last: tuple[int, float, float | None] | None = None  # source index, time, depth time
        self.committed = 0
        self.bytes_written = 0
        self.dropped = 0  # gaps in the source's frame numbers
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
            remove_output(p, RECORDING)  # only a recording har_utils wrote (core.outputs), else a clear refusal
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
        if self._pool is not None:  # copies: the source may reuse its buffers for the next frame
            color, depth = color.copy(), None if depth is None else depth.copy()
        if self._slots is None:
            self._slots = threading.BoundedSemaphore(self._max_pending)
            # "Behind": more frames waiting than two per worker (or half a small queue). Not half of the deep
            # queue: the writer should turn cheap long before the queue is full and frames drop.
            self._behind = max(1, min(self._max_pending // 2, 2 * max(1, self._workers)))
        self._slots.acquire()
        i = self._next
        depth_time = "" if frame.depth_time is None else f"{float(frame.depth_time):.6f}"
        job = _Job(
            i,
            f"{i},{int(frame.index)},{float(frame.time):.6f},{depth_time},{time.time():.6f}\n",
            int(frame.index),
            float(frame.time),
        )
        with self._lock:
            # Falling behind (self._behind frames waiting): store this depth frame uncompressed, ~10x cheaper.
            behind = self._adaptive and self._pool is not None and len(self._pending) >= self._behind
            self._pending.append(job)
        self.stored_frames += behind and depth is not None
        self._next += 1
        self._last = (int(frame.index), float(frame.time), frame.depth_time)
        self.dropped += dropped
        job.future = (
            self._pool.submit(self._store, i, color, depth, behind)
            if self._pool
            else _run_now(self._store, i, color, depth, False)
        )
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
        return {
            "format": FORMAT,
            "frames": n,
            "stopped_early": bool(stopped_early),
            "reason": reason,
            "end_time": datetime.now(UTC).isoformat(timespec="milliseconds"),
            "duration_s": round(duration, 6),
            "fps_achieved": round((n - 1) / duration, 3) if duration > 0 else None,
            "dropped_frames": int(self.dropped),
            "bytes": int(self.bytes_written),
            "depth_stored_uncompressed": int(self.stored_frames),
            "mean_store_ms": round(1000 * self._store_seconds / n, 3) if n else None,
            "max_pending": self._max_pending,
            "streams": self.stream_stats(),
        }

    def stream_stats(self) -> dict:
        """Per stream (color, depth) of the committed frames: bytes, CPU seconds of the writer threads,
        and store (encode + write) milliseconds per frame: mean, median and 99th percentile."""
        out = {}
        for name, ms in self._stream_ms.items():
            if len(ms):
                v = np.frombuffer(ms, np.float32)
                out[name] = {
                    "frames": len(ms),
                    "bytes": int(self._stream_bytes[name]),
                    "cpu_s": round(self._stream_cpu[name], 3),
                    "ms_mean": round(float(v.mean()), 3),
                    "ms_p50": round(float(np.percentile(v, 50)), 3),
                    "ms_p99": round(float(np.percentile(v, 99)), 3),
                }
        return out

    def __enter__(self) -> RecordingWriter:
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
            raise RecordingError(
                f"frame {i} (source frame {frame.index}): colour must be a (H, W, 3) uint8 BGR "
                f"array, got {getattr(color, 'dtype', type(color).__name__)} "
                f"{getattr(color, 'shape', '')}"
            )
        if depth is not None and not (isinstance(depth, np.ndarray) and depth.dtype == np.uint16 and depth.ndim == 2):
            raise RecordingError(
                f"frame {i} (source frame {frame.index}): depth must be a (H, W) uint16 array of "
                f"millimetres, got {getattr(depth, 'dtype', type(depth).__name__)} "
                f"{getattr(depth, 'shape', '')}"
            )
        if not math.isfinite(frame.time) or (frame.depth_time is not None and not math.isfinite(frame.depth_time)):
            raise RecordingError(
                f"frame {i} (source frame {frame.index}): timestamps must be finite, got "
                f"time={frame.time}, depth_time={frame.depth_time}"
            )
        color_size = [int(color.shape[1]), int(color.shape[0])]
        depth_size = None if depth is None else [int(depth.shape[1]), int(depth.shape[0])]
        if self._last is None:
            self._start(frame, color_size, depth_size)
            return color, depth, 0
        if color_size != self.meta.color_size or depth_size != self.meta.depth_size:
            raise RecordingError(
                f"frame {i} (source frame {frame.index}): colour {color_size} / depth {depth_size} "
                f"differ from the recording's {self.meta.color_size} / {self.meta.depth_size}"
            )
        last_index, last_time, last_depth_time = self._last
        if frame.index <= last_index:
            raise RecordingError(f"frame {i}: source frame number {frame.index} does not follow {last_index}")
        if frame.time <= last_time:
            raise RecordingError(
                f"frame {i} (source frame {frame.index}): time {frame.time:.6f} s is not after "
                f"the previous frame's {last_time:.6f} s"
            )
        if frame.depth_time is not None and last_depth_time is not None and frame.depth_time < last_depth_time:
            raise RecordingError(
                f"frame {i} (source frame {frame.index}): depth time {frame.depth_time:.6f} s "
                f"goes back from {last_depth_time:.6f} s"
            )
        return color, depth, int(frame.index) - last_index - 1

    def _start(self, frame: Frame, color_size: list[int], depth_size: list[int] | None) -> None:
        """At the first frame: the sizes go into meta.json, the camera model into camera.json."""
        cam = self.camera or CameraModel(registration="resize", source="unknown")
        for name, intr, size in (("colour", cam.color, color_size), ("depth", cam.depth, depth_size)):
            if intr is not None and size is not None and list(intr.size) != size:
                raise RecordingError(
                    f"frame 0: the camera model's {name} intrinsics are {intr.width}x{intr.height} but "
                    f"the frame's {name} image is {size[0]}x{size[1]}"
                )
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

    def _store(
        self, i: int, color: np.ndarray, depth: np.ndarray | None, stored: bool
    ) -> list[tuple[str, int, float, float]]:
        """Encode and write one frame's files (in a worker thread); per file (stream, bytes, seconds, CPU seconds
        of this thread: cv2 encodes in the calling thread, so thread_time is the file's own cost)."""
        jobs = [(COLOR_DIR, frame_file(i, self.meta.color_format), color, self._color_params)]
        if depth is not None:
            jobs.append(
                (DEPTH_DIR, frame_file(i, "png"), depth, self._depth_params_stored if stored else self._depth_params)
            )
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


def _run_now(fn, *args) -> Future:
    """``fn(*args)`` run in this thread, as a finished Future (the writer without worker threads)."""
    future: Future = Future()
    try:
        future.set_result(fn(*args))
    except Exception as e:  # reported through the future, like a worker thread's failure
        future.set_exception(e)
    return future


def _write_image(path: Path, image: np.ndarray, params: list[int]) -> int:
    ok, buf = cv2.imencode(path.suffix, image, params)
    if not ok:
        raise RecordingError(f"{path}: OpenCV could not encode the image")
    with atomic_file(path) as tmp:
        buf.tofile(tmp)
    return int(buf.size)

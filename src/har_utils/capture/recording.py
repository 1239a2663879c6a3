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

The parts: recording_format.py (names, metadata, errors), recording_writer.py, recording_reader.py.
"""

from __future__ import annotations

# The names callers import from here.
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
    frame_file,
)
from .recording_reader import RecordingReader
from .recording_writer import RecordingWriter

__all__ = [
    "CAMERA",
    "COLOR_DIR",
    "COLOR_FORMATS",
    "COMPLETE",
    "CSV_COLUMNS",
    "DEPTH_DIR",
    "FORMAT",
    "FRAMES",
    "META",
    "RecordingError",
    "RecordingMeta",
    "RecordingReader",
    "RecordingWriter",
    "frame_file",
]

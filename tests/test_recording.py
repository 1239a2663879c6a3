"""The crash-safe recording format: round trips, crashes, validation, Ctrl-C, record() and the 01 notebook."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from har_utils.capture import recording_format, recording_writer
from har_utils.capture.record import record
from har_utils.capture.recording import RecordingError, RecordingReader, RecordingWriter
from har_utils.capture.sources import SyntheticRGBDSource
from har_utils.core.camera import CameraModel, Intrinsics
from har_utils.core.interfaces import Frame
from har_utils.core.paths import project_root

SIZE = (160, 120)


@pytest.fixture(scope="module")
def source():
    return SyntheticRGBDSource("ech", seed=5, size=SIZE, scale=0.2)


@pytest.fixture(scope="module")
def frames(source):
    return [source.frame(k) for k in range(12)]


def _write(path, frames, **options):
    with RecordingWriter(path, {"task": "ech", "operator": "op1", "device": "test rig", "fps": 30.0}, **options) as w:
        for f in frames:
            w.write(f)
    return RecordingReader(path)


@pytest.fixture(scope="module")
def complete_rec(tmp_path_factory, frames):
    return _write(tmp_path_factory.mktemp("rec") / "take", frames, color_format="png").path


def _copy(rec_path, tmp_path, name="copy"):
    dst = tmp_path / name
    shutil.copytree(rec_path, dst)
    return dst


# ----------------------------------------------------------------------------- round trips


def test_lossless_round_trip(complete_rec, frames):
    r = RecordingReader(complete_rec)
    assert len(r) == len(frames) and r.complete and not r.stopped_early and r.issues == []
    for f, g in zip(frames, r):
        assert np.array_equal(f.color, g.color) and np.array_equal(f.depth, g.depth)
        assert g.time == pytest.approx(f.time, abs=1e-6) and g.depth_time == pytest.approx(f.depth_time, abs=1e-6)
    g = r[-1]
    assert g.index == len(frames) - 1 and np.array_equal(g.depth, frames[-1].depth)
    with pytest.raises(IndexError):
        r[len(frames)]
    assert (r.meta.task, r.meta.operator, r.meta.device, r.meta.fps) == ("ech", "op1", "test rig", 30.0)
    assert r.meta.color_size == [160, 120] and r.meta.depth_size == [160, 120] and r.meta.start_time
    s = r.summary()
    assert (s["frames"], s["dropped_frames"], s["fps_achieved"], s["complete"]) == (12, 0, 30.0, True)
    assert r.completion["frames"] == 12 and r.completion["bytes"] > 0
    r.validate()


def test_jpeg_round_trip_is_within_jpeg_tolerance_and_depth_exact(tmp_path, frames):
    r = _write(tmp_path / "jpg", frames, jpeg_quality=95)
    assert r.meta.color_format == "jpg" and r.meta.jpeg_quality == 95
    for f, g in zip(frames, r):
        err = np.abs(f.color.astype(int) - g.color.astype(int))
        assert err.mean() < 2.0 and np.percentile(err, 99) < 40
        assert np.array_equal(f.depth, g.depth)


def test_threaded_and_inline_writers_write_the_same_files(tmp_path, frames):
    a = _write(tmp_path / "threads", frames, workers=2, max_pending=2, color_format="png", adaptive_compression=False)
    b = _write(tmp_path / "inline", frames, workers=0, color_format="png")
    for k in range(len(frames)):
        for rel in (f"color/{k:06d}.png", f"depth/{k:06d}.png"):
            assert (a.path / rel).read_bytes() == (b.path / rel).read_bytes()
    assert a.frames_table().drop(columns="wall_time").equals(b.frames_table().drop(columns="wall_time"))


def test_a_writer_that_falls_behind_stores_depth_uncompressed_and_still_lossless(tmp_path, frames):
    # max_pending=2: every frame queued behind another one counts as "behind".
    r = _write(tmp_path / "busy", frames, workers=1, max_pending=2)
    stored = r.completion["depth_stored_uncompressed"]
    assert 0 < stored <= len(frames)
    sizes = [(r.path / "depth" / f"{k:06d}.png").stat().st_size for k in range(len(frames))]
    assert max(sizes) >= 160 * 120 * 2 > min(sizes)  # some stored raw, some compressed
    for f, g in zip(frames, r):
        assert np.array_equal(f.depth, g.depth)


def test_the_queue_is_bounded_by_memory_and_write_blocks_at_the_bound(tmp_path, frames, monkeypatch):
    # 160x120 colour + depth = 96 kB a frame: 0.4 MB hold 4 frames (the minimum); by default (256 MB) 64.
    assert _write(tmp_path / "default", frames[:1]).completion["max_pending"] == 64
    gate = threading.Event()
    real = recording_writer._write_image

    def held(path, image, params):
        gate.wait(timeout=60)
        return real(path, image, params)

    monkeypatch.setattr(recording_writer, "_write_image", held)
    w = RecordingWriter(tmp_path / "q", workers=1, max_pending_mb=0.4)
    producer = threading.Thread(target=lambda: [w.write(f) for f in frames])
    producer.start()
    deadline = time.monotonic() + 30
    while w.queued < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    producer.join(timeout=0.3)
    # Nothing is written yet, so the producer waits in write() with 4 frames in flight, not 12.
    assert w.max_pending == 4 and w.queued == 4 and producer.is_alive()
    gate.set()
    producer.join(timeout=60)
    summary = w.close()
    assert summary["frames"] == len(frames) and summary["max_pending"] == 4
    assert summary["streams"]["depth"]["frames"] == len(frames)


def test_a_deep_queue_turns_cheap_at_two_frames_per_worker_not_when_half_full(tmp_path, frames, monkeypatch):
    gate = threading.Event()
    real = recording_writer._write_image
    monkeypatch.setattr(recording_writer, "_write_image", lambda *a: gate.wait(timeout=60) and real(*a))
    w = RecordingWriter(tmp_path / "d", workers=1)  # default queue: 64 frames of this size
    for f in frames[:6]:
        w.write(f)  # nothing finishes while the gate is shut: frame k finds k frames waiting
    assert w.max_pending == 64 and w.stored_frames == 4  # frames 2..5
    gate.set()
    w.close()
    r = RecordingReader(tmp_path / "d")
    sizes = [(r.path / "depth" / f"{k:06d}.png").stat().st_size for k in range(6)]
    assert max(sizes[:2]) < 160 * 120 * 2 <= min(sizes[2:])
    assert all(np.array_equal(f.depth, g.depth) for f, g in zip(frames, r))


def test_colour_only_frames_and_dropped_frame_gaps(tmp_path):
    img = np.full((30, 40, 3), 90, np.uint8)
    with RecordingWriter(tmp_path / "c", {"device": "webcam 0"}, workers=0) as w:
        for i in (0, 1, 4, 5):  # the source skipped frames 2 and 3
            w.write(Frame(index=i, time=i / 10, color=img))
    r = RecordingReader(tmp_path / "c")
    assert r.meta.depth_size is None and not (r.path / "depth").exists()
    assert r[2].depth is None and r[2].time == pytest.approx(0.4) and r[2].depth_time is None
    assert r.summary()["dropped_frames"] == 2 and r.completion["dropped_frames"] == 2
    assert r.camera.registration == "resize" and r.camera.color is None


def test_writer_rejects_bad_frames_naming_them(tmp_path, frames):
    with RecordingWriter(tmp_path / "w", workers=0) as w:
        w.write(frames[0])
        with pytest.raises(ValueError, match="frame 1.*time 0.000000 s is not after"):
            w.write(Frame(index=1, time=0.0, color=frames[1].color, depth=frames[1].depth))
        with pytest.raises(ValueError, match="frame 1.*uint8 BGR"):
            w.write(Frame(index=1, time=1.0, color=frames[1].color.astype(np.float32), depth=frames[1].depth))
        with pytest.raises(ValueError, match="frame 1.*uint16"):
            w.write(Frame(index=1, time=1.0, color=frames[1].color, depth=frames[1].depth.astype(np.int32)))
        with pytest.raises(ValueError, match="frame 1.*differ"):
            w.write(Frame(index=1, time=1.0, color=frames[1].color[:60], depth=frames[1].depth[:60]))
        with pytest.raises(ValueError, match="frame 1: source frame number 0"):
            w.write(Frame(index=0, time=1.0, color=frames[1].color, depth=frames[1].depth))
    assert len(RecordingReader(tmp_path / "w")) == 1  # nothing bad was written
    with pytest.raises(FileExistsError, match="not empty"):
        RecordingWriter(tmp_path / "w")
    other = tmp_path / "notes"
    other.mkdir()
    (other / "thesis.txt").write_text("precious")
    with pytest.raises(FileExistsError, match="refusing to replace .*notes.*not look like a har-recording"):
        RecordingWriter(other, overwrite=True)
    assert (other / "thesis.txt").read_text() == "precious"
    RecordingWriter(tmp_path / "w", overwrite=True).close()
    assert len(RecordingReader(tmp_path / "w")) == 0


# ----------------------------------------------------------------------------- ending: Ctrl-C and crashes


def test_ctrl_c_inside_the_writer_block_is_a_complete_recording_stopped_early(tmp_path, frames):
    with pytest.raises(KeyboardInterrupt):
        with RecordingWriter(tmp_path / "k") as w:
            for f in frames[:5]:
                w.write(f)
            raise KeyboardInterrupt
    r = RecordingReader(tmp_path / "k")
    assert r.complete and r.stopped_early and len(r) == 5 and r.completion["reason"] == "KeyboardInterrupt"


def test_an_exception_inside_the_block_leaves_an_incomplete_readable_recording(tmp_path, frames):
    with pytest.raises(ZeroDivisionError):
        with RecordingWriter(tmp_path / "e") as w:
            for f in frames[:4]:
                w.write(f)
            raise ZeroDivisionError
    r = RecordingReader(tmp_path / "e")
    assert not r.complete and len(r) == 4 and r.issues == []
    r.validate()


@pytest.mark.parametrize("depth_hw", [None, (53, 64)])
def test_a_failing_frame_write_stops_the_recording_without_marking_it_complete(tmp_path, frames, monkeypatch, depth_hw):
    if depth_hw is not None:  # depth of another size than colour, as a Kinect's raw depth
        frames = [
            Frame(
                f.index,
                f.time,
                f.color,
                cv2.resize(f.depth, depth_hw[::-1], interpolation=cv2.INTER_NEAREST),
                f.depth_time,
            )
            for f in frames
        ]
    real = recording_writer._write_image

    def flaky(path, image, params):
        if path.name == "000003.png" and path.parent.name == "depth":
            raise OSError(28, "No space left on device")
        return real(path, image, params)

    monkeypatch.setattr(recording_writer, "_write_image", flaky)
    w = RecordingWriter(tmp_path / "f", workers=2)
    with pytest.raises(RecordingError, match="frame 3 failed.*No space left"):
        for f in frames:
            w.write(f)
            time.sleep(0.01)
        w.close()
    w.abort()
    r = RecordingReader(tmp_path / "f")
    assert not r.complete and len(r) == 3
    assert (tmp_path / "f" / "color" / "000003.jpg").is_file()  # frame 3's colour made it, its depth did not
    r.validate()


_CRASH_SCRIPT = """
import os, sys, time
import numpy as np
from har_utils.core.interfaces import Frame
from har_utils.capture.recording import RecordingWriter

DEPTH_HW = tuple(int(v) for v in sys.argv[5].split("x"))[::-1]   # colour is 160x120; depth WxH as a Kinect's may differ

def frame(k):
    rng = np.random.default_rng(k)
    return Frame(k, k / 30, rng.integers(0, 255, (120, 160, 3), dtype=np.uint8),
                 rng.integers(500, 4500, DEPTH_HW, dtype=np.uint16), k / 30)

w = RecordingWriter(sys.argv[1], {"task": "ech"}, workers=int(sys.argv[3]))
for k in range(int(sys.argv[2])):
    w.write(frame(k))
if sys.argv[4] == "exit":
    time.sleep(0.5)       # let the writer threads finish; then die without close()
    os._exit(3)
parent, t0 = os.getppid(), time.monotonic()
while True:               # keep writing until killed, but never outlive the test (a killed pytest) or 2 min
    k += 1
    w.write(frame(k))
    if os.getppid() != parent or time.monotonic() - t0 > 120:
        os._exit(4)
"""


def _run_crash(tmp_path, n, workers, mode, depth_size="160x120"):
    script = tmp_path / "crash.py"
    script.write_text(_CRASH_SCRIPT)
    env = dict(os.environ, PYTHONPATH=str(project_root() / "src"))
    return subprocess.Popen(
        [sys.executable, str(script), str(tmp_path / "rec"), str(n), str(workers), mode, depth_size], env=env
    )


# Depth the colour's size (aligned) and of another size (the Kinect's raw depth, scaled down).
@pytest.mark.parametrize("depth_size", ["160x120", "64x53"])
def test_process_exit_without_close_keeps_every_committed_frame(tmp_path, depth_size):
    assert _run_crash(tmp_path, 8, 2, "exit", depth_size).wait(timeout=60) == 3
    r = RecordingReader(tmp_path / "rec")
    assert not r.complete and len(r) == 8 and r.issues == []
    assert r.meta.depth_size == [int(v) for v in depth_size.split("x")]
    rng = np.random.default_rng(7)  # frame 7 as the script made it
    rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    want = rng.integers(500, 4500, tuple(int(v) for v in depth_size.split("x"))[::-1], dtype=np.uint16)
    assert np.array_equal(r[7].depth, want)


@pytest.mark.parametrize("depth_size", ["160x120", "64x53"])
def test_a_killed_recorder_leaves_a_readable_recording(tmp_path, depth_size):
    proc = _run_crash(tmp_path, 5, 2, "loop", depth_size)
    csv = tmp_path / "rec" / "frames.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (csv.is_file() and csv.read_text().count("\n") > 40):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    r = RecordingReader(tmp_path / "rec")
    assert not r.complete and len(r) >= 40 and r.meta.depth_size == [int(v) for v in depth_size.split("x")]
    r.validate()  # every frame it reports decodes
    assert r.frames_table()["index"].tolist() == list(range(len(r)))


def test_torn_tail_files_are_ignored_and_reported(tmp_path, frames):
    path = tmp_path / "t"
    w = RecordingWriter(path, workers=0)
    for f in frames[:6]:
        w.write(f)
    w.abort()  # a crash: no complete.json
    last = path / "color" / "000005.jpg"
    last.write_bytes(last.read_bytes()[:500])  # cut short, as by a dying process
    r = RecordingReader(path)
    assert len(r) == 5 and not r.complete
    assert any("000005.jpg (frame 5): truncated" in m for m in r.issues)
    # A torn last line of frames.csv, frame files without a line, a temporary file of a write in flight.
    with open(path / "frames.csv", "a") as fh:
        fh.write("6,6,0.2")
    shutil.copy(path / "depth" / "000001.png", path / "depth" / "000007.png")
    (path / "color" / ".000008.jpg.tmp-x.jpg").write_bytes(b"\xff\xd8")
    r = RecordingReader(path)
    assert len(r) == 5
    text = "\n".join(r.issues)
    assert "line 8 (frame 6) is cut off" in text and "have no line in frames.csv" in text and "temporary" in text
    r.validate()


def test_a_missing_depth_file_in_the_middle_is_an_error_naming_it(tmp_path, complete_rec):
    path = _copy(complete_rec, tmp_path)
    (path / "depth" / "000003.png").unlink()
    with pytest.raises(RecordingError, match=r"depth: holds 11 of the 12 frames.*depth/000003.png \(frame 3\)"):
        RecordingReader(path)
    (path / "complete.json").unlink()  # even an interrupted recording may not lose frame 3
    with pytest.raises(RecordingError, match="000003.png"):
        RecordingReader(path)


def test_colour_depth_count_mismatch_in_a_complete_recording(tmp_path, complete_rec):
    path = _copy(complete_rec, tmp_path)
    shutil.copy(path / "color" / "000000.png", path / "color" / "000012.png")
    with pytest.raises(
        RecordingError, match=r"color: holds 13 frame files but frames.csv lists 12.*000012.png \(frame 12\)"
    ):
        RecordingReader(path)


def test_timestamps_must_increase(tmp_path, complete_rec):
    path = _copy(complete_rec, tmp_path)
    lines = (path / "frames.csv").read_text().splitlines(keepends=True)
    parts = lines[5].split(",")  # frame 4
    parts[2] = "0.050000"  # before frame 3's 0.1 s
    lines[5] = ",".join(parts)
    (path / "frames.csv").write_text("".join(lines))
    with pytest.raises(RecordingError, match=r"frames.csv: line 6 \(frame 4\): time 0.050000 s is not after"):
        RecordingReader(path)


def test_unreadable_truncated_and_wrong_size_images_name_file_and_frame(tmp_path, complete_rec):
    path = _copy(complete_rec, tmp_path)
    (path / "color" / "000002.png").write_bytes(b"garbage" + recording_format._PNG_END)
    good = (path / "depth" / "000004.png").read_bytes()
    (path / "depth" / "000004.png").write_bytes(good[: len(good) // 2])
    cv2.imwrite(str(path / "color" / "000006.png"), np.zeros((10, 10, 3), np.uint8))
    r = RecordingReader(path)  # structure is fine: found when the frames are read
    with pytest.raises(RecordingError, match=r"color/000002.png \(frame 2\): unreadable"):
        r[2]
    with pytest.raises(RecordingError, match=r"depth/000004.png \(frame 4\): truncated"):
        r[4]
    with pytest.raises(
        RecordingError, match=r"000006.png \(frame 6\): uint8 image of 10x10, expected uint8 colour of 160x120"
    ):
        r[6]
    with pytest.raises(RecordingError, match="frame 2"):
        r.validate()
    assert np.array_equal(r[3].color, RecordingReader(complete_rec)[3].color)


def test_bad_metadata_and_completion_marker(tmp_path, complete_rec):
    path = _copy(complete_rec, tmp_path)
    done = json.loads((path / "complete.json").read_text())
    (path / "complete.json").write_text(json.dumps(dict(done, frames=99)))
    with pytest.raises(RecordingError, match="says 99 frames but frames.csv lists 12"):
        RecordingReader(path)
    meta = json.loads((path / "meta.json").read_text())
    (path / "meta.json").write_text(json.dumps(dict(meta, color_size=[160])))
    with pytest.raises(RecordingError, match="meta.json: key 'color_size'"):
        RecordingReader(path)
    (path / "meta.json").write_text("{not json")
    with pytest.raises(RecordingError, match="meta.json: not valid JSON"):
        RecordingReader(path)
    with pytest.raises(RecordingError, match="not found"):
        RecordingReader(tmp_path / "nothing")


# ----------------------------------------------------------------------------- record()


class _Interrupted:
    """A source whose user presses Ctrl-C after ``n`` frames."""

    def __init__(self, frames, n):
        self.frames, self.n, self.closed = frames, n, False
        self.camera = CameraModel(
            "aligned",
            Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5),
            Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5),
            source="test",
        )

    def __iter__(self):
        yield from self.frames[: self.n]
        raise KeyboardInterrupt

    def close(self):
        self.closed = True


def test_record_stops_cleanly_on_ctrl_c(tmp_path, frames):
    src = _Interrupted(frames, 7)
    r = record(src, tmp_path / "r", progress=False, meta={"task": "ech", "operator": "op2", "station": 3})
    assert r.complete and r.stopped_early and len(r) == 7 and r.camera == src.camera
    assert r.meta.extra == {"station": 3} and r.meta.operator == "op2"
    assert not src.closed  # a source passed in belongs to the caller


def test_record_limits_and_source_specs(tmp_path):
    r = record("synthetic:ccd?size=96x72&scale=0.1&seed=1", tmp_path / "a", frames=9, progress=False)
    assert len(r) == 9 and r.complete and not r.stopped_early
    assert (
        r.meta.device.startswith("synthetic ccd") and r.meta.fps == 30.0 and r.meta.source.startswith("synthetic:ccd")
    )
    r = record(SyntheticRGBDSource("ccd", size=(96, 72), scale=0.1), tmp_path / "b", duration_s=0.5, progress=False)
    assert len(r) == 15 and r.times[-1] < 0.5
    with pytest.raises(ValueError, match="duration_s"):
        record("synthetic", tmp_path / "c", duration_s=0)


def test_record_leaves_a_failing_source_incomplete_and_readable(tmp_path, frames):
    def broken():
        yield from frames[:4]
        raise RuntimeError("USB cable pulled")

    class Src:
        def __iter__(self):
            return broken()

        def close(self):
            pass

    with pytest.raises(RuntimeError, match="USB"):
        record(Src(), tmp_path / "x", progress=False)
    r = RecordingReader(tmp_path / "x")
    assert not r.complete and len(r) == 4


# ----------------------------------------------------------------------------- the 01 notebook


def test_record_notebook_runs_on_the_synthetic_source(tmp_path):
    import nbformat
    import papermill as pm

    from notebook_checks import assert_figures_render

    nb_path = project_root() / "notebooks" / "01_record.ipynb"
    nb = nbformat.read(nb_path, as_version=4)
    assert not any(c.get("outputs") for c in nb.cells if c.cell_type == "code")
    out = tmp_path / "rec"
    pm.execute_notebook(
        str(nb_path),
        str(tmp_path / "01.ipynb"),
        kernel_name="python3",
        progress_bar=False,
        parameters={
            "source": "synthetic:ech?size=160x120",
            "duration_s": 1.0,
            "out": str(out),
            "task": "ech",
            "operator": "op7",
            "preview": 2,
        },
    )
    r = RecordingReader(out)
    assert r.complete and len(r) == 30 and r.meta.operator == "op7" and r.meta.task == "ech"
    executed = nbformat.read(tmp_path / "01.ipynb", as_version=4)
    images = [o for c in executed.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) == 2  # the preview and the frame intervals
    assert_figures_render(tmp_path / "01.ipynb")

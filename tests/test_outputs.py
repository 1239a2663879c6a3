"""`--overwrite` replaces only folders har_utils wrote (core.outputs): marker + layout, legacy layouts,
refusals naming what was found, never a deletion outside the output folder, stale temporaries cleaned."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from har_utils.capture.recording import RecordingReader, RecordingWriter
from har_utils.core.dataset import frame_table, read_dataset, write_dataset
from har_utils.core.features import pose2d_columns
from har_utils.core.interfaces import Frame
from har_utils.core.outputs import MARKER, check_replaceable, clean_stale_temps, read_marker, temp_prefix, write_marker
from har_utils.importers.tas import export_tas
from har_utils.perception.extract import extract_recording
from test_extract import ScriptedPose, make_frame


def _write(path, overwrite=False, n=12):
    cols = pose2d_columns()
    t = frame_table("r1", "op", np.arange(n), 10, {c: np.full(n, 5.0) for c in cols}, labels=["a"] * n)
    return write_dataset(
        path, task="t", classes=["a"], fps=10, groups={"pose2d": cols}, tables={"r1": t}, overwrite=overwrite
    )


def _tree(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_dataset_has_a_marker_and_replaces_itself(tmp_path):
    _write(tmp_path / "ds")
    assert read_marker(tmp_path / "ds")["kind"] == "har-dataset"
    _write(tmp_path / "ds", overwrite=True, n=20)
    assert read_dataset(tmp_path / "ds").n_frames() == 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temporaries left


@pytest.mark.parametrize(
    "make, found",
    [
        (lambda d: (d.mkdir(), (d / "thesis.txt").write_text("precious")), "no .har_output.json and no manifest.yaml"),
        (
            lambda d: (
                d.mkdir(),
                (d / "manifest.yaml").write_text("format: mine\n"),
                (d / "notes.txt").write_text("x"),
            ),
            "does not say format 'har-dataset/1'",
        ),
        (
            lambda d: (d.mkdir(), write_marker(d, "har-recording"), (d / "meta.json").write_text("{}")),
            "says 'har-recording', not 'har-dataset'",
        ),
        (lambda d: d.write_text("a file"), "it is a file"),
    ],
)
def test_overwrite_refuses_what_it_does_not_own(tmp_path, make, found):
    target = tmp_path / "out"
    make(target)
    before = _tree(tmp_path)
    with pytest.raises(FileExistsError, match=f"refusing to replace {target}.*{found}"):
        _write(target, overwrite=True)
    assert _tree(tmp_path) == before  # nothing deleted, nothing left behind


def test_a_marked_dataset_with_foreign_content_is_refused_naming_it(tmp_path):
    _write(tmp_path / "ds")
    (tmp_path / "ds" / "my_analysis.ipynb").write_text("{}")
    (tmp_path / "ds" / "recordings" / "keep.csv").write_text("1,2")
    with pytest.raises(FileExistsError, match=r"holds my_analysis.ipynb, recordings/keep.csv"):
        _write(tmp_path / "ds", overwrite=True)
    assert (tmp_path / "ds" / "my_analysis.ipynb").is_file()


def test_a_dataset_of_the_previous_version_without_marker_is_replaced(tmp_path):
    _write(tmp_path / "ds")
    (tmp_path / "ds" / MARKER).unlink()  # as the previous version wrote it
    (tmp_path / "ds" / "qa").mkdir()
    (tmp_path / "ds" / "qa" / "r1_strip.png").write_bytes(b"png")
    _write(tmp_path / "ds", overwrite=True, n=15)
    assert read_dataset(tmp_path / "ds").n_frames() == 15 and read_marker(tmp_path / "ds")


def test_a_symbolic_link_is_never_followed_or_deleted(tmp_path):
    real = tmp_path / "elsewhere"
    _write(real)  # even a har dataset behind the link
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    with pytest.raises(FileExistsError, match="symbolic link"):
        _write(tmp_path / "link", overwrite=True)
    assert read_dataset(real).n_frames() == 12 and (tmp_path / "link").is_symlink()


def test_tas_export_replaces_only_its_own_export(tmp_path):
    _write(tmp_path / "ds")
    export_tas(tmp_path / "ds", tmp_path / "tas", feature_set=None)
    assert read_marker(tmp_path / "tas")["kind"] == "tas-export"
    export_tas(tmp_path / "ds", tmp_path / "tas", feature_set=None, overwrite=True)
    # the same layout without the marker is someone's TAS dataset (e.g. Breakfast): never replaced
    (tmp_path / "tas" / MARKER).unlink()
    with pytest.raises(FileExistsError, match="no .har_output.json"):
        export_tas(tmp_path / "ds", tmp_path / "tas", feature_set=None, overwrite=True)
    assert (tmp_path / "tas" / "mapping.txt").is_file()


def _frames(n=3):
    return [
        Frame(
            index=k,
            time=k / 10,
            color=np.full((24, 32, 3), k, np.uint8),
            depth=np.full((24, 32), 1000, np.uint16),
            depth_time=k / 10,
        )
        for k in range(n)
    ]


def _record(path, n=3, overwrite=False):
    with RecordingWriter(path, {"task": "ech"}, workers=0, overwrite=overwrite) as w:
        for f in _frames(n):
            w.write(f)


def test_recording_overwrite_needs_a_recording_layout(tmp_path):
    _record(tmp_path / "rec")
    assert read_marker(tmp_path / "rec")["kind"] == "har-recording"
    _record(tmp_path / "rec", n=5, overwrite=True)
    assert len(RecordingReader(tmp_path / "rec")) == 5
    (tmp_path / "rec" / MARKER).unlink()  # previous version: accepted by its layout
    _record(tmp_path / "rec", n=4, overwrite=True)
    assert len(RecordingReader(tmp_path / "rec")) == 4
    (tmp_path / "rec" / "color" / "holiday.jpg").write_bytes(b"x")  # what the old rule (meta.json) deleted
    with pytest.raises(FileExistsError, match="holds color/holiday.jpg"):
        _record(tmp_path / "rec", overwrite=True)
    assert (tmp_path / "rec" / "color" / "holiday.jpg").is_file()
    home = tmp_path / "home"
    home.mkdir()
    (home / "meta.json").write_text(json.dumps({"format": "har-recording/1"}))
    (home / "thesis.tex").write_text("years of work")
    with pytest.raises(FileExistsError, match="holds thesis.tex"):
        _record(home, overwrite=True)
    assert (home / "thesis.tex").read_text() == "years of work"


def test_extraction_removes_only_its_own_work_folders(tmp_path):
    work = tmp_path / "mywork"
    work.mkdir()
    (work / "unrelated.txt").write_text("keep me")
    frames = [make_frame(k) for k in range(8)]
    extract_recording(frames, {"id": "r1"}, tmp_path / "ds", ScriptedPose(), None, progress=False, work_dir=work)
    assert sorted(p.name for p in work.iterdir()) == ["unrelated.txt"]
    # a work folder the extraction did not make is refused, not deleted
    (work / "r2").mkdir()
    (work / "r2" / "data.bin").write_bytes(b"x")
    with pytest.raises(FileExistsError, match="refusing to replace .*r2"):
        extract_recording(
            frames, {"id": "r2"}, tmp_path / "ds2", ScriptedPose(), None, progress=False, work_dir=work, resume=False
        )
    assert (work / "r2" / "data.bin").is_file()
    # and without a work_dir the default one (.ds3.extract) is gone afterwards
    extract_recording(frames, {"id": "r3"}, tmp_path / "ds3", ScriptedPose(), None, progress=False)
    assert not (tmp_path / ".ds3.extract").exists()


def test_temporaries_of_a_killed_writer_are_cleaned_by_the_next_run(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    target = tmp_path / "ds"
    prefix = temp_prefix(target)
    stale = tmp_path / prefix.replace(str(os.getpid()), str(dead.pid)).__add__("abc")
    alive = tmp_path / prefix.replace(str(os.getpid()), str(os.getppid())).__add__("def")
    foreign = tmp_path / prefix.replace(str(os.getpid()), str(dead.pid)).__add__("ghi")
    for d in (stale, alive, foreign):
        d.mkdir()
        (d / "manifest.yaml").write_text("half")
    write_marker(stale, "har-dataset")
    write_marker(alive, "har-dataset")  # a writer still running: left alone
    _write(target)  # foreign: no marker, so not ours: left alone
    assert not stale.exists() and alive.exists() and foreign.exists()
    assert clean_stale_temps(target, "har-dataset") == []


def test_cli_overwrite_refusal_is_a_clear_error(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "data.csv").write_text("1")
    import contextlib
    import io

    from har_utils.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["synth", "ech", str(tmp_path / "mine"), "--overwrite", "--runs", "1", "--scale", "0.1"]) == 2
    assert "refusing to replace" in err.getvalue() and (tmp_path / "mine" / "data.csv").is_file()
    check_replaceable(tmp_path / "nothing-here", "har-dataset")  # a missing folder is fine

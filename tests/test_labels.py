"""Segments files <-> per-frame labels: round trips, the documented choices, and every error naming its line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from har_utils.core.labels import (
    SegmentsError,
    labels_from_segments,
    read_segments,
    segments_from_labels,
    write_segments,
)
from shared_data import COCO18_CSV

CLASSES = ["start_pose", "handover", "screw", "final_pose"]


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- round trips


def test_round_trip_on_real_label_sequence(tmp_path):
    if not COCO18_CSV.is_file():
        pytest.skip(f"real labelled data not found at {COCO18_CSV}")
    labels = pd.read_csv(COCO18_CSV)["class"].to_numpy(dtype=object)
    frames = np.arange(len(labels), dtype=np.int64)
    segs = segments_from_labels(frames, labels)
    # The file is grouped by class in time order: one segment per class, covering every frame.
    assert segs["action"].tolist() == list(dict.fromkeys(labels))
    assert segs["start"].iloc[0] == 0 and segs["end"].iloc[-1] == len(labels) - 1
    assert ((segs["end"] - segs["start"] + 1).sum()) == len(labels)
    for name in ("segments.csv", "segments.tsv"):
        path = write_segments(segs, tmp_path / name)
        back, classes = labels_from_segments(path, frames, classes=None)
        assert classes == list(dict.fromkeys(labels))
        assert np.array_equal(back, labels)


def test_round_trip_with_frame_gaps_and_repeated_actions(tmp_path):
    rng = np.random.default_rng(0)
    frames = np.sort(rng.choice(np.arange(5, 3000), size=900, replace=False)).astype(np.int64)
    runs = rng.integers(1, 60, size=40)
    actions = rng.choice(CLASSES, size=len(runs))
    labels = np.repeat(actions, runs)[: len(frames)].astype(object)
    labels = np.concatenate([labels, np.full(len(frames) - len(labels), "final_pose", dtype=object)])
    segs = segments_from_labels(frames, labels)
    assert (segs["action"].to_numpy()[1:] != segs["action"].to_numpy()[:-1]).all()  # maximal runs
    assert set(segs["start"]) <= set(frames) and set(segs["end"]) <= set(frames)
    path = write_segments(segs, tmp_path / "s.csv")
    back, classes = labels_from_segments(path, frames, CLASSES)
    assert classes == CLASSES
    assert np.array_equal(back, labels)


def test_segments_from_labels_exact_and_unlabelled_frames():
    frames = np.array([10, 11, 12, 14, 15, 16, 17])
    labels = ["a", "a", None, "b", "b", np.nan, "a"]
    segs = segments_from_labels(frames, labels)
    assert segs.to_dict("list") == {"start": [10, 14, 17], "end": [11, 15, 17], "action": ["a", "b", "a"]}
    back, classes = labels_from_segments(segs, frames, ["a", "b"], gaps="background", background="none")
    assert classes == ["a", "b", "none"]
    assert back.tolist() == ["a", "a", "none", "b", "b", "none", "a"]


# ----------------------------------------------------------------------------- documented choices


def test_end_is_inclusive_and_frames_are_numbers_not_rows(tmp_path):
    path = _write(tmp_path / "s.csv", "start,end,action\n100,104,handover\n105,109,screw\n")
    frames = np.arange(100, 110)
    labels, _ = labels_from_segments(path, frames, CLASSES)
    assert labels.tolist() == ["handover"] * 5 + ["screw"] * 5


def test_tsv_extra_columns_blank_lines_and_bom(tmp_path):
    path = tmp_path / "s.tsv"
    path.write_text("\ufeffaction\tend\tstart\tnote\n\nhandover\t4\t0\tfirst\n\nscrew\t9\t5\t\n", encoding="utf-8")
    segs = read_segments(path)
    assert segs.to_dict("list") == {"start": [0, 5], "end": [4, 9], "action": ["handover", "screw"]}
    # Line numbers in messages count the file's lines, blank ones included.
    bad = tmp_path / "bad.tsv"
    bad.write_text("start\tend\taction\n\n0\t4\thandover\n\n5\tnine\tscrew\n")
    with pytest.raises(SegmentsError, match=r"bad\.tsv line 5: field 'end' is 'nine'"):
        read_segments(bad)


def test_gaps_background_class_is_added_once_and_always(tmp_path):
    path = _write(tmp_path / "s.csv", "start,end,action\n0,3,handover\n7,9,screw\n")
    frames = np.arange(10)
    labels, classes = labels_from_segments(path, frames, CLASSES, gaps="background")
    assert classes == CLASSES + ["transition"]
    assert labels.tolist() == ["handover"] * 4 + ["transition"] * 3 + ["screw"] * 3
    # Same class list for a recording without gaps, so recordings share one list.
    full = _write(tmp_path / "full.csv", "start,end,action\n0,9,screw\n")
    assert labels_from_segments(full, frames, CLASSES, gaps="background")[1] == CLASSES + ["transition"]
    # An explicit transition class is not duplicated, and may be used in the file itself.
    explicit = _write(tmp_path / "e.csv", "start,end,action\n0,3,transition\n4,9,screw\n")
    labels, classes = labels_from_segments(explicit, frames, CLASSES + ["transition"], gaps="background")
    assert classes == CLASSES + ["transition"] and labels[0] == "transition"


def test_overlaps_last_lets_the_later_start_win(tmp_path):
    path = _write(tmp_path / "s.csv", "start,end,action\n0,9,screw\n3,4,handover\n")
    labels, _ = labels_from_segments(path, np.arange(10), CLASSES, overlaps="last")
    assert labels.tolist() == ["screw"] * 3 + ["handover"] * 2 + ["screw"] * 5


# ----------------------------------------------------------------------------- errors


def test_gap_error_names_first_unlabelled_frame(tmp_path):
    path = _write(tmp_path / "s.csv", "start,end,action\n0,3,handover\n7,9,screw\n")
    with pytest.raises(SegmentsError, match=r"s\.csv: frame 4 is in no segment \(3 frames"):
        labels_from_segments(path, np.arange(10), CLASSES)


def test_overlap_error_names_both_segments(tmp_path):
    path = _write(tmp_path / "s.csv", "start,end,action\n0,5,handover\n20,30,screw\n6,20,final_pose\n")
    with pytest.raises(
        SegmentsError,
        match=r"s\.csv line 4 \(6\.\.20 'final_pose'\) and .*s\.csv line 3 "
        r"\(20\.\.30 'screw'\)",
    ):
        labels_from_segments(path, np.arange(40), CLASSES)


def test_unknown_action_names_line(tmp_path):
    path = _write(tmp_path / "s.csv", "start,end,action\n0,5,handover\n6,9,hand_over\n")
    with pytest.raises(SegmentsError, match=r"s\.csv line 3: action 'hand_over' is not one of the classes"):
        labels_from_segments(path, np.arange(10), CLASSES)


@pytest.mark.parametrize("row", ["0,12,screw", "-1,5,screw"])
def test_segment_outside_frame_range(tmp_path, row):
    path = _write(tmp_path / "s.csv", f"start,end,action\n{row}\n")
    with pytest.raises(SegmentsError, match=r"s\.csv line 2: segment .* lies outside the recording's frames 0\.\.9"):
        labels_from_segments(path, np.arange(10), CLASSES)


@pytest.mark.parametrize(
    "text, message",
    [
        ("start,end,action\n5,4,screw\n", r"line 2: end 4 is before start 5"),
        ("start,end,action\n0,4.5,screw\n", r"line 2: field 'end' is '4.5'"),
        ("start,end,action\n0,4,\n", r"line 2: field 'action' is empty"),
        ("start,end,action\n0,4\n", r"line 2: 2 fields, the header has 3"),
        ("begin,end,action\n0,4,screw\n", r"line 1: header .* lacks columns \['start'\]"),
        ("", r"empty segments file"),
    ],
)
def test_malformed_files_name_the_line(tmp_path, text, message):
    path = _write(tmp_path / "s.csv", text)
    with pytest.raises(SegmentsError, match=message):
        labels_from_segments(path, np.arange(10), CLASSES)


def test_suffix_missing_file_and_bad_frames(tmp_path):
    with pytest.raises(SegmentsError, match=r"must end in \.csv or \.tsv"):
        read_segments(_write(tmp_path / "s.txt", "start,end,action\n"))
    with pytest.raises(SegmentsError, match="not found"):
        read_segments(tmp_path / "missing.csv")
    with pytest.raises(ValueError, match="strictly increasing: frame 3 is followed by 3"):
        labels_from_segments(
            pd.DataFrame({"start": [0], "end": [3], "action": ["screw"]}), np.array([1, 2, 3, 3]), CLASSES
        )
    with pytest.raises(SegmentsError, match=r"segments row 1: end 0 is before start 4"):
        labels_from_segments(
            pd.DataFrame({"start": [0, 4], "end": [3, 0], "action": ["screw"] * 2}), np.arange(5), CLASSES
        )
    with pytest.raises(ValueError, match="gaps must be"):
        labels_from_segments(tmp_path / "x.csv", np.arange(5), CLASSES, gaps="fill")


def test_write_segments_is_atomic_and_validates(tmp_path):
    path = tmp_path / "out" / "s.csv"
    write_segments(pd.DataFrame({"start": [0, 5], "end": [4, 9], "action": ["a", "b"]}), path)
    before = path.read_text()
    assert before == "start,end,action\n0,4,a\n5,9,b\n"
    with pytest.raises(SegmentsError, match="row 1: end 2 is before start 5"):
        write_segments(pd.DataFrame({"start": [0, 5], "end": [4, 2], "action": ["a", "b"]}), path)
    assert path.read_text() == before
    assert sorted(p.name for p in path.parent.iterdir()) == ["s.csv"]  # no temporary file left behind
    write_segments(pd.DataFrame({"start": [0], "end": [9], "action": ["c"]}), path)
    assert read_segments(path).to_dict("list") == {"start": [0], "end": [9], "action": ["c"]}

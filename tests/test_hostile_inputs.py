"""Issue 11's bare tracebacks and silent wrongs, each as a test: a clear error naming the file or field.

(The manifest's fields are in test_manifest_schema.py, `--overwrite` in test_outputs.py, exact resume in
test_extract_resume.py, property-based loader tests in test_loaders_hypothesis.py.)
"""

import contextlib
import errno
import io
import json

import numpy as np
import pandas as pd
import pytest

from har_utils.cli import main
from har_utils.core.dataset import frame_table, write_dataset
from har_utils.core.features import pose2d_columns
from har_utils.core.interfaces import Frame
from har_utils.models.hparams import check_hparams, parse_overrides
from har_utils.perception.featurizer import people_in_frame
from har_utils.perception.openpose_json import OpenPoseError, read_openpose_folder
from har_utils.perception.pose_backends import OpenPoseJsonPoses, PoseInputError


def har(*args):
    """(exit code, stderr) of the har command run in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main([str(a) for a in args])
    return code, err.getvalue()


def _keypoints(folder, name, values):
    folder.mkdir(exist_ok=True)
    (folder / name).write_text(json.dumps({"people": [{"pose_keypoints_2d": values}]}))
    return folder


GOOD = [10.0, 20.0, 0.9] * 25


def test_openpose_23_digit_frame_number_is_named(tmp_path):
    f = _keypoints(tmp_path / "op", "12345678901234567890123_keypoints.json", GOOD)
    code, err = har("import-openpose", f, tmp_path / "ds")
    assert (
        code == 2 and "12345678901234567890123_keypoints.json: frame number" in err and not (tmp_path / "ds").exists()
    )


def test_openpose_folder_named_like_a_keypoints_file_is_named(tmp_path):
    f = _keypoints(tmp_path / "op", "0_keypoints.json", GOOD)
    (f / "99_keypoints.json").mkdir()
    with pytest.raises(OpenPoseError, match="99_keypoints.json: is a folder"):
        read_openpose_folder(f)


@pytest.mark.parametrize(
    "bad, says",
    [([True] + GOOD[1:], "holds True"), ([-5.0] + GOOD[1:], "x, y >= 0"), ([5.0, -0.5] + GOOD[2:], "x, y >= 0")],
)
def test_openpose_bool_or_negative_coordinate_is_refused(tmp_path, bad, says):
    f = _keypoints(tmp_path / "op", "0_keypoints.json", bad)
    with pytest.raises(OpenPoseError, match=f"0_keypoints.json.*{says}"):
        read_openpose_folder(f)


def test_import_openpose_fps_inf_and_unsafe_recording_id(tmp_path):
    f = _keypoints(tmp_path / "op", "0_keypoints.json", GOOD)
    code, err = har("import-openpose", f, tmp_path / "ds", "--fps", "inf")
    assert code == 2 and "fps must be a finite positive number" in err
    code, err = har("import-openpose", f, tmp_path / "ds", "--recording", "../../x")
    assert code == 2 and "'../../x' is not a safe name" in err and "recordings[0].id" in err
    assert list(tmp_path.iterdir()) == [tmp_path / "op"]  # nothing written anywhere


def test_openpose_poses_of_another_video_size_are_refused_in_extraction(tmp_path):
    f = _keypoints(tmp_path / "op", "0_keypoints.json", [1900.0, 20.0, 0.9] * 25)
    frame = Frame(index=0, time=0.0, color=np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(PoseInputError, match=r"joint at \(1900.0, 20.0\), outside the 640x480 colour image"):
        people_in_frame(OpenPoseJsonPoses(f), frame, "recording 'r' frame 0")


def test_params_file_and_set_yaml_errors_name_the_source(tmp_path):
    evil = tmp_path / "evil.yaml"
    evil.write_text('!!python/object/apply:os.system ["echo owned"]\n')
    broken = tmp_path / "broken.yaml"
    broken.write_text("a: [1\n")
    for path in (evil, broken):
        code, err = har("train", tmp_path, "--model", "fnn", "--params", path)
        assert code == 2 and f"{path}: not valid YAML" in err and "Traceback" not in err
    with pytest.raises(ValueError, match="--set lr: .*not a YAML value"):
        parse_overrides(["lr=!!python/object/apply:os.system"])
    with pytest.raises(ValueError, match="--set windows: .*not a YAML value"):
        parse_overrides(["windows=[1"])


@pytest.mark.parametrize(
    "pair, says",
    [
        ("n_val=-1", "'n_val' is -1"),
        ("lr=inf", "'lr' is inf"),
        ("seed=abc", "'seed' is 'abc'"),
        ("epochs=0", "'epochs' is 0"),
        ("dropout=1.5", "'dropout' is 1.5"),
        ("windows=[3, 0]", "'windows'"),
        ("shuffle=maybe", "'shuffle'"),
        ("lr=nan", "'lr' is nan"),
    ],
)
def test_bad_hyper_parameters_are_refused_naming_them(pair, says):
    with pytest.raises(ValueError, match=f"hyper-parameter {says}"):
        check_hparams(parse_overrides([pair]))


def test_hyper_parameters_of_the_shipped_files_pass():
    from har_utils.models.hparams import load_hparams
    from har_utils.models.registry import names as model_names

    for task in ("ech", "ccd"):
        for model in model_names():
            for profile in (None, "quick", "thesis"):
                load_hparams(task, model, profile)  # raises on any bad value


def test_labels_dir_missing_or_incomplete_is_an_error(tmp_path):
    rec = tmp_path / "rec"
    code, err = har("record", "synthetic:ech?size=64x48", rec, "--frames", 3)
    assert code == 0, err
    code, err = har("extract", rec, "--out", tmp_path / "ds", "--pose", "mediapipe", "--labels-dir", tmp_path / "lbls")
    assert code == 2 and "--labels-dir" in err and "no such folder" in err
    (tmp_path / "labels").mkdir()
    code, err = har(
        "extract", rec, "--out", tmp_path / "ds", "--pose", "mediapipe", "--labels-dir", tmp_path / "labels"
    )
    assert code == 2 and f"{tmp_path / 'labels' / 'rec.csv'}" in err and not (tmp_path / "ds").exists()


def test_a_camera_that_is_not_there_is_named(tmp_path):
    code, err = har("record", "webcam:7", tmp_path / "r")
    assert code == 2 and "no camera at index 7" in err


def test_disk_full_while_writing_a_dataset_names_the_file_and_leaves_nothing(tmp_path, monkeypatch):
    real = pd.DataFrame.to_parquet
    calls = []

    def full_disk(self, path, *a, **kw):
        calls.append(path)
        if len(calls) == 2:
            real(self, path, *a, **kw)  # a partial file exists when the disk fills up
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, path, *a, **kw)

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full_disk)
    code, err = har("synth", "ech", tmp_path / "ds", "--runs", "2", "--operators", "1", "--scale", "0.1")
    assert code == 2 and f"{tmp_path / 'ds' / 'recordings'}" in err and "No space left on device" in err, err
    assert list(tmp_path.iterdir()) == []  # no dataset, no hidden temporary


def test_disk_full_during_extraction_names_the_chunk_and_the_rerun_resumes(tmp_path, monkeypatch):
    from har_utils.perception.extract import extract_recording
    from test_extract import ScriptedPose, make_frame

    real = pd.DataFrame.to_parquet
    calls = []

    def full_disk(self, path, *a, **kw):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, path, *a, **kw)

    frames = [make_frame(k) for k in range(20)]
    monkeypatch.setattr(pd.DataFrame, "to_parquet", full_disk)
    with pytest.raises(OSError, match=r"No space left on device.*resumes") as e:
        extract_recording(frames, {"id": "r1"}, tmp_path / "ds", ScriptedPose(), None, chunk_frames=4, progress=False)
    assert e.value.filename.endswith("chunk_00000008+00004.parquet")
    work = tmp_path / ".ds.extract" / "r1"
    assert sorted(p.name for p in work.glob("*chunk*")) == [
        "chunk_00000000+00004.parquet",
        "chunk_00000004+00004.parquet",
    ]  # no torn temporary
    monkeypatch.setattr(pd.DataFrame, "to_parquet", real)
    ds = extract_recording(frames, {"id": "r1"}, tmp_path / "ds", ScriptedPose(), None, chunk_frames=4, progress=False)
    assert ds.manifest.extra["recordings"]["r1"]["resumed_from_row"] == 8 and ds.n_frames() == 20


def test_unsafe_recording_id_is_refused_before_extracting(tmp_path):
    from har_utils.perception.extract import ExtractError, extract_recording
    from test_extract import ScriptedPose, make_frame

    pose = ScriptedPose()
    with pytest.raises(ExtractError, match=r"\['../../x'\] are not safe names"):
        extract_recording([make_frame(0)], {"id": "../../x"}, tmp_path / "ds", pose, None, progress=False)
    assert pose.calls == [] and list(tmp_path.iterdir()) == []


def test_a_label_that_makes_no_safe_id_still_imports_as_csv(tmp_path):
    csv = tmp_path / "x.csv"
    header = (
        ",".join(
            f"{j}_x,{j}_y"
            for j in (
                "nose neck Rshoulder Relbow Rwrist Lshoulder Lelbow Lwrist Rhip Rknee "
                "Rankle Lhip Lknee Lankle Reye Leye Rear Lear"
            ).split()
        )
        + ",class"
    )
    csv.write_text(header + "\n" + "".join(",".join(["0.5"] * 36) + ",wave hand\n" for _ in range(4)))
    code, err = har("import-csv", csv, tmp_path / "ds", "--fps", 10)
    assert code == 0, err
    from har_utils.core.dataset import read_dataset

    assert read_dataset(tmp_path / "ds").recording_ids == ["wave_hand_000"]


def test_write_dataset_refuses_values_beyond_float32(tmp_path):
    cols = pose2d_columns()
    t = frame_table("r", "", np.arange(3), 10, {c: np.ones(3) for c in cols})
    t[cols[0]] = np.array([1.0, 1e39, 1.0])  # float64 column, finite, overflows float32
    with pytest.raises(ValueError, match=rf"column '{cols[0]}' = 1e\+39 at frame 1 does not fit in float32"):
        write_dataset(tmp_path / "ds", task="t", classes=[], fps=10, groups={"pose2d": cols}, tables={"r": t})
    assert list(tmp_path.iterdir()) == []

"""Issue 24's last bad inputs, each as a test: a one-line error naming the file, field and real value,
with nothing written."""

import contextlib
import io
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from har_utils.cli import main
from har_utils.core.dataset import frame_table, write_dataset
from har_utils.core.features import depth_columns, group_of, pose2d_columns
from har_utils.live.options import LiveError
from har_utils.models import model_file, train
from har_utils.models.model_file import ModelFileError, read_predictor, save_predictor


def _fnn_folder(tmp_path, n_features=6, columns=None, info=None):
    """A saved FNN with untrained weights: what the loaders see of a model."""
    columns = columns or [f"f{i}" for i in range(n_features)]
    n_features = len(columns)
    groups = {"pose2d": slice(0, 4), "depth": slice(4, n_features)}
    hp = train.training_defaults("fnn")
    predictor = train.rebuild_predictor(
        "fnn",
        2,
        groups,
        hp,
        np.zeros(n_features, np.float32),
        np.ones(n_features, np.float32),
        class_names=["a", "b"],
        feature_names=columns,
    )
    return save_predictor(tmp_path / "m", predictor, model="fnn", groups=groups, hparams=hp, info=info)


def test_a_model_file_edited_to_60000_features_is_refused_before_the_net_is_built(tmp_path, monkeypatch):
    folder = _fnn_folder(tmp_path)
    manifest_file = folder / "har_model.json"
    good = json.loads(manifest_file.read_text())
    F = 60000  # the FNN's first two layers would be F x F and F x F/2: 21 GB of float32
    manifest_file.write_text(
        json.dumps(
            {
                **good,
                "n_features": F,
                "columns": [f"f{i}" for i in range(F)],
                "groups": {"pose2d": [0, 4], "depth": [4, F]},
                "standardisation": {"mean": [0.0] * F, "std": [1.0] * F},
            }
        )
    )
    devices = []
    real = train.rebuild_predictor

    def recording(*a, device="cpu", **kw):
        devices.append(device)
        return real(*a, device=device, **kw)

    monkeypatch.setattr(model_file, "rebuild_predictor", recording)
    with pytest.raises(ModelFileError) as e:
        read_predictor(folder)
    assert str(folder / "weights.pt") in str(e.value) and "n_features=60000" in str(e.value)
    assert "tensor 'mean' is (6,)" in str(e.value) and "gives (60000,)" in str(e.value)
    assert devices == ["meta"]  # no net with storage was built
    monkeypatch.setattr(model_file, "rebuild_predictor", real)
    manifest_file.write_text(json.dumps(good))
    assert read_predictor(folder).n_features == 6  # the untouched file still loads


def har(*args):
    """(exit code, stderr) of the har command run in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main([str(a) for a in args])
    return code, err.getvalue()


@pytest.mark.parametrize(
    "text, says",
    [
        ("dropout: 0.9\n", ": dropout: not a hyper-parameter of model 'fnn'"),
        ("models:\n  fnn:\n    dropout: 0.9\n", r": models.fnn has unknown hyper-parameters \['dropout'\]"),
        ("common:\n  dropuot: 0.9\n", r": common has unknown hyper-parameters \['dropuot'\]"),
        ("models:\n  resnet:\n    lr: 0.1\n", r": models \['resnet'\] are not registered models"),
    ],
)
def test_a_params_file_key_the_model_does_not_read_is_refused_like_set(tmp_path, monkeypatch, text, says):
    monkeypatch.chdir(tmp_path)  # the default MLflow store would be made here
    params = tmp_path / "p.yaml"
    params.write_text(text)
    code, err = har("train", tmp_path, "--model", "fnn", "--params", params)
    assert code == 2 and re.search(re.escape(str(params)) + says, err) and len(err.strip().splitlines()) == 1, err
    code, set_err = har("train", tmp_path, "--model", "fnn", "--set", "dropout=0.9")
    assert code == 2 and "--set dropout: not a hyper-parameter of model 'fnn'" in set_err
    assert list(tmp_path.iterdir()) == [params]  # no run, no store


def test_a_common_key_of_another_model_is_neither_applied_nor_logged():
    from har_utils.models.hparams import params_file_overrides

    assert params_file_overrides({"common": {"dropout": 0.9, "lr": 0.01}}, "fnn", Path("p.yaml")) == {"lr": 0.01}
    assert params_file_overrides({"common": {"dropout": 0.9}}, "lstm1s", Path("p.yaml")) == {"dropout": 0.9}


def _sqlite_full() -> Exception:
    """What MLflow raises when SQLite reports SQLITE_FULL: its MlflowException from sqlalchemy's error."""
    import sqlite3

    import sqlalchemy.exc
    from mlflow.exceptions import MlflowException

    orig = sqlite3.OperationalError("database or disk is full")
    wrapped = sqlalchemy.exc.OperationalError("INSERT INTO metrics ...", {}, orig)
    try:
        try:
            raise wrapped from orig
        except sqlalchemy.exc.OperationalError as e:
            raise MlflowException(message=str(e)) from e
    except MlflowException as e:
        return e


def test_a_full_disk_under_the_store_is_one_line_naming_it_injected(mlflow_store, monkeypatch, caplog):
    """Injected at MLflow's boundary (the test of a real full filesystem below needs root)."""
    import errno
    import logging

    import mlflow
    from mlflow.tracking import MlflowClient

    from har_utils.experiments.mlflow_io import StoreFullError, tracked_run

    def full(*a, **kw):
        try:
            raise _sqlite_full()
        except Exception:
            logging.getLogger("mlflow.store.db.utils").exception("SQLAlchemy database error.")  # as MLflow does
            raise

    with pytest.raises(StoreFullError) as e:
        with tracked_run("x", "r") as run:
            monkeypatch.setattr(mlflow, "log_metric", full)
            mlflow.log_metric("m", 1.0)
    db = mlflow_store[len("sqlite:///") :]
    assert str(e.value).startswith(f"{db}: no space left on device") and "\n" not in str(e.value)
    assert isinstance(e.value, OSError) and e.value.errno == errno.ENOSPC
    assert "SQLAlchemy database error" not in caplog.text  # the traceback MLflow logs is not shown
    assert MlflowClient().get_run(run.info.run_id).info.status == "FAILED"
    with pytest.raises(ValueError, match="not the store"), tracked_run("x", "r2"):
        raise ValueError("not the store")  # any other error passes unchanged


@pytest.mark.slow
def test_har_train_on_a_full_tmpfs_says_no_space_left_naming_the_store(tiny_ech, tmp_path, _empty_mlflow_db):
    """A real full filesystem: a 3 MB tmpfs holding the store, filled up (needs root to mount)."""
    import os
    import shutil
    import subprocess

    full = tmp_path / "full"
    full.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3M", "tmpfs", str(full)]).returncode:
        pytest.skip("mounting a tmpfs needs root; the injected test above covers the same path")
    try:
        (full / "mlruns").mkdir()
        shutil.copy(_empty_mlflow_db, full / "mlruns" / "mlflow.db")
        with open(full / "filler", "wb", buffering=0) as fh:  # fill the filesystem to the last block
            with contextlib.suppress(OSError):
                while True:
                    fh.write(b"\0" * 4096)
        env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
        # a process of its own: an open store in this one would keep the mount busy
        env.update(HAR_MLRUNS=str(full / "mlruns"), PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
        args = ["train", str(tiny_ech.path), "--model", "fnn", "--features", "2d", "--set", "epochs=1", "--quiet"]
        done = subprocess.run(
            [sys.executable, "-c", "import sys; from har_utils.cli import main; sys.exit(main())", *args],
            env=env,
            capture_output=True,
            text=True,
        )
        assert done.returncode == 2 and done.stderr.strip().splitlines() == [
            f"har train: error: {full / 'mlruns' / 'mlflow.db'}: no space left on device (the MLflow store; "
            "SQLite: database or disk is full): free space there, or move the store (HAR_MLRUNS=<folder> or "
            "MLFLOW_TRACKING_URI)"
        ], done.stderr
    finally:
        subprocess.run(["umount", str(full)], check=True)


@pytest.mark.parametrize("value", [1e39, 1e300])
def test_an_openpose_coordinate_beyond_float32_names_file_joint_and_value(tmp_path, value):
    folder = tmp_path / "op"
    folder.mkdir()
    for k in range(8):
        values = [10.0, 20.0, 0.9] * 25  # BODY_25
        if k == 5:
            values[3 * 4 + 1] = value  # joint 4 (RWrist) y
        (folder / f"{k}_keypoints.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": values}]}))
    code, err = har("import-openpose", folder, tmp_path / "ds")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"{folder / '5_keypoints.json'}: person 0 joint 4 (r_wrist) has y = {value:.6g}, which does not fit" in err
    assert list(tmp_path.iterdir()) == [folder]


def test_a_tas_feature_beyond_float32_names_file_row_column_and_value(tmp_path):
    from test_tas import make_tas

    make_tas(tmp_path / "tas")
    path = sorted((tmp_path / "tas" / "features").glob("*.npy"))[0]
    x = np.load(path).astype(np.float64)
    x[3, 5] = 1e300
    np.save(path, x)
    code, err = har("import-tas", tmp_path / "tas", tmp_path / "ds")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"{path}: row 3 (feat.f3) is 1e+300 at frame 5, which does not fit in float32" in err
    assert not (tmp_path / "ds").exists()


def _pose_dataset(folder, task, columns, recordings=("r0",)):
    tables = {r: frame_table(r, "", np.arange(5), 10, {c: np.full(5, 0.5) for c in columns}) for r in recordings}
    groups = {g: [c for c in columns if group_of(c) == g] for g in dict.fromkeys(group_of(c) for c in columns)}
    write_dataset(folder, task=task, classes=[], fps=10, groups=groups, tables=tables)
    return folder


MODEL_COLUMNS = pose2d_columns()[:4] + depth_columns()[:2]


def test_live_replay_of_a_dataset_without_the_models_columns_says_so(tmp_path):
    model = _fnn_folder(tmp_path, columns=MODEL_COLUMNS, info={"task": "ech", "fps": 10})
    other = _pose_dataset(tmp_path / "ccd", "ccd", pose2d_columns())  # 2D only, another task
    code, err = har("live", "--model", model, "--source", f"replay:{other}", "--no-publish", "--as-fast-as-possible")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert (
        f"{other}: is a dataset of task 'ccd', the model's is 'ech', and it lacks 2 of the model's 6 feature "
        "columns (e.g. ['depth.nose', 'depth.neck']; it has the groups ['pose2d'])"
    ) in err


def test_live_replay_of_another_dataset_falls_back_from_the_runs_test_recording(tmp_path, monkeypatch, capsys):
    from har_utils.live import sources
    from har_utils.live.streaming import LoadedModel

    loaded = LoadedModel("m", None, "run", MODEL_COLUMNS, ["a", "b"], {"task": "ech"})
    monkeypatch.setattr(sources, "_test_recording", lambda loaded: "P3_run2")  # of the dataset it was trained on
    same = _pose_dataset(tmp_path / "ech", "ech", MODEL_COLUMNS, recordings=("a0", "a1"))
    replay, _ = sources.open_live_source(f"replay:{same}", loaded, realtime=False)
    assert replay.recording_id == "a0"
    assert (
        "replaying a0 (the dataset's first; the model's test recording 'P3_run2' is not in it)"
        in capsys.readouterr().err
    )
    other = _pose_dataset(tmp_path / "other", "ccd", MODEL_COLUMNS)
    sources.open_live_source(f"replay:{other}", loaded, realtime=False)
    assert "is a dataset of task 'ccd', the model was trained on 'ech'" in capsys.readouterr().err
    with pytest.raises(LiveError, match=r"no recording 'zz'"):
        sources.open_live_source(f"replay:{same}", loaded, recording="zz", realtime=False)


@pytest.mark.parametrize(
    "uri", ["file:/tmp/har-nowhere/mlruns", "file:///tmp/har-nowhere/mlruns", "/tmp/har-nowhere/mlruns"]
)
def test_a_file_store_tracking_uri_is_one_line_naming_the_variable_and_what_to_set(tiny_ech, monkeypatch, uri):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.delenv("MLFLOW_ALLOW_FILE_STORE", raising=False)
    code, err = har("train", tiny_ech.path, "--model", "fnn", "--features", "2d", "--set", "epochs=1", "--quiet")
    assert code == 2 and err.strip().splitlines() == [
        f"har train: error: MLFLOW_TRACKING_URI={uri}: MLflow's file store is in maintenance mode and refused; "
        "use a database, e.g. MLFLOW_TRACKING_URI=sqlite:////tmp/har-nowhere/mlruns/mlflow.db (or unset it for "
        "the project's store), or set MLFLOW_ALLOW_FILE_STORE=true"
    ], err
    assert not Path("/tmp/har-nowhere").exists()  # refused before anything was written

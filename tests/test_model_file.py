"""Model files that loading executes nothing from (issue 11, serious #1) and the MLflow pyfunc with a
signature and an input example (issue 12)."""

from __future__ import annotations

import json
import pickle
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import har_utils
from har_utils.cli import main as har
from har_utils.core.features import group_slices
from har_utils.experiments.model_io import logged_model_uri
from har_utils.live.streaming import load_model
from har_utils.models import model_file, registry
from har_utils.models.model_file import (
    ModelFileError,
    PickledModelError,
    read_model_manifest,
    read_predictor,
    save_model,
)
from har_utils.models.train import build_classifier

# small, fast versions of every registered model (each model's own keys)
SMALL = {
    "fnn": {},
    "lstm1s": {"window": 4},
    "lstm3s": {"window": 3},
    "tslstm": {"windows": [2, 5]},
    "mstcn": {"stages": 2, "layers": 4, "channels": 8, "causal": True},
    "msgcn": {"graph_channels": 2, "stages": 2, "layers": 3, "channels": 8, "causal": True},
}


def _fit(ds, name: str, features: str = "3d", **hp):
    groups = ds.feature_groups(features)
    columns = [c for cols in groups.values() for c in cols]
    recs = [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes)) for r in ds.recording_ids]
    clf = build_classifier(
        name,
        len(ds.classes),
        group_slices(groups),
        {"epochs": 1, "threads": 1, **hp},
        seed=0,
        class_names=ds.classes,
        feature_names=columns,
    )
    clf.fit(recs[:2], recs[2:3], progress=False)
    return clf, columns


class _Evil:
    """A pickle that, when unpickled, writes `marker`: what a hostile model file would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return exec, (f"with open({str(self.marker)!r}, 'w') as f: f.write('pwned')",)


def _evil_pickle(marker: Path) -> bytes:
    return pickle.dumps({"net.weight": _Evil(marker)}, protocol=2)  # torch.save's protocol


@pytest.fixture(scope="module")
def lstm_clf(tiny_ech):
    return _fit(tiny_ech, "lstm1s", window=4)


@pytest.fixture
def folder(lstm_clf, tmp_path):
    clf, _ = lstm_clf
    return save_model(tmp_path / "m", clf, {"task": "ech", "fps": 13, "image_size": [1920, 1080]})


def test_every_registered_model_round_trips_bit_identically(tiny_ech, tmp_path):
    assert set(SMALL) == set(registry.names()), "a new model needs a SMALL entry here"
    for name in registry.names():
        clf, columns = _fit(tiny_ech, name, **SMALL[name])
        path = save_model(tmp_path / name, clf, {"task": "ech"})
        rng = torch.get_rng_state()
        loaded = read_predictor(path)
        assert torch.equal(torch.get_rng_state(), rng)  # rebuilding leaves torch's RNG alone
        assert type(loaded) is type(clf.predictor) and loaded.windows == clf.predictor.windows
        assert [type(n) for n in loaded.nets] == [type(n) for n in clf.predictor.nets]
        for rid in tiny_ech.recording_ids[:2]:
            X = tiny_ech.recordings[rid].matrix(columns)
            assert np.array_equal(loaded.predict_proba(X), clf.predictor.predict_proba(X)), name
        manifest = read_model_manifest(path)
        assert manifest["model"] == name and manifest["columns"] == columns and manifest["classes"] == tiny_ech.classes
        assert manifest["hparams"] == json.loads(json.dumps(clf.hparams))  # resolved, as trained
        assert sorted(p.name for p in path.iterdir()) == [".har_output.json", "har_model.json", "weights.pt"]


def test_a_manifest_with_hparams_missing_or_wrong_is_refused_naming_the_field(folder):
    manifest_file = folder / "har_model.json"
    good = json.loads(manifest_file.read_text())
    cases = [
        ({"format_version": 3}, "format_version is 3: written by a newer har_utils"),
        ({"model": "resnet"}, "model 'resnet' is not a registered model"),
        ({"classes": good["classes"][:-1]}, "classes must be a list of"),
        (
            {"standardisation": {"mean": good["standardisation"]["mean"], "std": [0.0] * good["n_features"]}},
            "standardisation.std must be > 0",
        ),
        (
            {"hparams": {k: v for k, v in good["hparams"].items() if k != "window"}},
            r"hyper-parameters \['window'\] are missing",
        ),
        ({"hparams": {**good["hparams"], "window": 0}}, "window=0 must be an integer >= 1"),
        ({"hparams": {**good["hparams"], "window": 5}}, r"windows \[4\] disagree with the hparams"),
        (
            {"groups": {"pose2d": [0, 10]}},
            f"groups do not fit n_features={good['n_features']}: feature groups .* cover 10 columns",
        ),
        (
            {
                "n_features": good["n_features"] - 1,
                "columns": good["columns"][:-1],
                "standardisation": {k: v[:-1] for k, v in good["standardisation"].items()},
                "groups": {"pose2d": [0, 10], "depth": [10, good["n_features"] - 1]},
            },
            "does not fit the net",
        ),
    ]
    for change, message in cases:
        manifest_file.write_text(json.dumps({**good, **change}))
        with pytest.raises(ModelFileError, match=message) as e:
            read_predictor(folder)
            pytest.fail(f"accepted {change}")
        assert "har_model.json" in str(e.value) or "weights.pt" in str(e.value)
    manifest_file.write_text("{not json")
    with pytest.raises(ModelFileError, match="har_model.json: not valid JSON"):
        read_predictor(folder)
    manifest_file.write_text(json.dumps(good).replace('"n_features": ', '"n_features": NaN, "x": '))
    with pytest.raises(ModelFileError, match="not valid JSON"):
        read_predictor(folder)
    manifest_file.write_text(json.dumps(good))
    (folder / "weights.pt").unlink()
    with pytest.raises(ModelFileError, match="weights.pt: no such file"):
        read_predictor(folder)


def test_changed_or_hostile_weights_are_refused_and_never_run(folder, tmp_path):
    weights = folder / "weights.pt"
    data = bytearray(weights.read_bytes())
    data[-20] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="weights.pt: sha256 .* differs from weights_sha256"):
        read_predictor(folder)

    # a hostile pickle whose sha256 was put into the JSON as well: weights_only refuses to unpickle it
    marker = tmp_path / "pwned"
    evil = _evil_pickle(marker)
    weights.write_bytes(evil)
    manifest = json.loads((folder / "har_model.json").read_text())
    import hashlib

    manifest["weights_sha256"] = hashlib.sha256(evil).hexdigest()
    (folder / "har_model.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="weights.pt: holds more than tensors, refused"):
        read_predictor(folder)
    assert not marker.exists()
    # the same pickle loaded the unsafe way really runs: the test would notice if it stopped doing so
    pickle.loads(evil)
    assert marker.read_text() == "pwned"


def test_an_mlmodel_pointing_outside_the_folder_is_refused(folder, tmp_path):
    mlflow_folder = tmp_path / "mlflow_model"
    mlflow_folder.mkdir()
    (mlflow_folder / "MLmodel").write_text(
        f"flavors:\n  python_function:\n    artifacts:\n      har_model:\n        path: ../{folder.name}\n"
    )
    with pytest.raises(ModelFileError, match="points outside the model folder"):
        model_file.model_dir(mlflow_folder)
    (mlflow_folder / "MLmodel").write_text("flavors:\n  sklearn: {}\n")
    with pytest.raises(ModelFileError, match="no 'har_model' artifact"):
        model_file.model_dir(mlflow_folder)


def test_save_refuses_to_replace_a_folder_it_did_not_write(lstm_clf, tmp_path):
    clf, _ = lstm_clf
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(FileExistsError, match="not a model folder"):
        save_model(other, clf)
    assert (other / "keep.txt").exists()
    path = save_model(tmp_path / "m", clf)
    with pytest.raises(FileExistsError):
        save_model(path, clf)
    save_model(path, clf, overwrite=True)
    assert read_predictor(path).windows == (4,)


def test_logged_model_is_a_pyfunc_with_signature_that_equals_hars_loader(tiny_ech, mlflow_store, tmp_path):
    import mlflow

    from har_utils.experiments.experiment import run_experiment

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_experiment(
            tiny_ech,
            "lstm1s",
            features="3d",
            overrides={"epochs": 1, "window": 4},
            experiment="model-file",
            log_figures=False,
            progress=False,
            threads=1,
        )
    # no pickle / cloudpickle / type-hint warning per training any more (issue 12, quiet console)
    noisy = [str(w.message) for w in caught if "pickle" in str(w.message).lower() or "type hint" in str(w.message)]
    assert noisy == []
    uri = f"runs:/{res.run_id}/model"  # har's alias; MLflow's own loader takes the logged model's URI
    pyfunc = mlflow.pyfunc.load_model(logged_model_uri(uri))
    sig = pyfunc.metadata.signature
    loaded = load_model(uri)
    assert sig is not None and sig.inputs.input_names() == loaded.columns
    assert all(c.required for c in sig.inputs.inputs)
    assert sig.outputs.input_names() == [f"prob.{c}" for c in tiny_ech.classes]
    example = pyfunc.metadata.load_input_example(mlflow.artifacts.download_artifacts(logged_model_uri(uri)))
    assert list(example.columns) == loaded.columns and len(example) == 20

    test_id = res.folds[0].fold.test[0]
    table = tiny_ech.recordings[test_id].table  # the dataset's frame table: extra columns are ignored
    via_pyfunc = pyfunc.predict(table)
    via_har = loaded.predictor.predict_proba(tiny_ech.recordings[test_id].matrix(loaded.columns))
    assert list(via_pyfunc.columns) == [f"prob.{c}" for c in tiny_ech.classes]
    assert np.array_equal(via_pyfunc.to_numpy(), via_har)
    logged = res.predictions[[f"prob.{c}" for c in tiny_ech.classes]].to_numpy()
    assert np.array_equal(via_har, logged)
    assert loaded.task == "ech" and loaded.fps == 13 and loaded.info["model"] == "lstm1s"
    with pytest.raises(Exception, match="pose2d.nose.x"):
        pyfunc.predict(table.drop(columns=["pose2d.nose.x"]))

    # a downloaded copy with hostile pickles dropped in: har's loader reads only the JSON and weights
    local = Path(mlflow.artifacts.download_artifacts(logged_model_uri(uri), dst_path=str(tmp_path / "dl")))
    marker = tmp_path / "pwned"
    evil = _evil_pickle(marker)
    for name in ("python_model.pkl", "data/model.pth", "model.pkl", "artifacts/har_model/weights.pkl"):
        (local / name).parent.mkdir(parents=True, exist_ok=True)
        (local / name).write_bytes(evil)
    again = load_model(str(local))
    assert np.array_equal(again.predictor.predict_proba(table[loaded.columns].to_numpy()), via_har)
    assert not marker.exists()


def test_pickled_models_load_only_with_trust_pickle(tiny_ech, lstm_clf, tmp_path, capsys):
    import mlflow.pytorch

    from har_utils.experiments.model_io import TrustedPickleWarning, convert_pickled_model

    clf, columns = lstm_clf
    old = tmp_path / "old"
    mlflow.pytorch.save_model(
        clf.predictor, old, serialization_format="pickle", pip_requirements=["torch", "har-utils"]
    )
    with pytest.raises(PickledModelError, match="can run arbitrary code.*--trust-pickle"):
        load_model(str(old))
    with pytest.warns(TrustedPickleWarning, match="only for models you logged yourself"):
        trusted = load_model(str(old), trust_pickle=True)
    X = tiny_ech.recordings[tiny_ech.recording_ids[0]].matrix(columns)
    assert np.array_equal(trusted.predictor.predict_proba(X), clf.predictor.predict_proba(X))

    args = [
        "--model",
        str(old),
        "--source",
        f"replay:{tiny_ech.path}",
        "--as-fast-as-possible",
        "--no-publish",
        "--max-frames",
        "5",
    ]
    assert har(["live"] + args) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    with pytest.warns(TrustedPickleWarning):
        assert har(["live"] + args + ["--trust-pickle"]) == 0

    # re-log it once as a safe model folder
    info = {
        "model": "lstm1s",
        "groups": {g: list(c) for g, c in tiny_ech.feature_groups("3d").items()},
        "classes": tiny_ech.classes,
        "hparams": {"epochs": 1, "threads": 1, "window": 4, "seed": 0},
        "task": "ech",
        "fps": 13,
    }
    with pytest.warns(TrustedPickleWarning):
        new = convert_pickled_model(str(old), tmp_path / "converted", model_info=info)
    assert np.array_equal(read_predictor(new).predict_proba(X), clf.predictor.predict_proba(X))
    assert har(["live", "--model", str(new)] + args[2:]) == 0


def test_the_frame_table_must_hold_the_model_columns_as_numbers(lstm_clf):
    clf, columns = lstm_clf
    table = pd.DataFrame(np.zeros((3, len(columns))), columns=columns)
    assert model_file.predict_frame_table(clf.predictor, table).shape == (3, len(clf.class_names))
    with pytest.raises(ValueError, match="lacks 1 of the model's"):
        model_file.predict_frame_table(clf.predictor, table.drop(columns=[columns[0]]))
    with pytest.raises(ValueError, match="must be numbers"):
        model_file.predict_frame_table(clf.predictor, table.assign(**{columns[0]: "x"}))
    with pytest.raises(TypeError, match="pandas DataFrame"):
        model_file.predict_frame_table(clf.predictor, table.to_numpy())


def test_the_logged_code_file_is_plain_and_imports_only_har_utils_and_mlflow():
    import ast

    from har_utils.experiments.model_io import PYFUNC_CODE

    tree = ast.parse(PYFUNC_CODE.read_text())
    roots = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    roots |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert roots == {"mlflow", "pandas", "har_utils"}


def test_the_loader_name_that_models_logged_before_issue_23_import_still_exists():
    """Their stored copy of mlflow_pyfunc.py runs `from har_utils.models.model_file import load_model_file`."""
    assert model_file.load_model_file is model_file.read_predictor
    assert "load_model_file" not in model_file.__all__ and "load_model_file" not in har_utils.__all__

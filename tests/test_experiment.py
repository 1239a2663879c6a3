"""End to end: a small simulated dataset through run_experiment into MLflow and back."""
import json
from pathlib import Path

import mlflow.pytorch
import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from har_utils.experiments.experiment import run_experiment
from har_utils.models.hparams import MODELS

QUICK = {"epochs": 2}


def _artifacts(client, run_id, path=""):
    out = []
    for f in client.list_artifacts(run_id, path):
        out += _artifacts(client, run_id, f.path) if f.is_dir else [f.path]
    return out


def test_run_logs_everything_and_model_round_trips(tiny_ech, mlflow_store):
    res = run_experiment(tiny_ech, "lstm1s", features="all", overrides=QUICK, progress=False)
    client = MlflowClient()
    run = client.get_run(res.run_id)
    assert run.info.status == "FINISHED"
    p = run.data.params
    assert p["model"] == "lstm1s" and p["features"] == "all" and p["window"] == "3" and p["epochs"] == "2"
    assert p["dataset_fingerprint"] == tiny_ech.fingerprint and p["seed"] == "0" and p["split"] == "thesis"
    assert len(p["test_recordings"].split(",")) == 1 and len(p["val_recordings"].split(",")) == 2
    m = run.data.metrics
    for key in ("test_accuracy", "test_macro_f1", "test_auc_micro", "test_auc_macro", "test_edit", "test_f1_50"):
        assert key in m and np.isfinite(m[key])
    assert len(client.get_metric_history(res.run_id, "val_loss")) == 2
    assert run.data.tags["task"] == "ech" and run.data.tags["simulated"] == "true" and "git_commit" in run.data.tags
    arts = set(_artifacts(client, res.run_id))
    for name in ("predictions.parquet", "metrics.json", "model_info.json", "figures/confusion_matrix.png",
                 "figures/roc.png", "figures/training_curves.png"):
        assert name in arts, f"{name} missing from {sorted(arts)}"
    assert any(a.startswith("figures/probabilities_") for a in arts)
    assert any(a.startswith("figures/barcode_") for a in arts)

    # one prediction per frame of the test recording, and the logged model reproduces it
    test_id = p["test_recordings"]
    rec = tiny_ech.recordings[test_id]
    pred = res.predictions
    assert list(pred["frame"]) == list(rec.frames)
    info = json.loads(Path(client.download_artifacts(res.run_id, "model_info.json")).read_text())
    model = mlflow.pytorch.load_model(f"runs:/{res.run_id}/model")
    proba = model.predict_proba(rec.matrix(info["columns"]))
    np.testing.assert_allclose(proba, pred[[f"prob.{c}" for c in info["classes"]]].to_numpy(), atol=1e-6)
    assert (pred["label"] == rec.table["label"].to_numpy()).all()


@pytest.mark.parametrize("model", [m for m in MODELS if m != "lstm1s"])
def test_every_model_predicts_every_test_frame(tiny_ech, mlflow_store, model):
    res = run_experiment(tiny_ech, model, features="3d", overrides={"epochs": 1}, progress=False, log_model=False)
    test_id = res.folds[0].fold.test[0]
    assert len(res.predictions) == len(tiny_ech.recordings[test_id])
    assert 0.0 <= res.summary["test_accuracy"] <= 1.0


def test_cross_validation_gives_parent_with_children_and_mean_std(tiny_ech, mlflow_store):
    res = run_experiment(tiny_ech, "fnn", features="2d", split="operator", overrides={"epochs": 1},
                         progress=False, log_model=False)
    client = MlflowClient()
    parent = client.get_run(res.run_id)
    assert parent.data.tags["cv"] == "parent"
    kids = client.search_runs([parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{res.run_id}'")
    assert len(kids) == len(res.folds) == 2
    assert {k.info.status for k in kids} == {"FINISHED"}
    accs = [k.data.metrics["test_accuracy"] for k in kids]
    assert parent.data.metrics["test_accuracy_mean"] == pytest.approx(np.mean(accs))
    assert parent.data.metrics["test_accuracy_std"] == pytest.approx(np.std(accs, ddof=1))
    # the test recordings of the folds are all recordings, each once
    tested = sorted(r for f in res.folds for r in f.fold.test)
    assert tested == sorted(tiny_ech.recording_ids)


def test_failing_run_ends_failed(tiny_ech, mlflow_store):
    # a bad value is refused before any run starts (models.hparams.check_hparams) ...
    with pytest.raises(ValueError, match="hyper-parameter 'batch_size' is 0"):
        run_experiment(tiny_ech, "fnn", overrides={"batch_size": 0}, progress=False, log_model=False)
    client = MlflowClient()
    assert client.get_experiment_by_name("har-ech") is None or not client.search_runs(
        [client.get_experiment_by_name("har-ech").experiment_id])
    # ... and a run that fails once started (an unknown key, refused by the model) ends FAILED
    with pytest.raises(ValueError):
        run_experiment(tiny_ech, "fnn", overrides={"bacth_size": 32}, progress=False, log_model=False)
    exp = client.get_experiment_by_name("har-ech")
    runs = client.search_runs([exp.experiment_id], order_by=["attributes.start_time DESC"], max_results=1)
    assert runs[0].info.status == "FAILED"


def test_three_stream_needs_two_groups(tiny_ech, mlflow_store):
    with pytest.raises(ValueError, match="two feature groups"):
        run_experiment(tiny_ech, "lstm3s", features="2d", progress=False)


def test_deterministic_under_seed(tiny_ech, mlflow_store):
    a = run_experiment(tiny_ech, "fnn", overrides={"epochs": 2}, progress=False, log_model=False)
    b = run_experiment(tiny_ech, "fnn", overrides={"epochs": 2}, progress=False, log_model=False)
    np.testing.assert_array_equal(a.predictions.filter(like="prob.").to_numpy(),
                                  b.predictions.filter(like="prob.").to_numpy())


def test_task_order_decoding_is_reported_beside_raw_predictions(tiny_ech, mlflow_store):
    from har_utils.evaluation.decoding import TaskGraph
    from har_utils.evaluation.decoding import task_graph
    res = run_experiment(tiny_ech, "fnn", overrides={"epochs": 2}, progress=False, log_model=False)
    m = res.summary
    for key in ("test_decoded_accuracy", "test_decoded_edit", "test_decoded_f1_50"):
        assert key in m
    graph, _ = task_graph(tiny_ech.task, tiny_ech.classes, required=False)
    assert isinstance(graph, TaskGraph)
    pred = res.predictions
    index = {c: i for i, c in enumerate(tiny_ech.classes)}
    decoded = pred["pred_decoded"].map(index).to_numpy()
    allowed = graph.adjacency()
    # the decoded sequence only makes class changes the task allows (state graph projected to classes)
    changes = {(a, b) for a, b in zip(decoded[:-1], decoded[1:]) if a != b}
    cls = graph.state_class
    ok = {(cls[i], cls[j]) for i, j in zip(*np.nonzero(allowed))}
    assert changes <= ok
    assert m["test_decoded_accuracy"] == pytest.approx((pred["pred_decoded"] == pred["label"]).mean())

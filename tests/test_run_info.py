"""MLflow runs you can compare: description, dataset input, source, headline metrics, grid parent table."""

from __future__ import annotations

import pytest
from mlflow.tracking import MlflowClient

from har_utils.experiments.run_info import headline_metrics


def test_headline_metrics_are_percent_and_sort_first():
    h = headline_metrics(
        {
            "test_accuracy": 0.8469,
            "test_edit": 30.0,
            "test_macro_f1_mean": 0.5,
            "test_macro_f1_std": 0.01,
            "val_loss": 1.0,
        }
    )
    assert h == pytest.approx(
        {"01_accuracy_pct": 84.69, "02_macro_f1_pct": 50.0, "02_macro_f1_pct_std": 1.0, "03_edit": 30.0}
    )
    assert sorted(h) == list(h) and all(k < "test_" and k < "a" for k in h)


def test_run_has_description_dataset_input_source_and_headline(tiny_ech, mlflow_store):
    from har_utils.experiments.experiment import run_experiment

    res = run_experiment(
        tiny_ech,
        "fnn",
        features="2d",
        profile="quick",
        overrides={"epochs": 1},
        experiment="compare",
        log_model=False,
        log_figures=False,
        progress=False,
    )
    run = MlflowClient().get_run(res.run_id)
    note = run.data.tags["mlflow.note.content"]
    assert "**fnn**" in note and "**2d**" in note and "**thesis**" in note and "SIMULATED" in note
    assert run.data.tags["mlflow.source.name"].startswith("har ") or run.data.tags["mlflow.source.name"].endswith(
        "03_train.ipynb"
    )
    m = run.data.metrics
    assert m["01_accuracy_pct"] == pytest.approx(100 * m["test_accuracy"]) and "test_accuracy" in m
    (inp,) = run.inputs.dataset_inputs
    assert inp.dataset.digest == tiny_ech.fingerprint and inp.dataset.name == "ech (SIMULATED)"
    assert inp.dataset.source.endswith(tiny_ech.path.name) or str(tiny_ech.path) in inp.dataset.source

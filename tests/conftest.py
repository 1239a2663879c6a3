"""Shared fixtures: the real data folder beside the checkout, and an isolated MLflow store."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from shared_data import SHARED_DATA

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (set HAR_SHARED_DATA to ../shared/data)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def _empty_mlflow_db(tmp_path_factory):
    """An MLflow SQLite store with its tables created once (the migrations take seconds)."""
    import mlflow
    from mlflow.tracking import MlflowClient

    db = tmp_path_factory.mktemp("mlflow-template") / "mlflow.db"
    previous = os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(f"sqlite:///{db}")
    MlflowClient().search_experiments()  # creates the schema
    if previous is None:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    else:
        os.environ["MLFLOW_TRACKING_URI"] = previous
    return db


@pytest.fixture
def mlflow_store(tmp_path, monkeypatch, _empty_mlflow_db):
    """A private SQLite store per test (a copy of the empty template), so tests never touch the
    project's mlruns/."""
    import shutil

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("HAR_MLRUNS", str(tmp_path / "mlruns"))
    (tmp_path / "mlruns").mkdir()
    shutil.copy(_empty_mlflow_db, tmp_path / "mlruns" / "mlflow.db")
    import mlflow

    from har_utils.experiments.mlflow_io import setup_tracking

    uri = setup_tracking()
    yield uri
    while mlflow.active_run() is not None:
        mlflow.end_run()


@pytest.fixture(scope="session")
def tiny_ech(tmp_path_factory):
    """A small simulated ECH dataset (6 recordings, short actions) shared by the end-to-end tests."""
    from har_utils.sim.simulator import write_synthetic_dataset

    return write_synthetic_dataset(
        "ech", tmp_path_factory.mktemp("sim") / "tiny_ech", seed=1, runs_per_operator=3, scale=0.3
    )

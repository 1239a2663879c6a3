"""The executor registry and the grid's guard for remote workers (no Ray needed: a registered stand-in)."""

from __future__ import annotations

import sys

import pytest
import yaml
from mlflow.tracking import MlflowClient

from har_utils.cli import main as har
from har_utils.experiments import executors
from har_utils.experiments.executors import EXECUTORS, LocalExecutor, make_executor
from har_utils.experiments.grid import run_grid


class _RemoteStandIn(LocalExecutor):
    """Runs like the local pool but says its workers are on other machines, as a cluster's are."""

    name = "remote-stand-in"
    remote_workers = True


@pytest.fixture
def one_cell_grid(tmp_path):
    path = tmp_path / "one.yaml"
    path.write_text(yaml.safe_dump({"name": "one", "models": ["fnn"], "features": ["2d"]}))
    return path


def test_registry_names_and_errors():
    assert set(EXECUTORS) >= {"local", "ray"}
    assert make_executor("local", workers=3).slots == 3
    with pytest.raises(ValueError, match=r"unknown executor 'dask' \(known: \['local', 'ray'"):
        make_executor("dask")
    with pytest.raises(ValueError, match="--address is for the ray executor"):
        make_executor("local", address="auto")


def test_local_executor_yields_each_result_and_each_failure():
    def square(x):
        if x == 3:
            raise RuntimeError("three")
        return x * x

    got = dict(LocalExecutor(2).map(square, [1, 2, 3]))
    assert got[1] == 1 and got[2] == 4 and isinstance(got[3], RuntimeError)


def test_local_default_does_not_import_ray(tiny_ech, mlflow_store, tmp_path, one_cell_grid, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` would raise
    monkeypatch.chdir(tiny_ech.path.parent)  # a dataset relative to the caller's folder, not the project's
    res = run_grid(
        tiny_ech.path.name,
        grid=one_cell_grid,
        overrides={"epochs": 1},
        workers=1,
        experiment="local-no-ray",
        log_model=False,
        output_dir=tmp_path / "nb",
        report_dir=tmp_path / "r",
        echo=lambda *_: None,
    )
    assert [o.status for o in res.outcomes] == ["FINISHED"]
    parent = MlflowClient().get_run(res.parent_run_id).data
    assert parent.params["executor"] == "local"
    assert (parent.metrics["cells_done"], parent.metrics["cells_running"], parent.metrics["cells_failed"]) == (1, 0, 0)
    with pytest.raises(executors.ExecutorError, match="make cluster"):
        make_executor("ray")


def test_remote_workers_are_refused_a_local_store(tiny_ech, mlflow_store, tmp_path, one_cell_grid, monkeypatch):
    monkeypatch.setitem(EXECUTORS, "remote-stand-in", _RemoteStandIn)
    with pytest.raises(
        ValueError,
        match=r"remote workers cannot log to the local tracking store sqlite:///.*"
        r"har server start",
    ):
        run_grid(
            tiny_ech.path, grid=one_cell_grid, executor="remote-stand-in", experiment="refused", echo=lambda *_: None
        )
    exp = MlflowClient().get_experiment_by_name("refused")
    assert not MlflowClient().search_runs([exp.experiment_id])  # refused before any run started


def test_cli_grid_reports_a_missing_ray_as_an_error(tiny_ech, mlflow_store, one_cell_grid, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)
    assert har(["grid", str(tiny_ech.path), "--grid", str(one_cell_grid), "--executor", "ray"]) == 2
    assert "the ray executor needs Ray, an optional extra" in capsys.readouterr().err


def test_server_env_without_a_server_is_a_clear_error(tmp_path, capsys):
    assert har(["server", "env", "--dir", str(tmp_path / "none")]) == 2
    assert "no server in" in capsys.readouterr().err
    assert har(["server", "status", "--dir", str(tmp_path / "none")]) == 3


@pytest.mark.parametrize("failures, status", [(1, "FINISHED"), (3, "FAILED")])
def test_a_kernel_that_dies_at_start_up_is_started_again(
    tiny_ech, mlflow_store, tmp_path, one_cell_grid, monkeypatch, failures, status
):
    # jupyter_client's port race (two workers' kernels handed one port): the kernel dies before any cell
    # ran. The cell starts a fresh kernel, up to KERNEL_START_ATTEMPTS in all, and fails naming the cause.
    import papermill

    from har_utils.experiments.grid import KERNEL_START_ATTEMPTS, kernel_never_started

    real, calls = papermill.execute_notebook, []

    def flaky(*args, **kwargs):
        calls.append(1)
        if len(calls) <= failures:
            raise RuntimeError("Kernel died before replying to kernel_info")
        return real(*args, **kwargs)

    monkeypatch.setattr(papermill, "execute_notebook", flaky)
    res = run_grid(
        tiny_ech.path,
        grid=one_cell_grid,
        overrides={"epochs": 1},
        workers=1,
        experiment=f"flaky{failures}",
        log_model=False,
        output_dir=tmp_path / "nb",
        report_dir=tmp_path / "r",
        echo=lambda *_: None,
    )
    (outcome,) = res.outcomes
    assert outcome.status == status and len(calls) == min(failures + 1, KERNEL_START_ATTEMPTS)
    if status == "FAILED":
        assert "Kernel died before replying to kernel_info" in outcome.error
    assert kernel_never_started(RuntimeError("Kernel didn't respond in 60 seconds"))
    assert not kernel_never_started(RuntimeError("Kernel died"))  # mid-notebook: not retried

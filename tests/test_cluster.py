"""The grid on Ray into a team tracking server, with the real parts: PostgreSQL (Debian package),
`mlflow server` with basic auth on loopback, a local Ray (2 CPUs).

Marked `cluster` (left out of `make test`): `make test-cluster` installs the extra and runs them,
and so does .ci/run. There HAR_REQUIRE_CLUSTER=1 turns a missing part into a failure, not a skip.
The README test stops the session's server, so it stays the last test of this file.
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import psutil
import pytest
import yaml
from mlflow.tracking import MlflowClient

from har_utils.cli import main as har
from har_utils.core.paths import project_root
from har_utils.experiments import server
from har_utils.experiments.grid import run_grid

pytestmark = pytest.mark.cluster
ROOT = project_root()


def _require(ok: bool, what: str) -> None:
    if ok:
        return
    if os.environ.get("HAR_REQUIRE_CLUSTER"):
        pytest.fail(f"{what} is missing (HAR_REQUIRE_CLUSTER is set: `make test-cluster` should install it)")
    pytest.skip(f"{what} is missing: `make cluster` installs it")


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


@pytest.fixture(scope="session")
def team_server():
    """The README's first command, for real: PostgreSQL + MLflow server with basic auth, in a
    folder the `postgres` user can reach (pytest's own tmp is 0700 under root)."""
    for module in ("ray", "psycopg2", "flask_wtf"):
        _require(_have(module), f"Python package {module}")
    try:
        server.pg_bindir()
    except server.ServerError:
        _require(False, "PostgreSQL (apt-get install postgresql)")
    d = Path(tempfile.mkdtemp(prefix="har-server-"))
    os.chmod(d, 0o755)
    env = {"HAR_SERVER_DIR": str(d), "HAR_SERVER_PORT": str(server.free_port())}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        assert har(["server", "start", "--auth"]) == 0
        yield server.ServerState.load(d)
    finally:
        server.stop(d, echo=lambda *_: None)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def on_server(team_server, monkeypatch):
    """This test logs to the team server as its admin."""
    for k, v in server.client_env(team_server.dir).items():
        monkeypatch.setenv(k, v)
    yield MlflowClient(team_server.url)
    import mlflow

    while mlflow.active_run() is not None:
        mlflow.end_run()


@pytest.fixture(scope="session")
def ray_local(team_server):
    """A real local Ray with 2 CPUs in this process; its workers inherit this environment."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def _grid(tmp_path, name, models, features) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, "models": models, "features": features, "splits": ["thesis"]}))
    return path


def _cells(client, parent_id):
    exp = client.get_run(parent_id).info.experiment_id
    return client.search_runs([exp], f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)


def _quiet(*_):
    pass


def test_basic_auth_refuses_anonymous_and_wrong_password(team_server):
    url = f"{team_server.url}/api/2.0/mlflow/experiments/search?max_results=1"

    def get(user=None, password=None) -> int:
        req = urllib.request.Request(url)
        if user:
            req.add_header("Authorization", "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode())
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status
        except urllib.error.HTTPError as e:
            return e.code

    assert get() == 401
    assert get("admin", "not-the-password") == 401
    assert get("admin", team_server.admin_password) == 200
    assert team_server.backend_uri.startswith("postgresql+psycopg2://")  # runs live in PostgreSQL
    assert server.status(team_server.dir)["postgres"] and server.status(team_server.dir)["auth"]


def test_ray_grid_logs_to_server_and_matches_local_executor(tiny_ech, on_server, ray_local, tmp_path):
    client = on_server
    grid = _grid(tmp_path, "eq", ["fnn", "lstm1s"], ["2d"])
    kw = dict(profile="quick", overrides={"epochs": 1}, log_model=False, echo=_quiet)
    res_ray = run_grid(
        tiny_ech.path,
        grid=grid,
        executor="ray",
        experiment="cluster-ray",
        report_dir=tmp_path / "r1",
        output_dir=tmp_path / "nb1",
        **kw,
    )
    res_local = run_grid(
        tiny_ech.path,
        grid=grid,
        executor="local",
        workers=2,
        experiment="cluster-local",
        report_dir=tmp_path / "r2",
        output_dir=tmp_path / "nb2",
        **kw,
    )
    for res in (res_ray, res_local):
        kids = _cells(client, res.parent_run_id)
        assert len(kids) == 2 and {k.info.status for k in kids} == {"FINISHED"}
        # artifacts went through the server, not to a path on the worker's disk
        assert all(k.info.artifact_uri.startswith("mlflow-artifacts:") for k in kids)
        assert all(client.list_artifacts(k.info.run_id, "notebook") for k in kids)
        parent = client.get_run(res.parent_run_id).data
        assert parent.metrics["cells_done"] == 2 and parent.metrics["cells_running"] == 0
        assert parent.metrics["cells_failed"] == 0
    assert client.get_run(res_ray.parent_run_id).data.params["executor"] == "ray"
    # the same cells, trained with the same threads and seeds, give the same metrics wherever they ran
    ray_metrics = {o.cell: o.metrics for o in res_ray.outcomes}
    local_metrics = {o.cell: o.metrics for o in res_local.outcomes}
    assert ray_metrics.keys() == local_metrics.keys()
    for cell, m in ray_metrics.items():
        assert m and m == local_metrics[cell], cell
    # resuming through Ray re-runs nothing
    again = run_grid(
        tiny_ech.path,
        grid=grid,
        executor="ray",
        experiment="cluster-ray",
        report_dir=tmp_path / "r1",
        output_dir=tmp_path / "nb3",
        **kw,
    )
    assert again.parent_run_id == res_ray.parent_run_id and {o.status for o in again.outcomes} == {"SKIPPED"}


def test_a_worker_killed_mid_cell_leaves_one_finished_run_per_cell(tiny_ech, on_server, ray_local, tmp_path):
    client = on_server
    grid = _grid(tmp_path, "kill", ["fnn", "lstm1s"], ["3d"])
    out: dict = {}

    def drive():
        try:
            out["res"] = run_grid(
                tiny_ech.path,
                grid=grid,
                executor="ray",
                experiment="cluster-kill",
                profile="quick",
                overrides={"epochs": 4, "patience": 100},
                log_model=False,
                report_dir=tmp_path / "r",
                output_dir=tmp_path / "nb",
                echo=_quiet,
            )
        except BaseException as e:  # surfaced in the main thread below
            out["error"] = e

    driver = threading.Thread(target=drive)
    driver.start()
    victim = None
    deadline = time.monotonic() + 240
    while victim is None and time.monotonic() < deadline and driver.is_alive():
        exp = client.get_experiment_by_name("cluster-kill")
        if exp is not None:
            running = client.search_runs(
                [exp.experiment_id], "tags.grid_role = 'cell' and attributes.status = 'RUNNING'", max_results=10
            )
            for run in running:
                pid = int(run.data.tags["cell_pid"])
                if psutil.pid_exists(pid) and psutil.Process(pid).cmdline()[0].startswith("ray::"):
                    victim = (pid, run.info.run_id)
                    break
        time.sleep(0.3)
    assert victim is not None, "no cell was seen running on a Ray worker"
    os.kill(victim[0], 9)  # the Ray worker executing the cell, mid-training
    driver.join(timeout=400)
    assert not driver.is_alive(), "the grid did not finish after its worker was killed"
    if "error" in out:
        raise out["error"]
    res = out["res"]
    assert not res.failures
    kids = _cells(client, res.parent_run_id)
    finished = [k for k in kids if k.info.status == "FINISHED"]
    fps = [k.data.tags["cell_fingerprint"] for k in finished]
    assert len(fps) == 2 and len(set(fps)) == 2  # every cell FINISHED exactly once
    exp_id = client.get_run(res.parent_run_id).info.experiment_id
    assert not client.search_runs([exp_id], "attributes.status = 'RUNNING'")  # no ghost (the parent ended too)
    killed = client.get_run(victim[1])
    assert killed.info.status == "KILLED" and "superseded" in killed.data.tags["error"]
    assert {o.run_id for o in res.outcomes} == {k.info.run_id for k in finished}


def test_remote_workers_refuse_local_sqlite_and_local_artifact_folder(
    tiny_ech, ray_local, mlflow_store, tmp_path, team_server, monkeypatch
):
    from har_utils.experiments.executors import RayExecutor

    grid = _grid(tmp_path, "refuse", ["fnn"], ["2d"])
    assert RayExecutor().remote_workers is False  # a private Ray on this machine may use SQLite
    assert RayExecutor(address=ray_local).remote_workers is True
    # ray_local's address: a cluster joined by address may have other machines
    with pytest.raises(
        ValueError,
        match=r"remote workers cannot log to the local tracking store sqlite:.*"
        r"har server start.*MLFLOW_TRACKING_URI",
    ) as e:
        run_grid(tiny_ech.path, grid=grid, executor="ray", address=ray_local, experiment="refuse", echo=_quiet)
    assert "SQLite takes no writers from other machines" in str(e.value)
    assert not MlflowClient().search_runs([MlflowClient().get_experiment_by_name("refuse").experiment_id])

    for k, v in server.client_env(team_server.dir).items():
        monkeypatch.setenv(k, v)
    client = MlflowClient(team_server.url)
    client.create_experiment("local-artifacts", artifact_location=(tmp_path / "art").as_uri())
    with pytest.raises(ValueError, match="cannot write artifacts to the local folder 'file:"):
        run_grid(tiny_ech.path, grid=grid, executor="ray", address=ray_local, experiment="local-artifacts", echo=_quiet)


def _readme_block() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Team server and cluster", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the section keeps its commands in one bash block"
    return blocks[0]


def test_readme_team_server_commands_run_as_written(tiny_ech, team_server, ray_local, tmp_path):
    """Every command of the README's section, run by bash in a project-like folder: `.venv` is this
    interpreter's environment, `data/sim_ech` the tiny dataset; HAR_SERVER_DIR/PORT point `har server`
    at the session's server (its start is the session fixture's). Runs last: it stops the server."""
    block = _readme_block()
    assert "har server start" in block and "--executor ray" in block and "har server stop" in block
    work = tmp_path / "project"
    (work / "data").mkdir(parents=True)
    (work / ".venv").symlink_to(Path(sys.prefix))
    (work / "data" / "sim_ech").symlink_to(tiny_ech.path)
    for sub in ("params", "notebooks"):
        (work / sub).symlink_to(ROOT / sub)
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    env["HAR_ROOT"] = str(work)  # reports/ and the like land in the stand-in project, not the checkout
    script = "set -euo pipefail\nset -x\n" + block
    r = subprocess.run(["bash", "-c", script], cwd=work, env=env, capture_output=True, text=True, timeout=600)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log[-6000:]
    # the smoke grid's two cells, through Ray (each line: status, cell, then the grid's progress)
    assert len(re.findall(r"FINISHED \S+-thesis .*\[smoke ech [12]/2 cells", log)) == 2, log[-4000:]
    assert "Ray (a private local Ray" in log
    assert "PostgreSQL up, MLflow up, basic auth" in log
    assert (work / "reports" / "smoke_ech" / "README.md").is_file()
    assert not server.status(team_server.dir)["mlflow"]  # `har server stop` ran
    client_env = server.client_env(team_server.dir)
    assert client_env["MLFLOW_TRACKING_USERNAME"] == "admin"

"""Grids and trainings leave no ghost or duplicate runs (issue 11, serious #5), and their stores and inputs
fail clearly.

kill -9 tests run real `har` subprocesses against a private store (HAR_MLRUNS) and kill them mid-cell.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import nbformat
import psutil
import pytest
import yaml
from mlflow.tracking import MlflowClient

from har_utils.cli import main as har
from har_utils.experiments import mlflow_io
from har_utils.experiments.grid import notebooks_dir, run_grid

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _env(mlruns: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env.update(HAR_MLRUNS=str(mlruns), PYTHONPATH=str(ROOT / "src"))
    return env


def _har(*args) -> list[str]:
    return [PY, "-c", "import sys; from har_utils.cli import main; sys.exit(main())", *args]


def _grid(dataset, grid, epochs: int, workers: int, experiment: str, report: Path) -> list[str]:
    """A grid driver process: `har grid` without logging models (faster; the kill -9 point is the same)."""
    code = (
        "import sys; from har_utils.experiments.grid import run_grid\n"
        f"res = run_grid({str(dataset)!r}, grid={str(grid)!r}, overrides={{'epochs': {epochs}}}, workers={workers}, "
        f"experiment={experiment!r}, report_dir={str(report)!r}, log_model=False)\n"
        "sys.exit(1 if res.failures else 0)"
    )
    return [
        PY,
        "-c",
        "import sys\n"
        "from har_utils.experiments.mlflow_io import LockBusy\n"
        "try:\n exec(sys.argv[1])\nexcept LockBusy as e:\n print(e, file=sys.stderr); sys.exit(2)",
        code,
    ]


def _client(mlruns: Path) -> MlflowClient:
    # under the store's creation lock: the `har` subprocess may be building the fresh store right now
    with mlflow_io.file_lock(mlruns / "mlflow.db.lock"):
        return MlflowClient(f"sqlite:///{mlruns / 'mlflow.db'}")


def _runs(client: MlflowClient, experiment: str, query: str = "") -> list:
    exp = client.get_experiment_by_name(experiment)
    return client.search_runs([exp.experiment_id], query, max_results=1000) if exp else []


def _wait_for(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        got = pred()
        if got:
            return got
        time.sleep(0.3)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _dead_pid() -> tuple[int, float]:
    proc = subprocess.Popen([PY, "-c", "pass"])
    started = psutil.Process(proc.pid).create_time()
    proc.wait()
    return proc.pid, started


# ---- the orphan rule, unit level ------------------------------------------------------------------------------


def test_orphans_on_this_host_end_failed_with_a_note_others_are_left(mlflow_store):
    client = MlflowClient()
    exp_id = mlflow_io.get_experiment_id("orphans")
    host = socket.gethostname()
    pid, started = _dead_pid()
    me = mlflow_io.owner_tags()

    def run(tags):
        return client.create_run(exp_id, tags=tags).info.run_id

    dead = run({"run_host": host, "run_pid": str(pid), "run_pid_started": f"{started:.3f}"})
    reused = run({**me, "run_pid_started": f"{float(me['run_pid_started']) - 3600:.3f}"})  # our pid, an older process
    alive = run(me)
    elsewhere = run({"run_host": host + "-other", "run_pid": str(pid), "run_pid_started": "1.0"})
    untagged = run({})
    driver_dead = run({**me, "cell_host": host, "cell_pid": str(pid), "cell_pid_started": f"{started:.3f}"})

    ended = mlflow_io.reap_orphans(client, exp_id)
    assert set(ended) == {dead, reused, driver_dead}
    for rid in ended:
        r = client.get_run(rid)
        assert r.info.status == "FAILED"
        assert r.data.tags["orphaned"].startswith("orphaned: found RUNNING but its process")
    for rid in (alive, elsewhere, untagged):
        assert client.get_run(rid).info.status == "RUNNING"


def test_every_run_records_its_owner(mlflow_store):
    with mlflow_io.tracked_run("owners", "r") as run:
        rid = run.info.run_id
    tags = MlflowClient().get_run(rid).data.tags
    assert tags["run_host"] == socket.gethostname() and tags["run_pid"] == str(os.getpid())
    assert abs(float(tags["run_pid_started"]) - psutil.Process().create_time()) < 1.0


# ---- kill -9 of a real `har grid` / `har train` ---------------------------------------------------------------


@pytest.mark.slow
def test_kill9_grid_then_rerun_leaves_one_finished_run_per_cell(tiny_ech, tmp_path):
    mlruns, exp = tmp_path / "mlruns", "kill9-grid"
    args = _grid(tiny_ech.path, "smoke", 3, 1, exp, tmp_path / "report")
    proc = subprocess.Popen(args, env=_env(mlruns), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for(
            lambda: (
                mlruns.joinpath("mlflow.db").exists()
                and _runs(_client(mlruns), exp, "tags.grid_role = 'cell' and attributes.status = 'RUNNING'")
            ),
            240,
            "a cell run RUNNING",
        )
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    client = _client(mlruns)
    killed = _runs(client, exp, "tags.grid_role = 'cell' and attributes.status = 'RUNNING'")
    assert len(killed) == 1
    time.sleep(3)  # the orphaned kernel notices its parent is gone (ipykernel's poller) and exits
    done = subprocess.run(args, env=_env(mlruns), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:]
    cells = _runs(client, exp, "tags.grid_role = 'cell'")
    finished = [r for r in cells if r.info.status == "FINISHED"]
    assert sorted(r.data.tags["features"] for r in finished) == ["2d", "3d"]  # each cell exactly once
    ghost = client.get_run(killed[0].info.run_id)
    assert ghost.info.status == "FAILED" and "orphaned" in ghost.data.tags
    assert not _runs(client, exp, "attributes.status = 'RUNNING'")
    parent = _runs(client, exp, "tags.grid_role = 'parent'")
    assert len(parent) == 1 and parent[0].info.status == "FINISHED" and "orphaned" not in parent[0].data.tags
    assert parent[0].data.tags["resumed_after"].startswith("orphaned:")


@pytest.mark.slow
def test_kill9_train_is_ended_failed_by_the_next_start(tiny_ech, tmp_path):
    mlruns, exp = tmp_path / "mlruns", "kill9-train"
    proc = subprocess.Popen(
        _har(
            "train",
            str(tiny_ech.path),
            "--model",
            "fnn",
            "--features",
            "2d",
            "--set",
            "epochs=500",
            "--experiment",
            exp,
            "--no-model",
            "--quiet",
        ),
        env=_env(mlruns),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        running = _wait_for(
            lambda: (
                mlruns.joinpath("mlflow.db").exists() and _runs(_client(mlruns), exp, "attributes.status = 'RUNNING'")
            ),
            120,
            "a RUNNING run",
        )
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert running[0].data.tags["run_pid"] == str(proc.pid)
    again = subprocess.run(
        _har(
            "train",
            str(tiny_ech.path),
            "--model",
            "fnn",
            "--features",
            "2d",
            "--set",
            "epochs=1",
            "--experiment",
            exp,
            "--no-model",
            "--quiet",
        ),
        env=_env(mlruns),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert again.returncode == 0, again.stderr[-3000:]
    client = _client(mlruns)
    for r in running:
        ghost = client.get_run(r.info.run_id)
        assert ghost.info.status == "FAILED" and str(proc.pid) in ghost.data.tags["orphaned"]
    assert not _runs(client, exp, "attributes.status = 'RUNNING'")


# ---- one driver per grid ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_two_grids_at_once_run_each_cell_once(tiny_ech, tmp_path):
    mlruns, exp = tmp_path / "mlruns", "twice"
    grid = tmp_path / "four.yaml"
    grid.write_text(
        yaml.safe_dump(
            {
                "name": "four",
                "models": ["fnn"],
                "features": ["2d", "3d"],
                "variants": {"a": {"lr": 0.001}, "b": {"lr": 0.002}},
            }
        )
    )
    mlflow_io_env = _env(mlruns)  # a fresh store: both drivers also race on creating it
    args = _grid(tiny_ech.path, grid, 1, 2, exp, tmp_path / "report")
    procs = [
        subprocess.Popen(args, env=mlflow_io_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], [out[-2000:] for out, _ in outs]
    refused = next(err for p, (_, err) in zip(procs, outs) if p.returncode == 2)
    assert "is already running" in refused and "Traceback" not in refused
    cells = _runs(_client(mlruns), exp, "tags.grid_role = 'cell'")
    assert len(cells) == 4 and all(r.info.status == "FINISHED" for r in cells)


def test_grid_lock_refuses_a_second_holder_and_frees_on_exit(mlflow_store):
    with mlflow_io.exclusive("grid-x", "grid 'x'"):
        with pytest.raises(mlflow_io.LockBusy, match=r"grid 'x' is already running \(pid \d+ on "):
            with mlflow_io.exclusive("grid-x", "grid 'x'"):
                pass
    with mlflow_io.exclusive("grid-x", "grid 'x'"):  # released
        pass


def test_server_lock_is_an_experiment_taken_over_from_a_dead_holder(mlflow_store, monkeypatch):
    # the server branch, run against the SQLite store as if it were a server (no disk shared)
    monkeypatch.setattr(mlflow_io, "_store_folder", lambda uri: None)
    client = MlflowClient()
    with mlflow_io.exclusive("grid-y", "grid 'y'"):
        exp = client.get_experiment_by_name("har-lock/grid-y")
        assert exp is not None and exp.tags["run_pid"] == str(os.getpid())
        with pytest.raises(mlflow_io.LockBusy, match="is already running"):
            with mlflow_io.exclusive("grid-y", "grid 'y'"):
                pass
    assert client.get_experiment_by_name("har-lock/grid-y") is None
    pid, started = _dead_pid()
    client.create_experiment(
        "har-lock/grid-y",
        tags={"run_host": socket.gethostname(), "run_pid": str(pid), "run_pid_started": f"{started:.3f}"},
    )
    with mlflow_io.exclusive("grid-y", "grid 'y'"):  # its holder died: taken over
        assert client.get_experiment_by_name("har-lock/grid-y").tags["run_pid"] == str(os.getpid())


# ---- failed cells, paths, bad grid files -------------------------------------------------------------------------


def _failing_notebook(path: Path) -> Path:
    nb = nbformat.read(notebooks_dir() / "03_train.ipynb", as_version=4)
    at = next(i for i, c in enumerate(nb.cells) if "parameters" in c.get("metadata", {}).get("tags", []))
    nb.cells.insert(at + 1, nbformat.v4.new_code_cell("raise RuntimeError('this cell fails on purpose')"))
    nbformat.write(nb, path)
    return path


def test_a_failed_cells_partial_notebook_is_logged_to_its_run(tiny_ech, mlflow_store, tmp_path, monkeypatch):
    grid = tmp_path / "one.yaml"
    grid.write_text(yaml.safe_dump({"name": "one", "models": ["fnn"], "features": ["2d"]}))
    nb = _failing_notebook(tmp_path / "failing.ipynb")
    res = run_grid(
        tiny_ech.path,
        grid=grid,
        overrides={"epochs": 1},
        workers=1,
        experiment="fails",
        log_model=False,
        notebook=nb,
        report_dir=tmp_path / "r",
        echo=lambda *_: None,
    )
    (o,) = res.outcomes
    assert o.status == "FAILED" and "this cell fails on purpose" in o.error
    client = MlflowClient()
    assert client.get_run(o.run_id).info.status == "FAILED"
    logged = Path(client.download_artifacts(o.run_id, "notebook/fnn-2d-thesis.ipynb", str(tmp_path / "dl")))
    executed = nbformat.read(logged, as_version=4)
    assert any(out.get("ename") == "RuntimeError" for c in executed.cells for out in c.get("outputs", []))


def test_relative_paths_resolve_against_the_callers_folder(tiny_ech, mlflow_store, tmp_path, monkeypatch):
    work = tmp_path / "elsewhere"
    (work / "grids").mkdir(parents=True)
    (work / "grids" / "one.yaml").write_text(yaml.safe_dump({"name": "one", "models": ["fnn"], "features": ["2d"]}))
    (work / "data").symlink_to(tiny_ech.path)
    monkeypatch.chdir(work)
    res = run_grid(
        "data",
        grid="grids/one.yaml",
        overrides={"epochs": 1},
        workers=1,
        experiment="relative",
        log_model=False,
        output_dir="nbs",
        report_dir="report",
        echo=lambda *_: None,
    )
    assert [o.status for o in res.outcomes] == ["FINISHED"], [o.error for o in res.outcomes]
    assert (work / "nbs" / "fnn-2d-thesis.ipynb").is_file()
    assert (work / "nbs" / "fnn-2d-thesis.result.json").is_file()  # written by the kernel, in the caller's folder
    assert Path(res.report["markdown"]).resolve().is_relative_to(work / "report")


@pytest.mark.parametrize(
    "text, why",
    [
        ("models: [fnn\nfeatures: [2d]\n", "not a valid grid YAML (line"),
        ("models: !!python/object/apply:os.system ['echo hi']\n", "are refused: they would run code"),
        ("- fnn\n- 2d\n", "a grid YAML must be a mapping"),
    ],
)
def test_a_broken_grid_yaml_is_a_clear_error_naming_the_file(tiny_ech, mlflow_store, tmp_path, capsys, text, why):
    grid = tmp_path / "bad.yaml"
    grid.write_text(text)
    assert har(["grid", str(tiny_ech.path), "--grid", str(grid)]) == 2
    err = capsys.readouterr().err
    assert f"har grid: error: {grid}: " in err and why in err and "Traceback" not in err


# ---- a fresh SQLite store from two processes at once --------------------------------------------------------------


def test_two_processes_create_a_fresh_sqlite_store_once(tmp_path):
    mlruns = tmp_path / "fresh"
    code = (
        "import sys; from har_utils.experiments import mlflow_io\n"
        "with mlflow_io.tracked_run('race', sys.argv[1]) as r: print(r.info.run_id)\n"
    )
    procs = [
        subprocess.Popen(
            [PY, "-c", code, f"p{i}"], env=_env(mlruns), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err[-2000:] for _, err in outs]
    runs = _runs(_client(mlruns), "race")
    assert sorted(r.info.run_name for r in runs) == ["p0", "p1"]
    assert all(r.info.status == "FINISHED" for r in runs)


# ---- disk full during training --------------------------------------------------------------------------------


def test_disk_full_during_train_names_the_file_and_keeps_nothing_half_written(
    tiny_ech, mlflow_store, tmp_path, monkeypatch, capsys
):
    # ENOSPC simulated in MLflow's local artifact writer: half of predictions.parquet is written, then the disk is full
    import errno
    import shutil

    import mlflow.store.artifact.local_artifact_repo as repo

    real = shutil.copyfileobj

    def full_disk(src, dst, length=0):
        if getattr(src, "name", "").endswith("predictions.parquet"):
            dst.write(src.read(100))
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst, length) if length else real(src, dst)

    monkeypatch.setattr(repo.shutil, "copyfileobj", full_disk)
    code = har(
        [
            "train",
            str(tiny_ech.path),
            "--model",
            "fnn",
            "--features",
            "2d",
            "--set",
            "epochs=1",
            "--experiment",
            "full",
            "--no-model",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert (
        "predictions.parquet: could not write the run's artifact predictions.parquet (No space left on device)" in err
    )
    (run,) = _runs(MlflowClient(), "full")
    assert run.info.status == "FAILED"
    folder = Path(run.info.artifact_uri.removeprefix("file://"))
    left = sorted(p.name for p in folder.rglob("*") if p.is_file())
    assert "predictions.parquet" not in left and not [n for n in left if n.startswith(".")], left

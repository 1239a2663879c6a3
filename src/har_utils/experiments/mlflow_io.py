"""MLflow tracking: where runs go, and runs that never stay RUNNING.

Default store: a SQLite database ``mlruns/mlflow.db`` with artifacts under
``mlruns/artifacts/`` of the project (``HAR_MLRUNS`` moves that folder).
``MLFLOW_TRACKING_URI`` overrides it, e.g. for a team server; artifacts then go
wherever that server says.

`tracked_run` ends a run FINISHED, FAILED (exception) or KILLED (Ctrl-C or SIGTERM),
so an interrupted grid never leaves a run looking alive.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Iterator

import mlflow
from mlflow.entities import RunStatus
from mlflow.tracking import MlflowClient

from ..core.paths import project_root

MAX_PARAM_CHARS = 6000  # MLflow's limit for one param value


def mlruns_dir() -> Path:
    return Path(os.environ.get("HAR_MLRUNS") or project_root() / "mlruns").resolve()


def local_uri() -> str:
    return f"sqlite:///{mlruns_dir() / 'mlflow.db'}"


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or local_uri()


def is_local_store() -> bool:
    # mlflow.set_tracking_uri exports MLFLOW_TRACKING_URI, so compare values, not presence
    return tracking_uri() == local_uri()


def setup_tracking() -> str:
    """Point MLflow at the project's store (idempotent); returns the URI."""
    # "Creating initial MLflow database tables..." / "Updating database tables" (and alembic's
    # migration lines) are INFO from every process that opens a new SQLite store: every grid
    # kernel. Warnings and errors of the same loggers still show.
    for name in ("mlflow.store.db.utils", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    uri = tracking_uri()
    if uri.startswith("sqlite:///"):
        Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    mlflow.set_tracking_uri(uri)
    return uri


def ui_command() -> str:
    """What a person types to look at the runs: a URL for a tracking server, else the `mlflow ui` command
    that opens this very store (a database file or folder cannot be opened in a browser)."""
    uri = tracking_uri()
    if uri.startswith(("http://", "https://", "databricks")):
        return f"open {uri} in a browser (tracking server)"
    if is_local_store():
        return (f"mlflow ui --backend-store-uri {uri} --default-artifact-root {(mlruns_dir() / 'artifacts').as_uri()} "
                f"--host 127.0.0.1 --port 5000   (or: make ui)")
    return f"mlflow ui --backend-store-uri {uri} --host 127.0.0.1 --port 5000"


def get_experiment_id(name: str) -> str:
    """The id of experiment `name`, created with artifacts under mlruns/artifacts/ when local."""
    setup_tracking()
    client = MlflowClient()
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    location = None
    if is_local_store():
        location = (mlruns_dir() / "artifacts" / _safe(name)).as_uri()
    try:
        return client.create_experiment(name, artifact_location=location)
    except mlflow.exceptions.MlflowException:
        # another worker created it between our lookup and create
        exp = client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


class RunKilled(BaseException):
    """Raised in the main thread on SIGTERM so the run ends KILLED."""


@contextlib.contextmanager
def _sigterm_as_exception() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise RunKilled(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def tracked_run(experiment: str, run_name: str | None = None, parent_run_id: str | None = None,
                tags: dict | None = None, run_id: str | None = None) -> Iterator[mlflow.ActiveRun]:
    """Start a run (nested under `parent_run_id` when given; `run_id` resumes one) that always
    ends with a final status."""
    exp_id = get_experiment_id(experiment)
    nested = parent_run_id is not None or mlflow.active_run() is not None
    if run_id is not None:
        run = mlflow.start_run(run_id=run_id, nested=nested)
        mlflow.set_tags({**git_tags(), **(tags or {})})
    else:
        run = mlflow.start_run(experiment_id=exp_id, run_name=run_name, parent_run_id=parent_run_id,
                               nested=nested, tags={**git_tags(), **(tags or {})})
    status = RunStatus.to_string(RunStatus.FINISHED)
    try:
        with _sigterm_as_exception():
            yield run
    except (KeyboardInterrupt, RunKilled):
        status = RunStatus.to_string(RunStatus.KILLED)
        raise
    except BaseException:
        status = RunStatus.to_string(RunStatus.FAILED)
        raise
    finally:
        mlflow.end_run(status=status)


def git_tags() -> dict[str, str]:
    root = project_root()
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return {}
    if not commit:
        return {}
    return {"mlflow.source.git.commit": commit, "git_commit": commit, "git_dirty": str(bool(dirty)).lower()}


def flatten(d: dict, prefix: str = "") -> dict[str, str]:
    """Nested dict -> {'a.b': 'value'} with values rendered for MLflow params."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            text = json.dumps(v) if isinstance(v, (list, tuple, bool)) or v is None else str(v)
            out[key] = text if len(text) <= MAX_PARAM_CHARS else text[:MAX_PARAM_CHARS - 3] + "..."
    return out


def log_params(params: dict) -> None:
    flat = flatten(params)
    items = list(flat.items())
    for i in range(0, len(items), 100):  # MLflow batches at most 100 params per call
        mlflow.log_params(dict(items[i:i + 100]))


def log_json(obj, artifact_file: str) -> None:
    mlflow.log_dict(obj, artifact_file)


def log_dataframe(df, artifact_file: str) -> None:
    """Write a DataFrame (Parquet or CSV by suffix) into the active run's artifacts."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(artifact_file).name
        if path.suffix == ".parquet":
            df.to_parquet(path, index=False)
        else:
            df.to_csv(path, index=False)
        sub = str(Path(artifact_file).parent)
        mlflow.log_artifact(str(path), artifact_path=None if sub == "." else sub)


def log_figure(fig, artifact_file: str) -> None:
    import matplotlib.pyplot as plt
    mlflow.log_figure(fig, artifact_file, save_kwargs={"dpi": 120, "bbox_inches": "tight"})
    plt.close(fig)

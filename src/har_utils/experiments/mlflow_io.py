"""MLflow tracking: where runs go, and runs that never stay RUNNING.

Default store: a SQLite database ``mlruns/mlflow.db`` with artifacts under
``mlruns/artifacts/`` of the project (``HAR_MLRUNS`` moves that folder).
``MLFLOW_TRACKING_URI`` overrides it, e.g. for a team server; artifacts then go
wherever that server says.

`tracked_run` ends a run FINISHED, FAILED (exception) or KILLED (Ctrl-C or SIGTERM),
so an interrupted grid never leaves a run looking alive. What no handler sees (kill -9, a
power cut) is caught afterwards: every run records its owner (``run_host``, ``run_pid`` and
the process's start time ``run_pid_started``), and each top-level run started later on the
same host (``har train``, ``har grid``, ``run_experiment``) first ends the experiment's
orphans - RUNNING, owned by this host, owner process dead or its pid reused - FAILED with an
``orphaned`` note (`reap_orphans`). Runs owned by other hosts are left alone: their processes
cannot be checked from here.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import signal
import socket
import sqlite3
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlparse

import mlflow
import psutil
from mlflow.entities import RunStatus, ViewType
from mlflow.tracking import MlflowClient

from ..core.errors import HarError
from ..core.paths import project_root
from .ui_view import experiment_view_tags, view_url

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


_READY_STORES: set[str] = set()


@contextlib.contextmanager
def file_lock(path: Path, blocking: bool = True) -> Iterator[bool]:
    """An exclusive advisory lock on `path` (created), held for the block; the OS drops it when the
    holder dies, even by kill -9, so it can never go stale. Yields False when not `blocking` and
    another process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


class StoreFullError(HarError, OSError):
    """The disk of the tracking store (SQLite) is full: said in one line, naming the store."""

    def __init__(self, message: str):
        super().__init__(message)
        self.errno = errno.ENOSPC


def _disk_full(e: BaseException | None) -> bool:
    """Whether SQLite's SQLITE_FULL is in e's chain (MLflow wraps it in sqlalchemy's OperationalError,
    that in an MlflowException)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, sqlite3.OperationalError) and "database or disk is full" in str(e):
            return True
        e = e.__cause__ or e.__context__
    return False


class _DropDiskFull(logging.Filter):
    """MLflow logs a SQLite error with its traceback before raising it; a full disk is reported once,
    in one line, by `store_errors`."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and _disk_full(record.exc_info[1]))


_DB_LOGGER = "mlflow.store.db.utils"


@contextlib.contextmanager
def store_errors() -> Iterator[None]:
    """Around work on the tracking store: SQLite's "database or disk is full" (from any depth of
    MLflow and sqlalchemy) becomes a StoreFullError naming the store, not a 120-line traceback."""
    try:
        yield
    except StoreFullError:
        raise
    except Exception as e:
        if not _disk_full(e):
            raise
        uri = tracking_uri()
        store = uri[len("sqlite:///") :] if uri.startswith("sqlite:///") else uri
        raise StoreFullError(
            f"{store}: no space left on device (the MLflow store; SQLite: database or disk is full): "
            "free space there, or move the store (HAR_MLRUNS=<folder> or MLFLOW_TRACKING_URI)"
        ) from e


class TrackingStoreError(HarError, ValueError):
    """A tracking URI MLflow will not open, said in one line with what to set instead."""


def _refuse_file_store(uri: str) -> None:
    """MLflow 3 refuses its file store (`file:` or a bare folder) unless MLFLOW_ALLOW_FILE_STORE is true,
    with a traceback from deep inside the first run; said here, before any work, naming the variable."""
    if uri in ("databricks", "databricks-uc", "uc"):  # MLflow's scheme-less names of remote stores
        return
    scheme = uri.split(":", 1)[0].lower() if "://" in uri or uri.startswith("file:") else "file"  # else a path
    allowed = os.environ.get("MLFLOW_ALLOW_FILE_STORE", "").strip().lower() in ("1", "true", "yes")
    if scheme == "file" and not allowed:
        raise TrackingStoreError(
            f"MLFLOW_TRACKING_URI={uri}: MLflow's file store is in maintenance mode and refused; use a database, "
            f"e.g. MLFLOW_TRACKING_URI=sqlite:///{Path(uri.removeprefix('file:').removeprefix('//')).resolve()}"
            f"/mlflow.db (or unset it for the project's store), or set MLFLOW_ALLOW_FILE_STORE=true"
        )


def setup_tracking() -> str:
    """Point MLflow at the project's store (idempotent); returns the URI.

    A fresh SQLite store gets its tables created here, once, under a file lock beside the database:
    MLflow's migrations are not safe to run from two processes at once (two `har train` on a new
    store failed with 'table already exists' / 'database is locked')."""
    # "Creating initial MLflow database tables..." / "Updating database tables" (and alembic's
    # migration lines) are INFO from every process that opens a new SQLite store: every grid
    # kernel. Warnings and errors of the same loggers still show.
    for name in (_DB_LOGGER, "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    db_logger = logging.getLogger(_DB_LOGGER)
    if not any(isinstance(f, _DropDiskFull) for f in db_logger.filters):
        db_logger.addFilter(_DropDiskFull())
    uri = tracking_uri()
    _refuse_file_store(uri)
    if uri.startswith("sqlite:///"):
        db = Path(uri[len("sqlite:///") :])
        db.parent.mkdir(parents=True, exist_ok=True)
        if uri not in _READY_STORES:
            with store_errors(), file_lock(db.with_name(db.name + ".lock")):
                MlflowClient(uri).search_experiments(max_results=1)  # builds (and caches) the store: migrations
            _READY_STORES.add(uri)
    mlflow.set_tracking_uri(uri)
    return uri


# `mlflow ui` as this project starts it: one worker (the default four each import MLflow, ~10 s of
# CPU apiece) and without MLflow's job runner (a dozen processes that run GenAI scorers and prompt
# optimisation, nothing a run here uses): on 2 busy cores the first page came after 72 s.
UI_ENV = "env MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false"
UI_OPTIONS = "--workers 1 --host 127.0.0.1 --port 5000"


def ui_command(experiment: str | None = None) -> str:
    """What a person types to look at the runs: a URL for a tracking server, else the `mlflow ui` command
    that opens this very store (a database file or folder cannot be opened in a browser); with
    `experiment`, also the link to its runs in the project's default view (`ui_view`)."""
    uri = tracking_uri()
    server = uri.startswith(("http://", "https://", "databricks"))
    if server:
        text = f"open {uri} in a browser (tracking server)"
    elif is_local_store():
        text = (
            f"{UI_ENV} mlflow ui --backend-store-uri {uri} --default-artifact-root "
            f"{(mlruns_dir() / 'artifacts').as_uri()} {UI_OPTIONS}   (or: make ui)"
        )
    else:
        text = f"{UI_ENV} mlflow ui --backend-store-uri {uri} {UI_OPTIONS}"
    if experiment and not uri.startswith("databricks"):
        exp = MlflowClient().get_experiment_by_name(experiment)
        if exp is not None:
            base = uri.rstrip("/") if server else "http://127.0.0.1:5000"
            text += "\n  its runs: " + view_url(base, exp.experiment_id)
    return text


# What MLflow 3 infers and writes itself once it has seen runs (and its experiment list shows): set
# from the start, so it never guesses GenAI for an experiment without runs yet. The page an
# experiment opens on is the UI's global switch in 3.18, though: see ui_view.
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}


def get_experiment_id(name: str) -> str:
    """The id of experiment `name`, created with artifacts under mlruns/artifacts/ when local, marked as
    a machine-learning experiment and given the default view of its runs (`ui_view`)."""
    setup_tracking()
    client = MlflowClient()
    exp = client.get_experiment_by_name(name)
    if exp is None:
        location = None
        if is_local_store():
            location = (mlruns_dir() / "artifacts" / _safe(name)).as_uri()
        try:
            exp = client.get_experiment(client.create_experiment(name, artifact_location=location))
        except mlflow.exceptions.MlflowException:
            # another worker created it between our lookup and create
            exp = client.get_experiment_by_name(name)
            if exp is None:
                raise
    # also on experiments made by an earlier version; set only what differs (one write per tag)
    for key, value in {**EXPERIMENT_KIND, **experiment_view_tags()}.items():
        if exp.tags.get(key) != value:
            client.set_experiment_tag(exp.experiment_id, key, value)
    return exp.experiment_id


def unique_run_name(experiment: str, name: str) -> str:
    """`name`, or `name-2`, `name-3`, ... when runs of that name exist in `experiment`: runs you can
    tell apart in the UI's table and its compare view."""
    setup_tracking()
    client = MlflowClient()
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return name
    quoted = name.replace("'", "\\'")
    taken = {
        r.info.run_name
        for r in client.search_runs(
            [exp.experiment_id], f"attributes.run_name LIKE '{quoted}%'", max_results=5000, run_view_type=ViewType.ALL
        )
    }
    if name not in taken:
        return name
    return next(f"{name}-{k}" for k in range(2, len(taken) + 3) if f"{name}-{k}" not in taken)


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


def owner_tags() -> dict[str, str]:
    """Who runs this run: host, pid and the pid's start time (a pid alone may be reused later)."""
    pid = os.getpid()
    return {
        "run_host": socket.gethostname(),
        "run_pid": str(pid),
        "run_pid_started": f"{psutil.Process(pid).create_time():.3f}",
    }


def _process_alive(pid: str, started: str | None) -> bool:
    try:
        proc = psutil.Process(int(pid))
        if proc.status() == psutil.STATUS_ZOMBIE:
            return False
        now = proc.create_time()
    except (psutil.NoSuchProcess, ValueError):
        return False
    except psutil.AccessDenied:  # cannot look: do not end what may be alive
        return True
    # create_time comes from boot time and clock ticks: one process gives the same value to well under 1 s
    return started is None or abs(now - float(started)) < 1.0


def owner_alive(tags: dict) -> bool | None:
    """Whether the processes that own a run still run: its own (``run_*`` tags) and, for a grid cell,
    the grid driver that waits for it (``cell_*``). False when one of them on this host is gone (or
    its pid is now another process); None when none is on this host (nothing can be said here)."""
    host = socket.gethostname()
    owners = [
        (tags.get(f"{k}_pid"), tags.get(f"{k}_pid_started"))
        for k in ("run", "cell")
        if tags.get(f"{k}_host") == host and tags.get(f"{k}_pid")
    ]
    if not owners:
        return None
    return all(_process_alive(pid, started) for pid, started in owners)


def reap_orphans(client: MlflowClient, exp_id: str) -> list[str]:
    """End the experiment's orphaned runs FAILED with a note: RUNNING, owned by this host, owner dead
    (or its pid now another process). Other hosts' runs are left alone. Returns the run ids ended."""
    host = socket.gethostname()
    runs = client.search_runs(
        [exp_id], f"attributes.status = 'RUNNING' and tags.run_host = '{host}'", max_results=10000
    )
    ended = []
    for run in runs:
        if owner_alive(run.data.tags) is not False:
            continue
        note = (
            f"orphaned: found RUNNING but its process {run.data.tags.get('run_pid')} on {host} is gone "
            f"(killed, e.g. kill -9, or the machine restarted); ended FAILED by process {os.getpid()}"
        )
        client.set_tag(run.info.run_id, "orphaned", note)
        client.set_terminated(run.info.run_id, "FAILED")
        ended.append(run.info.run_id)
    return ended


@contextlib.contextmanager
def tracked_run(
    experiment: str,
    run_name: str | None = None,
    parent_run_id: str | None = None,
    tags: dict | None = None,
    run_id: str | None = None,
) -> Iterator[mlflow.ActiveRun]:
    """Start a run (nested under `parent_run_id` when given; `run_id` resumes one) that always
    ends with a final status. A full disk under the store, met anywhere in the run, is a StoreFullError."""
    with store_errors(), _tracked_run(experiment, run_name, parent_run_id, tags, run_id) as run:
        yield run


@contextlib.contextmanager
def _tracked_run(
    experiment: str,
    run_name: str | None,
    parent_run_id: str | None,
    tags: dict | None,
    run_id: str | None,
) -> Iterator[mlflow.ActiveRun]:
    exp_id = get_experiment_id(experiment)
    nested = parent_run_id is not None or mlflow.active_run() is not None
    if not nested:  # a top-level start (har train / har grid): end this host's ghosts of earlier kills first
        reap_orphans(MlflowClient(), exp_id)
    tags = {**git_tags(), **(tags or {}), **owner_tags()}
    if run_id is not None:
        run = mlflow.start_run(run_id=run_id, nested=nested)
        note = run.data.tags.get("orphaned") if run.data else None
        if note:  # resumed (a grid's parent): keep why it was ended, but it is no longer an orphan
            MlflowClient().delete_tag(run_id, "orphaned")
            tags["resumed_after"] = note
        mlflow.set_tags(tags)
    else:
        run = mlflow.start_run(
            experiment_id=exp_id, run_name=run_name, parent_run_id=parent_run_id, nested=nested, tags=tags
        )
    status = RunStatus.to_string(RunStatus.FINISHED)
    try:
        with _sigterm_as_exception():
            yield run
    except (KeyboardInterrupt, RunKilled):
        status = RunStatus.to_string(RunStatus.KILLED)
        raise
    except BaseException as e:
        status = RunStatus.to_string(RunStatus.FAILED)
        try:  # why, on the run itself (MLflow's FAILED says only that it failed)
            mlflow.set_tag("failure", f"{type(e).__name__}: {e}"[:5000])
        except Exception:  # noqa: BLE001 - the store may be what failed; the original error matters
            pass
        raise
    finally:
        mlflow.end_run(status=status)


def git_tags() -> dict[str, str]:
    root = project_root()
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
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
            out[key] = text if len(text) <= MAX_PARAM_CHARS else text[: MAX_PARAM_CHARS - 3] + "..."
    return out


def log_params(params: dict) -> None:
    flat = flatten(params)
    items = list(flat.items())
    for i in range(0, len(items), 100):  # MLflow batches at most 100 params per call
        mlflow.log_params(dict(items[i : i + 100]))


@contextlib.contextmanager
def writing_artifact(artifact_file: str) -> Iterator[None]:
    """Around one artifact write: an OSError (disk full, quota, permissions) becomes one that names
    the file. Nothing half-written stays: our own files are written in temporary folders that go
    with the error, and MLflow's local store stages each artifact in a hidden file it renames into
    place or removes (tests/test_ghost_runs.py checks both); the run then ends FAILED (tracked_run)."""
    try:
        yield
    except OSError as e:
        uri = mlflow.get_artifact_uri(artifact_file) if mlflow.active_run() else ""
        where = urlparse(uri).path if uri.startswith("file:") else uri or artifact_file
        raise OSError(
            e.errno,
            f"could not write the run's artifact {artifact_file} ({e.strerror or e}); nothing of it was kept",
            where,
        ) from e


def log_json(obj, artifact_file: str) -> None:
    with writing_artifact(artifact_file):
        mlflow.log_dict(obj, artifact_file)


def log_dataframe(df, artifact_file: str) -> None:
    """Write a DataFrame (Parquet or CSV by suffix) into the active run's artifacts."""
    with writing_artifact(artifact_file), tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(artifact_file).name
        if path.suffix == ".parquet":
            df.to_parquet(path, index=False)
        else:
            df.to_csv(path, index=False)
        sub = str(Path(artifact_file).parent)
        mlflow.log_artifact(str(path), artifact_path=None if sub == "." else sub)


def log_figure(fig, artifact_file: str) -> None:
    import matplotlib.pyplot as plt

    try:
        with writing_artifact(artifact_file):
            mlflow.log_figure(fig, artifact_file, save_kwargs={"dpi": 120, "bbox_inches": "tight"})
    finally:
        plt.close(fig)


class LockBusy(HarError, ValueError):
    """Another process holds the lock (a ValueError: the CLI reports it as a clear error)."""


LOCK_EXPERIMENT_PREFIX = "har-lock/"


def _store_folder(uri: str) -> Path | None:
    """The folder of a store on this machine's disk (sqlite:/// or file:), else None (a server)."""
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///") :]).parent
    if uri.startswith("file:"):
        return Path(urlparse(uri).path)
    if ":" not in uri:
        return Path(uri)
    return None


@contextlib.contextmanager
def exclusive(name: str, what: str) -> Iterator[None]:
    """Hold the store-wide lock `name` for the block, or raise LockBusy naming `what` and the holder.

    A store on this disk: a file lock under it (``locks/<name>.lock``); the OS drops it when the
    holder dies, so a kill -9 leaves nothing to clean up. A tracking server: processes on other
    machines share no disk, so the lock is an MLflow experiment named ``har-lock/<name>`` -
    creating an experiment is atomic on the server (names are unique), and its tags say who holds
    it. A holder on this host that died is taken over; one on another host that died must be
    cleared by hand (the message says how), since its process cannot be checked from here."""
    uri = tracking_uri()
    folder = _store_folder(uri)
    if folder is not None:
        path = folder / "locks" / f"{name}.lock"
        with file_lock(path, blocking=False) as got:
            if not got:
                holder = path.with_suffix(".owner")
                who = holder.read_text().strip() if holder.is_file() else "another process"
                raise LockBusy(
                    f"{what} is already running ({who}; lock {path}): wait for it to end, then "
                    f"run again (it resumes: finished cells are not re-run)"
                )
            path.with_suffix(".owner").write_text(f"pid {os.getpid()} on {socket.gethostname()}\n")
            yield
        return
    client = MlflowClient(uri)
    exp_name = LOCK_EXPERIMENT_PREFIX + name
    mine = owner_tags()
    for _attempt in range(2):
        try:
            exp_id = client.create_experiment(exp_name, tags=mine)
            break
        except mlflow.exceptions.MlflowException:  # "already exists" is how a taken lock shows: not a cause
            exp = client.get_experiment_by_name(exp_name)
            if exp is None:
                continue  # released between our create and our look
            if owner_alive(exp.tags) is False:  # its holder on this host died: take it over
                _release_marker(client, exp.experiment_id)
                continue
            raise LockBusy(
                f"{what} is already running (process {exp.tags.get('run_pid')} on "
                f"{exp.tags.get('run_host')}; lock: experiment {exp_name!r}, id {exp.experiment_id}, "
                f"on {uri}). Wait for it to end. If that process is gone, run again on "
                f"{exp.tags.get('run_host')} (a dead holder there is taken over) or rename and "
                f"delete that experiment in the MLflow UI"
            ) from None
    else:
        raise LockBusy(f"{what}: could not take the lock experiment {exp_name!r} on {uri} (contended)")
    try:
        yield
    finally:
        _release_marker(client, exp_id)


def _release_marker(client: MlflowClient, exp_id: str) -> None:
    # rename first: a deleted experiment keeps its name reserved, a renamed one frees it at once
    client.rename_experiment(exp_id, f"{LOCK_EXPERIMENT_PREFIX}released-{os.getpid()}-{time.time_ns()}")
    client.delete_experiment(exp_id)

"""The ablation grid: one papermill run of notebooks/03_train.ipynb per cell, under one MLflow parent.

A grid YAML (params/grids/<name>.yaml) lists models, feature sets and splits. Cells
that cannot exist are skipped with a reason (a model's `min_groups`: the 3S-LSTM needs two feature groups).

- Resumable: a cell whose child run already FINISHED with the same cell fingerprint
  (dataset fingerprint + model + features + split + resolved hyper-parameters) is not
  run again unless ``force``; the parent run is found again by its grid key.
- A failing cell keeps its partial executed notebook as an artifact, its run ends
  FAILED, and the grid goes on; the summary lists failures.
- Cells run in parallel kernels (``workers``, default: number of cores), each told to
  use ``cores // workers`` torch threads so the machine is not oversubscribed.
- ``executor`` picks where (executors.py): the local pool, or Ray tasks on a cluster that log
  to a shared tracking server. A cell is idempotent per submission (its ``cell_job`` tag): a
  retried attempt first ends the dead attempt's RUNNING run KILLED, and reuses a run that did
  finish, so a worker that dies leaves neither a RUNNING ghost nor a duplicate.
- No ghosts after kill -9 either: every run records its host and pid (and the cell's run the grid
  driver's), and a resumed grid first ends this host's orphans FAILED with an ``orphaned`` note
  (mlflow_io.reap_orphans); runs owned by other hosts are left alone.
- One driver per grid key at a time (mlflow_io.exclusive): a second `har grid` on the same grid and
  dataset is refused with a message naming the holder, instead of re-running every cell beside it.
- Paths the caller gives (dataset, report_dir, output_dir, notebook, grid file) are resolved against
  the caller's folder before the kernels, which run from the project root, see them.
- The parent run shows progress as metrics: ``cells_done``, ``cells_running``, ``cells_failed``.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from mlflow.tracking import MlflowClient

from ..core.dataset import read_dataset
from ..core.paths import project_root
from ..models.hparams import check_overrides
from . import mlflow_io
from .executors import make_executor
from .grid_spec import (
    Cell,
    GridError,
    cell_fingerprint,
    cell_overrides,
    expand_cells,
    load_grid,
    seed_overrides,
)
from .progress import Progress, papermill_kwargs, percent
from .report import write_grid_report
from .run_info import describe_grid_parent, for_mlflow, from_mlflow

KERNEL = "python3"
RUNNING = "RUNNING"
# How long a retry waits before taking over a dead attempt's run: the dead worker's kernel notices
# its parent is gone within ~1 s (ipykernel's parent poller) and exits without ending the run.
GHOST_GRACE_S = 3.0


def notebooks_dir() -> Path:
    return project_root() / "notebooks"


@dataclass
class CellOutcome:
    cell: Cell
    status: str  # FINISHED | FAILED | SKIPPED (already finished earlier)
    run_id: str | None
    metrics: dict = field(default_factory=dict)
    seconds: float = 0.0
    error: str = ""


@dataclass
class GridResult:
    parent_run_id: str
    experiment: str
    outcomes: list[CellOutcome]
    skipped: list[tuple[Cell, str]]
    report: dict = field(default_factory=dict)

    @property
    def failures(self) -> list[CellOutcome]:
        return [o for o in self.outcomes if o.status == "FAILED"]

    def table(self) -> pd.DataFrame:
        rows = []
        for o in self.outcomes:
            rows.append(
                {
                    "model": o.cell.model,
                    "features": o.cell.features,
                    "split": o.cell.split,
                    "variant": o.cell.variant,
                    "status": o.status,
                    "run_id": o.run_id,
                    "seconds": round(o.seconds, 1),
                    **o.metrics,
                }
            )
        return pd.DataFrame(rows)


def run_grid(
    dataset: str | os.PathLike,
    grid: str = "thesis",
    profile: str | None = "quick",
    overrides: dict | None = None,
    workers: int | None = None,
    force: bool = False,
    experiment: str | None = None,
    report_dir: str | os.PathLike | None = None,
    output_dir: str | os.PathLike | None = None,
    log_model: bool = True,
    notebook: str | os.PathLike | None = None,
    executor: str = "local",
    address: str | None = None,
    cpus_per_cell: int = 1,
    echo=print,
) -> GridResult:
    """Run (or resume) a grid on one dataset; returns outcomes and the report's file paths.

    ``executor="ray"`` runs each cell as a Ray task asking ``cpus_per_cell`` CPUs (and as many
    torch threads) on the cluster at ``address`` (None: a private local Ray)."""
    ds = read_dataset(dataset)
    spec = load_grid(grid)
    overrides = dict(overrides or {})
    check_overrides(spec["models"], overrides)
    if not {"repeats", "seeds"} & set(overrides):
        overrides = {**seed_overrides(spec), **overrides}
    cells, skipped = expand_cells(spec, ds)
    experiment = experiment or f"har-{ds.task}"
    mlflow_io.setup_tracking()
    exp_id = mlflow_io.get_experiment_id(experiment)
    client = MlflowClient()
    grid_key = hashlib.sha256(
        json.dumps(
            [spec["name"], ds.fingerprint, profile, overrides, spec["models"], spec["features"], spec["splits"]]
            + ([spec["variants"]] if spec["variants"] else []),
            sort_keys=True,
            default=str,
        ).encode()
    ).hexdigest()[:16]
    # the kernels run from the project root: every path the caller gave is made absolute here, against
    # the caller's folder (a relative dataset/report/output/notebook path was the caller's cwd)
    report_dir = Path(report_dir).resolve() if report_dir else None
    output_dir = Path(output_dir).resolve() if output_dir else None
    notebook = Path(notebook).resolve() if notebook else None
    # one driver per grid and dataset at a time: a second one would re-run every cell beside the first
    with mlflow_io.exclusive(f"grid-{grid_key}", f"grid {spec['name']!r} on dataset {ds.fingerprint} ({ds.path})"):
        return _run_pool(
            executor,
            workers,
            address,
            client,
            exp_id,
            experiment,
            ds,
            spec,
            cells,
            skipped,
            grid_key,
            profile,
            overrides,
            cpus_per_cell,
            notebook,
            output_dir,
            force,
            report_dir,
            log_model,
            echo,
        )


def _run_pool(
    executor,
    workers,
    address,
    client,
    exp_id,
    experiment,
    ds,
    spec,
    cells,
    skipped,
    grid_key,
    profile,
    overrides,
    cpus_per_cell,
    notebook,
    output_dir,
    force,
    report_dir,
    log_model,
    echo,
) -> GridResult:
    pool = make_executor(executor, workers=workers, address=address)
    try:
        if pool.remote_workers:
            refuse_local_store_for_remote_workers(client, exp_id)
        if pool.name == "local":
            workers = pool.slots
            threads = max(1, (os.cpu_count() or 1) // min(workers, max(len(cells), 1)))
        else:
            workers, threads = pool.slots, max(1, int(cpus_per_cell))
        return _run_cells(
            pool,
            client,
            exp_id,
            experiment,
            ds,
            spec,
            cells,
            skipped,
            grid_key,
            profile,
            overrides,
            workers,
            threads,
            notebook,
            output_dir,
            force,
            report_dir,
            log_model,
            echo,
        )
    finally:
        pool.close()


def _run_cells(
    pool,
    client,
    exp_id,
    experiment,
    ds,
    spec,
    cells,
    skipped,
    grid_key,
    profile,
    overrides,
    workers,
    threads,
    notebook,
    output_dir,
    force,
    report_dir,
    log_model,
    echo,
) -> GridResult:
    notebook = Path(notebook) if notebook else notebooks_dir() / "03_train.ipynb"
    output_dir = Path(output_dir) if output_dir else Path(tempfile.mkdtemp(prefix=f"grid-{spec['name']}-"))
    output_dir.mkdir(parents=True, exist_ok=True)

    parent_id = _find_parent(client, exp_id, grid_key)
    resumed = parent_id is not None
    tags = {
        "grid": spec["name"],
        "grid_key": grid_key,
        "grid_role": "parent",
        "task": ds.task,
        "dataset_fingerprint": ds.fingerprint,
        "simulated": str(ds.manifest.simulated).lower(),
    }
    with mlflow_io.tracked_run(experiment, f"grid-{spec['name']}-{ds.task}", tags=tags, run_id=parent_id) as parent:
        parent_id = parent.info.run_id
        if not resumed:
            mlflow_io.log_params(
                {
                    "grid": spec["name"],
                    "dataset": str(ds.path),
                    "dataset_fingerprint": ds.fingerprint,
                    "profile": profile or "",
                    "overrides": overrides,
                    "models": spec["models"],
                    "features": spec["features"],
                    "splits": spec["splits"],
                    "workers": workers,
                    "threads_per_cell": threads,
                    "executor": pool.name,
                }
            )
        done = {} if force else _finished_children(client, exp_id, parent_id)
        echo(
            f"grid {spec['name']!r} on {ds.task} ({'SIMULATED ' if ds.manifest.simulated else ''}dataset "
            f"{ds.fingerprint}): {len(cells)} cells, {len(skipped)} skipped by design, {pool.describe()}, "
            f"{threads} thread(s) per cell; parent run {parent_id}{' (resumed)' if resumed else ''}"
        )
        for cell, why in skipped:
            echo(f"  skip {cell.name}: {why}")
        outcomes: list[CellOutcome] = []
        todo = []
        for cell in cells:
            fp = cell_fingerprint(ds, cell, profile, cell_overrides(spec, cell, overrides))
            if fp in done:
                run = done[fp]
                outcomes.append(CellOutcome(cell, "SKIPPED", run.info.run_id, _cell_metrics(run.data.metrics)))
            else:
                todo.append((cell, fp))
        if outcomes:
            echo(f"  {len(outcomes)} cells already FINISHED with the same fingerprint: not re-run (force=True re-runs)")
        t_grid = time.perf_counter()
        submission = uuid.uuid4().hex  # one per driver call: a Ray retry of a cell shares it
        # absolute: the kernels run from the project root, a relative path was the caller's cwd
        jobs = [
            CellJob(
                cell,
                fp,
                f"{submission}-{i}",
                exp_id,
                experiment,
                parent_id,
                str(Path(ds.path).resolve()),
                profile,
                cell_overrides(spec, cell, overrides),
                threads,
                str(notebook),
                str(output_dir),
                log_model,
                mlflow_io.tracking_uri(),
            )
            for i, (cell, fp) in enumerate(todo)
        ]
        failed = 0
        bar = Progress(len(todo), "cells", f"{spec['name']} {ds.task}", echo=echo, bar=None if echo is print else False)
        _log_progress(client, exp_id, parent_id, len(outcomes), failed, 0)
        with bar:
            for n, (job, o) in enumerate(pool.map(execute_cell, jobs, cpus=threads), 1):
                if isinstance(o, BaseException):  # the task itself was lost (e.g. its worker died too often)
                    o = _lost_cell(client, job, f"{type(o).__name__}: {o}")
                outcomes.append(o)
                failed += o.status == "FAILED"
                _log_progress(client, exp_id, parent_id, len(outcomes) - failed, failed, n)
                acc = o.metrics.get("test_accuracy_pct", o.metrics.get("test_accuracy_pct_mean"))
                what = f"accuracy {percent(acc)}" if acc is not None else o.error.splitlines()[0][:160]
                bar.step(f"  {o.status:<8} {o.cell.name:<28} {what}  ({o.seconds:.0f} s)")
        order = {c: i for i, c in enumerate(cells)}
        outcomes.sort(key=lambda o: order[o.cell])
        result = GridResult(parent_id, experiment, outcomes, skipped)
        result.report = write_grid_report(result, ds, report_dir, title=f"{spec['name']} grid — {ds.task}")
        describe_grid_parent(result.table(), ds, spec["name"], result.report)
        import mlflow

        best = best_outcome(result)
        if best is not None:
            # the parent's row in the run table: the numbers and name of the cell best on validation, its
            # run's name (with the seed) as the table lists it
            mlflow.log_metrics(for_mlflow(best.metrics))
            best_name = client.get_run(best.run_id).info.run_name
            mlflow.set_tags({"best_cell": best_name, "best_cell_run_id": best.run_id})

        mlflow.log_metrics(
            {
                "cells_finished": sum(o.status != "FAILED" for o in outcomes),
                "cells_failed": len(result.failures),
                "grid_seconds": time.perf_counter() - t_grid,
            }
        )
        if result.failures:
            mlflow.set_tag("failed_cells", ",".join(o.cell.name for o in result.failures))
            echo(f"  {len(result.failures)} cell(s) FAILED: " + ", ".join(o.cell.name for o in result.failures))
    return result


def best_outcome(result: GridResult) -> CellOutcome | None:
    """The cell the report chose as best on validation (its first split's), None when it chose none."""
    best_ids = [v for k, v in result.report.items() if k.startswith("best_") and k.endswith("_run_id")]
    return next((o for o in result.outcomes if best_ids and o.run_id == best_ids[0]), None)


def _find_parent(client: MlflowClient, exp_id: str, grid_key: str) -> str | None:
    runs = client.search_runs(
        [exp_id],
        f"tags.grid_key = '{grid_key}' and tags.grid_role = 'parent'",
        order_by=["attributes.start_time DESC"],
        max_results=1,
    )
    return runs[0].info.run_id if runs else None


def _finished_children(client: MlflowClient, exp_id: str, parent_id: str) -> dict:
    runs = client.search_runs(
        [exp_id], f"tags.`mlflow.parentRunId` = '{parent_id}' and attributes.status = 'FINISHED'", max_results=10000
    )
    return {r.data.tags["cell_fingerprint"]: r for r in runs if "cell_fingerprint" in r.data.tags}


def _cell_metrics(metrics: dict) -> dict:
    """A cell run's test and validation metrics (older runs' names read on today's scale)."""
    return {k: v for k, v in from_mlflow(metrics).items() if k.startswith(("test_", "val_accuracy"))}


def refuse_local_store_for_remote_workers(client: MlflowClient, exp_id: str) -> None:
    """Remote workers cannot share this machine's SQLite file or artifact folder: refuse up front."""
    uri = mlflow_io.tracking_uri()
    fix = (
        "Start the team server (`har server start`, README 'Team server and cluster') and set "
        "MLFLOW_TRACKING_URI=http://HOST:PORT; it proxies artifacts (mlflow-artifacts:/) or points them "
        "at an object store (s3://, MinIO)."
    )
    if not uri.startswith(("http://", "https://", "databricks")):
        raise GridError(
            f"remote workers cannot log to the local tracking store {uri}: each machine would "
            f"write its own copy of that path (and SQLite takes no writers from other machines), so "
            f"the grid's runs would be scattered or lost. {fix}"
        )
    location = client.get_experiment(exp_id).artifact_location or ""
    if location.startswith(("file:", "/")) or "://" not in location and ":" not in location:
        raise GridError(
            f"remote workers cannot write artifacts to the local folder {location!r} (the "
            f"experiment's artifact location on {uri}): each worker would write to its own disk. "
            f"{fix} Create the experiment on a server started with --artifacts-destination, or "
            f"with an s3:// artifact location."
        )


def _log_progress(client: MlflowClient, exp_id: str, parent_id: str, done: int, failed: int, step: int) -> None:
    """The parent's progress metrics; `running` is what MLflow itself shows RUNNING under the parent."""
    running = client.search_runs(
        [exp_id], f"tags.`mlflow.parentRunId` = '{parent_id}' and attributes.status = 'RUNNING'", max_results=10000
    )
    now = int(time.time() * 1000)
    from mlflow.entities import Metric

    client.log_batch(
        parent_id,
        metrics=[
            Metric("cells_done", done, now, step),
            Metric("cells_failed", failed, now, step),
            Metric("cells_running", len(running), now, step),
        ],
    )


@dataclass(frozen=True)
class CellJob:
    """Everything a worker (maybe on another machine) needs to run one cell; picklable."""

    cell: Cell
    fp: str
    job: str  # the same for every attempt of this cell in one grid call
    exp_id: str
    experiment: str
    parent_id: str
    dataset: str
    profile: str | None
    overrides: dict
    threads: int
    notebook: str
    output_dir: str
    log_model: bool
    tracking_uri: str


def _job_runs(client: MlflowClient, job: CellJob, status: str, cell_runs_only: bool = False) -> list:
    """This job's runs in `status`: its cell runs, and (unless `cell_runs_only`) their fold children."""
    query = f"tags.cell_job = '{job.job}' and attributes.status = '{status}'"
    if cell_runs_only:
        query += f" and tags.`mlflow.parentRunId` = '{job.parent_id}'"
    return client.search_runs([job.exp_id], query, max_results=1000)


# jupyter_client picks a new kernel's TCP ports by binding port 0 and closing it; the kernel binds
# them a second later, so two workers starting kernels at once can be handed the same port and one
# kernel dies with "Address already in use" before any cell ran (papermill issue 511). Such a cell
# is started again with a fresh kernel; a kernel that dies after the notebook began is not retried.
KERNEL_START_ATTEMPTS = 3
_KERNEL_START_FAILURES = ("Kernel died before replying to kernel_info", "Kernel didn't respond in")


def kernel_never_started(error: BaseException) -> bool:
    """The error is a kernel that died or hung at start-up (nbclient/jupyter_client), before any cell."""
    return isinstance(error, RuntimeError) and any(text in str(error) for text in _KERNEL_START_FAILURES)


def execute_cell(job: CellJob) -> CellOutcome:
    """Run one cell's notebook (in this process's thread or on a Ray worker); idempotent per job.

    A Ray retry of a cell whose worker died finds that attempt's run: FINISHED (it died after the
    notebook ended) is reused as is; RUNNING (a ghost: the kernel died with its worker) is ended
    KILLED before the cell runs again. So each cell ends with exactly one FINISHED run."""
    import mlflow
    import papermill as pm

    if job.tracking_uri != mlflow_io.tracking_uri():  # a worker that does not share the driver's environment
        os.environ["MLFLOW_TRACKING_URI"] = job.tracking_uri
    mlflow.set_tracking_uri(job.tracking_uri)
    client = MlflowClient(job.tracking_uri)
    cell = job.cell
    t0 = time.perf_counter()
    earlier = _job_runs(client, job, "FINISHED", cell_runs_only=True)
    if earlier:
        run = earlier[0]
        return CellOutcome(cell, "FINISHED", run.info.run_id, _cell_metrics(run.data.metrics), time.perf_counter() - t0)
    ghosts = _job_runs(client, job, RUNNING)
    if ghosts:
        time.sleep(GHOST_GRACE_S)
        for g in ghosts:
            now = client.get_run(g.info.run_id)
            if now.info.status == "FINISHED":
                if now.data.tags.get("mlflow.parentRunId") == job.parent_id:  # it ended just as its worker died
                    return CellOutcome(cell, "FINISHED", now.info.run_id, _cell_metrics(now.data.metrics), 0.0)
                continue  # a fold that finished; its cell run is among the ghosts
            client.set_tag(g.info.run_id, "error", "superseded: this attempt's worker died; the cell was retried")
            client.set_terminated(g.info.run_id, "KILLED")
    output_dir = Path(job.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)  # a temp folder of the driver's: made anew on another node
    notebook = Path(job.notebook)
    if not notebook.is_file():  # another node's checkout may live elsewhere
        notebook = notebooks_dir() / notebook.name
    token = uuid.uuid4().hex
    out_nb = output_dir / f"{cell.name}.ipynb"
    result_file = output_dir / f"{cell.name}.result.json"
    result_file.unlink(missing_ok=True)
    params = {
        "dataset": job.dataset,
        "model": cell.model,
        "features": cell.features,
        "split": cell.split,
        "profile": job.profile,
        "overrides": job.overrides,
        "experiment": job.experiment,
        "parent_run_id": job.parent_id,
        "tags": {
            "cell_fingerprint": job.fp,
            "cell_token": token,
            "cell_job": job.job,
            "grid_role": "cell",
            # the driver waiting for this cell: if it dies, the run is an orphan too
            "cell_host": socket.gethostname(),
            "cell_pid": str(os.getpid()),
            "cell_pid_started": mlflow_io.owner_tags()["run_pid_started"],
        },
        "threads": job.threads,
        "log_model": job.log_model,
        "result_file": str(result_file),
        "PAPERMILL_OUTPUT_PATH": str(out_nb),
    }
    error = ""
    if not Path(job.dataset).is_dir():
        error = (
            f"dataset {job.dataset} not found on worker {socket.gethostname()}: every node must see the "
            f"dataset at the same path (a shared or copied folder)"
        )
    elif not notebook.is_file():
        error = f"notebook {job.notebook} not found on worker {socket.gethostname()} (nor {notebook})"
    else:
        for attempt in range(1, KERNEL_START_ATTEMPTS + 1):
            try:
                pm.execute_notebook(
                    str(notebook),
                    str(out_nb),
                    parameters=params,
                    kernel_name=KERNEL,
                    progress_bar=False,
                    log_output=False,
                    cwd=str(project_root()),
                    **papermill_kwargs(),
                )
                error = ""
                break
            except Exception as e:  # PapermillExecutionError carries the failing cell's traceback
                error = f"{type(e).__name__}: {e}"
                if (
                    attempt == KERNEL_START_ATTEMPTS
                    or not kernel_never_started(e)
                    or result_file.is_file()
                    or _token_run(client, job, token) is not None
                ):  # the notebook began: not retried
                    break
    seconds = time.perf_counter() - t0
    run_id = None
    if result_file.is_file():
        run_id = json.loads(result_file.read_text()).get("run_id")
    if run_id is None:
        run_id = _token_run(client, job, token)
    if run_id is None:  # the notebook failed before it could start its run: record the failure anyway
        run_id = _failed_run(client, job, token)
    run = client.get_run(run_id)
    if run.info.status == RUNNING:  # the kernel died under the run
        client.set_terminated(run_id, "FAILED")
    if error:
        client.set_tag(run_id, "error", error[-4000:])
    if out_nb.is_file():
        client.log_artifact(run_id, str(out_nb), "notebook")
    status = "FAILED" if error else client.get_run(run_id).info.status
    return CellOutcome(cell, status, run_id, _cell_metrics(client.get_run(run_id).data.metrics), seconds, error)


def _token_run(client: MlflowClient, job: CellJob, token: str) -> str | None:
    """The id of the run this attempt's notebook started (tagged with its token), None before it did."""
    found = client.search_runs([job.exp_id], f"tags.cell_token = '{token}'", max_results=1)
    return found[0].info.run_id if found else None


def _failed_run(client: MlflowClient, job: CellJob, token: str) -> str:
    cell = job.cell
    run = client.create_run(
        job.exp_id,
        run_name=cell.name,
        tags={
            "mlflow.parentRunId": job.parent_id,
            "cell_fingerprint": job.fp,
            "cell_token": token,
            "cell_job": job.job,
            "grid_role": "cell",
            "model": cell.model,
            "features": cell.features,
            "split": cell.split,
        },
    )
    client.set_terminated(run.info.run_id, "FAILED")
    return run.info.run_id


def _lost_cell(client: MlflowClient, job: CellJob, error: str) -> CellOutcome:
    """The executor gave up on a cell (its worker kept dying): end its ghosts, record one FAILED run."""
    for g in _job_runs(client, job, RUNNING):
        client.set_tag(g.info.run_id, "error", f"superseded: the executor gave up on this cell ({error[:200]})")
        client.set_terminated(g.info.run_id, "KILLED")
    run_id = _failed_run(client, job, uuid.uuid4().hex)
    client.set_tag(run_id, "error", error[-4000:])
    return CellOutcome(job.cell, "FAILED", run_id, {}, 0.0, error)

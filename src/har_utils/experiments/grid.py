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
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import yaml
from mlflow.tracking import MlflowClient

from ..core.dataset import Dataset, read_dataset
from ..core.features import FEATURE_SETS
from ..core.paths import params_dir, project_root
from ..models import registry
from ..models.hparams import check_overrides, load_hparams
from . import mlflow_io
from .progress import Progress, papermill_kwargs, percent
from .report import write_grid_report
from .run_info import describe_grid_parent

KERNEL = "python3"
RUNNING = "RUNNING"


def notebooks_dir() -> Path:
    return project_root() / "notebooks"


@dataclass(frozen=True)
class Cell:
    model: str
    features: str
    split: str

    @property
    def name(self) -> str:
        return f"{self.model}-{self.features}-{self.split}"


@dataclass
class CellOutcome:
    cell: Cell
    status: str                 # FINISHED | FAILED | SKIPPED (already finished earlier)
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
            rows.append({"model": o.cell.model, "features": o.cell.features, "split": o.cell.split,
                         "status": o.status, "run_id": o.run_id, "seconds": round(o.seconds, 1), **o.metrics})
        return pd.DataFrame(rows)


def load_grid(grid: str | os.PathLike) -> dict:
    path = Path(grid)
    if not path.suffix:
        path = params_dir() / "grids" / f"{grid}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (params_dir() / "grids").glob("*.yaml"))
        raise FileNotFoundError(f"grid {grid!r} not found ({path}); known grids: {known}")
    spec = yaml.safe_load(path.read_text()) or {}
    for key in ("models", "features"):
        if not spec.get(key):
            raise ValueError(f"{path}: grid needs a non-empty {key!r} list")
    bad = [m for m in spec["models"] if m not in registry.names()]
    if bad:
        raise ValueError(f"{path}: unknown models {bad} (known: {list(registry.names())})")
    bad = [f for f in spec["features"] if f not in FEATURE_SETS]
    if bad:
        raise ValueError(f"{path}: unknown feature sets {bad} (known: {sorted(FEATURE_SETS)})")
    spec.setdefault("splits", ["thesis"])
    spec.setdefault("name", path.stem)
    return spec


def expand_cells(spec: dict, dataset: Dataset) -> tuple[list[Cell], list[tuple[Cell, str]]]:
    cells, skipped = [], []
    for split in spec["splits"]:
        for features in spec["features"]:
            groups = dataset.feature_groups(features)
            for model in spec["models"]:
                cell = Cell(model, features, split)
                why = registry.get(model).needs_groups(len(groups), repr(features))
                if why:
                    skipped.append((cell, why))
                else:
                    cells.append(cell)
    return cells, skipped


def cell_fingerprint(dataset: Dataset, cell: Cell, profile: str | None, overrides: dict) -> str:
    hp = load_hparams(dataset.task, cell.model, profile, overrides)
    blob = json.dumps({"dataset": dataset.fingerprint, "cell": cell.__dict__, "hparams": hp}, sort_keys=True,
                      default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run_grid(dataset: str | os.PathLike, grid: str = "thesis", profile: str | None = "quick",
             overrides: dict | None = None, workers: int | None = None, force: bool = False,
             experiment: str | None = None, report_dir: str | os.PathLike | None = None,
             output_dir: str | os.PathLike | None = None, log_model: bool = True,
             notebook: str | os.PathLike | None = None, echo=print) -> GridResult:
    """Run (or resume) a grid on one dataset; returns outcomes and the report's file paths."""
    ds = read_dataset(dataset)
    spec = load_grid(grid)
    overrides = dict(overrides or {})
    check_overrides(spec["models"], overrides)
    cells, skipped = expand_cells(spec, ds)
    experiment = experiment or f"har-{ds.task}"
    mlflow_io.setup_tracking()
    exp_id = mlflow_io.get_experiment_id(experiment)
    client = MlflowClient()
    grid_key = hashlib.sha256(json.dumps([spec["name"], ds.fingerprint, profile, overrides, spec["models"],
                                          spec["features"], spec["splits"]], sort_keys=True,
                                         default=str).encode()).hexdigest()[:16]
    workers = max(1, int(workers or os.cpu_count() or 1))
    threads = max(1, (os.cpu_count() or 1) // min(workers, max(len(cells), 1)))
    notebook = Path(notebook) if notebook else notebooks_dir() / "03_train.ipynb"
    output_dir = Path(output_dir) if output_dir else Path(tempfile.mkdtemp(prefix=f"grid-{spec['name']}-"))
    output_dir.mkdir(parents=True, exist_ok=True)

    parent_id = _find_parent(client, exp_id, grid_key)
    resumed = parent_id is not None
    tags = {"grid": spec["name"], "grid_key": grid_key, "grid_role": "parent", "task": ds.task,
            "dataset_fingerprint": ds.fingerprint, "simulated": str(ds.manifest.simulated).lower()}
    with mlflow_io.tracked_run(experiment, f"grid-{spec['name']}-{ds.task}", tags=tags, run_id=parent_id) as parent:
        parent_id = parent.info.run_id
        if not resumed:
            mlflow_io.log_params({"grid": spec["name"], "dataset": str(ds.path), "dataset_fingerprint": ds.fingerprint,
                                 "profile": profile or "", "overrides": overrides, "models": spec["models"],
                                 "features": spec["features"], "splits": spec["splits"], "workers": workers,
                                 "threads_per_cell": threads})
        done = {} if force else _finished_children(client, exp_id, parent_id)
        echo(f"grid {spec['name']!r} on {ds.task} ({'SIMULATED ' if ds.manifest.simulated else ''}dataset "
             f"{ds.fingerprint}): {len(cells)} cells, {len(skipped)} skipped by design, {workers} workers x "
             f"{threads} threads; parent run {parent_id}{' (resumed)' if resumed else ''}")
        for cell, why in skipped:
            echo(f"  skip {cell.name}: {why}")
        outcomes: list[CellOutcome] = []
        todo = []
        for cell in cells:
            fp = cell_fingerprint(ds, cell, profile, overrides)
            if fp in done:
                run = done[fp]
                outcomes.append(CellOutcome(cell, "SKIPPED", run.info.run_id, _cell_metrics(run.data.metrics)))
            else:
                todo.append((cell, fp))
        if outcomes:
            echo(f"  {len(outcomes)} cells already FINISHED with the same fingerprint: not re-run (force=True re-runs)")
        lock = threading.Lock()
        t_grid = time.perf_counter()
        bar = Progress(len(todo), "cells", f"{spec['name']} {ds.task}", echo=echo, bar=None if echo is print else False)
        with ThreadPoolExecutor(max_workers=workers) as pool, bar:
            futures = [pool.submit(_execute_cell, client, exp_id, experiment, parent_id, ds, cell, fp, profile,
                                   overrides, threads, notebook, output_dir, log_model) for cell, fp in todo]
            for fut in as_completed(futures):
                o = fut.result()
                with lock:
                    outcomes.append(o)
                    acc = o.metrics.get("test_accuracy", o.metrics.get("test_accuracy_mean"))
                    what = f"accuracy {percent(acc)}" if acc is not None else o.error.splitlines()[0][:160]
                    bar.step(f"  {o.status:<8} {o.cell.name:<28} {what}  ({o.seconds:.0f} s)")
        order = {c: i for i, c in enumerate(cells)}
        outcomes.sort(key=lambda o: order[o.cell])
        result = GridResult(parent_id, experiment, outcomes, skipped)
        result.report = write_grid_report(result, ds, report_dir, title=f"{spec['name']} grid — {ds.task}")
        describe_grid_parent(result.table(), ds, spec["name"], result.report)
        import mlflow
        mlflow.log_metrics({"cells_finished": sum(o.status != "FAILED" for o in outcomes),
                            "cells_failed": len(result.failures), "grid_seconds": time.perf_counter() - t_grid})
        if result.failures:
            mlflow.set_tag("failed_cells", ",".join(o.cell.name for o in result.failures))
            echo(f"  {len(result.failures)} cell(s) FAILED: " + ", ".join(o.cell.name for o in result.failures))
    return result


def _find_parent(client: MlflowClient, exp_id: str, grid_key: str) -> str | None:
    runs = client.search_runs([exp_id], f"tags.grid_key = '{grid_key}' and tags.grid_role = 'parent'",
                              order_by=["attributes.start_time DESC"], max_results=1)
    return runs[0].info.run_id if runs else None


def _finished_children(client: MlflowClient, exp_id: str, parent_id: str) -> dict:
    runs = client.search_runs([exp_id], f"tags.`mlflow.parentRunId` = '{parent_id}' and "
                              f"attributes.status = 'FINISHED'", max_results=10000)
    return {r.data.tags["cell_fingerprint"]: r for r in runs if "cell_fingerprint" in r.data.tags}


def _cell_metrics(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k.startswith("test_")}


def _execute_cell(client: MlflowClient, exp_id: str, experiment: str, parent_id: str, ds: Dataset, cell: Cell,
                  fp: str, profile, overrides, threads, notebook: Path, output_dir: Path,
                  log_model: bool) -> CellOutcome:
    import papermill as pm
    token = uuid.uuid4().hex
    out_nb = output_dir / f"{cell.name}.ipynb"
    result_file = output_dir / f"{cell.name}.result.json"
    result_file.unlink(missing_ok=True)
    params = {"dataset": str(ds.path), "model": cell.model, "features": cell.features, "split": cell.split,
              "profile": profile, "overrides": overrides, "experiment": experiment, "parent_run_id": parent_id,
              "tags": {"cell_fingerprint": fp, "cell_token": token, "grid_role": "cell"}, "threads": threads,
              "log_model": log_model, "result_file": str(result_file), "PAPERMILL_OUTPUT_PATH": str(out_nb)}
    t0 = time.perf_counter()
    error = ""
    try:
        pm.execute_notebook(str(notebook), str(out_nb), parameters=params, kernel_name=KERNEL, progress_bar=False,
                            log_output=False, cwd=str(project_root()), **papermill_kwargs())
    except Exception as e:  # PapermillExecutionError carries the failing cell's traceback
        error = f"{type(e).__name__}: {e}"
    seconds = time.perf_counter() - t0
    run_id = None
    if result_file.is_file():
        run_id = json.loads(result_file.read_text()).get("run_id")
    if run_id is None:
        found = client.search_runs([exp_id], f"tags.cell_token = '{token}'", max_results=1)
        run_id = found[0].info.run_id if found else None
    if run_id is None:  # the notebook failed before it could start its run: record the failure anyway
        run = client.create_run(exp_id, run_name=cell.name, tags={
            "mlflow.parentRunId": parent_id, "cell_fingerprint": fp, "cell_token": token, "grid_role": "cell",
            "model": cell.model, "features": cell.features, "split": cell.split})
        run_id = run.info.run_id
        client.set_terminated(run_id, "FAILED")
    run = client.get_run(run_id)
    if run.info.status == RUNNING:  # the kernel died under the run
        client.set_terminated(run_id, "FAILED")
    if error:
        client.set_tag(run_id, "error", error[-4000:])
    if out_nb.is_file():
        client.log_artifact(run_id, str(out_nb), "notebook")
    status = "FAILED" if error else client.get_run(run_id).info.status
    return CellOutcome(cell, status, run_id, _cell_metrics(client.get_run(run_id).data.metrics), seconds, error)

"""Feature importance of a logged run: find the run in MLflow, load its model and data, compute and
draw (evaluation.importance), and write the report.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from ..core.atomic import write_text_atomic
from ..core.dataset import read_dataset
from ..core.paths import project_root
from ..evaluation import figures
from ..evaluation.importance import ImportanceResult, compute_importance, heatmap_figure, importance_steps
from .mlflow_io import setup_tracking
from .progress import Progress

# ----------------------------------------------------------------------------- MLflow glue

def best_cell_run(client, experiment: str | None = None, grid_parent_run_id: str | None = None) -> str:
    """The child with the highest test accuracy of a grid parent (default: the latest grid of `experiment`)."""
    if grid_parent_run_id is None:
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            raise ValueError(f"no MLflow experiment {experiment!r}")
        parents = client.search_runs([exp.experiment_id], "tags.grid_role = 'parent'",
                                     order_by=["attributes.start_time DESC"], max_results=1)
        if not parents:
            raise ValueError(f"experiment {experiment!r} has no grid run; pass run_id")
        grid_parent_run_id = parents[0].info.run_id
    exp_id = client.get_run(grid_parent_run_id).info.experiment_id
    kids = client.search_runs([exp_id], f"tags.`mlflow.parentRunId` = '{grid_parent_run_id}' and "
                              "attributes.status = 'FINISHED'", max_results=10000)

    def acc(r):
        m = r.data.metrics
        return m.get("test_accuracy", m.get("test_accuracy_mean", -1))
    if not kids:
        raise ValueError(f"grid run {grid_parent_run_id} has no finished cells")
    return max(kids, key=acc).info.run_id


def _model_run(client, run_id: str) -> str:
    """A run with a logged model: the run itself, or (cross-validation parent) its best fold."""
    run = client.get_run(run_id)
    if "model" not in run.data.params:
        raise ValueError(f"run {run_id} is not a training run (no 'model' param)")
    if run.data.tags.get("cv") != "parent":
        return run_id
    kids = client.search_runs([run.info.experiment_id], f"tags.`mlflow.parentRunId` = '{run_id}'", max_results=1000)
    return max(kids, key=lambda r: r.data.metrics.get("test_accuracy", -1)).info.run_id


def run_importance(run_id: str | None = None, experiment: str | None = "har-ech",
                   grid_parent_run_id: str | None = None, n_iter: int = 5, seed: int = 0,
                   max_frames: int | None = None, report_dir: str | os.PathLike | None = None,
                   new_folder: bool = False, progress: bool = True) -> ImportanceResult:
    """Load a run's model and test recordings, compute importances, draw, export and log.

    The report goes to `report_dir`/importance_<task>_<run>/ (the demo's place); `new_folder`
    adds a timestamp so a later `har importance` never overwrites the demo's report."""
    import mlflow.pytorch
    from mlflow.tracking import MlflowClient

    setup_tracking()
    client = MlflowClient()
    run_id = run_id or best_cell_run(client, experiment, grid_parent_run_id)
    run_id = _model_run(client, run_id)
    run = client.get_run(run_id)
    info = json.loads(Path(client.download_artifacts(run_id, "model_info.json")).read_text())
    predictor = mlflow.pytorch.load_model(f"runs:/{run_id}/model")
    predictor.eval()
    ds = read_dataset(run.data.params["dataset"])
    if ds.fingerprint != run.data.params.get("dataset_fingerprint"):
        raise ValueError(f"dataset {ds.path} changed since run {run_id} (fingerprint {ds.fingerprint} != "
                         f"{run.data.params.get('dataset_fingerprint')})")
    columns, classes = info["columns"], info["classes"]
    tests = run.data.params["test_recordings"].split(",")
    recs = []
    budget = max_frames
    for rid in tests:
        rec = ds.recordings[rid]
        X, y = rec.matrix(columns), rec.label_ids(classes)
        if budget is not None:
            X, y = X[:budget], y[:budget]
            budget -= len(y)
        if len(y):
            recs.append((X, y))
        if budget is not None and budget <= 0:
            break
    frames = sum(len(y) for _, y in recs)
    with Progress(importance_steps(columns, n_iter), "shuffles",
                  f"importance of {run.data.params['model']}/{run.data.params['features']} ({frames} test frames)",
                  bar=None if progress else False, min_interval_s=15) as bar:
        base, per_feature, per_joint, per_group = compute_importance(
            predictor.predict_proba, recs, columns, n_iter, seed, on_step=bar.step if progress else None)

    out = Path(report_dir) if report_dir else project_root() / "reports"
    out = out / (f"importance_{ds.task}_{run_id[:8]}" + (time.strftime("_%Y%m%d-%H%M%S") if new_folder else ""))
    out.mkdir(parents=True, exist_ok=new_folder is False)
    report = {}
    for name, df in (("per_feature", per_feature), ("per_joint", per_joint), ("per_group", per_group)):
        write_text_atomic(out / f"{name}.csv", df.to_csv(index=False))
        report[name] = str(out / f"{name}.csv")
    sim = " (SIMULATED data)" if ds.manifest.simulated else ""
    title = (f"Permutation importance — {run.data.params['model']} / {run.data.params['features']} on "
             f"{ds.task}{sim}; base accuracy {100 * base:.1f}%")
    fig = heatmap_figure(ds.recordings[tests[0]].table, per_joint, ds.manifest.image_size, title)
    figures.save_figure(fig, out / "heatmap", formats=("png", "svg"), dpi=300)
    report["heatmap"] = str(out / "heatmap.png")
    bar = figures.accuracy_heatmap_figure(per_joint.set_index("joint")[["importance"]].mul(100),
                                          f"Accuracy drop (points) when shuffled — {ds.task}{sim}", ".1f")
    figures.save_figure(bar, out / "per_joint", formats=("png", "svg"), dpi=300)
    report["per_joint_figure"] = str(out / "per_joint.png")
    client.log_artifacts(run_id, str(out), "importance")
    client.log_metric(run_id, "importance_base_accuracy", base)
    client.set_tag(run_id, "importance_n_iter", str(n_iter))
    return ImportanceResult(run_id, base, per_feature, per_joint, per_group, report)

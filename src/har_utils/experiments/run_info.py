"""What makes runs comparable in the MLflow UI: a description, the dataset as a logged input, the
notebook (or command) as the run's source, and a few headline metrics whose names sort first.

The headline metrics repeat, in percent, what the full metric set holds under its own names
(`test_accuracy`, ...), which reports and the grid read; they are extra columns, never a rename.
"""

from __future__ import annotations

import sys
import warnings

import mlflow
import pandas as pd

from ..core.dataset import Dataset

# (metric logged by the experiment, headline name, scale to percent). "0n_" sorts them first
# among ~170 columns in the UI's run table and metric lists.
HEADLINE = (
    ("test_accuracy", "01_accuracy_pct", 100.0),
    ("test_macro_f1", "02_macro_f1_pct", 100.0),
    ("test_edit", "03_edit", 1.0),
    ("test_f1_50", "04_f1_at_50", 1.0),
    ("test_decoded_accuracy", "05_decoded_accuracy_pct", 100.0),
)
TRAIN_NOTEBOOK = "notebooks/03_train.ipynb"


def headline_metrics(metrics: dict[str, float]) -> dict[str, float]:
    """The headline subset of `metrics` (single run or cross-validated `_mean`/`_std`)."""
    out = {}
    for key, name, scale in HEADLINE:
        if key in metrics:
            out[name] = scale * float(metrics[key])
        elif f"{key}_mean" in metrics:
            out[name] = scale * float(metrics[f"{key}_mean"])
            if f"{key}_std" in metrics:
                out[f"{name}_std"] = scale * float(metrics[f"{key}_std"])
    return out


def run_description(ds: Dataset, model: str, features: str, split: str, n_folds: int = 1) -> str:
    """Markdown for the run's Description field (tag mlflow.note.content)."""
    data = "**SIMULATED** data" if ds.manifest.simulated else "recorded data"
    folds = f", {n_folds} folds" if n_folds > 1 else ""
    return (
        f"**{model}** on feature set **{features}**, split **{split}**{folds} — task `{ds.task}`, {data}, "
        f"dataset `{ds.path}` (fingerprint `{ds.fingerprint}`, {len(ds.recording_ids)} recordings, "
        f"{ds.n_frames()} frames)"
    )


def source_tags() -> dict[str, str]:
    """mlflow.source.* for the active process: the train notebook inside a kernel (papermill,
    JupyterLab), the `har` command otherwise (MLflow would name ipykernel_launcher.py)."""
    in_kernel = "ipykernel" in sys.modules
    return {
        "mlflow.source.name": TRAIN_NOTEBOOK if in_kernel else "har " + " ".join(sys.argv[1:3]).strip(),
        "mlflow.source.type": "NOTEBOOK" if in_kernel else "LOCAL",
    }


def log_dataset_input(ds: Dataset, test_ids: list[str] | None = None) -> None:
    """The dataset as the run's input: name, source folder, digest = the dataset's fingerprint, and a
    per-recording table (operator, frames, test or not) as what the UI shows of it."""
    rows = pd.DataFrame(
        [
            {
                "recording": r.id,
                "operator": r.operator,
                "frames": float(r.frames),
                "test": bool(test_ids) and r.id in test_ids,
            }
            for r in ds.manifest.recordings
        ]
    )
    name = f"{ds.task}{' (SIMULATED)' if ds.manifest.simulated else ''}"
    with warnings.catch_warnings():  # a local folder matches MLflow's local source twice; it picks it, fine
        warnings.filterwarnings("ignore", message="The specified dataset source can be interpreted in multiple")
        dataset = mlflow.data.from_pandas(rows, source=str(ds.path), name=name, digest=ds.fingerprint)
    mlflow.log_input(dataset, context="training", tags={"simulated": str(ds.manifest.simulated).lower()})


def describe_grid_parent(table: pd.DataFrame, ds: Dataset, grid: str, report: dict) -> None:
    """On the active grid parent: its cell table as an MLflow table (the UI's Evaluation/Artifacts view)
    and a description linking the report files."""
    mlflow.log_table(
        table.astype({c: str for c in ("model", "features", "split", "status", "run_id") if c in table}),
        "grid_table.json",
    )
    data = "**SIMULATED** data" if ds.manifest.simulated else "recorded data"
    files = "\n".join(f"- {k}: `{v}`" for k, v in report.items() if isinstance(v, str))
    mlflow.set_tag(
        "mlflow.note.content",
        f"Grid **{grid}** on task `{ds.task}` ({data}, dataset fingerprint `{ds.fingerprint}`): "
        f"{len(table)} cells; each child run is one cell. Report:\n{files}",
    )

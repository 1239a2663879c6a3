"""What the thin notebooks share: threads, paths relative to the project, results for the grid,
and logging the executed notebook itself to its MLflow run."""
from __future__ import annotations

import json
import os
from pathlib import Path

from ..core.atomic import write_text_atomic
from ..core.paths import project_root


def setup(threads: int | None = None) -> None:
    """Set torch's thread count (the grid passes cores // workers) and headless plotting."""
    import matplotlib
    if "ipykernel" not in matplotlib.get_backend().lower() and not os.environ.get("MPLBACKEND"):
        matplotlib.use("Agg")
    if threads:
        import torch
        torch.set_num_threads(int(threads))


def resolve(path: str | os.PathLike) -> Path:
    """A path as given if it exists, else relative to the project root (notebooks run from notebooks/)."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p.resolve()
    return (project_root() / p).resolve()


def write_result(path: str | os.PathLike | None, **values) -> None:
    """Atomically write the cell's outcome (run id, metrics) for the grid driver."""
    if not path:
        return
    write_text_atomic(path, json.dumps(values, default=float))


def executed_notebook_path(explicit: str | None = None) -> Path | None:
    """Where papermill is writing this notebook: the injected PAPERMILL_OUTPUT_PATH, else the
    output argument of the `papermill IN OUT ...` command that started this kernel."""
    if explicit:
        return Path(explicit)
    try:
        import psutil
        for proc in psutil.Process(os.getpid()).parents()[:3]:
            args = proc.cmdline()
            if any(Path(a).name == "papermill" or a.endswith("papermill/__main__.py") for a in args[:3]):
                nbs = [a for a in args if a.endswith(".ipynb")]
                if len(nbs) >= 2:
                    return Path(proc.cwd()) / nbs[1]
    except Exception:  # psutil may be denied access; the grid driver logs the notebook anyway
        return None
    return None


def log_executed_notebook(run_id: str, explicit: str | None = None) -> str | None:
    """Log the executed notebook (as papermill has saved it so far) to the run; returns the path or None."""
    path = executed_notebook_path(explicit)
    if path is None or not path.is_file():
        print("executed notebook not found (run through papermill, or pass PAPERMILL_OUTPUT_PATH); not logged")
        return None
    from mlflow.tracking import MlflowClient
    MlflowClient().log_artifact(run_id, str(path), "notebook")
    return str(path)

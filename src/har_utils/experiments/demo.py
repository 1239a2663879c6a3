"""The README's demo: the thesis's ablation grid on both simulated tasks, through papermill.

The thesis grid trains every cell with 3 weight seeds on the same split (``repeats: 3``), so its
tables show mean ± std; the ``demo`` profile gives each training a third of the quick profile's
epochs to keep the wall time (README).

For each task: simulate it (data/sim_<task>, reused when the seed matches), execute
notebooks/04_ablation.ipynb (which runs notebooks/03_train.ipynb once per grid cell),
then notebooks/05_feature_importance.ipynb on that grid's best run. Executed notebooks,
tables and figures land in reports/; every run is in MLflow.

The data come from the simulator (har_utils.sim.simulator), so every number printed here is
SIMULATED: it shows the pipeline working, not what the thesis measured.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ..core.dataset import read_dataset
from ..core.paths import project_root
from ..sim.simulator import write_synthetic_dataset
from .mlflow_io import setup_tracking, ui_command
from .progress import Progress, papermill_kwargs


def ensure_simulated(task: str, data_dir: Path, seed: int = 0):
    """Reuse data/sim_<task> when it was simulated with this seed, else (re)simulate it."""
    path = data_dir / f"sim_{task}"
    if (path / "manifest.yaml").is_file():
        try:
            ds = read_dataset(path)
            if ds.manifest.extra.get("seed") == seed and ds.manifest.simulated:
                return ds
        except ValueError:
            pass  # unreadable: simulate again
    return write_synthetic_dataset(task, path, seed=seed, overwrite=True)


def run_demo(
    profile: str = "demo",
    data_dir: Path | None = None,
    tasks=("ech", "ccd"),
    grid: str = "thesis",
    workers: int | None = None,
    report_dir: Path | None = None,
    seed: int = 0,
) -> dict:
    import papermill as pm

    root = project_root()
    data_dir = Path(data_dir) if data_dir else root / "data"
    report_dir = Path(report_dir) if report_dir else root / "reports"
    executed = report_dir / "notebooks"
    executed.mkdir(parents=True, exist_ok=True)
    setup_tracking()
    t0 = time.perf_counter()
    out = {}
    # the demo's overall state: a grid and an importance run per task (each grid prints its own cells)
    overall = Progress(2 * len(tasks), "steps", "demo", stream=sys.stdout, bar=False)
    for task in tasks:
        ds = ensure_simulated(task, data_dir, seed)
        print(f"\n[{task}] {ds} — SIMULATED data", flush=True)
        result = executed / f"04_ablation_{task}.json"
        pm.execute_notebook(
            str(root / "notebooks" / "04_ablation.ipynb"),
            str(executed / f"04_ablation_{task}.ipynb"),
            parameters={
                "dataset": str(ds.path),
                "grid": grid,
                "profile": profile,
                "workers": workers,
                "experiment": f"har-{task}",
                "report_dir": str(report_dir),
                "result_file": str(result),
            },
            kernel_name="python3",
            progress_bar=False,
            log_output=True,
            stdout_file=sys.stdout,
            cwd=str(root),
            **papermill_kwargs(),
        )
        g = json.loads(result.read_text())
        overall.step(f"[{task}] grid done; next: feature importance on its best run (ELI5, a few minutes)")
        imp_result = executed / f"05_feature_importance_{task}.json"
        pm.execute_notebook(
            str(root / "notebooks" / "05_feature_importance.ipynb"),
            str(executed / f"05_feature_importance_{task}.ipynb"),
            parameters={
                "experiment": f"har-{task}",
                "grid_parent_run_id": g["parent_run_id"],
                "report_dir": str(report_dir),
                "result_file": str(imp_result),
            },
            kernel_name="python3",
            progress_bar=False,
            log_output=True,
            stdout_file=sys.stdout,
            cwd=str(root),
            **papermill_kwargs(),
        )
        imp = json.loads(imp_result.read_text())
        overall.step(f"[{task}] importance done")
        out[task] = {"grid": g, "importance": imp}
    minutes = (time.perf_counter() - t0) / 60
    print(f"\n==== demo finished in {minutes:.1f} min (profile {profile!r}, grid {grid!r}) — SIMULATED data ====")
    for task, r in out.items():
        print(f"\n[{task}] grid parent run {r['grid']['parent_run_id']} in experiment har-{task}")
        print(Path(r["grid"]["report"]["markdown"]).read_text().split("\n## ", 2)[1].split("\n", 1)[1].strip())
        if r["grid"]["failures"]:
            print(f"FAILED cells: {r['grid']['failures']}")
        sel = r["importance"]["report"].get("selection", {})
        print(
            f"importance heat map of run {r['importance']['run_id']} ({sel.get('why', 'best on validation')}): "
            f"{r['importance']['report']['heatmap']}"
        )
    print(f"\nreports: {report_dir}   executed notebooks: {executed}")
    print(f"MLflow:  {ui_command()}")
    return out

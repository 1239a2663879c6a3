"""The MLflow UI in a real headless Chromium, opened as a newcomer does: the experiment lands on its
runs (not MLflow 3's GenAI traces page); the project's default view shows the headline metrics as
columns with 2 decimals and the grid parent carrying its best-on-validation cell's numbers and name;
the compare view opens on those metrics; the parent's description links the report
(docs/mlflow_screenshots.py does the driving; the same code makes docs/mlflow_*.png)."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("mlflow_screenshots", ROOT / "docs" / "mlflow_screenshots.py")
shots = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = shots  # its dataclasses look their module up there
_spec.loader.exec_module(shots)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_ui_opens_on_runs_with_headline_metrics_best_cell_and_compare_charts(mlflow_store, tmp_path):
    from mlflow.tracking import MlflowClient

    from har_utils.experiments.run_info import HEADLINE
    from har_utils.experiments.ui_view import VIEW_NAME

    chromium = shots.find_chromium()
    if chromium is None:
        pytest.skip("no Chromium on PATH (apt-get install -y chromium, or `make browser` as root)")
    result = shots.run_tiny_grid(tmp_path)
    assert not result.failures, [(o.cell.name, o.error[-500:]) for o in result.failures]
    client = MlflowClient()
    pngs = (tmp_path / "runs.png", tmp_path / "compare.png", tmp_path / "run.png")
    pages = shots.screenshots(result, Path(mlflow_store[len("sqlite:///") :]).parent, *pngs, chromium)

    # a fresh browser on the experiment's plain link lands on its runs, not on "Send your first trace"
    assert "/traces" not in pages.landing_url and "Send your first trace" not in pages.landing_text
    # the run table: every cell by its name (model-features-split-seed), the headline metric columns
    names = [client.get_run(o.run_id).info.run_name for o in result.outcomes]
    parent_name = client.get_run(result.parent_run_id).info.run_name
    assert len(set(names)) == len(names) and all(re.fullmatch(r".+-.+-.+-seed\d+", n) for n in names), names
    for n in names:
        assert n in pages.runs_text
    # opened by the printed link, by a browser that has seen the experiment (landing above): the saved
    # view is applied, not the browser's own layout
    assert VIEW_NAME in pages.runs_text and "Sort: test_accuracy_pct" in pages.runs_text
    # every headline column on screen without scrolling, in the view's order
    assert [h for h in pages.headers if h.startswith("metrics.")][: len(HEADLINE)] == [
        f"metrics.`{key}`" for key, _ in HEADLINE
    ], pages.headers
    # the rows as shown, by run name (its cell starts with the run's colour)
    rows = {r["attributes.`Run Name`"].splitlines()[-1]: r for r in pages.rows}
    assert set(names) | {parent_name} <= set(rows), sorted(rows)
    # values as logged: percent with at most 2 decimals, as the table prints them
    for o, name in zip(result.outcomes, names):
        shown = rows[name]
        assert shown["metrics.`test_accuracy_pct`"] == f"{o.metrics['test_accuracy_pct']:.2f}".rstrip("0").rstrip(".")
        for key, _ in HEADLINE:
            assert re.fullmatch(r"\d{1,3}(\.\d{1,2})?", shown[f"metrics.`{key}`"]), (name, key, shown)
        assert "SIMULATED" in shown["attributes.`Dataset`"]  # the dataset input column
    # the grid parent's row: its best cell (on validation) by name, with that cell's numbers
    parent = client.get_run(result.parent_run_id)
    best = client.get_run(parent.data.tags["best_cell_run_id"])
    assert parent.data.tags["best_cell"] == best.info.run_name and best.info.run_id != parent.info.run_id
    assert rows[parent_name]["tags.`best_cell`"] == best.info.run_name
    for key, _ in HEADLINE:
        assert rows[parent_name][f"metrics.`{key}`"] == rows[best.info.run_name][f"metrics.`{key}`"], key
    assert parent.data.metrics["test_accuracy_pct"] == best.data.metrics["test_accuracy_pct"]
    # the compare view: charts of the headline metrics, not of batch_size / decay_rate
    # (the section's title and its chart count; the charts below the fold are drawn only when scrolled to)
    assert f"headline metrics [%]\n({len(HEADLINE)})" in pages.compare_text and "batch_size" not in pages.compare_text
    for key, _ in HEADLINE[:5]:
        assert key in pages.compare_text, key
    # the parent's run page: its description names the grid and links the report files
    assert "Grid smoke" in pages.run_text and str(result.report["markdown"]) in pages.run_text
    for png in pngs:
        data = png.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 20_000, png

"""The MLflow UI in a real headless Chromium: a tiny grid's cell runs with their headline metrics in the
run table, and the grid parent's description linking the report (docs/mlflow_screenshots.py does the
driving; the same code makes docs/mlflow_runs.png and docs/mlflow_run.png)."""

from __future__ import annotations

import importlib.util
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
def test_ui_shows_cells_headline_metrics_and_parent_report(mlflow_store, tmp_path):
    chromium = shots.find_chromium()
    if chromium is None:
        pytest.skip("no Chromium on PATH (apt-get install -y chromium, or `make browser` as root)")
    result = shots.run_tiny_grid(tmp_path)
    assert not result.failures, [(o.cell.name, o.error[-500:]) for o in result.failures]
    pages = shots.screenshots(
        result, Path(mlflow_store[len("sqlite:///") :]).parent, tmp_path / "runs.png", tmp_path / "run.png", chromium
    )

    # the run table: every cell (a child of the expanded parent) and the headline metric columns,
    # rendered as grid columns (ag-grid renders only what fits on screen, so "sort first" matters)
    for o in result.outcomes:
        assert o.cell.name in pages.runs_text
    for col in shots.HEADLINE_COLUMNS:
        assert f"metrics.`{col}`" in pages.headers
    # the cells' accuracy in percent, as the table prints it (it truncates long floats: compare a prefix)
    for o in result.outcomes:
        assert str(100 * o.metrics["test_accuracy"])[:4] in pages.runs_text
    assert "SIMULATED" in pages.runs_text  # the dataset input column

    # the parent's run page: its description names the grid and links the report files
    assert "Grid smoke" in pages.run_text and str(result.report["markdown"]) in pages.run_text
    for png in (pages.runs_png, pages.run_png):
        data = png.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 20_000, png

"""The notebooks run under papermill with tiny parameters, and the grid behaves as users rely on."""

import json
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import papermill as pm
import pytest
import yaml
from mlflow.tracking import MlflowClient

from har_utils.core.paths import project_root
from har_utils.experiments.grid import run_grid
from notebook_checks import FIGURE_TAG, assert_figures_render, figures_without_simulated_note, untagged_figure_cells

NB = project_root() / "notebooks"


def _children(client, parent_id):
    exp = client.get_run(parent_id).info.experiment_id
    return client.search_runs([exp], f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=1000)


def test_notebooks_are_committed_without_outputs_and_have_a_parameters_cell():
    paths = sorted(NB.glob("*.ipynb"))
    assert [p.stem[:2] for p in paths] == ["01", "02", "03", "04", "05", "06"]
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert not any(c.outputs or c.execution_count for c in code), f"{path.name} has outputs"
        assert sum("parameters" in c.metadata.get("tags", []) for c in code) == 1, path.name
        # every plot is tagged, so the executed-notebook tests check that it renders as an image
        assert untagged_figure_cells(path) == [], f"{path.name}: figure cells without the 'figure' tag"
        if path.stem[:2] in ("03", "04", "05"):  # figures of a dataset's runs (01, 02, 06 show recordings)
            assert figures_without_simulated_note(path) == [], f"{path.name}: figure titles that never say SIMULATED"
        assert any(FIGURE_TAG in c.metadata.get("tags", []) for c in code), f"{path.name} has no figure cell"
        # thin: no plotting code of their own (figures come from har_utils.evaluation.figures)
        assert not any("pyplot" in c.source or "plt." in c.source for c in code), f"{path.name} uses pyplot"


def test_notebooks_import_har_utils_only_through_the_facade():
    import ast
    import types

    import har_utils

    for path in sorted(NB.glob("*.ipynb")):
        for cell in nbformat.read(path, as_version=4).cells:
            if cell.cell_type != "code":
                continue
            for node in ast.walk(ast.parse(cell.source)):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("har_utils"):
                    assert node.module == "har_utils", f"{path.name}: from {node.module} import ... (use the facade)"
                    names = [a.name for a in node.names]
                    assert set(names) <= set(har_utils.__all__), f"{path.name}: {names} not all in the facade"
    for name in har_utils.__all__:  # every facade name resolves; only the namespaces are modules
        value = getattr(har_utils, name)
        assert isinstance(value, types.ModuleType) == (name in ("figures", "notebook_support")), name


def test_setup_makes_figures_display_as_png_in_an_ipython_shell():
    from IPython.core.interactiveshell import InteractiveShell

    from har_utils.evaluation.figures import frame_intervals_figure
    from har_utils.experiments import notebook_support as nbs

    shell = InteractiveShell.instance()
    try:
        fig = frame_intervals_figure([0.0, 0.1, 0.2])
        data, _ = shell.display_formatter.format(fig)
        assert "image/png" not in data and data["text/plain"].startswith("<Figure size")  # the old text-only cell
        nbs.setup()
        data, _ = shell.display_formatter.format(fig)
        assert data["image/png"].startswith(b"\x89PNG\r\n\x1a\n")
        assert data["image/png"] == nbs.figure_png(fig)
    finally:
        InteractiveShell.clear_instance()


def test_train_notebook_applies_injected_parameters(tiny_ech, mlflow_store, tmp_path):
    out = tmp_path / "train.ipynb"
    result = tmp_path / "result.json"
    pm.execute_notebook(
        str(NB / "03_train.ipynb"),
        str(out),
        kernel_name="python3",
        progress_bar=False,
        parameters={
            "dataset": str(tiny_ech.path),
            "model": "fnn",
            "features": "2d_obj",
            # a string, as `papermill -p overrides '{...}'` passes it; epochs wins
            "overrides": '{"epochs": 5, "lr": 0.002}',
            "epochs": 2,
            "experiment": "nb-test",
            "log_model": False,
            "result_file": str(result),
            "PAPERMILL_OUTPUT_PATH": str(out),
        },
    )
    run_id = json.loads(result.read_text())["run_id"]
    run = MlflowClient().get_run(run_id)
    assert run.data.params["model"] == "fnn" and run.data.params["features"] == "2d_obj"
    assert run.data.params["epochs"] == "2" and run.data.params["profile"] == "quick"
    assert float(run.data.params["lr"]) == 0.002
    assert run.info.status == "FINISHED"
    assert [a.path for a in MlflowClient().list_artifacts(run_id, "notebook")] == ["notebook/train.ipynb"]
    assert_figures_render(out)


def test_a_misspelt_papermill_parameter_is_refused_naming_it_before_any_work(mlflow_store, tmp_path):
    """The command line a user types (README): papermill only warns about the name, the notebook refuses it."""
    import subprocess
    import sys

    papermill = Path(sys.executable).parent / "papermill"
    out = tmp_path / "out.ipynb"
    proc = subprocess.run(
        [str(papermill), "notebooks/03_train.ipynb", str(out), "-p", "modle", "fnn", "-p", "epochs", "1"],
        cwd=project_root(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode != 0
    said = " ".join(proc.stderr.split())
    assert "NotebookParameterError: unknown parameter 'modle' (did you mean 'model'?)" in said, proc.stderr[-2000:]
    assert "this notebook's parameters are: dataset, model, features, split, profile, epochs" in said
    executed = nbformat.read(out, as_version=4)
    code = [c for c in executed.cells if c.cell_type == "code"]
    failed = next(i for i, c in enumerate(code) if any(o.get("output_type") == "error" for o in c.outputs))
    assert "nbs.setup(" in code[failed].source and "injected-parameters" in code[failed - 1].metadata.tags
    assert all(c.execution_count is None for c in code[failed + 1 :])  # nothing trained, nothing logged


def test_unknown_parameters_are_the_injected_names_the_parameters_cell_lacks():
    from har_utils.experiments.notebook_support import unknown_parameters

    params = 'model = "lstm3s"  # a model\nepochs: int | None = None\nPAPERMILL_OUTPUT_PATH = None\n'
    assert unknown_parameters(params, '# Parameters\nmodel = "fnn"\nepochs = 2\n') == []
    assert unknown_parameters(params, '# Parameters\nmodle = "fnn"\nPAPERMILL_INPUT_PATH = "x"\n') == ["modle"]


def test_notebook_overrides_accept_a_mapping_or_a_json_yaml_string():
    from har_utils.experiments.notebook_support import parse_overrides

    assert parse_overrides({"epochs": 3}) == {"epochs": 3}
    assert parse_overrides('{"epochs": 3}') == parse_overrides("epochs: 3") == {"epochs": 3}
    assert parse_overrides("", epochs=None) == {} and parse_overrides(None) == {}
    assert parse_overrides('{"epochs": 3, "lr": 0.1}', epochs=1) == {"epochs": 1, "lr": 0.1}
    with pytest.raises(ValueError, match="must be a mapping"):
        parse_overrides("[1, 2]")
    with pytest.raises(ValueError, match="not JSON/YAML"):
        parse_overrides('{"epochs": 3')


@pytest.fixture
def tiny_grid(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(
        yaml.safe_dump({"name": "tiny", "models": ["fnn", "lstm3s"], "features": ["2d", "3d"], "splits": ["thesis"]})
    )
    return path


@pytest.mark.slow  # ~50 s: three cell kernels twice (the resume); the grid's failing-cell test stays fast
def test_grid_parent_children_resume_and_report(tiny_ech, mlflow_store, tmp_path, tiny_grid):
    res = run_grid(
        tiny_ech.path,
        grid=tiny_grid,
        profile="quick",
        overrides={"epochs": 1},
        workers=2,
        experiment="grid-test",
        report_dir=tmp_path / "reports",
        output_dir=tmp_path / "nb",
        log_model=True,
        echo=lambda *_: None,
    )
    client = MlflowClient()
    kids = _children(client, res.parent_run_id)
    # lstm3s on 2d is skipped by design: 3 cells
    assert len(kids) == 3 and {k.info.status for k in kids} == {"FINISHED"}
    assert {(k.data.params["model"], k.data.params["features"]) for k in kids} == {
        ("fnn", "2d"),
        ("fnn", "3d"),
        ("lstm3s", "3d"),
    }
    assert [c.name for c, _ in res.skipped] == ["lstm3s-2d-thesis"]
    for k in kids:
        assert any(a.path == "notebook" for a in client.list_artifacts(k.info.run_id))
    table = pd.read_csv(res.report["table_thesis"], header=[0, 1], index_col=0)
    acc = {(k.data.params["model"], k.data.params["features"]): k.data.metrics["test_accuracy_pct"] for k in kids}
    assert table[("mean", "3d")]["lstm3s"] == pytest.approx(acc[("lstm3s", "3d")])
    assert np.isnan(table[("mean", "2d")]["lstm3s"])
    assert Path(res.report["heatmap_thesis"]).stat().st_size > 0
    assert Path(res.report["heatmap_thesis"]).with_suffix(".svg").is_file()
    assert "report" in [a.path for a in client.list_artifacts(res.parent_run_id)]
    # the best cell (by VALIDATION accuracy) has its figures in the report, 300 dpi PNG + SVG
    from PIL import Image

    from har_utils.experiments.selection import validation_accuracy

    val = {k.info.run_id: validation_accuracy(client, k) for k in kids}
    assert res.report["best_thesis_run_id"] == max(val, key=val.get)
    figures_ = [k for k in res.report if k.startswith("best_thesis_") and k != "best_thesis_run_id"]
    assert {"best_thesis_confusion_matrix", "best_thesis_roc"} <= set(figures_)
    assert any(k.startswith("best_thesis_probabilities_") for k in figures_)
    assert any(k.startswith("best_thesis_barcode_") for k in figures_)
    for key in figures_:
        png = Path(res.report[key])
        assert png.with_suffix(".svg").is_file()
        with Image.open(png) as image:
            assert round(image.info["dpi"][0]) == 300
    readme = Path(res.report["markdown"]).read_text()
    assert "Best cell on validation" in readme and "(SIMULATED data)" in readme
    assert res.report["best_thesis_run_id"] in readme

    again = run_grid(
        tiny_ech.path,
        grid=tiny_grid,
        profile="quick",
        overrides={"epochs": 1},
        workers=2,
        experiment="grid-test",
        report_dir=tmp_path / "reports",
        output_dir=tmp_path / "nb2",
        echo=lambda *_: None,
    )
    assert again.parent_run_id == res.parent_run_id
    assert {o.status for o in again.outcomes} == {"SKIPPED"}
    assert len(_children(client, res.parent_run_id)) == 3


def test_grid_survives_a_failing_cell(tiny_ech, mlflow_store, tmp_path):
    grid = tmp_path / "fail.yaml"
    grid.write_text(yaml.safe_dump({"name": "fail", "models": ["fnn", "lstm1s"], "features": ["2d"]}))
    # an unknown label rule fails the LSTM's training (the FNN reads no label rule): exactly one cell fails
    res = run_grid(
        tiny_ech.path,
        grid=grid,
        profile="quick",
        overrides={"epochs": 1, "label_rule": "bogus"},
        workers=2,
        experiment="grid-fail",
        report_dir=tmp_path / "r",
        output_dir=tmp_path / "nb",
        log_model=False,
        echo=lambda *_: None,
    )
    assert [o.cell.model for o in res.failures] == ["lstm1s"]
    client = MlflowClient()
    failed = client.get_run(res.failures[0].run_id)
    assert failed.info.status == "FAILED" and "label_rule" in failed.data.tags["error"]
    assert [a.path for a in client.list_artifacts(failed.info.run_id, "notebook")]
    ok = [o for o in res.outcomes if o.status == "FINISHED"]
    assert [o.cell.model for o in ok] == ["fnn"]
    assert "lstm1s" in Path(res.report["markdown"]).read_text().split("## Failed cells")[1]


@pytest.mark.slow  # ~70 s: five kernels (two notebooks and a grid of three cells)
def test_ablation_and_importance_notebooks(tiny_ech, mlflow_store, tmp_path, tiny_grid):
    from har_utils.evaluation.importance import compute_importance
    from har_utils.live.streaming import load_model

    out = tmp_path / "ablation.ipynb"
    result = tmp_path / "ablation.json"
    pm.execute_notebook(
        str(NB / "04_ablation.ipynb"),
        str(out),
        kernel_name="python3",
        progress_bar=False,
        parameters={
            "dataset": str(tiny_ech.path),
            "grid": str(tiny_grid),
            "overrides": {"epochs": 1},
            "workers": 2,
            "experiment": "nb-grid",
            "report_dir": str(tmp_path / "rep"),
            "result_file": str(result),
        },
    )
    grid = json.loads(result.read_text())
    assert grid["failures"] == [] and Path(grid["report"]["markdown"]).is_file()
    assert_figures_render(out)

    out5 = tmp_path / "importance.ipynb"
    result5 = tmp_path / "importance.json"
    pm.execute_notebook(
        str(NB / "05_feature_importance.ipynb"),
        str(out5),
        kernel_name="python3",
        progress_bar=False,
        parameters={
            "experiment": "nb-grid",
            "grid_parent_run_id": grid["parent_run_id"],
            "n_iter": 2,
            "seed": 3,
            "report_dir": str(tmp_path / "rep"),
            "result_file": str(result5),
        },
    )
    imp = json.loads(result5.read_text())
    assert Path(imp["report"]["heatmap"]).stat().st_size > 0
    assert_figures_render(out5)
    # the notebook's numbers agree with a direct call of the library function
    client = MlflowClient()
    run = client.get_run(imp["run_id"])
    info = json.loads(Path(client.download_artifacts(imp["run_id"], "model_info.json")).read_text())
    model = load_model(f"runs:/{imp['run_id']}/model").predictor
    recs = [
        (tiny_ech.recordings[r].matrix(info["columns"]), tiny_ech.recordings[r].label_ids(info["classes"]))
        for r in run.data.params["test_recordings"].split(",")
    ]
    _, per_feature, per_joint, _ = compute_importance(model.predict_proba, recs, info["columns"], n_iter=2, seed=3)
    logged = pd.read_csv(imp["report"]["per_joint"])
    pd.testing.assert_frame_equal(logged, per_joint, check_dtype=False, atol=1e-9)
    assert per_joint["importance"].max() > 0, "shuffling no joint changed any prediction"

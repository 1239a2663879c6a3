"""No third-party noise at the default level: what `har train` writes to stderr and what an executed
notebook 02 (MediaPipe poses) saves as output are our own lines only (core/quiet.py sets the switches);
a notebook run as har runs them (experiments/progress.py's `papermill_kwargs`), or by the papermill
command with `--engine har` as the README runs them, starts its kernel without ipykernel's "Kernel is
running over TCP without encryption" line on the console."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
# the lines har_utils itself writes to stderr in these runs: its tqdm bars (training, extraction)
OWN_STDERR = (
    re.compile(r"^\s*$"),
    re.compile(r"^fnn 2d: +\d+%\|"),  # train.py's bar, desc "<model> <features>"
    re.compile(r"^extract \S+: +\d+%\|"),  # extract.py's bar
)


def _foreign(text: str) -> list[str]:
    """Lines (a bar's \\r refreshes count as lines) that none of OWN_STDERR allows."""
    lines = re.split(r"[\r\n]+", text)
    return [line for line in lines if not any(p.search(line) for p in OWN_STDERR)]


@pytest.mark.slow
def test_har_train_prints_no_third_party_lines(tmp_path):
    from har_utils.sim.simulator import write_synthetic_dataset

    write_synthetic_dataset("ech", tmp_path / "sim", seed=0, runs_per_operator=2, scale=0.2)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "TQDM_"))}
    env.update(PYTHONPATH=str(SRC), HAR_MLRUNS=str(tmp_path / "mlruns"))
    argv = [
        "train",
        str(tmp_path / "sim"),
        "--model",
        "fnn",
        "--features",
        "2d",
        "--set",
        "epochs=1",
        "--set",
        "threads=1",
    ]
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from har_utils.cli import main; sys.exit(main(sys.argv[1:]))", *argv],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "run_id " in proc.stdout
    assert _foreign(proc.stderr) == [], proc.stderr[-3000:]  # was: MLflow INFO lines, "Downloading artifacts"


@pytest.mark.slow
def test_an_executed_extraction_notebook_saves_no_third_party_output(tmp_path, capfd):
    pytest.importorskip("mediapipe")
    import papermill as pm

    from har_utils.capture.record import record
    from har_utils.capture.sources import SyntheticRGBDSource
    from har_utils.core.paths import project_root
    from har_utils.experiments.progress import papermill_kwargs

    src = SyntheticRGBDSource("ech", seed=1, fps=13, size=(320, 240), scale=0.05)
    record(src, tmp_path / "take", progress=False)
    out = tmp_path / "02.ipynb"
    pm.execute_notebook(
        str(project_root() / "notebooks" / "02_extract.ipynb"),
        str(out),
        kernel_name="python3",
        progress_bar=False,
        parameters={
            "recording": str(tmp_path / "take"),
            "out": str(tmp_path / "ds"),
            "pose_backend": "mediapipe",
            "objects": "markers:synthetic",
            "result_file": str(tmp_path / "result.json"),
        },
        **papermill_kwargs(),  # as `har grid` and `har demo` run their notebooks
    )
    assert json.loads((tmp_path / "result.json").read_text())["frames"] == len(src)
    # the kernel writes its own log to our stderr: with the keys the manager provisions, no TCP warning
    console = capfd.readouterr().err
    assert "Kernel is running over TCP" not in console, console[-3000:]
    assert _foreign(console) == [], console[-3000:]  # the kernel's own C++ lines reach this console
    saved = [
        o
        for c in nbformat.read(out, as_version=4).cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.get("output_type") == "stream" and o.get("name") == "stderr"
    ]
    text = "".join(o["text"] for o in saved)
    assert _foreign(text) == [], text[-3000:]  # was: absl / TFLite lines, ~70 tqdm refreshes
    assert len(saved) <= 5, f"{len(saved)} progress outputs saved"


def test_the_papermill_command_with_the_har_engine_starts_its_kernel_encrypted(tmp_path):
    """The README's `.venv/bin/papermill --engine har ...` lines: the engine comes from the package's
    entry point and provisions the kernel's CurveZMQ keys; papermill's default engine, for contrast,
    still gets ipykernel's warning (so the check can fail)."""
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("print(6 * 7)")])
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, tmp_path / "in.ipynb")
    papermill = Path(sys.executable).parent / "papermill"
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    warning = "Kernel is running over TCP without encryption"
    for engine, warned in ((["--engine", "har"], False), ([], True)):
        out = tmp_path / f"out{len(engine)}.ipynb"
        proc = subprocess.run(
            [str(papermill), *engine, str(tmp_path / "in.ipynb"), str(out)],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert (warning in proc.stderr) == warned, (engine, proc.stderr[-2000:])
        assert nbformat.read(out, as_version=4).cells[0].outputs[0]["text"] == "42\n"


@pytest.mark.parametrize("first", ["har_utils.experiments.papermill_engine", "papermill"])
def test_the_har_engine_is_registered_whichever_module_imports_papermill_first(first):
    """Imported before papermill, the engine's module is loaded by papermill's entry points half done."""
    code = (
        f"import {first}\nimport har_utils.experiments.papermill_engine as m\n"
        "from papermill.engines import papermill_engines\nassert papermill_engines.get_engine('har') is m.HarEngine"
    )
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_native_stderr_filter_drops_only_the_known_lines(capfd):
    from har_utils.core.quiet import MEDIAPIPE_STARTUP, native_stderr_filtered

    with native_stderr_filtered(MEDIAPIPE_STARTUP):
        os.write(2, b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\n")
        feedback = b"W0000 00:00:1797538200.980816   16671 inference_feedback_manager.cc:114] Feedback manager"
        os.write(2, feedback + b" requires a model with a single signature inference.\n")
        os.write(2, b"E0000 a real error from C++\n")
        print("a Python line", file=sys.stderr)
    err = capfd.readouterr().err
    assert sorted(err.splitlines()) == ["E0000 a real error from C++", "a Python line"]

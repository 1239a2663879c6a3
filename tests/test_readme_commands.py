"""Every command of the README's ```bash blocks, run exactly as written, through the CLI.

The README is parsed here, so a block another section adds is picked up without touching this
file; a line this file does not know is simply run and must exit 0 (if it is a service or needs
hardware, add it to SERVICES / NEEDS_HARDWARE below with the reason).

Each line runs with bash in a clone-like temporary project (the checkout's files copied, `.venv`
a link to the venv running the tests, `../shared` a link to the real data, the copy's `src/`
first on PYTHONPATH, its own `mlruns/`), in README order, so later lines see what earlier ones
made, as a reader's would. Placeholders the README asks the reader to fill in are the reader's
own data: `path/to/json_folder`, `segments.csv`, `path/to/breakfast`, `groups.yaml` are created
from real/small data before the lines run, and `<run id>` becomes the run id the first
`har train` line printed.

Not run here, on purpose, each with its test:
- `make demo` / `make test`: CI runs exactly these two (.ci/run); running them inside the suite
  would run the suite inside itself. test_readme_lists_the_two_commands_ci_runs checks they are
  still the README's first block.
- NEEDS_HARDWARE (a RealSense/Kinect camera): these lines ARE run, and must fail with the one-line
  "needs the Python package pyrealsense2" error instead of a traceback; lines that consume the
  missing camera's recording must fail naming what is missing.
- SERVICES (JupyterLab, the MLflow UI, live recognition): started as written, checked to come up
  (an HTTP answer on 127.0.0.1 / printed predictions), then stopped.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from shared_data import SHARED_DATA

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
VENV = Path(sys.prefix)

NO_SDK = "needs the Python package"
# line pattern -> (why it cannot run for real here, what it must print instead)
NEEDS_HARDWARE = {
    r"--source realsense|har record realsense|har record kinect": ("a RealSense/Kinect camera and its SDK", NO_SDK),
    r"har extract data/rec/\*": ("the camera recording of the line above", "data/rec/*: recording folder not found"),
    r"har train data/mine\b": ("the dataset extracted from that recording", "data/mine/manifest.yaml: no manifest"),
}
# line pattern -> what shows it is up: ("http", port) or ("output", regex); the process is then stopped
SERVICES = {
    r"jupyter lab": ("http", 8888),
    r"mlflow ui": ("http", 5000),
    r"har live .*--source replay:": (
        "output",
        r"(?s)replaying \S+ \(a test recording.*frame \d+ .* true=\w+ (ok|WRONG)",
    ),
}
CI_RUNS = ("make demo", "make test")
# The team-server section needs PostgreSQL run as its own user and Ray: tests/test_cluster.py::
# test_readme_team_server_commands_run_as_written runs exactly these lines (`make test-cluster`, in CI).
CLUSTER_RUNS = (
    r"har server |har server env|--executor ray"
    r"|^\.venv/bin/har train data/sim_ech --model fnn --features 2d --set epochs=2$"
)
LINE_TIMEOUT_S = 420


def readme_commands(text: str) -> list[str]:
    """Command lines of every ```bash block (comments and blank lines dropped, continuations joined)."""
    lines = []
    for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M):
        pending = ""
        for raw in block.splitlines():
            line = _strip_comment(raw).strip()
            if line.endswith("\\"):
                pending += line[:-1] + " "
                continue
            line = (pending + line).strip()
            pending = ""
            if line:
                lines.append(line)
    return lines


def _strip_comment(line: str) -> str:
    """Drop a trailing `# comment` outside quotes (README lines explain themselves that way)."""
    quote = None
    for i, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def _matches(table: dict, line: str):
    return next((v for k, v in table.items() if re.search(k, line)), None)


# ----------------------------------------------------------------------------- the temp project


def _clone_like(tmp: Path) -> Path:
    project = tmp / "project"
    skip = {".git", ".venv", "mlruns", "data", "reports", "out", "__pycache__", ".pytest_cache"}
    shutil.copytree(ROOT, project, ignore=lambda d, names: [n for n in names if n in skip or n.endswith(".egg-info")])
    (project / ".venv").symlink_to(VENV, target_is_directory=True)
    if SHARED_DATA.is_dir():
        (tmp / "shared").mkdir()
        (tmp / "shared" / "data").symlink_to(SHARED_DATA, target_is_directory=True)
    return project


def _own_data(project: Path) -> None:
    """The reader's own data the "Bring your own data" lines name, made from real or small data."""
    src = SHARED_DATA / "openpose_json" / "assembly_lab_testo1"
    if src.is_dir():
        dst = project / "path" / "to" / "json_folder"
        dst.parent.mkdir(parents=True, exist_ok=True)
        files = sorted(src.glob("*_keypoints.json"), key=lambda p: int(p.name.split("_")[0]))[:200]
        dst.mkdir()
        for f in files:
            shutil.copy(f, dst / f.name)
        last = int(files[-1].name.split("_")[0])
        # the README's format: frame numbers, end inclusive, every frame covered
        (project / "segments.csv").write_text(f"start,end,action\n0,99,reach\n100,{last},assemble\n")
    tas = project / "path" / "to" / "breakfast"
    (tas / "features").mkdir(parents=True)
    (tas / "groundTruth").mkdir()
    (tas / "mapping.txt").write_text("0 SIL\n1 take_cup\n2 pour_milk\n")
    rng = np.random.default_rng(0)
    for v in ("P03_cam01_P03_milk", "P04_cam01_P04_milk"):
        np.save(tas / "features" / f"{v}.npy", rng.normal(size=(6, 40)).astype(np.float32))
        (tas / "groundTruth" / f"{v}.txt").write_text("\n".join(["SIL"] * 10 + ["take_cup"] * 15 + ["pour_milk"] * 15))
    (project / "groups.yaml").write_text(
        "pose2d: {rows: '0:4', names: [nose.x, nose.y, neck.x, neck.y]}\nflow: '4:6'\n"
    )


def _env(project: Path) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MLFLOW_TRACKING_URI", "HAR_MLRUNS", "HAR_ROOT", "HAR_SHARED_DATA")
    }
    env["PYTHONPATH"] = str(project / "src")
    env["PYTHONUNBUFFERED"] = "1"
    env["JUPYTER_CONFIG_DIR"] = str(project / ".jupyter-user")  # no user-level config of the machine
    # what `make` installs into the venv (etc/jupyter -> .venv/etc/jupyter); the venv in use may predate it
    env["JUPYTER_CONFIG_PATH"] = str(project / "etc" / "jupyter")
    return env


# ----------------------------------------------------------------------------- running


def _run(line: str, project: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "-c", line], cwd=project, env=env, capture_output=True, text=True, timeout=LINE_TIMEOUT_S
    )


def _service(line: str, project: Path, env: dict, ready) -> str:
    """Start a long-running command as written, wait until it is up, stop it; '' or what went wrong."""
    kind, what = ready
    log = project / f".service-{abs(hash(line))}.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            ["bash", "-c", f"exec {line}"],
            cwd=project,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                return f"exited {proc.returncode} before it was up:\n{log.read_text()[-2000:]}"
            if kind == "http":
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{what}/", timeout=2) as r:
                        if r.status < 500:
                            return ""
                except OSError:
                    pass
            elif re.search(what, log.read_text()):
                return ""
            time.sleep(1)
        return f"not up after 120 s:\n{log.read_text()[-2000:]}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C: JupyterLab and mlflow shut down cleanly
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def _server_block() -> str:
    """The README's team-server section (the lines tests/test_cluster.py runs)."""
    from test_cluster import _readme_block

    return _readme_block()


def test_readme_lists_the_two_commands_ci_runs():
    assert readme_commands(README.read_text())[:2] == list(CI_RUNS)


def test_readme_parser_handles_comments_quotes_and_continuations():
    text = "x\n```bash\na b   # note\nc '#not' \\\n  d\n\n```\n```python\nno\n```\n"
    assert readme_commands(text) == ["a b", "c '#not'  d"]


# ~6 min on the shared 2-core machine at load 2 (the grid, `har train` and the papermill lines dominate;
# ~15 min while training used two torch threads); slow, as it would add that to make test. The parser
# tests above stay fast.
@pytest.mark.slow
def test_every_readme_command_runs_as_written(tmp_path):
    commands = readme_commands(README.read_text())
    assert len(commands) > 10
    project = _clone_like(tmp_path)
    _own_data(project)
    env = _env(project)
    run_id = None
    failures, log = [], []
    for line in commands:
        if line in CI_RUNS:
            log.append(f"CI      {line}")
            continue
        if re.search(CLUSTER_RUNS, line) and line in _server_block():
            log.append(f"CLUSTER {line}  (tests/test_cluster.py runs it with the real server)")
            continue
        if "../shared/" in line and not SHARED_DATA.is_dir():
            log.append(f"NO DATA {line}")  # the real data folder is absent on this machine
            continue
        if "path/to/json_folder" in line and not (project / "path" / "to" / "json_folder").is_dir():
            log.append(f"NO DATA {line}")
            continue
        if "<run id>" in line:
            if run_id is None:
                failures.append(f"{line}: no run id printed by an earlier `har train` line")
                continue
            line = line.replace("<run id>", run_id)
        t0 = time.monotonic()
        hardware, service = _matches(NEEDS_HARDWARE, line), _matches(SERVICES, line)
        if hardware:
            res = _run(line, project, env)
            why, expect = hardware
            if res.returncode == 0 or expect not in res.stderr or "Traceback" in res.stderr:
                failures.append(
                    f"{line}: needs {why}, so it must fail with {expect!r} (no traceback); got "
                    f"exit {res.returncode}:\n{res.stderr[-1500:]}"
                )
            log.append(f"NO HW   {line}  -> {res.stderr.strip().splitlines()[-1][:120]}")
        elif service:
            problem = _service(line, project, env, service)
            if problem:
                failures.append(f"{line}: service {problem}")
            log.append(f"SERVICE {line}  -> {'up' if not problem else 'FAILED'} ({time.monotonic() - t0:.0f} s)")
        else:
            res = _run(line, project, env)
            if res.returncode != 0:
                failures.append(f"{line}: exit {res.returncode}\n{res.stdout[-1000:]}\n{res.stderr[-2000:]}")
            found = re.search(r"^run_id (\w+)", res.stdout, flags=re.M)
            if found and run_id is None and "har train" in line:
                run_id = found.group(1)
            last = (res.stdout.strip().splitlines() or [""])[-1][:120]
            log.append(f"RAN     {line}  -> {last} ({time.monotonic() - t0:.0f} s)")
        print(log[-1])
    (tmp_path / "readme_walk.json").write_text(json.dumps(log, indent=1))
    assert not failures, "README commands that do not work as written:\n\n" + "\n\n".join(failures)

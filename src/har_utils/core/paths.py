"""Where the project's folders are: params/ (YAML) and the project root (mlruns/, data/).

(Written by the lead for tracking.py: keep project_root() and params_dir(); add to this module.)

Task descriptions live in params/tasks/<task>.yaml, the single source of a task's facts (classes in
order, work pieces, the fixed action `sequence`, which handover brings which piece, which action
installs it, the detector threshold) and of the simulator's geometry. `load_task` reads one and
validates it completely up front, so a typo fails with the file and dotted key instead of a
KeyError deep inside the simulator or the task-order decoder.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent  # src/har_utils/core


def project_root() -> Path:
    """The checkout this package runs from (src/har_utils/../..), else the current directory.

    ``HAR_ROOT`` overrides it, so notebooks run by papermill from another folder log to the same place.
    """
    env = os.environ.get("HAR_ROOT")
    if env:
        return Path(env).resolve()
    candidate = _PACKAGE.parents[2]  # src/har_utils/core -> the checkout
    if (candidate / "pyproject.toml").is_file() and (candidate / "params").is_dir():
        return candidate
    return Path.cwd().resolve()


def params_dir() -> Path:
    """``HAR_PARAMS`` if set, else ``<project root>/params``."""
    env = os.environ.get("HAR_PARAMS")
    path = Path(env) if env else project_root() / "params"
    if not path.is_dir():
        raise FileNotFoundError(f"parameter folder {path} not found (set HAR_PARAMS to your params/ folder)")
    return path


def params_file(kind: str, name: str | os.PathLike[str]) -> Path:
    """``params/<kind>/<name>.yaml`` for a bare name; a path (a folder part or a .yaml suffix) as is."""
    path = Path(name)
    if path.parent != Path(".") or path.suffix.lower() in (".yaml", ".yml"):
        return path
    return params_dir() / kind / f"{path.name}.yaml"

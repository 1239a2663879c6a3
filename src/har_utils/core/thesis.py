"""The thesis's own results, transcribed in params/thesis/results.yaml (Tables 6.11 / 6.12).

Figures show them BESIDE this project's numbers for a thesis task, labelled as the thesis's, on
its data: they are a reference point, never a target the code is tuned to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import yaml

from .features import FEATURE_SETS
from .paths import params_dir


@dataclass(frozen=True)
class ThesisResults:
    task: str
    source: str  # table and section, as cited in the YAML
    test_frames: int
    accuracy: pd.DataFrame  # percent; rows model keys (fnn, lstm1s, ...), columns feature-set keys; NaN = not run


def results_file() -> Path:
    return params_dir() / "thesis" / "results.yaml"


def thesis_results(task: str) -> ThesisResults | None:
    """The thesis's test accuracies for `task`, or None when the thesis has no such task."""
    path = results_file()
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the thesis's results file is missing")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping task -> results, got {type(data).__name__}")
    entry = data.get(task)
    if entry is None:
        return None
    where = f"{path}: {task}"
    if not isinstance(entry, dict) or not isinstance(entry.get("accuracy"), dict) or not entry["accuracy"]:
        raise ValueError(f"{where}.accuracy must be a mapping model -> {{feature set: percent}}")
    for key in ("source", "test_frames"):
        if key not in entry:
            raise ValueError(f"{where}: missing field {key!r}")
    rows = {}
    for model, cells in entry["accuracy"].items():
        if not isinstance(cells, dict):
            raise ValueError(f"{where}.accuracy.{model} must be a mapping feature set -> percent")
        for features, value in cells.items():
            if features not in FEATURE_SETS:
                raise ValueError(
                    f"{where}.accuracy.{model}.{features}: unknown feature set (known: {sorted(FEATURE_SETS)})"
                )
            if value is not None and (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not 0 <= value <= 100
                or math.isnan(value)
            ):
                raise ValueError(
                    f"{where}.accuracy.{model}.{features} = {value!r}: expected a percentage 0..100 or null"
                )
        rows[str(model)] = {f: (float("nan") if v is None else float(v)) for f, v in cells.items()}
    table = pd.DataFrame.from_dict(rows, orient="index")
    return ThesisResults(task, str(entry["source"]), int(entry["test_frames"]), table)

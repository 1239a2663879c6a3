"""A grid's specification: the grid YAML (params/grids/<name>.yaml) read and checked, expanded into its
cells (model x feature set x split x variant x repeat; cells that cannot exist skipped with a reason),
each cell's hyper-parameter overrides and its fingerprint (what makes a finished cell reusable).
`experiments.grid` runs the cells."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..core.dataset import Dataset
from ..core.errors import HarError
from ..core.features import FEATURE_SETS
from ..core.paths import params_dir
from ..models import registry
from ..models.hparams import load_hparams


class GridError(HarError, ValueError):
    """A grid YAML (params/grids/) that is malformed, or a grid that cannot run where it was asked to."""


@dataclass(frozen=True)
class Cell:
    model: str
    features: str
    split: str
    variant: str = ""  # a named set of hyper-parameter overrides (grid `variants:`)

    @property
    def name(self) -> str:
        return f"{self.model}-{self.features}-{self.split}" + (f"-{self.variant}" if self.variant else "")


def load_grid(grid: str | os.PathLike) -> dict:
    path = Path(grid)
    if not path.suffix:
        path = params_dir() / "grids" / f"{grid}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in (params_dir() / "grids").glob("*.yaml"))
        raise FileNotFoundError(f"grid {grid!r} not found ({path}); known grids: {known}")
    try:  # safe_load: a `!!python/...` tag is refused, never run
        spec = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" (line {where.line + 1}, column {where.column + 1})" if where else ""
        what = getattr(e, "problem", None) or str(e).splitlines()[0]
        if isinstance(e, yaml.constructor.ConstructorError):
            what += " (tags such as !!python/... are refused: they would run code)"
        raise GridError(f"{path}: not a valid grid YAML{at}: {what}") from e
    if not isinstance(spec, dict):
        raise GridError(f"{path}: a grid YAML must be a mapping (models:, features:, ...), got {type(spec).__name__}")
    for key in ("models", "features"):
        if not spec.get(key):
            raise GridError(f"{path}: grid needs a non-empty {key!r} list")
    bad = [m for m in spec["models"] if m not in registry.names()]
    if bad:
        raise GridError(f"{path}: unknown models {bad} (known: {list(registry.names())})")
    bad = [f for f in spec["features"] if f not in FEATURE_SETS]
    if bad:
        raise GridError(f"{path}: unknown feature sets {bad} (known: {sorted(FEATURE_SETS)})")
    spec.setdefault("splits", ["thesis"])
    spec.setdefault("name", path.stem)
    # variants: {name: {key: value}} run every cell once per named set of overrides (an ablation
    # of hyper-parameters such as label_rule x align); cells and tables name the variant
    variants = spec.setdefault("variants", {})
    if not isinstance(variants, dict) or not all(isinstance(v, dict) and v for v in variants.values()):
        raise GridError(f"{path}: 'variants' must map names to non-empty mappings of hyper-parameters")
    # repeats: N / seeds: [..] train every cell's fold(s) once per weight seed on the same split
    if "repeats" in spec and "seeds" in spec:
        raise GridError(f"{path}: give 'repeats' or 'seeds', not both")
    if "repeats" in spec and (
        isinstance(spec["repeats"], bool) or not isinstance(spec["repeats"], int) or spec["repeats"] < 1
    ):
        raise GridError(f"{path}: 'repeats' must be an integer >= 1, got {spec['repeats']!r}")
    if "seeds" in spec and (
        not isinstance(spec["seeds"], list)
        or not spec["seeds"]
        or not all(isinstance(x, int) and not isinstance(x, bool) for x in spec["seeds"])
    ):
        raise GridError(f"{path}: 'seeds' must be a non-empty list of integers, got {spec['seeds']!r}")
    return spec


def seed_overrides(spec: dict) -> dict:
    """The grid's repeats/seeds as cell overrides (explicit --set repeats/seeds win)."""
    return {k: spec[k] for k in ("repeats", "seeds") if k in spec}


def expand_cells(spec: dict, dataset: Dataset) -> tuple[list[Cell], list[tuple[Cell, str]]]:
    cells, skipped = [], []
    for split in spec["splits"]:
        for features in spec["features"]:
            groups = dataset.feature_groups(features)
            for model in spec["models"]:
                for variant in list(spec.get("variants") or {}) or [""]:
                    cell = Cell(model, features, split, variant)
                    why = registry.get(model).needs_groups(len(groups), repr(features))
                    if why:
                        skipped.append((cell, why))
                    else:
                        cells.append(cell)
    return cells, skipped


def cell_overrides(spec: dict, cell: Cell, overrides: dict) -> dict:
    """The overrides one cell trains with: the grid's, then its variant's."""
    return {**overrides, **((spec.get("variants") or {}).get(cell.variant) or {})}


def cell_fingerprint(dataset: Dataset, cell: Cell, profile: str | None, overrides: dict) -> str:
    hp = load_hparams(dataset.task, cell.model, profile, overrides)
    blob = json.dumps(
        {"dataset": dataset.fingerprint, "cell": cell.__dict__, "hparams": hp}, sort_keys=True, default=str
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]

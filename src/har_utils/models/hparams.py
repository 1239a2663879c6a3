"""Hyper-parameters: thesis values per task in params/hparams/, profiles in params/profiles/.

Resolution order (later wins): the task file's ``common`` -> its ``models.<model>`` ->
the profile's ``common`` -> the profile's ``models.<model>`` -> explicit overrides
(``--set key=value`` or a papermill parameter). Tasks without their own file use
``params/hparams/default.yaml``.
"""
from __future__ import annotations

import math
from pathlib import Path

import yaml

from ..core.paths import params_dir

MODELS = ("fnn", "lstm1s", "lstm3s", "tslstm", "mstcn")  # the thesis four, then MS-TCN


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such parameter file") from None
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level")
    return data


def hparams_file(task: str) -> Path:
    path = params_dir() / "hparams" / f"{task}.yaml"
    return path if path.is_file() else params_dir() / "hparams" / "default.yaml"


def load_hparams(task: str, model: str, profile: str | None = None, overrides: dict | None = None) -> dict:
    """The merged hyper-parameters for one model on one task."""
    path = hparams_file(task)
    base = _read_yaml(path)
    models = base.get("models", {})
    if model not in models:
        raise ValueError(f"{path}: no hyper-parameters for model {model!r} (has {sorted(models)})")
    hp = {**base.get("common", {}), **models[model]}
    if profile:
        ppath = params_dir() / "profiles" / f"{profile}.yaml"
        if not ppath.is_file():
            known = sorted(p.stem for p in (params_dir() / "profiles").glob("*.yaml"))
            raise ValueError(f"unknown profile {profile!r} (params/profiles has {known})")
        prof = _read_yaml(ppath)
        hp.update(prof.get("common", {}) or {})
        hp.update((prof.get("models", {}) or {}).get(model, {}) or {})
    for key, value in (overrides or {}).items():
        hp[key] = value
    check_hparams(hp)
    return hp


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


# key -> (test, what it must be); a value failing its test is refused naming the key, before training
# starts (an lr of inf used to run until the first NaN, seed=abc failed without naming seed)
_RULES = {
    "epochs": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "batch_size": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "window": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "windows": (lambda v: isinstance(v, list) and len(v) > 0 and all(_is_int(w) and w >= 1 for w in v),
                "a non-empty list of integers >= 1"),
    "stages": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "layers": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "channels": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "batch_recordings": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "smooth_tau": (lambda v: _is_number(v) and v > 0, "a finite number > 0"),
    "smooth_weight": (lambda v: _is_number(v) and v >= 0, "a finite number >= 0"),
    "lr": (lambda v: _is_number(v) and v > 0, "a finite number > 0"),
    "dropout": (lambda v: _is_number(v) and 0 <= v < 1, "a number in [0, 1)"),
    "decay_steps": (lambda v: v is None or (_is_number(v) and v > 0), "null or a finite number > 0"),
    "decay_rate": (lambda v: v is None or (_is_number(v) and v > 0), "null or a finite number > 0"),
    "patience": (lambda v: v is None or (_is_int(v) and v >= 1), "null or an integer >= 1"),
    "threads": (lambda v: v is None or (_is_int(v) and v >= 1), "null or an integer >= 1"),
    "seed": (lambda v: _is_int(v) and v >= 0, "an integer >= 0"),
    "n_val": (lambda v: _is_int(v) and v >= 0, "an integer >= 0 (validation recordings per fold)"),
    "shuffle": (lambda v: isinstance(v, bool), "true or false"),
    "causal": (lambda v: isinstance(v, bool), "true or false"),
    "monitor": (lambda v: isinstance(v, str), "a string"),
    "label_rule": (lambda v: isinstance(v, str), "a string"),
}


def check_hparams(hp: dict) -> None:
    """Refuse a hyper-parameter of the wrong type or range, naming it (ValueError). Unknown keys are
    left to the model (models.train refuses typos)."""
    for key, value in hp.items():
        rule = _RULES.get(key)
        if rule is not None and not rule[0](value):
            raise ValueError(f"hyper-parameter {key!r} is {value!r}; it must be {rule[1]}")


def parse_overrides(pairs: list[str]) -> dict:
    """``["epochs=3", "windows=[3,7]"]`` -> {"epochs": 3, "windows": [3, 7]} (values parsed as YAML)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {pair!r}")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as e:   # also a !!python/... tag, which safe_load refuses
            raise ValueError(f"--set {key.strip()}: {value!r} is not a YAML value ({str(e).splitlines()[0]})") from None
        if isinstance(parsed, str):
            try:  # YAML 1.1 reads "1e-4" as a string
                parsed = float(parsed)
            except ValueError:
                pass
        out[key.strip()] = parsed
    return out

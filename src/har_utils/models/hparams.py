"""Hyper-parameters: thesis values per task in params/hparams/, profiles in params/profiles/.

Resolution order (later wins): the task file's ``common`` -> its ``models.<model>`` ->
the profile's ``common`` -> the profile's ``models.<model>`` -> explicit overrides
(``--set key=value`` or a papermill parameter). Tasks without their own file use
``params/hparams/default.yaml``.
"""
from __future__ import annotations

from pathlib import Path

import yaml

from ..core.paths import params_dir

MODELS = ("fnn", "lstm1s", "lstm3s", "tslstm", "mstcn")  # the thesis four, then MS-TCN
# Run settings that may sit beside the hyper-parameters (task file, profile, --set) but belong
# to the split and the repeats, not to the model: run_experiment takes them out before training.
RUN_SETTINGS = ("split_seed", "n_val", "repeats", "seeds")


def model_hparams(hp: dict) -> dict:
    """hp without the RUN_SETTINGS, i.e. what build_classifier accepts."""
    return {k: v for k, v in hp.items() if k not in RUN_SETTINGS}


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
    return hp


def parse_overrides(pairs: list[str]) -> dict:
    """``["epochs=3", "windows=[3,7]"]`` -> {"epochs": 3, "windows": [3, 7]} (values parsed as YAML)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {pair!r}")
        parsed = yaml.safe_load(value)
        if isinstance(parsed, str):
            try:  # YAML 1.1 reads "1e-4" as a string
                parsed = float(parsed)
            except ValueError:
                pass
        out[key.strip()] = parsed
    return out

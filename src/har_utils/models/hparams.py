"""Hyper-parameters: model defaults in params/models/, thesis values per task in params/hparams/,
profiles in params/profiles/.

Resolution order (later wins): params/models/common.yaml -> params/models/<model>.yaml (the
model's defaults, once) -> the task file's ``common`` -> its ``models.<model>`` -> the profile's
``common`` -> the profile's ``models.<model>`` -> explicit overrides (``--set key=value`` or a
papermill parameter). Tasks without their own file use ``params/hparams/default.yaml``.

`load_hparams` returns the ``hparams`` blocks of the model files merged with the rest: what a
run logs and a grid cell's fingerprint hashes. Their ``unlogged`` blocks (threads, shuffle, the
MS-TCN's constant learning rate) are defaults that training fills in (`training_defaults`)
without logging them, as before these files existed.
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml

from ..core.errors import HarError
from ..core.paths import params_dir
from . import registry

# Run settings that may sit beside the hyper-parameters (task file, profile, --set) but belong
# to the split and the repeats, not to the model: run_experiment takes them out before training.
RUN_SETTINGS = ("split_seed", "n_val", "repeats", "seeds")


class HparamsError(HarError, ValueError):
    """A hyper-parameter file, profile or --set override that is malformed or names unknown keys."""


def model_hparams(hp: dict) -> dict:
    """hp without the RUN_SETTINGS, i.e. what build_classifier accepts."""
    return {k: v for k, v in hp.items() if k not in RUN_SETTINGS}


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such parameter file") from None
    except yaml.YAMLError as e:
        raise HparamsError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(data, dict):
        raise HparamsError(f"{path}: expected a mapping at the top level")
    return data


def _block(data: dict, key: str, path: Path) -> dict:
    value = data.get(key) or {}
    if not isinstance(value, dict):
        raise HparamsError(f"{path}: {key!r} must be a mapping of hyper-parameters, got {type(value).__name__}")
    return value


def _check_keys(block: dict, allowed, path: Path, where: str) -> None:
    unknown = sorted(set(block) - set(allowed))
    if unknown:
        raise HparamsError(f"{path}: {where} has unknown hyper-parameters {unknown}; known: {sorted(allowed)}")


def hparams_file(task: str) -> Path:
    path = params_dir() / "hparams" / f"{task}.yaml"
    return path if path.is_file() else params_dir() / "hparams" / "default.yaml"


def model_file(model: str) -> Path:
    return params_dir() / "models" / f"{model}.yaml"


def model_defaults(model: str) -> tuple[dict, dict]:
    """(logged, unlogged) defaults of a model: params/models/common.yaml under <model>.yaml.

    Every key the model reads must get a default from one of the two files, and <model>.yaml
    may only name keys the model reads; both are checked, naming the file and the key."""
    try:
        spec = registry.get(model)
    except ValueError as e:
        raise HparamsError(f"no hyper-parameters for model {model!r}: {e}") from e
    cpath, mpath = params_dir() / "models" / "common.yaml", model_file(model)
    common = _read_yaml(cpath)
    if not mpath.is_file():
        raise FileNotFoundError(
            f"no hyper-parameters for model {model!r}: {mpath} is missing (each registered "
            "model has its defaults there)"
        )
    own = _read_yaml(mpath)
    if own.get("model", model) != model:
        raise HparamsError(f"{mpath}: says model {own['model']!r}, expected {model!r}")
    logged, unlogged = {}, {}
    for path, data, allowed in ((cpath, common, registry.all_keys() | set(RUN_SETTINGS)), (mpath, own, spec.all_keys)):
        for key, into in (("hparams", logged), ("unlogged", unlogged)):
            block = _block(data, key, path)
            _check_keys(block, allowed, path, key if path == cpath else f"{key} of model {model!r}")
            into.update(block)
    for key in set(logged) & set(unlogged):  # a model's logged value beats common's unlogged one and back
        if key in _block(own, "hparams", mpath):
            unlogged.pop(key)
        else:
            logged.pop(key)
    missing = [k for k in spec.all_keys if k not in logged and k not in unlogged]
    if missing:
        raise HparamsError(f"{mpath}: no default for {missing} (model {model!r} reads them; give them under hparams)")
    return logged, unlogged


def training_defaults(model: str) -> dict:
    """What training uses for a key nobody set: both blocks of the model's defaults (no seed: the
    seed is an argument of its own)."""
    logged, unlogged = model_defaults(model)
    return {k: v for k, v in {**logged, **unlogged}.items() if k != "seed" and k not in RUN_SETTINGS}


def load_hparams(task: str, model: str, profile: str | None = None, overrides: dict | None = None) -> dict:
    """The merged hyper-parameters for one model on one task (see the module docstring for the order)."""
    hp, _ = model_defaults(model)
    spec = registry.get(model)
    shared = registry.all_keys() | set(RUN_SETTINGS)
    own = set(spec.all_keys) | set(RUN_SETTINGS)
    path = hparams_file(task)
    base = _read_yaml(path)
    layers = [(path, base)]
    if profile:
        ppath = params_dir() / "profiles" / f"{profile}.yaml"
        if not ppath.is_file():
            known = sorted(p.stem for p in (params_dir() / "profiles").glob("*.yaml"))
            raise HparamsError(f"unknown profile {profile!r} (params/profiles has {known})")
        layers.append((ppath, _read_yaml(ppath)))
    for lpath, data in layers:
        common = _block(data, "common", lpath)
        _check_keys(common, shared, lpath, "common")
        block = _block(_block(data, "models", lpath), model, lpath)
        _check_keys(block, own, lpath, f"models.{model}")
        hp.update(common)
        hp.update(block)
    for key, value in (overrides or {}).items():
        hp[key] = value
    check_hparams(hp)
    return hp


def check_overrides(models, overrides: dict, source: str = "--set") -> None:
    """Refuse an override no given model reads, naming the key and the model(s).

    One model (`har train`): the key must be one of its hyper-parameters. Several (a grid, whose
    overrides go to every cell): at least one of them must read it; the others ignore it."""
    models = [models] if isinstance(models, str) else list(models)
    specs = [registry.get(m) for m in models]
    known = set(RUN_SETTINGS).union(*(s.all_keys for s in specs))
    for key in overrides:
        if key not in known:
            who = f"model {models[0]!r}" if len(models) == 1 else f"any of the models {models}"
            raise HparamsError(f"{source} {key}: not a hyper-parameter of {who}; known: {sorted(known)}")


def params_file_overrides(data: dict, model: str, path: Path) -> dict:
    """The overrides for `model` in a --params file, checked as strictly as --set: either a flat mapping
    of the model's own hyper-parameters, or `common` / `models.<name>` blocks as in params/hparams/.
    A key of `common` that only other models read belongs to them and is left out (neither applied nor
    logged); a flat key or a `models.<model>` key the model does not read is refused, naming it."""
    own = set(registry.get(model).all_keys) | set(RUN_SETTINGS)
    if "models" not in data and "common" not in data:
        check_overrides(model, data, source=f"{path}:")
        return dict(data)
    extra = sorted(set(data) - {"common", "models"})
    if extra:
        raise HparamsError(f"{path}: top-level keys {extra} beside 'common'/'models'; use one layout or the other")
    common = _block(data, "common", path)
    _check_keys(common, registry.all_keys() | set(RUN_SETTINGS), path, "common")
    models = _block(data, "models", path)
    strangers = sorted(set(models) - set(registry.names()))
    if strangers:
        raise HparamsError(f"{path}: models {strangers} are not registered models ({list(registry.names())})")
    block = _block(models, model, path)
    _check_keys(block, own, path, f"models.{model}")
    return {**{k: v for k, v in common.items() if k in own}, **block}


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) and math.isfinite(v)


# key -> (test, what it must be); a value failing its test is refused naming the key, before training
# starts (an lr of inf used to run until the first NaN, seed=abc failed without naming seed)
HPARAM_RULES = {
    "epochs": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "batch_size": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "window": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "windows": (
        lambda v: isinstance(v, list) and len(v) > 0 and all(_is_int(w) and w >= 1 for w in v),
        "a non-empty list of integers >= 1",
    ),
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
    "split_seed": (lambda v: _is_int(v) and v >= 0, "an integer >= 0"),
    "repeats": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "shuffle": (lambda v: isinstance(v, bool), "true or false"),
    "balance": (lambda v: isinstance(v, bool), "true or false"),
    "members": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "causal": (lambda v: isinstance(v, bool), "true or false"),
    "monitor": (lambda v: isinstance(v, str), "a string"),
    "label_rule": (lambda v: isinstance(v, str), "a string"),
    "preprocess": (
        lambda v: v is None or (isinstance(v, list) and all(isinstance(s, str) for s in v)),
        "a list of preprocessing steps such as [center:neck, velocity] (models.preprocess)",
    ),
}


def check_hparams(hp: dict) -> None:
    """Refuse a hyper-parameter of the wrong type or range, naming it (ValueError). Unknown keys are
    left to the model (models.train refuses typos)."""
    for key, value in hp.items():
        rule = HPARAM_RULES.get(key)
        if rule is not None and not rule[0](value):
            raise HparamsError(f"hyper-parameter {key!r} is {value!r}; it must be {rule[1]}")


def parse_overrides(pairs: list[str]) -> dict:
    """``["epochs=3", "windows=[3,7]"]`` -> {"epochs": 3, "windows": [3, 7]} (values parsed as YAML)."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise HparamsError(f"--set expects key=value, got {pair!r}")
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as e:  # also a !!python/... tag, which safe_load refuses
            raise HparamsError(f"--set {key.strip()}: {value!r} is not a YAML value ({str(e).splitlines()[0]})") from e
        if isinstance(parsed, str):
            try:  # YAML 1.1 reads "1e-4" as a string
                parsed = float(parsed)
            except ValueError:
                pass
        out[key.strip()] = parsed
    return out

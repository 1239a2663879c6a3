"""The model file: a trained model as data that loading executes nothing from.

A model folder holds two files:

* ``har_model.json`` - what rebuilds the exact net: the registry name of the model
  (`models.registry`), n_features, n_classes, the feature groups as column ranges, the RESOLVED
  hyper-parameters (used as saved, so later changes to params/models/ never change a saved
  model), the window(s), classes, feature columns, the standardisation mean/std, what the data
  was (task, fps, image size), the sha256 of the weights and a ``format_version``. A model with a
  skeleton preprocessing (`models.preprocess`, its steps in ``hparams.preprocess``) keeps in
  ``columns`` the RAW input columns it is fed and in ``preprocess`` the steps, whether they are causal
  and the columns the net sees (``n_features`` of them); it is written as format_version 2, so that an
  older har_utils refuses it instead of feeding raw columns to its net.
* ``weights.pt`` - the predictor's state dict (tensors only), written by ``torch.save`` and read
  with ``torch.load(weights_only=True)``, whose unpickler accepts tensors and plain containers
  and refuses anything that would construct an arbitrary object or call a function.

`read_predictor(folder)` rebuilds the net through the model's registered builder
(`models.train.rebuild_predictor`) and loads the weights into it; every problem is a
`ModelFileError` naming the file and field. The same folder is the ``har_model`` artifact of the
MLflow pyfunc that `experiments.model_io.log_har_model` logs; `model_dir` finds it inside such
an MLflow model folder, reading the MLmodel file as plain YAML. An MLflow model that is a pickle
(the ``mlflow.pytorch`` flavour that earlier versions logged) raises `PickledModelError` here:
unpickling it could run any code, so only `experiments.model_io.fetch_predictor(...,
trust_pickle=True)` opens it.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import pickle
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
import yaml

from ..core.atomic import atomic_dir
from ..core.errors import HarError
from ..core.outputs import MODEL
from . import registry
from .nets import FramewisePredictor, check_groups
from .train import Classifier, rebuild_predictor

FORMAT = "har-model"
FORMAT_VERSION = 2  # 2: a `preprocess` block (models.preprocess); a file without one is still written as 1
MANIFEST_FILE = "har_model.json"
WEIGHTS_FILE = "weights.pt"
MLMODEL_FILE = "MLmodel"
PYFUNC_ARTIFACT = "har_model"  # the artifact name of the model folder inside the MLflow pyfunc
PROB_PREFIX = "prob."  # output columns of `predict_frame_table`, as in predictions.parquet


class ModelFileError(HarError, ValueError):
    """A model folder that cannot be read; the message names the file and field."""


class PickledModelError(ModelFileError):
    """An MLflow model stored as a pickle (loading it could run arbitrary code)."""

    def __init__(self, message: str, folder: Path):
        super().__init__(message)
        self.folder = folder


# ----------------------------------------------------------------------------- saving


def save_model(folder: str | os.PathLike, clf: Classifier, info: dict | None = None, overwrite: bool = False) -> Path:
    """Write a fitted Classifier as a model folder (module docstring). `info`: what the data was
    (task, fps, image_size), kept in the file so a model folder alone can run live. An existing
    folder is replaced only with overwrite and only when it is a model folder itself."""
    predictor = clf.predictor  # refuses an unfitted classifier
    return save_predictor(
        folder,
        predictor,
        model=clf.name,
        groups=clf.groups,
        hparams=clf.hparams,
        seed=clf.seed,
        info=info,
        overwrite=overwrite,
    )


def save_predictor(
    folder: str | os.PathLike,
    predictor: FramewisePredictor,
    *,
    model: str,
    groups: dict[str, slice],
    hparams: dict,
    seed: int | None = None,
    info: dict | None = None,
    overwrite: bool = False,
) -> Path:
    """`save_model` for a predictor and the model name, groups and resolved hparams that made it."""
    folder = Path(folder)
    if folder.exists() and not (folder / MANIFEST_FILE).is_file():
        raise FileExistsError(f"{folder} exists and is not a model folder (no {MANIFEST_FILE}); not replacing it")
    if predictor.class_names is None or predictor.feature_names is None:
        raise ValueError(
            "the predictor must name its classes and feature columns (build_classifier(..., "
            "class_names=, feature_names=)): a model file without them cannot be fed"
        )
    state = {k: v.detach().cpu().clone() for k, v in predictor.state_dict().items()}
    spoilt = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if spoilt:  # a diverged training (models.train stops one; this guards every other way in)
        raise ModelFileError(f"{folder}: not written: the weights {spoilt} hold NaN or infinite values")
    manifest = {
        "format": FORMAT,
        # an older reader must refuse a preprocessed model (it would feed raw columns to the net), not misread it
        "format_version": FORMAT_VERSION if getattr(predictor, "preprocess", None) else 1,
        "model": model,
        "kind": registry.get(model).kind,
        "n_features": predictor.n_features,
        "n_classes": len(predictor.class_names),
        "groups": {g: [s.start, s.stop] for g, s in groups.items()},
        "hparams": _jsonable(dict(hparams), "hparams"),
        "seed": seed,
        "windows": list(predictor.windows),
        "classes": list(predictor.class_names),
        "columns": list(predictor.input_names or predictor.feature_names),
        "standardisation": {
            "mean": [float(v) for v in predictor.mean.tolist()],
            "std": [float(v) for v in predictor.std.tolist()],
        },
        "info": _jsonable(dict(info or {}), "info"),
        **({"preprocess": predictor.preprocess.describe()} if getattr(predictor, "preprocess", None) else {}),
        "created_by": {"har_utils": _version("har-utils"), "torch": torch.__version__},
    }
    buf = io.BytesIO()
    torch.save(state, buf)
    weights = buf.getvalue()
    manifest["weights_sha256"] = hashlib.sha256(weights).hexdigest()
    # Check before writing: the folder must load back into exactly this predictor.
    rebuilt = _rebuild(_check_manifest(manifest, f"{folder / MANIFEST_FILE} (being written)"), folder)
    _load_state(rebuilt, state, f"{folder / WEIGHTS_FILE} (being written)")
    with atomic_dir(folder, overwrite=overwrite, kind=MODEL) as tmp:
        (tmp / WEIGHTS_FILE).write_bytes(weights)
        (tmp / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1, allow_nan=False) + "\n")
    return folder


# ----------------------------------------------------------------------------- loading


def read_model_manifest(folder: str | os.PathLike) -> dict:
    """The checked contents of a model folder's har_model.json."""
    path = Path(folder) / MANIFEST_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file (not a har model folder)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{path}: cannot be read ({e})") from e
    try:
        manifest = json.loads(text, parse_constant=_refuse_constant)
    except (json.JSONDecodeError, ValueError) as e:
        raise ModelFileError(f"{path}: not valid JSON ({e})") from e
    return _check_manifest(manifest, str(path))


def read_predictor(folder: str | os.PathLike) -> FramewisePredictor:
    """The predictor (eval mode) of a model folder, rebuilt from har_model.json through the model
    registry and given the weights of weights.pt (tensors only; nothing in the folder is executed)."""
    folder = Path(folder)
    manifest = read_model_manifest(folder)
    path = folder / WEIGHTS_FILE
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file (the weights of {folder / MANIFEST_FILE})") from None
    except OSError as e:
        raise ModelFileError(f"{path}: cannot be read ({e})") from e
    digest = hashlib.sha256(data).hexdigest()
    if digest != manifest["weights_sha256"]:
        raise ModelFileError(
            f"{path}: sha256 {digest} differs from weights_sha256 in {folder / MANIFEST_FILE}; "
            "the weights were changed or replaced after the model was saved"
        )
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise ModelFileError(f"{path}: holds more than tensors, refused without unpickling it ({e})") from e
    except Exception as e:  # truncated or not a torch file at all
        raise ModelFileError(f"{path}: not a torch state dict ({type(e).__name__}: {e})") from e
    # The net's size follows from har_model.json alone (an edited n_features of 60000 would make the FNN
    # 21 GB): its shapes, built without storage, must match the tensors of weights.pt before it is allocated.
    _check_shapes(_rebuild(manifest, folder, device="meta"), state, str(path))
    predictor = _rebuild(manifest, folder)
    _load_state(predictor, state, str(path))
    return predictor.eval()


# The name read_predictor had until issue 23: the copy of mlflow_pyfunc.py that MLflow stored in every model
# logged before then imports it, and mlflow.pyfunc.load_model runs that copy, not the file in this package.
load_model_file = read_predictor


def model_dir(folder: str | os.PathLike) -> Path:
    """The har model folder in `folder`: `folder` itself, or inside an MLflow pyfunc model folder the
    artifact its MLmodel names. Raises PickledModelError for a pickled mlflow.pytorch model."""
    folder = Path(folder)
    if (folder / MANIFEST_FILE).is_file():
        return folder
    mlmodel = folder / MLMODEL_FILE
    if not mlmodel.is_file():
        raise ModelFileError(f"{folder}: neither {MANIFEST_FILE} nor an MLflow {MLMODEL_FILE} file; not a model folder")
    try:
        conf = yaml.safe_load(mlmodel.read_text(encoding="utf-8"))
    except (yaml.YAMLError, OSError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{mlmodel}: not readable YAML ({e})") from e
    flavors = conf.get("flavors") if isinstance(conf, dict) else None
    if not isinstance(flavors, dict):
        raise ModelFileError(f"{mlmodel}: no 'flavors' mapping")
    pyfunc = flavors.get("python_function") or {}
    artifacts = pyfunc.get("artifacts") if isinstance(pyfunc, dict) else None
    entry = artifacts.get(PYFUNC_ARTIFACT) if isinstance(artifacts, dict) else None
    if isinstance(entry, dict) and isinstance(entry.get("path"), str):
        rel = entry["path"]
        target = (folder / rel).resolve()
        if Path(rel).is_absolute() or not target.is_relative_to(folder.resolve()):
            raise ModelFileError(
                f"{mlmodel}: artifacts.{PYFUNC_ARTIFACT}.path {rel!r} points outside the model folder; refused"
            )
        if not (target / MANIFEST_FILE).is_file():
            raise ModelFileError(f"{target / MANIFEST_FILE}: no such file (named by {mlmodel})")
        return target
    if "pytorch" in flavors:
        raise PickledModelError(
            f"{folder}: an mlflow.pytorch model stored as a pickle (logged by har_utils before model files "
            "held only weights and JSON). Unpickling it can run arbitrary code, so it is not loaded by default. "
            "If you logged it yourself, load it with --trust-pickle (load_model(uri, trust_pickle=True)); "
            "otherwise re-train it with this version (har train ...), or convert it once with "
            "har_utils.experiments.model_io.convert_pickled_model(uri, folder).",
            folder,
        )
    raise ModelFileError(
        f"{mlmodel}: no {PYFUNC_ARTIFACT!r} artifact in its python_function flavour "
        f"(flavours: {sorted(flavors)}); not a har model"
    )


def predict_frame_table(predictor: FramewisePredictor, frame_table: pd.DataFrame) -> pd.DataFrame:
    """Per-frame probabilities (columns prob.<class>) of one recording given as a table of the
    model's feature columns in frame order (extra columns are ignored; NaN = missing)."""
    if not isinstance(frame_table, pd.DataFrame):
        raise TypeError(f"expected a pandas DataFrame of feature columns, got {type(frame_table).__name__}")
    columns = predictor.input_names  # the raw columns (the preprocessing's inputs where there is one)
    missing = [c for c in columns if c not in frame_table.columns]
    if missing:
        raise ValueError(
            f"the frame table lacks {len(missing)} of the model's {len(columns)} feature columns, e.g. {missing[:5]}"
        )
    try:
        X = frame_table[columns].to_numpy(dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise ValueError(f"the feature columns must be numbers (NaN for missing): {e}") from e
    proba = predictor.predict_proba(X)
    return pd.DataFrame(proba, columns=[PROB_PREFIX + c for c in predictor.class_names], index=frame_table.index)


# ----------------------------------------------------------------------------- checks


def _check_manifest(manifest: Any, where: str) -> dict:
    def bad(field: str, what: str) -> ModelFileError:
        return ModelFileError(f"{where}: {field} {what}")

    if not isinstance(manifest, dict):
        raise ModelFileError(f"{where}: expected a JSON object, got {type(manifest).__name__}")
    if manifest.get("format") != FORMAT:
        raise bad("format", f"is {manifest.get('format')!r}, expected {FORMAT!r}")
    v = manifest.get("format_version")
    if not _is_int(v) or v < 1:
        raise bad("format_version", f"must be an integer >= 1, got {v!r}")
    if v > FORMAT_VERSION:
        raise bad(
            "format_version",
            f"is {v}: written by a newer har_utils (this one reads up to {FORMAT_VERSION}); upgrade har_utils",
        )
    model = manifest.get("model")
    if not isinstance(model, str) or model not in registry.names():
        raise bad("model", f"{model!r} is not a registered model ({list(registry.names())})")
    for key in ("n_features", "n_classes"):
        if not _is_int(manifest.get(key)) or manifest[key] < 1:
            raise bad(key, f"must be an integer >= 1, got {manifest.get(key)!r}")
    F, C = manifest["n_features"], manifest["n_classes"]
    groups = manifest.get("groups")
    if not isinstance(groups, dict) or not groups:
        raise bad("groups", "must be a non-empty mapping group -> [start, stop]")
    for g, r in groups.items():
        if not (isinstance(r, list) and len(r) == 2 and all(_is_int(x) for x in r)):
            raise bad(f"groups.{g}", f"must be [start, stop] integers, got {r!r}")
    try:
        check_groups({g: slice(a, b) for g, (a, b) in groups.items()}, F)
    except ValueError as e:
        raise bad("groups", f"do not fit n_features={F}: {e}") from e
    pre = manifest.get("preprocess")
    if pre is not None:
        outputs = pre.get("output_columns") if isinstance(pre, dict) else None
        if not (isinstance(outputs, list) and len(outputs) == F and all(isinstance(x, str) for x in outputs)):
            raise bad("preprocess.output_columns", f"must be a list of {F} names (the net's columns)")
        if not isinstance(manifest.get("hparams"), dict) or not manifest["hparams"].get("preprocess"):
            raise bad("hparams.preprocess", "must list the steps that preprocess.output_columns come from")
    n_columns = len(manifest.get("columns") or []) if pre is not None else F  # raw inputs: the pipeline checks them
    for key, n in (("classes", C), ("columns", n_columns)):
        names = manifest.get(key)
        if not (isinstance(names, list) and all(isinstance(x, str) for x in names)) or len(names) != n or n < 1:
            raise bad(key, f"must be a list of {n} names")
        if len(set(names)) != n:
            raise bad(key, "has duplicates")
    if not isinstance(manifest.get("hparams"), dict):
        raise bad("hparams", "must be a mapping")
    if not isinstance(manifest.get("windows"), list) or not all(w is None or _is_int(w) for w in manifest["windows"]):
        raise bad("windows", "must be a list of window sizes (null for a frame or sequence model)")
    members = manifest["hparams"].get("members", 1)  # every copy has at least one net, so one window
    if not _is_int(members) or not 1 <= members <= len(manifest["windows"]):
        raise bad(
            "hparams.members", f"must be an integer from 1 to the {len(manifest['windows'])} nets, got {members!r}"
        )
    std = manifest.get("standardisation")
    if not isinstance(std, dict):
        raise bad("standardisation", "must be a mapping with mean and std")
    for key in ("mean", "std"):
        vals = std.get(key)
        if not (isinstance(vals, list) and len(vals) == F and all(_is_number(x) and math.isfinite(x) for x in vals)):
            raise bad(f"standardisation.{key}", f"must be {F} finite numbers")
    if not all(x > 0 for x in std["std"]):
        raise bad("standardisation.std", "must be > 0")
    if not isinstance(manifest.get("info", {}), dict):
        raise bad("info", "must be a mapping")
    sha = manifest.get("weights_sha256")
    if not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
        raise bad("weights_sha256", "must be the 64-digit hex sha256 of weights.pt")
    return manifest


def _rebuild(manifest: dict, folder: Path, device: str = "cpu") -> FramewisePredictor:
    where = folder / MANIFEST_FILE
    groups = {g: slice(a, b) for g, (a, b) in manifest["groups"].items()}
    try:
        predictor = rebuild_predictor(
            manifest["model"],
            manifest["n_classes"],
            groups,
            manifest["hparams"],
            np.asarray(manifest["standardisation"]["mean"], dtype=np.float32),
            np.asarray(manifest["standardisation"]["std"], dtype=np.float32),
            class_names=manifest["classes"],
            feature_names=manifest["columns"],
            device=device,
        )
    except (ValueError, TypeError, KeyError) as e:
        raise ModelFileError(f"{where}: cannot rebuild model {manifest['model']!r} ({e})") from e
    pre = getattr(predictor, "preprocess", None)
    if "preprocess" in manifest and (pre is None or pre.output_columns != manifest["preprocess"]["output_columns"]):
        raise ModelFileError(
            f"{where}: preprocess.output_columns differ from what the steps {manifest['hparams'].get('preprocess')} "
            f"give over columns (this har_utils builds {None if pre is None else pre.n_outputs} columns)"
        )
    if pre is not None and list(pre.input_columns) != manifest["columns"]:
        raise ModelFileError(f"{where}: columns must be the preprocessing's inputs {pre.input_columns[:4]} ...")
    if list(predictor.windows) != manifest["windows"]:
        raise ModelFileError(
            f"{where}: windows {manifest['windows']} disagree with the hparams (which give {list(predictor.windows)})"
        )
    return predictor


def _check_state_dict(state: Any, where: str) -> None:
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ModelFileError(f"{where}: expected a state dict of named tensors")


def _check_shapes(skeleton: FramewisePredictor, state: Any, where: str) -> None:
    """The tensors of `state` have exactly the names and shapes of `skeleton` (a net built on the meta device)."""
    _check_state_dict(state, where)
    expected = {k: tuple(v.shape) for k, v in skeleton.state_dict().items()}
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ModelFileError(
            f"{where}: does not fit the net that {MANIFEST_FILE} describes (missing tensors {missing[:3]}, "
            f"unexpected {unexpected[:3]})"
        )
    for k, shape in expected.items():
        if tuple(state[k].shape) != shape:
            raise ModelFileError(
                f"{where}: does not fit the net that {MANIFEST_FILE} describes: tensor {k!r} is "
                f"{tuple(state[k].shape)}, {MANIFEST_FILE} (n_features={skeleton.n_features}) gives {shape}"
            )


def _load_state(predictor: FramewisePredictor, state: Any, where: str) -> None:
    _check_state_dict(state, where)
    mean, std = predictor.mean.clone(), predictor.std.clone()
    try:
        predictor.load_state_dict(state, strict=True)
    except RuntimeError as e:  # missing / unexpected keys, shape mismatches
        raise ModelFileError(f"{where}: does not fit the net that har_model.json describes ({e})") from e
    if not (torch.equal(predictor.mean, mean) and torch.equal(predictor.std, std)):
        raise ModelFileError(f"{where}: its standardisation mean/std differ from har_model.json's")


def _jsonable(obj: Any, where: str) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v, where) for v in obj]
    if isinstance(obj, (bool, str)) or obj is None:
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        if not math.isfinite(obj):
            raise ValueError(f"{where}: {obj!r} cannot be stored in a model file")
        return float(obj)
    raise ValueError(f"{where}: {type(obj).__name__} {obj!r} cannot be stored in a model file")


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _version(dist: str) -> str | None:
    try:
        return version(dist)
    except PackageNotFoundError:
        return None


__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "ModelFileError",
    "PickledModelError",
    "PYFUNC_ARTIFACT",
    "MANIFEST_FILE",
    "WEIGHTS_FILE",
    "model_dir",
    "predict_frame_table",
    "read_model_manifest",
    "read_predictor",
    "save_model",
    "save_predictor",
]

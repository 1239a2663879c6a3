"""One experiment cell: dataset x model x feature set x split -> MLflow run(s).

Every model is scored on the same frames: one prediction per frame of every test
recording. A split with several folds (cross-validation) gives one parent run with
a nested child per fold; the parent carries mean and std of every test metric.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import mlflow
import mlflow.pytorch
import numpy as np
import pandas as pd

from ..core.dataset import Dataset, read_dataset
from ..core.features import group_slices
from ..core.splits import Fold, make_folds
from ..evaluation import figures
from ..evaluation.decoding import TaskGraph, task_graph, viterbi_decode
from ..evaluation.metrics import aggregate, flat_metrics, frame_metrics
from ..evaluation.segments import segment_metrics
from ..models import registry
from ..models.hparams import load_hparams
from ..models.train import build_classifier
from . import mlflow_io
from .run_info import headline_metrics, log_dataset_input, run_description, source_tags

TEST_PREFIX = "test_"
DECODED_PREFIX = "test_decoded_"


@dataclass
class FoldResult:
    fold: Fold
    run_id: str
    metrics: dict[str, float]
    predictions: pd.DataFrame
    history: dict[str, list[dict]]  # per ensemble member ("" for single-net models)
    classifier: object = field(repr=False, default=None)


@dataclass
class RunResult:
    run_id: str
    folds: list[FoldResult]
    summary: dict[str, float]
    experiment: str

    @property
    def predictions(self) -> pd.DataFrame:
        return pd.concat([f.predictions for f in self.folds], ignore_index=True)


def default_experiment(dataset: Dataset) -> str:
    return f"har-{dataset.task}"


def run_experiment(dataset: Dataset | str, model: str, features: str = "all", split: str = "thesis",
                   profile: str | None = None, overrides: dict | None = None, experiment: str | None = None,
                   run_name: str | None = None, parent_run_id: str | None = None, tags: dict | None = None,
                   log_model: bool = True, progress: bool = True, max_recording_figures: int = 2,
                   log_figures: bool = True, threads: int | None = None) -> RunResult:
    """Train and evaluate one cell and log it to MLflow; returns run id(s), metrics and predictions.

    `threads` caps torch's threads (the grid gives each parallel cell cores // workers)."""
    ds = dataset if isinstance(dataset, Dataset) else read_dataset(dataset)
    hp = load_hparams(ds.task, model, profile, overrides)
    if threads:
        hp["threads"] = int(threads)
    seed = int(hp.get("seed", 0))
    groups = ds.feature_groups(features)
    why = registry.get(model).needs_groups(len(groups), f"feature set {features!r} ({list(groups)})")
    if why:
        raise ValueError(why)
    n_val = int(hp.pop("n_val", 2))  # a split setting, not a model hyper-parameter
    folds = make_folds(ds, split, seed=seed, n_val=n_val)
    experiment = experiment or default_experiment(ds)
    run_name = run_name or f"{model}-{features}-{split}"
    base = {
        "model": model, "features": features, "feature_groups": list(groups),
        "n_features": sum(len(c) for c in groups.values()), "split": split, "profile": profile or "",
        "task": ds.task, "dataset": str(ds.path) if ds.path else "", "dataset_fingerprint": ds.fingerprint,
        "classes": ds.classes, "n_classes": len(ds.classes), "simulated": ds.manifest.simulated, "n_val": n_val, **hp,
    }
    tags = {"task": ds.task, "model": model, "features": features, "split": split,
            "dataset_fingerprint": ds.fingerprint, "simulated": str(ds.manifest.simulated).lower(),
            **(tags or {})}
    cell = dict(ds=ds, model=model, groups=groups, hp=hp, seed=seed, base=base, log_model=log_model,
                progress=progress, max_recording_figures=max_recording_figures, log_figures=log_figures)
    described = {"mlflow.note.content": run_description(ds, model, features, split, len(folds)), **source_tags()}
    if len(folds) == 1:
        with mlflow_io.tracked_run(experiment, run_name, parent_run_id, {**described, **tags}) as run:
            log_dataset_input(ds, folds[0].test)
            fr = _run_fold(folds[0], run.info.run_id, **cell)
        return RunResult(run.info.run_id, [fr], fr.metrics, experiment)

    with mlflow_io.tracked_run(experiment, run_name, parent_run_id, {**described, **tags, "cv": "parent"}) as parent:
        log_dataset_input(ds)
        mlflow_io.log_params({**base, "n_folds": len(folds)})
        results = []
        for k, fold in enumerate(folds, 1):
            with mlflow_io.tracked_run(experiment, f"{run_name}/{fold.name}", parent.info.run_id,
                                      {**tags, "cv": "fold"}) as child:
                results.append(_run_fold(fold, child.info.run_id, **cell,
                                         bar_label=f"{model} {features} fold {k}/{len(folds)} ({fold.name})"))
        summary = aggregate([r.metrics for r in results])
        mlflow.log_metrics({**summary, **headline_metrics(summary)})
        per_fold = pd.DataFrame([{"fold": r.fold.name, "run_id": r.run_id, **r.metrics} for r in results])
        mlflow_io.log_dataframe(per_fold, "folds.csv")
        pooled = pd.concat([r.predictions for r in results], ignore_index=True)
        if log_figures:
            _log_pooled_figures(pooled, ds.classes, f"{model} / {features} / {split} (all folds)")
    return RunResult(parent.info.run_id, results, summary, experiment)


def _run_fold(fold: Fold, run_id: str, *, ds: Dataset, model: str, groups: dict, hp: dict, seed: int, base: dict,
              log_model: bool, progress: bool, max_recording_figures: int, log_figures: bool,
              bar_label: str | None = None) -> FoldResult:
    columns = [c for cols in groups.values() for c in cols]
    classes = ds.classes

    def arrays(ids):
        return [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(classes)) for r in ids]

    mlflow_io.log_params({**base, **fold.as_params(),
                         "n_train_frames": sum(len(ds.recordings[r]) for r in fold.train),
                         "n_val_frames": sum(len(ds.recordings[r]) for r in fold.val),
                         "n_test_frames": sum(len(ds.recordings[r]) for r in fold.test)})
    clf = build_classifier(model, len(classes), group_slices(groups), hp, seed, class_names=classes,
                           feature_names=columns)

    def on_epoch(epoch: int, record: dict) -> None:
        values = {k: float(v) for k, v in record.items()
                  if k != "epoch" and isinstance(v, (int, float, np.floating)) and np.isfinite(v)}
        if values:
            mlflow.log_metrics(values, step=int(epoch))

    t0 = time.perf_counter()
    clf.fit(arrays(fold.train), arrays(fold.val), progress=progress, on_epoch=on_epoch,
            desc=bar_label or f"{model} {base['features']}")
    train_seconds = time.perf_counter() - t0

    frames = []
    t0 = time.perf_counter()
    for rid in fold.test:
        rec = ds.recordings[rid]
        proba = clf.predict_proba(rec.matrix(columns))
        if proba.shape != (len(rec), len(classes)):
            raise RuntimeError(f"{model} returned {proba.shape} for recording {rid!r} with {len(rec)} frames; "
                               f"every model must give one prediction per frame")
        frames.append(prediction_table(rid, rec.table, proba, classes))
    infer_seconds = time.perf_counter() - t0
    predictions = pd.concat(frames, ignore_index=True)
    decoder = task_graph(ds.task, ds.classes, required=False)
    if decoder is not None:
        predictions["pred_decoded"] = decode_predictions(predictions, classes, *decoder)
    metrics, details = evaluate_predictions(predictions, classes)
    n_test = len(predictions)
    metrics.update({"train_seconds": train_seconds, "inference_ms_per_frame": 1000 * infer_seconds / max(n_test, 1)})
    mlflow.log_metrics({**metrics, **headline_metrics(metrics)})

    mlflow_io.log_dataframe(predictions, "predictions.parquet")
    mlflow_io.log_json(_jsonable(details), "metrics.json")
    mlflow_io.log_json({"columns": columns, "groups": {g: list(c) for g, c in groups.items()}, "classes": classes,
                       "model": model, "task": ds.task, "fps": ds.manifest.fps, "image_size": ds.manifest.image_size,
                       "hparams": hp}, "model_info.json")
    title = f"{model} / {base['features']} / {fold.name}"
    if log_figures:
        _log_figures(predictions, details["frame"], clf.member_histories, classes, title, max_recording_figures)
    if log_model:
        # pickle keeps the whole FramewisePredictor (predict_proba, windows, class names) for
        # streaming and importance; loading needs har_utils installed, as it is wherever runs are read
        mlflow.pytorch.log_model(clf.predictor, name="model", serialization_format="pickle",
                                 pip_requirements=["torch==2.13.0", "har-utils"])
    return FoldResult(fold, run_id, metrics, predictions, clf.member_histories, clf)


def prediction_table(rec_id: str, table: pd.DataFrame, proba: np.ndarray, classes: list[str]) -> pd.DataFrame:
    """Per-frame predictions with probabilities: the artifact every figure can be rebuilt from."""
    pred = proba.argmax(axis=1)
    out = pd.DataFrame({"recording": rec_id, "frame": table["frame"].to_numpy(), "time": table["time"].to_numpy(),
                        "label": table["label"].to_numpy(), "pred": np.asarray(classes, dtype=object)[pred]})
    for i, c in enumerate(classes):
        out[f"prob.{c}"] = proba[:, i].astype(np.float32)
    return out


def decode_predictions(predictions: pd.DataFrame, classes: list[str], graph: TaskGraph, eps: float) -> np.ndarray:
    """Task-order decoded labels per frame (argmax kept for a recording too short for the task)."""
    out = predictions["pred"].to_numpy(dtype=object).copy()
    names = np.asarray(classes, dtype=object)
    cols = [f"prob.{c}" for c in classes]
    for rid, idx in predictions.groupby("recording", sort=False).indices.items():
        proba = predictions[cols].to_numpy()[idx]
        try:
            out[idx] = names[viterbi_decode(proba, graph, eps=eps)]
        except ValueError as e:  # shorter than the shortest complete task
            warnings.warn(f"recording {rid!r}: not decoded ({e})")
    return out


def evaluate_predictions(predictions: pd.DataFrame, classes: list[str]) -> tuple[dict[str, float], dict]:
    """Frame metrics over all test frames, segment metrics per recording then averaged; the same
    for the task-order decoded predictions when the table has them (prefix test_decoded_)."""
    index = {c: i for i, c in enumerate(classes)}
    proba = predictions[[f"prob.{c}" for c in classes]].to_numpy(dtype=np.float64)
    y = predictions["label"].map(index).to_numpy()
    frame = frame_metrics(y, proba, classes)
    metrics = {TEST_PREFIX + k: v for k, v in flat_metrics(frame).items()}
    seg_rows = {}
    for rid, part in predictions.groupby("recording", sort=False):
        seg_rows[rid] = segment_metrics(part["pred"].tolist(), part["label"].tolist())
    seg_keys = [k for k in next(iter(seg_rows.values())).keys()]
    for k in seg_keys:
        metrics[TEST_PREFIX + _metric_name(k)] = float(np.mean([row[k] for row in seg_rows.values()]))
    details = {"frame": frame, "segments": seg_rows}
    if "pred_decoded" in predictions:
        decoded = predictions["pred_decoded"].map(index).to_numpy()
        onehot = np.eye(len(classes))[decoded]
        dframe = frame_metrics(y, onehot, classes)
        metrics.update({DECODED_PREFIX + k: v for k, v in flat_metrics(dframe).items()
                        if not k.startswith("auc")})  # AUC of one-hot decisions says nothing
        dseg = {rid: segment_metrics(part["pred_decoded"].tolist(), part["label"].tolist())
                for rid, part in predictions.groupby("recording", sort=False)}
        for k in seg_keys:
            metrics[DECODED_PREFIX + _metric_name(k)] = float(np.mean([row[k] for row in dseg.values()]))
        details["decoded_segments"] = dseg
    return metrics, details


def _metric_name(key: str) -> str:
    return key.replace("@", "_")  # MLflow metric names may not contain '@'


def _log_figures(predictions, frame, history, classes, title, max_recording_figures) -> None:
    mlflow_io.log_figure(figures.confusion_matrix_figure(frame["confusion_normalised"], classes, f"Confusion — {title}"),
                        "figures/confusion_matrix.png")
    mlflow_io.log_figure(figures.roc_figure(frame["roc"], classes, f"ROC — {title}"), "figures/roc.png")
    mlflow_io.log_figure(figures.training_curves_figure(history, f"Training — {title}"), "figures/training_curves.png")
    index = {c: i for i, c in enumerate(classes)}
    for n, (rid, part) in enumerate(predictions.groupby("recording", sort=False)):
        if n >= max_recording_figures:
            break
        proba = part[[f"prob.{c}" for c in classes]].to_numpy()
        y = part["label"].map(index).to_numpy()
        mlflow_io.log_figure(figures.probabilities_figure(proba, y, classes, f"{rid} — {title}",
                                                         time=part["time"].to_numpy()),
                            f"figures/probabilities_{rid}.png")
        rows = {"prediction": proba.argmax(1)}
        if "pred_decoded" in part:
            rows["decoded (task order)"] = part["pred_decoded"].map(index).to_numpy()
        mlflow_io.log_figure(figures.barcode_figure(y, rows, classes, f"{rid} — {title}"),
                            f"figures/barcode_{rid}.png")


def _log_pooled_figures(pooled: pd.DataFrame, classes, title) -> None:
    _, details = evaluate_predictions(pooled, classes)
    mlflow_io.log_figure(figures.confusion_matrix_figure(details["frame"]["confusion_normalised"], classes, f"Confusion — {title}"),
                        "figures/confusion_matrix.png")
    mlflow_io.log_figure(figures.roc_figure(details["frame"]["roc"], classes, f"ROC — {title}"), "figures/roc.png")


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return None if not np.isfinite(obj) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj

"""The steps of the live notebook (notebooks/06_live.ipynb) as functions, so the notebook stays a
parameters cell and a few calls: what to replay, a quick model when no logged one is given, and a
live run whose probability plot follows the stream.

`run_live_plotted` runs `runner.run_live` in a worker thread and redraws in the calling thread, so
drawing (a few tens of ms per figure) never delays a prediction; the figure is handed to
`on_plot` (in a notebook, `notebook_support.LiveDisplay()`, which updates one output in place).
"""

from __future__ import annotations

import tempfile
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from ..core.dataset import Dataset, read_dataset
from ..core.features import group_slices
from ..evaluation import figures
from ..models.nets import FramewisePredictor
from ..models.train import build_classifier
from ..sim.simulator import write_synthetic_dataset
from .options import LiveError, LiveOptions
from .publish import PredictionPublisher
from .replay import FeatureReplaySource, prediction_arrays
from .runner import run_live
from .summary import LiveSummary


def replay_dataset(
    dataset: str | Path | None = None,
    *,
    seed: int = 0,
    runs_per_operator: int = 2,
    scale: float = 0.5,
    folder: str | Path | None = None,
) -> Dataset:
    """The dataset to replay: `dataset` read as is (unlabelled recordings allowed), or, when None, a
    small simulated ECH dataset written into `folder` (default: a new temporary folder)."""
    if dataset:
        return read_dataset(dataset, require_labels=False)
    where = Path(folder) if folder is not None else Path(tempfile.mkdtemp(prefix="har-live-"))
    return write_synthetic_dataset(
        "ech", where / "sim_ech", seed=seed, runs_per_operator=runs_per_operator, scale=scale
    )


def quick_model(
    ds: Dataset,
    model: str = "lstm3s",
    features: str = "all",
    *,
    epochs: int = 5,
    exclude: Sequence[str] = (),
    threads: int | None = 1,
    seed: int = 0,
) -> FramewisePredictor:
    """`model` on `features`, trained for `epochs` on every recording of `ds` except `exclude` (the
    one to replay), without validation and not logged: a demo model when no logged one is given."""
    unknown = [r for r in exclude if r not in ds.recordings]
    if unknown:
        raise LiveError(f"{ds.path}: no recording {unknown}; it has {ds.recording_ids}")
    train_ids = [r for r in ds.recording_ids if r not in set(exclude)]
    if not train_ids:
        raise LiveError(f"{ds.path}: no recording left to train on after leaving out {list(exclude)}")
    unlabelled = [r for r in train_ids if ds.recordings[r].table["label"].isna().any()]
    if unlabelled:
        raise LiveError(
            f"{ds.path}: recordings {unlabelled} have unlabelled frames, so a quick model cannot be "
            f"trained on them; give a logged model (model_uri) or a labelled dataset"
        )
    groups = ds.feature_groups(features)
    columns = [c for cols in groups.values() for c in cols]
    train = [(ds.recordings[r].matrix(columns), ds.recordings[r].label_ids(ds.classes)) for r in train_ids]
    hparams = {"epochs": int(epochs)} | ({"threads": int(threads)} if threads else {})
    clf = build_classifier(
        model, len(ds.classes), group_slices(groups), hparams, seed=seed, class_names=ds.classes, feature_names=columns
    )
    clf.fit(train, [], progress=False)
    return clf.predictor


def live_figure(messages: Sequence[dict], source: FeatureReplaySource, title: str | None = None) -> Figure | None:
    """The probabilities of a run's prediction messages over stream time, with the replayed
    recording's true label (its argmax when the recording is unlabelled); None below 2 predictions."""
    classes = source.classes
    a = prediction_arrays(messages, classes)
    if len(a["frame"]) < 2:
        return None
    truth, label = source.labels_at(a["frame"]), "true label"
    if truth is None:
        truth, label = [classes[k] for k in a["proba"].argmax(1)], "argmax (no labels)"
    title = title or f"{source.recording_id} live"
    return figures.probabilities_figure(a["proba"], truth, classes, f"{title} — black: {label}", time=a["stream_time"])


@dataclass
class LiveRun:
    """What `run_live_plotted` returns: the summary, every message, and the replayed source."""

    summary: LiveSummary
    messages: list[dict]
    source: FeatureReplaySource

    def figure(self, title: str | None = None) -> Figure | None:
        return live_figure(self.messages, self.source, title)

    def headline(self) -> str:
        """Predictions, gap messages and latency in one line."""
        n = len(prediction_arrays(self.messages, self.source.classes)["frame"])
        lat = self.summary.latency_ms
        return (
            f"{n} predictions, {self.summary.gap_messages} gap messages; latency p50 "
            f"{lat.get('p50', float('nan')):.2f} ms, p99 {lat.get('p99', float('nan')):.2f} ms"
        )


def run_live_plotted(
    source: FeatureReplaySource,
    model: Any,
    options: LiveOptions | None = None,
    *,
    publish: bool | PredictionPublisher = True,
    on_plot: Callable[[Figure], Any] | None = None,
    plot_every: float = 1.0,
    title: str | None = None,
) -> LiveRun:
    """`run_live(source, model, options, publish=publish)` in a worker thread, `on_plot(figure)` every
    `plot_every` seconds here and once more at the end with every message (it collects them itself).

    An error of the run is re-raised here. Interrupting this thread (Ctrl-C, a notebook's interrupt)
    closes the source, so the run ends at the next frame with `summary.interrupted` set.
    """
    if not plot_every > 0:
        raise LiveError(f"plot_every must be > 0 seconds, got {plot_every!r}")
    messages: list[dict] = []
    outcome: dict[str, Any] = {}

    def work() -> None:
        try:
            outcome["summary"] = run_live(source, model, options, publish=publish, on_message=messages.append)
        except BaseException as e:  # re-raised below, in the caller's thread
            outcome["error"] = e

    def redraw() -> None:
        if on_plot is not None:
            fig = live_figure(messages[: len(messages)], source, title)  # a snapshot: the worker appends
            if fig is not None:
                on_plot(fig)

    worker = threading.Thread(target=work, name="har-live-run", daemon=True)
    worker.start()
    interrupted = False
    try:
        while worker.is_alive():
            worker.join(plot_every)
            if worker.is_alive():
                redraw()
    except KeyboardInterrupt:
        interrupted = True
        source.close()
        worker.join()
    if "error" in outcome:
        raise outcome["error"]
    summary = outcome["summary"]
    summary.interrupted = summary.interrupted or interrupted
    redraw()
    return LiveRun(summary=summary, messages=messages, source=source)

"""Replaying a dataset recording's feature rows as if a camera delivered them: `FeatureReplaySource`
makes the whole live path runnable and testable without a camera."""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture.sources import Pacer  # the one pacing rule of every replayed source (sources.PlaybackSource's)
from ..core.dataset import Dataset, read_dataset
from .options import LiveError


@dataclass
class FeatureFrame:
    """One frame's raw features as a FeatureReplaySource delivers them."""

    index: int  # the recording's frame number
    time: float  # seconds since the replay's first frame
    features: np.ndarray  # (F,) float32 in the source's `columns` order, NaN = missing


class FeatureReplaySource:
    """A dataset recording's feature rows, replayed like a camera: at its fps x `speed` when
    `realtime`, else as fast as they are read.

    In realtime, each row waits for its timestamp and, as a camera with a one-frame buffer does, a
    row whose deadline (timestamp + one period) passed before it was asked for is dropped and
    counted in `dropped` (the pacing of sources.PlaybackSource). `labels` are the true labels of the
    replayed frames (for plots); `fps`, `task`, `recording_id` come from the dataset.
    """

    def __init__(
        self,
        dataset: str | Path | Dataset,
        recording: str | None = None,
        *,
        realtime: bool = True,
        speed: float = 1.0,
        start: int = 0,
        stop: int | None = None,
    ):
        ds = dataset if isinstance(dataset, Dataset) else read_dataset(dataset, require_labels=False)
        where = ds.path or "dataset"
        rid = recording if recording is not None else ds.recording_ids[0]
        if rid not in ds.recordings:
            raise LiveError(f"{where}: no recording {rid!r}; it has {ds.recording_ids}")
        if not speed > 0:
            raise LiveError(f"speed must be > 0, got {speed!r}")
        rec = ds.recordings[rid]
        self.columns = list(ds.manifest.feature_columns)
        rows = slice(int(start), None if stop is None else int(stop))
        self._X = rec.matrix(self.columns)[rows]
        if len(self._X) == 0:
            raise LiveError(f"{where}: recording {rid!r} has no frames in [{start}, {stop})")
        self.frames = rec.frames[rows].astype(np.int64)
        self.times = rec.table["time"].to_numpy(dtype=float)[rows]
        self.labels = rec.table["label"].to_numpy(dtype=object)[rows]
        self.fps = float(ds.manifest.fps)
        self.nominal_fps = self.fps
        self.task, self.classes, self.recording_id = ds.task, list(ds.classes), rid
        self.realtime, self.speed = bool(realtime), float(speed)
        self.spec = f"replay:{where}#{rid}"
        self._pacer = None
        self._closed = threading.Event()

    def __len__(self) -> int:
        return len(self._X)

    @property
    def dropped(self) -> int:
        return self._pacer.dropped if self._pacer is not None else 0

    def __iter__(self) -> Iterator[FeatureFrame]:
        self._closed.clear()
        self._pacer = Pacer(1.0 / self.fps, self.speed) if self.realtime else None
        t0 = float(self.times[0])
        for i in range(len(self._X)):
            if self._closed.is_set():
                return
            t = float(self.times[i]) - t0
            if self._pacer is None or self._pacer.admit(t):
                yield FeatureFrame(index=int(self.frames[i]), time=t, features=self._X[i].copy())

    def close(self) -> None:
        self._closed.set()

    def labels_at(self, frames: Sequence[int]) -> np.ndarray | None:
        """True labels of the given frame numbers (object array), None when the recording is unlabelled."""
        if any(label is None for label in self.labels):
            return None
        frames = np.asarray(frames, dtype=np.int64)
        pos = np.searchsorted(self.frames, frames)
        if ((pos >= len(self.frames)) | (self.frames[np.minimum(pos, len(self.frames) - 1)] != frames)).any():
            raise LiveError(f"frames {list(frames)[:5]} ... are not all frames of recording {self.recording_id!r}")
        return self.labels[pos]


def prediction_arrays(messages: Sequence[dict], classes: Sequence[str]) -> dict[str, np.ndarray]:
    """The prediction messages of a run (gap messages left out) as arrays: frame, stream_time,
    proba (n, C) in `classes` order, latency_ms — for plots and checks."""
    preds = [m for m in messages if not m["gap"]]
    return {
        "frame": np.array([m["frame"] for m in preds], dtype=np.int64),
        "stream_time": np.array([m["stream_time"] for m in preds], dtype=float),
        "proba": np.array([[m["probabilities"][c] for c in classes] for m in preds], dtype=float).reshape(
            -1, len(classes)
        ),
        "latency_ms": np.array([m["latency_ms"] for m in preds], dtype=float),
    }

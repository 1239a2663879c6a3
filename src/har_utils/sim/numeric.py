"""Small numeric helpers the simulator's parts share: unit vectors, a logistic, and the two noise
processes (AR(1) drift, bursts of events) of its motion, sensors and realistic edits."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _ar1(rng: np.random.Generator, n: int, shape: tuple, sd: float, corr: float) -> np.ndarray:
    """Stationary AR(1) noise of standard deviation ``sd`` and lag-1 correlation ``corr`` along axis 0."""
    e = rng.standard_normal((n,) + tuple(shape)) * sd * math.sqrt(1.0 - corr**2)
    e[0] /= math.sqrt(1.0 - corr**2)
    return lfilter([1.0], [1.0, -corr], e, axis=0)


def _bursts(rng: np.random.Generator, n: int, shape: tuple, rate, mean_frames: float) -> np.ndarray:
    """Boolean (n, *shape): events start with probability ``rate`` per frame and last a geometric
    number of frames with mean ``mean_frames`` (sensor dropouts come in runs, not single frames)."""
    starts = rng.random((n,) + tuple(shape)) < rate
    lengths = rng.geometric(1.0 / max(float(mean_frames), 1.0), size=starts.shape)
    delta = np.zeros((n + 1,) + tuple(shape), dtype=np.int32)
    idx = np.nonzero(starts)
    np.add.at(delta, idx, 1)
    np.add.at(delta, (np.minimum(idx[0] + lengths[idx], n),) + idx[1:], -1)
    return np.cumsum(delta[:-1], axis=0) > 0


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))

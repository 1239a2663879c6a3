"""Sliding windows over a recording, one window per frame.

The thesis (Algorithm 1, §5.4) copies every window out of the feature matrix in a
per-frame Python loop. As printed, its outer loop runs i < T - w - 1 and gathers
features[i + j + stepsize] (stepsize 1), so a recording of T frames gives T - w - 1
windows, the first one starting at frame 1: frame 0 and the last frames never get a
prediction of their own. Here:

* Windows are end-aligned by default (`align="end"`): window t covers frames
  t-w+1 .. t, so every model predicts every frame, all models are scored on the same
  frames, and a live system can compute it as soon as frame t arrives.
* Offline only, `align="center"`: the window scored on frame t is centred on it,
  frames t-w+1+L .. t+L with L = (w-1)//2 frames of look-ahead (its middle frame,
  index w//2, is t). The end of a recording repeats its last frame L times. It needs
  future frames, so live use refuses it.
* Documented choice for the start of a recording: the first w-1 frames get a window
  whose earliest entries repeat frame 0 (edge padding, `pad_start`). This is the
  only input a live system has at start-up, unlike zero padding it stays inside the
  feature distribution, and it never borrows frames from another recording.
* Windows are strided views (`numpy.lib.stride_tricks.sliding_window_view`), never
  copies; `WindowIndex` keeps one view over all training recordings and gathers a
  batch by fancy indexing, so memory stays O(frames), not O(frames x window).
* Window label (`window_labels`, the training target), `rule`:
  - ``last`` (default): the label of the window's end frame, which is the frame an
    end-aligned window is scored on. Train and score on the same frame.
  - ``middle``: the label of the window's middle frame (index w//2), the frame a
    centre-aligned window is scored on.
  - ``majority``: the thesis's rule (§5.4.2), the most frequent frame label in the
    window (cumulative one-hot sums, no loop); ties go to the most recent of the
    tied labels. It describes the window's middle, so for end-aligned windows the
    target trails the scored frame by about w/2 frames (measured cost in README,
    "Metrics"). Kept for reproducing the thesis.

`loop_windows` is Algorithm 1's per-frame loop kept on purpose (copies) as the
baseline for the benchmark and for a test that both give the same windows; it makes
end-aligned, start-padded windows like the rest of this module, not T - w - 1 of them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

LABEL_RULES = ("last", "middle", "majority")
ALIGNS = ("end", "center")


def lookahead(w: int, align: str = "end") -> int:
    """Future frames a window of size w scored on frame t needs: 0 (end) or (w-1)//2 (center)."""
    w = _check_window(w)
    if align not in ALIGNS:
        raise ValueError(f"unknown alignment {align!r}; choose one of {list(ALIGNS)}")
    return 0 if align == "end" else (w - 1) // 2


def pad_end(X: np.ndarray, n: int) -> np.ndarray:
    """X with its last frame repeated n times behind: (T + n, ...)."""
    X = np.asarray(X)
    if n == 0:
        return X
    return np.concatenate([X, np.repeat(X[-1:], n, axis=0)], axis=0)


def _check_window(w: int) -> int:
    if isinstance(w, bool) or not isinstance(w, (int, np.integer)) or w < 1:
        raise ValueError(f"window size must be a positive integer, got {w!r}")
    return int(w)


def pad_start(X: np.ndarray, w: int) -> np.ndarray:
    """X with its first frame repeated w-1 times in front: (T + w - 1, ...)."""
    w = _check_window(w)
    X = np.asarray(X)
    if X.ndim == 0 or len(X) == 0:
        raise ValueError(f"cannot window an empty recording (shape {X.shape})")
    if w == 1:
        return X
    return np.concatenate([np.repeat(X[:1], w - 1, axis=0), X], axis=0)


def end_aligned_windows(X: np.ndarray, w: int, align: str = "end") -> np.ndarray:
    """Read-only view (T, w, F): window t holds frames t-w+1 .. t (start edge-padded).

    align="center": window t holds frames t-w+1+L .. t+L (L = lookahead), the end
    edge-padded too. The view shares memory with the padded copy of X, so it costs
    (T + w - 1) x F, whatever w is. Copy a slice (`np.array(V[a:b])`) before writing to it.
    """
    X = np.asarray(X)
    if X.ndim != 2:
        raise ValueError(f"expected a (frames, features) matrix, got shape {X.shape}")
    L = lookahead(w, align)
    padded = pad_end(pad_start(X, w), L)
    # sliding_window_view puts the window axis last: (T, F, w) -> (T, w, F), still a view.
    return sliding_window_view(padded, w, axis=0).transpose(0, 2, 1)[L:]


def window_labels(y: np.ndarray, w: int, n_classes: int, rule: str = "last", align: str = "end") -> np.ndarray:
    """(T,) training label of the window scored on each frame (rules: module docstring).

    rule="majority": the most frequent frame label in the window (thesis §5.4.2); a tie
    goes to the tied label seen most recently. rule="last": the window's end frame's
    label; rule="middle": its middle frame's (index w//2). The window is the one
    `end_aligned_windows(X, w, align)` gives for that frame, padding included.
    """
    w = _check_window(w)
    if rule not in LABEL_RULES:
        raise ValueError(f"unknown label rule {rule!r}; choose one of {list(LABEL_RULES)}")
    y = _check_labels(y, n_classes)
    L = lookahead(w, align)
    T = len(y)
    if L:
        # the window scored on t is the end-aligned window ending on t+L of the end-padded labels
        return window_labels(pad_end(y, L), w, n_classes, rule, "end")[L:]
    if rule == "last" or w == 1:
        return y.copy()
    if rule == "middle":
        # end frame t, middle frame t - (w-1) + w//2, frame 0 standing in for the start padding
        return y[np.maximum(np.arange(T) - (w - 1) + w // 2, 0)].copy()
    yp = pad_start(y, w)  # (T + w - 1,)
    onehot = np.zeros((len(yp), n_classes), dtype=np.int32)
    onehot[np.arange(len(yp)), yp] = 1
    cum = np.concatenate([np.zeros((1, n_classes), np.int32), np.cumsum(onehot, axis=0, dtype=np.int32)])
    counts = cum[w : w + T] - cum[:T]  # window t = padded rows t .. t+w-1
    # Position of each class's latest occurrence up to the window's end (-1 = never).
    seen = np.where(onehot.astype(bool), np.arange(len(yp))[:, None], -1)
    latest = np.maximum.accumulate(seen, axis=0)[w - 1 :]  # (T, C), row t = padded row t+w-1
    # Lexicographic argmax: count first, recency breaks ties (latest < len(yp) always).
    key: np.ndarray = counts.astype(np.int64) * (len(yp) + 1) + latest
    return np.asarray(np.argmax(key, axis=1), dtype=np.int64)


def _check_labels(y: np.ndarray, n_classes: int, name: str = "labels") -> np.ndarray:
    y = np.asarray(y)
    if y.ndim != 1 or len(y) == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D array of class indices, got shape {y.shape}")
    if not np.issubdtype(y.dtype, np.integer):
        raise ValueError(f"{name}: class indices must be integers, got dtype {y.dtype}")
    bad = (y < 0) | (y >= n_classes)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}: label {int(y[i])} at frame {i} is outside [0, {n_classes})")
    return y.astype(np.int64, copy=False)


class WindowIndex:
    """End-aligned windows of several recordings behind one strided view.

    The padded recordings are concatenated into `data` ((sum T_i + w - 1), F) and
    `view` is its sliding-window view; `rows[k]` is the view row of the k-th real
    frame (recordings in order), so a window never crosses into another recording:
    each recording brings its own w-1 padding rows. `index[batch]` gathers only that
    batch, a (B, w, F) copy.
    """

    def __init__(self, recordings: Sequence[np.ndarray], w: int, align: str = "end"):
        self.w = _check_window(w)
        self.align = align
        L = lookahead(self.w, align)
        if len(recordings) == 0:
            raise ValueError("WindowIndex needs at least one recording")
        mats = [np.asarray(X) for X in recordings]
        for i, X in enumerate(mats):
            if X.ndim != 2 or len(X) == 0:
                raise ValueError(f"recording {i}: expected a non-empty (frames, features) matrix, got shape {X.shape}")
            if X.shape[1] != mats[0].shape[1]:
                raise ValueError(f"recording {i} has {X.shape[1]} features, recording 0 has {mats[0].shape[1]}")
        lengths = np.array([len(X) for X in mats], dtype=np.int64)
        padded_lengths = lengths + self.w - 1 + L
        offsets = np.concatenate([[0], np.cumsum(padded_lengths)[:-1]])
        self.data: np.ndarray = np.concatenate([pad_end(pad_start(X, self.w), L) for X in mats], axis=0)
        self.view: np.ndarray = sliding_window_view(self.data, self.w, axis=0).transpose(0, 2, 1)
        # Window starting at offset_i + t ends on padded row offset_i + t + w - 1 = real frame t;
        # centred, the window scored on frame t is the one ending on frame t + L.
        self.recording = np.repeat(np.arange(len(mats)), lengths)
        self.frame = np.arange(lengths.sum()) - np.repeat(np.cumsum(lengths) - lengths, lengths)
        self.rows = np.repeat(offsets, lengths) + self.frame + L
        self.lengths = lengths

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def n_features(self) -> int:
        return int(self.data.shape[1])

    def __getitem__(self, idx: int | slice | np.ndarray) -> np.ndarray:
        """Windows of the given frame positions (0 .. len-1): (B, w, F) copy, or (w, F) view for an int."""
        return np.asarray(self.view[self.rows[idx]])  # asarray: no copy, only the type numpy's stubs lose

    def labels(self, ys: Sequence[np.ndarray], n_classes: int, rule: str = "last") -> np.ndarray:
        """Window labels of all frames in index order (`window_labels` per recording)."""
        if len(ys) != len(self.lengths):
            raise ValueError(f"got labels for {len(ys)} recordings, the index holds {len(self.lengths)}")
        out = []
        for i, (y, n) in enumerate(zip(ys, self.lengths)):
            if len(y) != n:
                raise ValueError(f"recording {i}: {len(y)} labels for {n} frames")
            out.append(window_labels(y, self.w, n_classes, rule, self.align))
        return np.concatenate(out)


def loop_windows(X: np.ndarray, w: int) -> np.ndarray:
    """The thesis's Algorithm 1 (per-frame Python loop, every window copied), end-aligned.

    Deliberately naive: only the benchmark and the equality test use it.
    """
    X = np.asarray(X)
    padded = pad_start(X, w)
    windows = []
    for i in range(len(X)):
        window = []
        for j in range(w):
            window.append(padded[i + j].copy())
        windows.append(window)
    return np.array(windows, dtype=X.dtype)

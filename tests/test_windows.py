"""End-aligned sliding windows, window labels and the multi-recording WindowIndex."""

from collections import Counter

import numpy as np
import pytest

from har_utils.core.windows import WindowIndex, end_aligned_windows, loop_windows, pad_start, window_labels


def frames(T: int, F: int = 3, offset: float = 0.0) -> np.ndarray:
    # Row t holds t (+ column index / 10), so a window's content names its frames.
    return (offset + np.arange(T)[:, None] + np.arange(F)[None, :] / 10).astype(np.float32)


def test_pad_start_repeats_first_frame():
    X = frames(5)
    P = pad_start(X, 4)
    assert P.shape == (8, 3)
    np.testing.assert_array_equal(P[:3], np.repeat(X[:1], 3, axis=0))
    np.testing.assert_array_equal(P[3:], X)
    assert pad_start(X, 1) is X


@pytest.mark.parametrize("bad", [0, -2, 2.5, True])
def test_pad_start_rejects_bad_window(bad):
    with pytest.raises(ValueError, match="window size"):
        pad_start(frames(3), bad)


def test_empty_recording_is_refused():
    with pytest.raises(ValueError, match="empty"):
        end_aligned_windows(np.zeros((0, 3), np.float32), 3)


@pytest.mark.parametrize("T,w", [(10, 1), (10, 3), (10, 10), (4, 7)])
def test_window_t_ends_on_frame_t_and_start_is_padded(T, w):
    X = frames(T)
    V = end_aligned_windows(X, w)
    assert V.shape == (T, w, 3)
    for t in range(T):
        expected = [X[max(0, t - w + 1 + k)] for k in range(w)]
        np.testing.assert_array_equal(V[t], expected)
    np.testing.assert_array_equal(V[:, -1], X)  # window t ends on frame t


def test_windows_are_a_view_not_a_copy():
    X = frames(1000, 59)
    V = end_aligned_windows(X, 15)
    assert np.shares_memory(V[0], V[1])  # overlapping windows share their frames
    assert not V.flags.writeable
    assert V.base is not None
    assert V.strides[0] == X.strides[0]  # one frame further per window, no copy
    copy = np.array(V)
    assert not np.shares_memory(copy[0], copy[1])


def test_loop_windows_equals_strided_windows():
    rng = np.random.default_rng(1)
    for T, w in [(50, 3), (50, 12), (6, 25)]:
        X = rng.normal(size=(T, 5)).astype(np.float32)
        np.testing.assert_array_equal(loop_windows(X, w), end_aligned_windows(X, w))


def reference_majority(y, w):
    """Plain-Python reading of the rule: most frequent; ties -> the tied label seen last."""
    out = []
    for t in range(len(y)):
        win = [y[max(0, t - w + 1 + k)] for k in range(w)]
        counts = Counter(win)
        top = max(counts.values())
        tied = {c for c, n in counts.items() if n == top}
        out.append(next(c for c in reversed(win) if c in tied))
    return np.array(out)


def test_majority_labels_hand_checked():
    y = np.array([0, 0, 1, 1, 1, 2])
    np.testing.assert_array_equal(window_labels(y, 3, 3, rule="majority"), [0, 0, 0, 1, 1, 1])
    # w=2: every mixed window is a 1:1 tie, which the end frame's label wins.
    np.testing.assert_array_equal(window_labels(np.array([0, 1, 1, 2]), 2, 3, rule="majority"), [0, 1, 1, 2])
    # A tie the end frame is not part of: [0, 0, 1, 1, 2] -> 1, the more recent of 0 and 1.
    assert window_labels(np.array([0, 0, 1, 1, 2]), 5, 3, rule="majority")[-1] == 1


def test_majority_labels_match_reference_on_random_labels():
    rng = np.random.default_rng(7)
    for w in (2, 3, 4, 7, 12):
        y = rng.integers(0, 4, size=300)
        np.testing.assert_array_equal(window_labels(y, w, 4, rule="majority"), reference_majority(list(y), w))
    # Segment-like labels (the realistic case) and a window longer than the recording.
    y = np.repeat([3, 1, 0, 2], [5, 2, 9, 1])
    np.testing.assert_array_equal(window_labels(y, 25, 4, rule="majority"), reference_majority(list(y), 25))


def test_last_rule_and_bad_labels():
    y = np.array([2, 0, 1, 1])
    np.testing.assert_array_equal(window_labels(y, 3, 3, rule="last"), y)
    with pytest.raises(ValueError, match="unknown label rule"):
        window_labels(y, 3, 3, rule="mode")
    with pytest.raises(ValueError, match="label 3 at frame 2"):
        window_labels(np.array([0, 1, 3]), 2, 3)
    with pytest.raises(ValueError, match="integers"):
        window_labels(np.array([0.0, 1.0]), 2, 3)


def test_window_index_never_crosses_recordings():
    lengths = [7, 2, 12]
    w = 5
    recs = [frames(T, 2, offset=100 * i) for i, T in enumerate(lengths)]
    index = WindowIndex(recs, w)
    assert len(index) == sum(lengths)
    np.testing.assert_array_equal(index.recording, np.repeat([0, 1, 2], lengths))
    np.testing.assert_array_equal(index.frame, np.concatenate([np.arange(T) for T in lengths]))
    all_windows = index[np.arange(len(index))]
    assert all_windows.shape == (sum(lengths), w, 2)
    # Every value of a window comes from its own recording (offset 100 * i) ...
    owner = (all_windows[..., 0] // 100).astype(int)
    assert (owner == index.recording[:, None]).all()
    # ... and equals that recording's own end-aligned window.
    for k in range(len(index)):
        r, t = index.recording[k], index.frame[k]
        np.testing.assert_array_equal(index[k], end_aligned_windows(recs[r], w)[t])


def test_window_index_gathers_only_the_batch():
    recs = [frames(400, 59), frames(300, 59, offset=1000)]
    index = WindowIndex(recs, 12)
    assert index.data.nbytes == (700 + 2 * 11) * 59 * 4  # padded frames only, not frames x window
    assert np.shares_memory(index.view, index.data)
    batch = index[np.array([0, 399, 400, 699])]
    assert batch.shape == (4, 12, 59)
    assert not np.shares_memory(batch, index.data)
    np.testing.assert_array_equal(batch[2], np.repeat(recs[1][:1], 12, axis=0))  # start of recording 1


def test_window_index_labels_and_errors():
    ys = [np.array([0, 0, 1, 1]), np.array([2, 2, 1])]
    index = WindowIndex([frames(4), frames(3)], 3)
    np.testing.assert_array_equal(index.labels(ys, 3), np.concatenate([window_labels(y, 3, 3) for y in ys]))
    with pytest.raises(ValueError, match="recording 1: 2 labels for 3 frames"):
        index.labels([ys[0], ys[1][:2]], 3)
    with pytest.raises(ValueError, match="recording 1 has 2 features"):
        WindowIndex([frames(4, 3), frames(4, 2)], 3)
    with pytest.raises(ValueError, match="at least one recording"):
        WindowIndex([], 3)


def test_default_rule_is_the_scored_frames_label():
    y = np.repeat([0, 1, 2], [6, 2, 5])
    np.testing.assert_array_equal(window_labels(y, 7, 3), y)  # end-aligned: the end frame's label
    # the thesis's majority target trails the scored frame: here it never says 1 on frames 6..7
    assert (window_labels(y, 7, 3, rule="majority")[6:8] == 0).all()


def test_middle_rule_is_the_windows_middle_frame():
    rng = np.random.default_rng(3)
    y = rng.integers(0, 4, size=60)
    for w in (1, 2, 3, 4, 12):
        padded = np.concatenate([np.repeat(y[:1], w - 1), y])  # start padding as the windows have it
        expect = [padded[t : t + w][w // 2] for t in range(len(y))]  # window ending on t, its middle entry
        np.testing.assert_array_equal(window_labels(y, w, 4, rule="middle"), expect)


@pytest.mark.parametrize("w", [1, 2, 3, 6, 7])
def test_centre_aligned_windows_are_centred_on_the_scored_frame(w):
    X = frames(9, 2)
    V = end_aligned_windows(X, w, align="center")
    L = (w - 1) // 2
    assert V.shape == (9, w, 2) and not V.flags.writeable
    padded = np.concatenate([np.repeat(X[:1], w - 1 - L, axis=0), X, np.repeat(X[-1:], L, axis=0)])
    for t in range(9):
        np.testing.assert_array_equal(V[t], padded[t : t + w])
        np.testing.assert_array_equal(V[t][w // 2], X[t])  # its middle entry is frame t
    y = np.array([0, 0, 1, 1, 1, 2, 2, 2, 2])
    np.testing.assert_array_equal(window_labels(y, w, 3, rule="middle", align="center"), y)
    ys = [y, y[:5]]
    index = WindowIndex([X, X[:5]], w, align="center")
    for k in range(len(index)):
        r, t = index.recording[k], index.frame[k]
        np.testing.assert_array_equal(index[k], end_aligned_windows([X, X[:5]][r], w, align="center")[t])
    np.testing.assert_array_equal(
        index.labels(ys, 3, "majority"), np.concatenate([window_labels(v, w, 3, "majority", "center") for v in ys])
    )
    with pytest.raises(ValueError, match="unknown alignment 'middle'"):
        end_aligned_windows(X, w, align="middle")

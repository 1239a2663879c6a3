"""Task-order decoding: turn per-frame class probabilities into a label sequence the task allows.

An assembly task goes through a known order of actions (its `sequence` of class ids).
A frame classifier ignores that order, so its argmax flickers between neighbouring
classes and sometimes jumps backwards. Decoding finds the label sequence that
maximises ``sum_t log p_t(label_t)`` among the sequences the task graph can produce
(a hidden semi-Markov model with hard constraints: every allowed transition costs
the same, forbidden ones are impossible, every segment lasts at least its class's
minimum duration). Probabilities are floored at `eps` before the log, so one frame
can cost at most ``-log(eps)`` whatever the model says: an over-confident model
(probabilities like 1e-30 on the true class) otherwise vetoes the right path. On the
real stand/walk/squat/wave poses a Gaussian naive Bayes decoded to 55 % of frames
with eps=1e-8 and to 100 % with eps=1e-4 (argmax: 78 %); calibrated models (logistic
regression, softmax networks) are insensitive to it.

The graph (`TaskGraph`), exactly. Let ``s_0 .. s_{K-1}`` be the sequence and
``u`` the number of positions skipped so far (``0 <= u <= slack``). Nodes:

- ``step(k, u)``    position ``k`` of the sequence, class ``s_k``.
- ``extra(k, c, u)`` an interruption of position ``k`` by a repeatable class
  ``c != s_k`` (a second handover because a piece was dropped).
- ``resume(k, u)``  position ``k`` continued after its interruption, class ``s_k``.

Edges (each node also stays in itself, frame after frame):

- ``step(k, u)``   -> ``step(m, u + m - k - 1)`` for every ``m > k`` within the skip
  budget (``m = k + 1`` is the plain next action; larger ``m`` skips actions).
- ``step(k, u)``   -> ``extra(k, c, u)`` for every repeatable ``c != s_k``.
- ``extra(k, c, u)`` -> ``resume(k, u)``, or straight on to ``step(m, ...)`` as above
  but only where ``s_m != c`` (otherwise the extra visit would merge into the next
  action and be indistinguishable from not having it).
- ``resume(k, u)`` -> ``step(m, ...)`` as from ``step(k, u)``; a position is
  interrupted at most once, which keeps the graph acyclic apart from self-loops.

So with ``repeatable={handover}`` the labels ``rollers, handover, rollers`` (dropped
roller) and ``bumper, handover, anti_opening`` (an extra handover where the
sequence has none) are both allowed; ``slack=1`` additionally lets one action be
missing anywhere in the run (including the first or the last one).

Start states (``require_start=True``): ``step(j, j)`` for ``j <= slack``, i.e. the
first action, or a later one with the skipped actions counted. With
``require_start=False`` the recording may begin anywhere (any node, any frame of
its duration) - for recordings cut out of a longer stream.
End states (``require_end=True``): ``step`` or ``resume`` of position ``K-1-j`` with
``u + j <= slack``, its minimum duration complete. ``require_end=False`` lets the
path stop anywhere (a truncated recording). The online decoder cannot know when
a stream ends, so it uses the end states only in `OnlineDecoder.flush`.

Minimum durations are exact: a node of class ``c`` is expanded into a chain of
``min_duration[c]`` sub-states; only the last one loops on itself and has the
outgoing edges. The Viterbi recursion is vectorised over states through a padded
predecessor table, so one frame costs O(edges) numpy work and the only Python
loops run over frames.

Online decoding (`OnlineDecoder`) is fixed-lag smoothing that never contradicts
itself: the label emitted for frame ``t - lag`` is read off the best path, at frame
``t``, among the paths whose labels agree with every label already emitted. The
constraint is on labels, not states, because one label can belong to several nodes
(a handover as the next step or as an extra visit) and committing to one of them
would decide an interpretation the data has not decided yet. The decoder keeps the
label-constrained scores of the last emitted frame (updated in O(edges) per frame)
and re-runs the last ``lag + 1`` frames from them, so a frame costs
O((lag + 1) x edges): about 0.4 ms at lag 26 (2 s at 13 fps) on the 250-state ECH
graph with slack 1. Before anything is emitted the recursion is the offline one,
which makes the output for ``lag >= T`` identical to `viterbi_decode`.
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from ..core.tasks import load_task, task_file

# Probabilities may exceed 1 by float rounding of a softmax; anything beyond this is not a probability.
_PROBA_TOLERANCE = 1e-6

STEP, EXTRA, RESUME = "step", "extra", "resume"


class Node(NamedTuple):
    """One node of the task graph before duration expansion."""

    kind: str  # STEP, EXTRA or RESUME
    position: int  # index into the sequence
    cls: int  # class id the node emits
    skipped: int  # sequence positions skipped before reaching this node


class TaskGraph:
    """Left-to-right state graph of a task's action order (see the module docstring for the exact rules).

    `sequence` lists class indices in task order; `n_classes` is the number of
    probability columns the decoder will receive (classes outside the sequence are
    never output unless repeatable). `min_duration` is an int for every class, a
    {class: frames} dict (others default to 1) or a length-`n_classes` array.
    """

    def __init__(
        self,
        sequence: Sequence[int],
        n_classes: int,
        *,
        min_duration: int | Mapping[int, int] | Sequence[int] | np.ndarray = 1,
        repeatable: Sequence[int] | set[int] | frozenset[int] = (),
        slack: int = 0,
        require_start: bool = True,
        require_end: bool = True,
    ) -> None:
        self.n_classes = _positive_int(n_classes, "n_classes")
        self.sequence = tuple(_class_index(c, self.n_classes, f"sequence[{i}]") for i, c in enumerate(sequence))
        if not self.sequence:
            raise ValueError("sequence is empty: a task needs at least one action")
        self.min_duration = _min_durations(min_duration, self.n_classes)
        self.repeatable = frozenset(_class_index(c, self.n_classes, "repeatable") for c in repeatable)
        if isinstance(slack, bool) or not isinstance(slack, (int, np.integer)) or not 0 <= slack < len(self.sequence):
            raise ValueError(
                f"slack must be an int in [0, {len(self.sequence) - 1}] (positions that may be skipped), got {slack!r}"
            )
        self.slack = int(slack)
        self.require_start = bool(require_start)
        self.require_end = bool(require_end)
        self._build()

    @classmethod
    def from_task(
        cls, task: Mapping[str, Any], classes: Sequence[str] | None = None, *, source: str = "task", **options: Any
    ) -> TaskGraph:
        """Build from a task description {classes: [names], sequence: [names or indices]}.

        `classes` is the class order of the probability columns (default: the task's
        own). `min_duration` (dict form) and `repeatable` in `options` may use class
        names. `source` (e.g. the YAML path) prefixes error messages.
        """
        for key in ("classes", "sequence"):
            if key not in task:
                raise ValueError(f"{source}: missing key {key!r} (a task needs 'classes' and 'sequence')")
        task_classes = list(task["classes"])
        classes = task_classes if classes is None else list(classes)
        unknown = [c for c in task_classes if c not in classes]
        if unknown:
            raise ValueError(f"{source}: task classes {unknown} are not among the model's classes {classes}")
        index = {name: i for i, name in enumerate(classes)}

        def to_index(item: Any, where: str) -> int:
            if isinstance(item, str):
                if item not in index:
                    raise ValueError(f"{source}: {where} {item!r} is not one of the classes {classes}")
                return index[item]
            return _class_index(item, len(classes), f"{source}: {where}")

        sequence = [to_index(c, f"sequence[{i}]") for i, c in enumerate(task["sequence"])]
        if "repeatable" in options:
            options["repeatable"] = [to_index(c, "repeatable") for c in options["repeatable"]]
        if isinstance(options.get("min_duration"), Mapping):
            options["min_duration"] = {to_index(c, "min_duration key"): d for c, d in options["min_duration"].items()}
        try:
            return cls(sequence, len(classes), **options)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from err

    # ---- construction -------------------------------------------------------------------------

    def _build(self) -> None:
        seq, K, slack = self.sequence, len(self.sequence), self.slack
        nodes: list[Node] = []
        node_id: dict[tuple[Any, ...], int] = {}

        def add(key: tuple[Any, ...], node: Node) -> None:
            node_id[key] = len(nodes)
            nodes.append(node)

        detour_classes = {k: sorted(c for c in self.repeatable if c != seq[k]) for k in range(K)}
        for u in range(slack + 1):
            for k in range(K):
                add((STEP, k, u), Node(STEP, k, seq[k], u))
                for c in detour_classes[k]:
                    add((EXTRA, k, c, u), Node(EXTRA, k, c, u))
                if detour_classes[k]:
                    add((RESUME, k, u), Node(RESUME, k, seq[k], u))

        def onward(k: int, u: int, exclude: int | None = None) -> list[int]:
            out = []
            for m in range(k + 1, min(K, k + 1 + slack - u + 1)):
                if exclude is None or seq[m] != exclude:
                    out.append(node_id[(STEP, m, u + m - k - 1)])
            return out

        edges: list[tuple[int, int]] = []
        for key, n in node_id.items():
            kind, k, u = key[0], key[1], key[-1]
            if kind == EXTRA:
                targets = [node_id[(RESUME, k, u)]] + onward(k, u, exclude=key[2])
            else:
                targets = onward(k, u)
                if kind == STEP:
                    targets += [node_id[(EXTRA, k, c, u)] for c in detour_classes[k]]
            edges += [(n, m) for m in targets]
        self.nodes: tuple[Node, ...] = tuple(nodes)
        self.node_edges: tuple[tuple[int, int], ...] = tuple(sorted(edges))

        # Expand every node into its chain of minimum-duration sub-states.
        lengths = np.array([self.min_duration[n.cls] for n in nodes], dtype=np.int64)
        first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        last = first + lengths - 1
        S = int(lengths.sum())
        self.n_states = S
        self.state_node = np.repeat(np.arange(len(nodes)), lengths)
        self.state_class = np.array([n.cls for n in nodes], dtype=np.int64)[self.state_node]
        # Frames spent in the node so far; the count stops at the node's minimum duration.
        self.state_offset = np.arange(S) - first[self.state_node]

        preds: list[list[int]] = [[] for _ in range(S)]
        for n in range(len(nodes)):
            for s in range(first[n] + 1, last[n] + 1):
                preds[s].append(s - 1)
            preds[last[n]].append(last[n])
        for a, b in self.node_edges:
            preds[first[b]].append(last[a])
        width = max(len(p) for p in preds)
        table = np.full((S, width), S, dtype=np.int64)  # S points at the -inf sentinel
        for s, p in enumerate(preds):
            table[s, : len(p)] = sorted(p)
        self.predecessors = table

        kinds = np.array([n.kind for n in nodes])[self.state_node]
        skipped = np.array([n.skipped for n in nodes])[self.state_node]
        position = np.array([n.position for n in nodes])[self.state_node]
        if self.require_start:
            self.start_mask = (kinds == STEP) & (position == skipped) & (self.state_offset == 0)
        else:
            self.start_mask = skipped == 0
        if self.require_end:
            self.end_mask = (
                (kinds != EXTRA) & (skipped + (K - 1 - position) <= slack) & (np.arange(S) == last[self.state_node])
            )
        else:
            self.end_mask = np.ones(S, dtype=bool)

    # ---- inspection ---------------------------------------------------------------------------

    def adjacency(self) -> np.ndarray:
        """(S, S) bool: entry [a, b] is True when state b may follow state a (self-loops included)."""
        adj = np.zeros((self.n_states + 1, self.n_states), dtype=bool)  # extra row catches the padding
        cols = np.repeat(np.arange(self.n_states), self.predecessors.shape[1])
        adj[self.predecessors.ravel(), cols] = True
        return adj[: self.n_states]

    def shortest_frames(self) -> int:
        """Fewest frames any path from a start to an end state needs (breadth-first over sub-states)."""
        adj = self.adjacency()
        frontier = self.start_mask.copy()
        seen = frontier.copy()
        for n_frames in range(1, self.n_states + 1):
            if (frontier & self.end_mask).any():
                return n_frames
            frontier = adj[frontier].any(axis=0) & ~seen
            seen |= frontier
        raise AssertionError("task graph has no path from a start to an end state")  # cannot happen by construction

    def __repr__(self) -> str:
        return (
            f"TaskGraph(sequence={list(self.sequence)}, n_classes={self.n_classes}, "
            f"repeatable={sorted(self.repeatable)}, slack={self.slack}, nodes={len(self.nodes)}, "
            f"states={self.n_states})"
        )


# ---- the recursion shared by offline and online decoding ------------------------------------------


class _Recursion:
    """One Viterbi step over all states at once; offline and online use the very same arithmetic."""

    def __init__(self, graph: TaskGraph) -> None:
        self.pred = graph.predecessors
        self._scores = np.full(graph.n_states + 1, -np.inf)  # last slot stays -inf for padded predecessors
        self._rows = np.arange(graph.n_states)
        self.bp_dtype = np.uint8 if self.pred.shape[1] <= 256 else np.uint16

    def step(self, delta: np.ndarray, emission: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self._scores[:-1] = delta
        cand = self._scores[self.pred]
        arg = cand.argmax(axis=1)
        new = cand[self._rows, arg] + emission
        new -= new.max()  # keeps scores bounded on endless streams; argmax is unchanged
        return new, arg.astype(self.bp_dtype)


def _initial(graph: TaskGraph, emission: np.ndarray) -> np.ndarray:
    delta = np.where(graph.start_mask, emission, -np.inf)
    return np.asarray(delta - delta.max())


def _log_proba(proba: Any, n_classes: int, eps: float, first_frame: int = 0) -> np.ndarray:
    """Validated log(max(proba, eps)); errors name the frame (counted from `first_frame`) and class."""
    if not (isinstance(eps, (float, int)) and 0 < eps < 1):
        raise ValueError(f"eps must be a float in (0, 1), got {eps!r}")
    p = np.asarray(proba, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"proba must be a 2-D array (frames, classes), got shape {p.shape}")
    if p.shape[1] != n_classes:
        raise ValueError(f"proba has {p.shape[1]} class columns but the task graph has {n_classes} classes")
    bad = ~np.isfinite(p) | (p < 0) | (p > 1 + _PROBA_TOLERANCE)
    if bad.any():
        t, c = np.argwhere(bad)[0]
        raise ValueError(
            f"proba frame {first_frame + t}, class {c} is {float(p[t, c])!r}: expected a probability in [0, 1]"
        )
    return np.log(np.maximum(p, eps))


def _no_end_message(graph: TaskGraph, n_frames: int) -> str:
    return (
        f"{n_frames} frames are too few to complete the task: the shortest complete path needs "
        f"{graph.shortest_frames()} frames (use require_end=False for truncated recordings)"
    )


# ---- offline ------------------------------------------------------------------------------------


def viterbi_path(proba: np.ndarray, graph: TaskGraph, eps: float = 1e-8) -> np.ndarray:
    """Most likely state path (T,) of sub-state indices into `graph` for probabilities (T, C)."""
    logp = _log_proba(proba, graph.n_classes, eps)
    T = len(logp)
    if T == 0:
        return np.zeros(0, dtype=np.int64)
    emission = logp[:, graph.state_class]
    rec = _Recursion(graph)
    bp = np.zeros((T, graph.n_states), dtype=rec.bp_dtype)
    delta = _initial(graph, emission[0])
    for t in range(1, T):
        delta, bp[t] = rec.step(delta, emission[t])
    final = np.where(graph.end_mask, delta, -np.inf)
    if not np.isfinite(final).any():
        raise ValueError(_no_end_message(graph, T))
    path = np.empty(T, dtype=np.int64)
    s = int(final.argmax())
    path[-1] = s
    pred = graph.predecessors
    for t in range(T - 1, 0, -1):
        s = int(pred[s, bp[t, s]])
        path[t - 1] = s
    return path


def viterbi_decode(proba: np.ndarray, graph: TaskGraph, eps: float = 1e-8) -> np.ndarray:
    """Most likely class label per frame (T,) int under the task graph, for probabilities (T, C)."""
    return np.asarray(graph.state_class[viterbi_path(proba, graph, eps)])


def decode_recordings(
    probas: Sequence[np.ndarray], graph: TaskGraph, eps: float = 1e-8, names: Sequence[str] | None = None
) -> list[np.ndarray]:
    """`viterbi_decode` of each recording's (T, C) probabilities; errors name the recording."""
    if names is not None and len(names) != len(probas):
        raise ValueError(f"{len(names)} names for {len(probas)} recordings")
    out = []
    for i, proba in enumerate(probas):
        try:
            out.append(viterbi_decode(proba, graph, eps))
        except ValueError as err:
            raise ValueError(f"recording {names[i] if names is not None else i}: {err}") from err
    return out


# ---- online -------------------------------------------------------------------------------------


class OnlineDecoder:
    """Causal fixed-lag decoding: `push` one frame's probabilities, get the label of frame t - lag.

    Each label is read off the best path, at the current frame, among the paths
    whose labels agree with everything emitted so far, so the emitted labels always
    form a sequence the graph allows; with ``lag >= T`` the output equals
    `viterbi_decode`. Cost per frame: O(edges) until the first label is emitted,
    then O((lag + 1) x edges), because the last lag + 1 frames are re-run from the
    constrained scores of the last emitted frame. Memory O(lag x states).
    `flush` ends the stream, returns the remaining labels using the graph's end
    states (with a RuntimeWarning and the best reachable state instead when the task
    cannot be completed from what was emitted) and resets the decoder.
    """

    def __init__(self, graph: TaskGraph, lag: int, eps: float = 1e-8) -> None:
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 0:
            raise ValueError(f"lag must be an int >= 0 (frames of delay), got {lag!r}")
        _log_proba(np.zeros((0, graph.n_classes)), graph.n_classes, eps)  # validates eps
        self.graph, self.lag, self.eps = graph, int(lag), eps
        self._rec = _Recursion(graph)
        self.reset()

    def reset(self) -> None:
        """Forget the stream; the next push is frame 0 of a new recording."""
        self._t = 0  # frames pushed
        self._delta: np.ndarray | None = None  # scores at the newest frame
        self._bp: deque[np.ndarray] = deque(maxlen=self.lag + 1)  # back-pointers of the newest frames
        self._emission: deque[np.ndarray] = deque(maxlen=self.lag + 1)  # their per-state log-probabilities
        # Scores at the last emitted frame over paths that agree with all emitted labels (None: nothing emitted).
        self._anchor: np.ndarray | None = None

    @property
    def n_pushed(self) -> int:
        return self._t

    def push(self, p: np.ndarray) -> int | None:
        """Add frame t's probabilities (C,); return the label of frame t - lag, or None while t < lag."""
        row = np.asarray(p, dtype=np.float64)
        if row.shape != (self.graph.n_classes,):
            raise ValueError(
                f"frame {self._t}: expected {self.graph.n_classes} class probabilities, got shape {row.shape}"
            )
        emission = _log_proba(row[None], self.graph.n_classes, self.eps, first_frame=self._t)[0]
        emission = emission[self.graph.state_class]
        self._emission.append(emission)
        self._t += 1
        if self._anchor is not None:
            self._rerun_from_anchor()
        elif self._t == 1:
            self._delta = _initial(self.graph, emission)
            self._bp.append(np.zeros(self.graph.n_states, dtype=self._rec.bp_dtype))
        else:
            assert self._delta is not None  # set from the first frame on
            self._delta, bp = self._rec.step(self._delta, emission)
            self._bp.append(bp)
        if self._t <= self.lag:
            return None
        assert self._delta is not None
        path = self._best_path(self._delta, n_frames=self.lag + 1)
        label = int(self.graph.state_class[path[0]])
        self._advance_anchor(label)
        return label

    def flush(self) -> list[int]:
        """Labels of the frames not yet emitted (the last min(lag, T) frames); then reset."""
        pending = min(self.lag, self._t)
        if pending == 0:  # lag 0: every frame is out already; only say whether the task could end here
            if self._anchor is not None and not np.isfinite(self._anchor[self.graph.end_mask]).any():
                self._warn_unfinished()
            self.reset()
            return []
        if self._anchor is not None:
            self._rerun_from_anchor(n_frames=pending)
        assert self._delta is not None  # pending > 0: a frame came
        final = np.where(self.graph.end_mask, self._delta, -np.inf)
        if not np.isfinite(final).any():
            self._warn_unfinished()
            final = self._delta
        path = self._best_path(final, n_frames=pending)
        self.reset()
        return [int(c) for c in self.graph.state_class[path]]

    def _warn_unfinished(self) -> None:
        warnings.warn(
            f"stream of {self._t} frames ended where the task cannot be completed from the labels "
            "already emitted; the tail follows the best reachable state instead of an end state",
            RuntimeWarning,
            stacklevel=3,
        )

    def _best_path(self, scores: np.ndarray, n_frames: int) -> list[int]:
        """States of the newest `n_frames` frames on the path ending in the best of `scores`."""
        s = int(scores.argmax())
        path = [s]
        for i in range(len(self._bp) - 1, len(self._bp) - n_frames, -1):
            s = int(self.graph.predecessors[s, self._bp[i][s]])
            path.append(s)
        path.reverse()
        return path

    def _rerun_from_anchor(self, n_frames: int | None = None) -> None:
        """Recompute scores and back-pointers of the frames after the last emitted one, starting from it."""
        n_frames = self.lag + 1 if n_frames is None else n_frames
        first = len(self._emission) - n_frames
        self._bp.clear()
        delta = self._anchor
        assert delta is not None  # called only once a frame was emitted
        for i in range(first, len(self._emission)):
            delta, bp = self._rec.step(delta, self._emission[i])
            self._bp.append(bp)
        self._delta = delta

    def _advance_anchor(self, label: int) -> None:
        """Constrain the scores of the newly emitted frame to its label (frame t - lag)."""
        emission = self._emission[-(self.lag + 1)]
        if self._anchor is None:
            delta = _initial(self.graph, emission)
        else:
            delta, _ = self._rec.step(self._anchor, emission)
        delta = np.where(self.graph.state_class == label, delta, -np.inf)
        self._anchor = delta - delta.max()


# ---- helpers ------------------------------------------------------------------------------------


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _class_index(value: Any, n_classes: int, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value < n_classes:
        raise ValueError(f"{where}: {value!r} is not a class index in [0, {n_classes})")
    return int(value)


def _min_durations(spec: Any, n_classes: int) -> np.ndarray:
    if isinstance(spec, Mapping):
        out = np.ones(n_classes, dtype=np.int64)
        for c, d in spec.items():
            out[_class_index(c, n_classes, "min_duration key")] = _positive_int(d, f"min_duration[{c}]")
        return out
    if isinstance(spec, (int, np.integer)) and not isinstance(spec, bool):
        return np.full(n_classes, _positive_int(spec, "min_duration"), dtype=np.int64)
    arr = np.asarray(spec)
    if arr.shape != (n_classes,):
        raise ValueError(
            f"min_duration must be an int, a {{class: frames}} dict or {n_classes} values, got shape {arr.shape}"
        )
    return np.array([_positive_int(d, f"min_duration[{c}]") for c, d in enumerate(arr.tolist())], dtype=np.int64)


def task_graph(task: str, classes: Sequence[str], *, required: bool = True) -> tuple[TaskGraph, float] | None:
    """The graph and probability floor (eps) of a known task (params/tasks/<task>.yaml:
    `sequence` and the `decoding` options) over the model's class order: the one builder that
    experiments (offline decoding) and live streaming (``OnlineDecoder(graph, lag, eps=eps)``) use.

    With ``required=False`` a task that cannot be decoded gives None instead of an error: no task
    file of that name, no `sequence`, or classes other than the task's (an imported dataset).
    """
    if not required:
        try:
            path = task_file(task)
        except (FileNotFoundError, ValueError):
            return None
        if not path.is_file():
            return None
        known = load_task(task)
        if "sequence" not in known or set(known["classes"]) != set(classes):
            return None
    spec = load_task(task)
    options = dict(spec.get("decoding") or {})
    eps = float(options.pop("eps", 1e-8))
    return TaskGraph.from_task(spec, list(classes), source=str(spec.get("source", task)), **options), eps

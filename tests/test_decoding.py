"""Task-order decoding: hand-worked cases, a brute-force check against the documented graph, online decoding."""

from __future__ import annotations

import itertools
import re
import time
import warnings

import numpy as np
import pytest

from har_utils.evaluation.decoding import OnlineDecoder, TaskGraph, decode_recordings, viterbi_decode, viterbi_path
from shared_data import COCO18_CSV as REAL_CSV

ECH_CLASSES = [
    "start_pose",
    "handover",
    "rollers",
    "labyrinth_hanger",
    "shunt_bracket",
    "bumper_bracket",
    "anti_opening_device",
    "final_pose",
]
ECH_SEQUENCE = [
    "start_pose",
    "handover",
    "rollers",
    "handover",
    "labyrinth_hanger",
    "handover",
    "shunt_bracket",
    "handover",
    "bumper_bracket",
    "anti_opening_device",
    "final_pose",
]
ECH_TASK = {"classes": ECH_CLASSES, "sequence": ECH_SEQUENCE}
H = ECH_CLASSES.index("handover")


def ech_graph(**options) -> TaskGraph:
    return TaskGraph.from_task(ECH_TASK, **options)


def segments_to_labels(segments: list[tuple[int, int]]) -> np.ndarray:
    return np.concatenate([np.full(n, c) for c, n in segments])


def score(proba: np.ndarray, labels: np.ndarray, eps: float = 1e-8) -> float:
    return float(np.log(np.maximum(proba[np.arange(len(labels)), labels], eps)).sum())


def check_state_path(graph: TaskGraph, path: np.ndarray) -> None:
    adj = graph.adjacency()
    assert graph.start_mask[path[0]], "path does not begin in a start state"
    assert adj[path[:-1], path[1:]].all(), "path uses a transition the graph does not have"
    assert graph.end_mask[path[-1]], "path does not end in an end state"


# ---- an independent reference: the documented graph written as a regular expression over labels ----


class Lang:
    """A regex for the complete label strings (`full`) and one for their prefixes (`pre`)."""

    def __init__(self, full: str, pre: str) -> None:
        self.full, self.pre = full, pre


EMPTY = Lang("", "")


def run(c: int, d: int) -> Lang:
    ch = chr(ord("a") + c)
    return Lang(f"{ch}{{{d},}}", f"{ch}*")


def cat(a: Lang | None, b: Lang | None) -> Lang | None:
    if a is None or b is None:
        return None
    return Lang(a.full + b.full, f"(?:{a.pre}|{a.full}{b.pre})")


def alt(options: list[Lang | None]) -> Lang | None:
    options = [o for o in options if o is not None]
    if not options:
        return None
    return Lang("(?:" + "|".join(o.full for o in options) + ")", "(?:" + "|".join(o.pre for o in options) + ")")


def reference_language(seq: list[int], dmin: list[int], repeatable: set[int], slack: int) -> Lang:
    """The module docstring's rules, re-derived here without the implementation's node tables."""
    K = len(seq)

    def onward(k: int, u: int, exclude: int | None = None, may_end: bool = True) -> Lang | None:
        options = [EMPTY] if may_end and K - 1 - k <= slack - u else []
        for m in range(k + 1, K):
            used = u + m - k - 1
            if used <= slack and seq[m] != exclude:
                options.append(step(m, used))
        return alt(options)

    def step(k: int, u: int) -> Lang | None:
        detours = [
            cat(
                run(c, dmin[c]),
                alt([cat(run(seq[k], dmin[seq[k]]), onward(k, u)), onward(k, u, exclude=c, may_end=False)]),
            )
            for c in sorted(repeatable)
            if c != seq[k]
        ]
        return cat(run(seq[k], dmin[seq[k]]), alt([onward(k, u)] + detours))

    return alt([step(j, j) for j in range(slack + 1)])


def as_text(labels) -> str:
    return "".join(chr(ord("a") + int(c)) for c in labels)


SMALL_GRAPHS = [
    dict(sequence=[0, 1, 2], n_classes=3, min_duration=[1, 2, 1], repeatable=set(), slack=0),
    dict(sequence=[0, 1, 2], n_classes=4, min_duration=[1, 2, 1, 2], repeatable={3}, slack=1),
    dict(sequence=[0, 1, 0, 2], n_classes=3, min_duration=[2, 1, 1], repeatable={1}, slack=1),
    dict(sequence=[0, 1, 2, 1], n_classes=3, min_duration=[1, 1, 1], repeatable={1, 2}, slack=2),
]


def small_graph(spec: dict, **overrides) -> TaskGraph:
    spec = {**spec, **overrides}
    return TaskGraph(
        spec["sequence"],
        spec["n_classes"],
        min_duration=spec["min_duration"],
        repeatable=spec["repeatable"],
        slack=spec["slack"],
        require_end=spec.get("require_end", True),
    )


# ---- hand-worked cases ----


def test_flickering_argmax_becomes_one_segment_per_action():
    proba = np.array(
        [
            [0.8, 0.1, 0.1],
            [0.7, 0.2, 0.1],
            [0.4, 0.5, 0.1],
            [0.6, 0.3, 0.1],
            [0.2, 0.7, 0.1],
            [0.1, 0.8, 0.1],
            [0.1, 0.3, 0.6],
            [0.1, 0.5, 0.4],
            [0.1, 0.2, 0.7],
        ]
    )
    assert proba.argmax(1).tolist() == [0, 0, 1, 0, 1, 1, 2, 1, 2]
    # 0->1 boundary: frames 2,3 as class 0 cost log(.4)+log(.6) = -1.43 against -1.90 / -2.12 for the
    # other splits; the 1->2 boundary is the mirror image, so class 2 starts at frame 6.
    labels = viterbi_decode(proba, TaskGraph([0, 1, 2], 3))
    assert labels.tolist() == [0, 0, 0, 0, 1, 1, 2, 2, 2]
    assert labels.dtype.kind == "i"


def test_min_duration_removes_a_one_frame_detour_blip():
    # Sequence 0 -> 1 -> 2 with handover (3) repeatable; frame 3 is a one-frame handover blip inside action 0.
    proba = np.full((18, 4), 0.02)
    truth = segments_to_labels([(0, 6), (1, 6), (2, 6)])
    proba[np.arange(18), truth] = 0.94
    proba[3] = [0.05, 0.01, 0.01, 0.93]
    blip = viterbi_decode(proba, TaskGraph([0, 1, 2], 4, repeatable=[3]))
    assert blip.tolist() == [0, 0, 0, 3] + truth[4:].tolist()  # a 1-frame detour is allowed at min_duration 1
    fixed = viterbi_decode(proba, TaskGraph([0, 1, 2], 4, repeatable=[3], min_duration={3: 3}))
    assert fixed.tolist() == truth.tolist()


def test_min_duration_with_slack_drops_a_too_short_action():
    proba = np.array([[0.9, 0.05, 0.05]] * 5 + [[0.15, 0.8, 0.05]] + [[0.05, 0.05, 0.9]] * 5)
    kept = viterbi_decode(proba, TaskGraph([0, 1, 2], 3, slack=1))
    assert kept.tolist() == [0] * 5 + [1] + [2] * 5
    # Keeping action 1 for 3 frames costs log(.8)+2log(.05)-2log(.9) = -6.0, skipping it log(.15) = -1.9.
    dropped = viterbi_decode(proba, TaskGraph([0, 1, 2], 3, slack=1, min_duration={1: 3}))
    assert dropped.tolist() == [0] * 6 + [2] * 5


def test_slack_zero_forbids_skipping_and_slack_one_allows_one_skip():
    proba = np.array([[0.9, 0.05, 0.05]] * 5 + [[0.5, 0.1, 0.4]] + [[0.05, 0.05, 0.9]] * 5)
    assert viterbi_decode(proba, TaskGraph([0, 1, 2], 3)).tolist() == [0] * 5 + [1] + [2] * 5
    assert viterbi_decode(proba, TaskGraph([0, 1, 2], 3, slack=1)).tolist() == [0] * 6 + [2] * 5

    # Only actions 0 and 3 are visible: slack 1 must still show one of 1 or 2, slack 2 shows neither.
    two_missing = np.array([[0.91, 0.03, 0.03, 0.03]] * 6 + [[0.03, 0.03, 0.03, 0.91]] * 6)
    one_skip = set(viterbi_decode(two_missing, TaskGraph([0, 1, 2, 3], 4, slack=1)).tolist())
    assert one_skip in ({0, 1, 3}, {0, 2, 3})
    assert viterbi_decode(two_missing, TaskGraph([0, 1, 2, 3], 4, slack=2)).tolist() == [0] * 6 + [3] * 6


def test_slack_may_skip_the_first_action_and_require_start_false_starts_anywhere():
    proba = np.array([[0.05, 0.9, 0.05]] * 4 + [[0.05, 0.05, 0.9]] * 4)
    forced = viterbi_decode(proba, TaskGraph([0, 1, 2], 3))
    assert forced[0] == 0 and forced.tolist().count(0) == 1  # the start must be action 0, for one frame
    assert viterbi_decode(proba, TaskGraph([0, 1, 2], 3, slack=1)).tolist() == [1] * 4 + [2] * 4
    mid = TaskGraph([0, 1, 2], 3, min_duration=3, require_start=False)
    # Starting mid-task also means the first segment may be shorter than its minimum duration.
    assert viterbi_decode(proba[2:], mid).tolist() == [1] * 2 + [2] * 4


def test_repeatable_handover_allows_a_dropped_piece_and_an_extra_handover():
    c = {name: i for i, name in enumerate(ECH_CLASSES)}
    task = {
        "classes": ECH_CLASSES,
        "sequence": ["start_pose", "handover", "rollers", "handover", "labyrinth_hanger", "bumper_bracket"],
    }
    truth = segments_to_labels(
        [
            (c["start_pose"], 3),
            (H, 3),
            (c["rollers"], 4),
            (H, 3),
            (c["rollers"], 4),
            (H, 3),
            (c["labyrinth_hanger"], 4),
            (H, 3),
            (c["bumper_bracket"], 4),
        ]
    )
    proba = np.full((len(truth), len(ECH_CLASSES)), 0.01)
    proba[np.arange(len(truth)), truth] = 0.93
    strict = viterbi_decode(proba, TaskGraph.from_task(task, min_duration=2))
    assert strict.tolist() != truth.tolist()
    assert (np.diff(strict) != 0).sum() == len(task["sequence"]) - 1  # every action exactly once
    loose = viterbi_decode(proba, TaskGraph.from_task(task, min_duration=2, repeatable=["handover"]))
    assert loose.tolist() == truth.tolist()


def test_from_task_maps_names_and_reorders_to_the_model_classes():
    model_classes = list(reversed(ECH_CLASSES))
    g = TaskGraph.from_task(
        ECH_TASK, model_classes, min_duration={"handover": 3, "rollers": 7}, repeatable=["handover"]
    )
    assert [model_classes[i] for i in g.sequence] == ECH_SEQUENCE
    assert g.n_classes == len(ECH_CLASSES)
    assert g.min_duration[model_classes.index("rollers")] == 7
    assert g.min_duration[model_classes.index("handover")] == 3
    assert g.min_duration[model_classes.index("final_pose")] == 1
    assert g.repeatable == {model_classes.index("handover")}


@pytest.mark.parametrize(
    "task, classes, options, match",
    [
        ({"sequence": ["a"]}, None, {}, "missing key 'classes'"),
        ({"classes": ["a", "b"], "sequence": ["a", "c"]}, None, {}, r"sequence\[1\] 'c'"),
        ({"classes": ["a", "b"], "sequence": ["a", "b"]}, ["a"], {}, r"task classes \['b'\]"),
        ({"classes": ["a", "b"], "sequence": ["a", "b"]}, None, {"repeatable": ["x"]}, "repeatable 'x'"),
        ({"classes": ["a", "b"], "sequence": ["a", "b"]}, None, {"min_duration": {"b": 0}}, r"min_duration\[1\]"),
        ({"classes": ["a", "b"], "sequence": ["a", "b"]}, None, {"slack": 2}, "slack"),
    ],
)
def test_from_task_errors_name_the_source_and_field(task, classes, options, match):
    with pytest.raises(ValueError, match=match) as err:
        TaskGraph.from_task(task, classes, source="params/tasks/x.yaml", **options)
    assert str(err.value).startswith("params/tasks/x.yaml")


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        (([], 3), {}, "sequence is empty"),
        (([0, 3], 3), {}, r"sequence\[1\]: 3"),
        (([0, 1], 0), {}, "n_classes"),
        (([0, 1], 2), {"min_duration": [1, 2, 3]}, "min_duration must be"),
        (([0, 1], 2), {"min_duration": 0}, "min_duration"),
        (([0, 1], 2), {"slack": -1}, "slack"),
        (([0, 1], 2), {"repeatable": [5]}, "repeatable"),
    ],
)
def test_bad_graph_arguments_raise(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        TaskGraph(*args, **kwargs)


def test_graph_size_and_start_end_states():
    g = ech_graph(min_duration=5, repeatable=["handover"], slack=1)
    # 11 steps + (extra + resume) at the 7 non-handover positions, for 2 skip levels, 5 sub-states each.
    assert len(g.nodes) == 2 * (11 + 2 * 7)
    assert g.n_states == 5 * len(g.nodes)
    assert g.shortest_frames() == 5 * 10  # one action skipped
    starts = {
        (g.nodes[g.state_node[s]].position, g.nodes[g.state_node[s]].skipped) for s in np.flatnonzero(g.start_mask)
    }
    assert starts == {(0, 0), (1, 1)}
    ends = {
        (g.nodes[g.state_node[s]].kind, g.nodes[g.state_node[s]].position, g.nodes[g.state_node[s]].skipped)
        for s in np.flatnonzero(g.end_mask)
    }
    assert ends == {
        ("step", 10, 0),
        ("step", 10, 1),
        ("step", 9, 0),
        ("resume", 10, 0),
        ("resume", 10, 1),
        ("resume", 9, 0),
    }


# ---- never a forbidden transition; optimal over everything the documented graph allows ----


@pytest.mark.parametrize("seed", range(4))
def test_random_probabilities_give_a_path_of_the_graph(seed):
    rng = np.random.default_rng(seed)
    for graph in [
        ech_graph(min_duration=5, repeatable=["handover"], slack=1),
        ech_graph(min_duration=3),
        *(small_graph(spec) for spec in SMALL_GRAPHS),
    ]:
        proba = rng.dirichlet(np.full(graph.n_classes, 0.3), size=300)
        path = viterbi_path(proba, graph)
        check_state_path(graph, path)
        assert (viterbi_decode(proba, graph) == graph.state_class[path]).all()


@pytest.mark.parametrize("spec", SMALL_GRAPHS)
def test_decoder_is_the_best_sequence_the_documented_graph_allows(spec):
    T = 7 if spec["n_classes"] == 3 else 6  # every label sequence of length T is enumerated
    language = reference_language(spec["sequence"], spec["min_duration"], spec["repeatable"], spec["slack"])
    full, prefix = re.compile(language.full), re.compile(language.pre)
    candidates = np.array(list(itertools.product(range(spec["n_classes"]), repeat=T)))
    texts = [as_text(c) for c in candidates]
    accepted = np.array([full.fullmatch(t) is not None for t in texts])
    accepted_prefix = np.array([prefix.fullmatch(t) is not None for t in texts])
    rng = np.random.default_rng(len(texts))
    for _trial in range(3):
        proba = rng.dirichlet(np.ones(spec["n_classes"]), size=T)
        all_scores = np.log(proba[np.arange(T), candidates]).sum(axis=1)
        for require_end, allowed in ((True, accepted), (False, accepted_prefix)):
            labels = viterbi_decode(proba, small_graph(spec, require_end=require_end))
            assert allowed[texts.index(as_text(labels))], f"decoded {labels} is outside the documented graph"
            assert score(proba, labels) == pytest.approx(all_scores[allowed].max(), abs=1e-9)
    # Same language both ways: one-hot evidence decodes to itself exactly when the rules allow the sequence.
    for require_end, allowed in ((True, accepted), (False, accepted_prefix)):
        g = small_graph(spec, require_end=require_end)
        eye = np.eye(spec["n_classes"])
        reproduced = np.array([viterbi_decode(eye[c], g).tolist() == c.tolist() for c in candidates])
        assert (reproduced == allowed).all(), [texts[i] for i in np.flatnonzero(reproduced != allowed)[:5]]


# ---- clean evidence is decoded exactly ----

ECH_SCENARIOS = {
    "plain": ECH_SEQUENCE,
    "dropped roller": ECH_SEQUENCE[:3] + ["handover", "rollers"] + ECH_SEQUENCE[3:],
    "extra handover": ECH_SEQUENCE[:9] + ["handover"] + ECH_SEQUENCE[9:],
    "no shunt bracket": ECH_SEQUENCE[:6] + ECH_SEQUENCE[7:],
    "no start pose": ECH_SEQUENCE[1:],
}


@pytest.mark.parametrize("scenario", sorted(ECH_SCENARIOS))
def test_clean_valid_segmentation_is_returned_exactly(scenario):
    rng = np.random.default_rng(sorted(ECH_SCENARIOS).index(scenario))
    names = ECH_SCENARIOS[scenario]
    segments = [(ECH_CLASSES.index(n), int(rng.integers(5, 20))) for n in names]
    truth = segments_to_labels(segments)
    # Truth keeps >= 0.6 and no other class reaches 0.4, so truth is the per-frame best AND a valid path.
    proba = 0.4 * rng.dirichlet(np.ones(len(ECH_CLASSES)), size=len(truth))
    proba[np.arange(len(truth)), truth] += 0.6
    graph = ech_graph(min_duration=5, repeatable=["handover"], slack=1)
    assert viterbi_decode(proba, graph).tolist() == truth.tolist()


def test_short_blips_inside_segments_are_removed_by_min_duration():
    rng = np.random.default_rng(7)
    segments = [(ECH_CLASSES.index(n), int(rng.integers(20, 40))) for n in ECH_SEQUENCE]
    truth = segments_to_labels(segments)
    proba = np.full((len(truth), len(ECH_CLASSES)), 0.1 / (len(ECH_CLASSES) - 1))
    proba[np.arange(len(truth)), truth] = 0.9
    starts = np.cumsum([0] + [n for _, n in segments])
    for a, b in zip(starts[:-1], starts[1:]):
        for t in rng.choice(np.arange(a + 6, b - 8), size=2, replace=False):
            wrong = rng.choice([c for c in range(len(ECH_CLASSES)) if c != truth[t]])
            proba[t : t + 2] = 0.3 / (len(ECH_CLASSES) - 2)
            proba[t : t + 2, truth[t]], proba[t : t + 2, wrong] = 0.3, 0.5
    assert (proba.argmax(1) != truth).sum() >= 2 * len(segments)
    graph = ech_graph(min_duration=5, repeatable=["handover"])
    assert viterbi_decode(proba, graph).tolist() == truth.tolist()


# ---- input checking ----


def test_bad_probabilities_name_the_frame_and_class():
    g = TaskGraph([0, 1], 2)
    p = np.full((10, 2), 0.5)
    with pytest.raises(ValueError, match="2-D"):
        viterbi_decode(p[0], g)
    with pytest.raises(ValueError, match="3 class columns but the task graph has 2"):
        viterbi_decode(np.full((10, 3), 0.3), g)
    bad = p.copy()
    bad[6, 1] = np.nan
    with pytest.raises(ValueError, match="frame 6, class 1 is nan"):
        viterbi_decode(bad, g)
    bad[6, 1] = -0.2
    with pytest.raises(ValueError, match="frame 6, class 1 is -0.2"):
        viterbi_decode(bad, g)
    with pytest.raises(ValueError, match="eps"):
        viterbi_decode(p, g, eps=0)
    assert viterbi_decode(np.zeros((0, 2)), g).shape == (0,)


def test_too_few_frames_for_a_complete_task():
    g = TaskGraph([0, 1, 2], 3, min_duration=4)
    p = np.full((10, 3), 1 / 3)
    with pytest.raises(ValueError, match="10 frames are too few.*needs 12 frames"):
        viterbi_decode(p, g)
    truncated = viterbi_decode(p, TaskGraph([0, 1, 2], 3, min_duration=4, require_end=False))
    assert len(truncated) == 10 and truncated[0] == 0


def test_decode_recordings_decodes_each_and_names_the_bad_one():
    rng = np.random.default_rng(3)
    g = ech_graph(min_duration=3, repeatable=["handover"])
    probas = [rng.dirichlet(np.ones(8), size=n) for n in (40, 90, 65)]
    out = decode_recordings(probas, g)
    assert [o.tolist() for o in out] == [viterbi_decode(p, g).tolist() for p in probas]
    with pytest.raises(ValueError, match="recording run_b: 10 frames are too few"):
        decode_recordings([probas[0], probas[0][:10]], g, names=["run_a", "run_b"])


def test_two_thousand_frames_decode_well_under_a_second():
    g = ech_graph(min_duration=5, repeatable=["handover"], slack=1)
    proba = np.random.default_rng(0).dirichlet(np.ones(8), size=2000)
    start = time.perf_counter()
    viterbi_decode(proba, g)
    assert time.perf_counter() - start < 1.0


# ---- online ----


def online(graph: TaskGraph, proba: np.ndarray, lag: int) -> list[int]:
    dec = OnlineDecoder(graph, lag)
    out = []
    for t, p in enumerate(proba):
        label = dec.push(p)
        assert (label is None) == (t < lag)
        if label is not None:
            out.append(label)
    return out + dec.flush()


def smooth_random_proba(rng: np.random.Generator, T: int, C: int) -> np.ndarray:
    """Slowly drifting class preferences, so the online decoder keeps revising its recent past."""
    logits = np.cumsum(rng.normal(size=(T, C)), axis=0) * 0.7
    e = np.exp(logits - logits.max(1, keepdims=True))
    return e / e.sum(1, keepdims=True)


@pytest.mark.parametrize("seed", range(3))
def test_online_with_lag_beyond_the_stream_equals_offline(seed):
    rng = np.random.default_rng(seed)
    for graph in [
        ech_graph(min_duration=5, repeatable=["handover"], slack=1),
        *(small_graph(spec) for spec in SMALL_GRAPHS),
    ]:
        proba = smooth_random_proba(rng, 150, graph.n_classes)
        offline = viterbi_decode(proba, graph).tolist()
        assert online(graph, proba, lag=150) == offline
        assert online(graph, proba, lag=400) == offline


@pytest.mark.parametrize("spec", SMALL_GRAPHS)
def test_online_output_never_contains_a_forbidden_transition(spec):
    language = reference_language(spec["sequence"], spec["min_duration"], spec["repeatable"], spec["slack"])
    full, prefix = re.compile(language.full), re.compile(language.pre)
    rng = np.random.default_rng(11)
    revised = 0
    for lag in (0, 1, 2, 4, 8):
        for _ in range(3):
            proba = smooth_random_proba(rng, 60, spec["n_classes"])
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                labels = online(small_graph(spec), proba, lag)
            assert len(labels) == 60
            if caught:  # the stream ended where the task cannot be completed: still a valid prefix
                assert prefix.fullmatch(as_text(labels)), (lag, labels)
            else:
                assert full.fullmatch(as_text(labels)), (lag, labels)
            open_end = online(small_graph(spec, require_end=False), proba, lag)
            assert prefix.fullmatch(as_text(open_end)), (lag, open_end)
            revised += open_end != viterbi_decode(proba, small_graph(spec, require_end=False)).tolist()
    assert revised > 0, "small lags never differed from offline: the test did not exercise revisions"


def test_online_on_the_ech_graph_stays_on_the_graph():
    graph = ech_graph(min_duration=5, repeatable=["handover"], slack=1, require_end=False)
    proba = smooth_random_proba(np.random.default_rng(5), 400, graph.n_classes)
    for lag in (0, 3, 13):
        labels = np.array(online(graph, proba, lag))
        # Hard one-hot evidence of a label sequence decodes to itself exactly when the graph allows it.
        again = viterbi_decode(np.eye(graph.n_classes)[labels], graph, eps=1e-12)
        assert again.tolist() == labels.tolist(), lag


def test_online_recovers_clean_evidence_with_a_short_lag_and_can_be_reused():
    rng = np.random.default_rng(2)
    names = ECH_SCENARIOS["dropped roller"]
    truth = segments_to_labels([(ECH_CLASSES.index(n), int(rng.integers(5, 15))) for n in names])
    proba = 0.4 * rng.dirichlet(np.ones(8), size=len(truth))
    proba[np.arange(len(truth)), truth] += 0.6
    graph = ech_graph(min_duration=5, repeatable=["handover"])
    dec = OnlineDecoder(graph, lag=2)
    for _ in range(2):  # flush resets, so a second stream decodes the same way
        out = [x for x in map(dec.push, proba) if x is not None] + dec.flush()
        assert out == truth.tolist()
        assert dec.n_pushed == 0


def test_online_warns_when_the_stream_stops_mid_task():
    graph = TaskGraph([0, 1, 2], 3, min_duration=3)
    proba = np.array([[0.9, 0.05, 0.05]] * 6 + [[0.05, 0.9, 0.05]] * 4)
    dec = OnlineDecoder(graph, lag=1)
    out = [x for x in map(dec.push, proba) if x is not None]
    with pytest.warns(RuntimeWarning, match="cannot be completed"):
        out += dec.flush()
    assert out == [0] * 6 + [1] * 4


def test_online_rejects_bad_frames_and_lags():
    graph = TaskGraph([0, 1], 2)
    with pytest.raises(ValueError, match="lag"):
        OnlineDecoder(graph, lag=-1)
    dec = OnlineDecoder(graph, lag=1)
    dec.push([0.5, 0.5])
    with pytest.raises(ValueError, match="frame 1: expected 2 class probabilities"):
        dec.push([0.2, 0.3, 0.5])
    with pytest.raises(ValueError, match="proba frame 1, class 0 is inf"):
        dec.push([np.inf, 0.5])
    assert OnlineDecoder(graph, lag=3).flush() == []


# ---- real recorded poses ----


def test_real_pose_sequence_decodes_better_than_argmax():
    if not REAL_CSV.exists():
        pytest.skip(f"real data not found at {REAL_CSV}")
    import pandas as pd
    from sklearn.linear_model import LogisticRegression

    table = pd.read_csv(REAL_CSV)
    names = table.iloc[:, -1].to_numpy()
    classes = list(dict.fromkeys(names))  # stand, walk, squat, wave: one block each, in time order
    y = np.array([classes.index(n) for n in names])
    X = table.iloc[:, [2, 3, 8, 9, 18, 19]].to_numpy(float)  # neck, right wrist, right knee: a weak classifier
    blocks = [np.flatnonzero(y == c) for c in range(len(classes))]
    train = np.concatenate([b[: len(b) // 2] for b in blocks])
    test = np.concatenate([b[len(b) // 2 :] for b in blocks])  # held-out second halves, still in task order
    proba = LogisticRegression(max_iter=2000).fit(X[train], y[train]).predict_proba(X[test])
    graph = TaskGraph.from_task({"classes": classes, "sequence": classes}, min_duration=10)
    argmax_acc = (proba.argmax(1) == y[test]).mean()
    decoded = viterbi_decode(proba, graph)
    assert (np.diff(decoded) != 0).sum() == len(classes) - 1
    assert (decoded == y[test]).mean() > max(argmax_acc + 0.1, 0.98)
    lagged = np.array(online(graph, proba, lag=13))  # one second at the thesis's 13 fps
    assert (lagged == y[test]).mean() > argmax_acc + 0.1


def test_eps_bounds_what_an_over_confident_model_can_veto_on_real_poses():
    if not REAL_CSV.exists():
        pytest.skip(f"real data not found at {REAL_CSV}")
    import pandas as pd
    from sklearn.naive_bayes import GaussianNB

    table = pd.read_csv(REAL_CSV)
    names = table.iloc[:, -1].to_numpy()
    classes = list(dict.fromkeys(names))
    y = np.array([classes.index(n) for n in names])
    X = table.iloc[:, [2, 3, 8, 9, 18, 19]].to_numpy(float)
    blocks = [np.flatnonzero(y == c) for c in range(len(classes))]
    train = np.concatenate([b[: len(b) // 2] for b in blocks])
    test = np.concatenate([b[len(b) // 2 :] for b in blocks])
    proba = GaussianNB().fit(X[train], y[train]).predict_proba(X[test])
    assert proba.min() < 1e-20  # naive Bayes is wildly over-confident here
    graph = TaskGraph(list(range(len(classes))), len(classes), min_duration=10)
    argmax_acc = (proba.argmax(1) == y[test]).mean()
    tight = (viterbi_decode(proba, graph, eps=1e-8) == y[test]).mean()
    floored = (viterbi_decode(proba, graph, eps=1e-4) == y[test]).mean()
    assert tight < argmax_acc < floored  # measured: 0.55 < 0.78 < 1.00
    assert floored > 0.98


@pytest.mark.parametrize("spec", [s for s in SMALL_GRAPHS if s["n_classes"] == 3])
@pytest.mark.parametrize("lag", [0, 1, 3])
def test_online_decision_is_the_best_path_agreeing_with_what_was_emitted(spec, lag):
    T = 7
    language = reference_language(spec["sequence"], spec["min_duration"], spec["repeatable"], spec["slack"])
    full, prefix = re.compile(language.full), re.compile(language.pre)
    rng = np.random.default_rng(lag)
    proba = rng.dirichlet(np.ones(3), size=T)
    dec = OnlineDecoder(small_graph(spec), lag)
    emitted: list[int] = []

    def best_agreeing(n_frames: int, pattern: re.Pattern) -> list[int]:
        cands = [
            c
            for c in itertools.product(range(3), repeat=n_frames)
            if list(c[: len(emitted)]) == emitted and pattern.fullmatch(as_text(c))
        ]
        return list(max(cands, key=lambda c: score(proba, np.array(c))))

    for t in range(T):
        label = dec.push(proba[t])
        if label is not None:
            assert label == best_agreeing(t + 1, prefix)[t - lag]
            emitted.append(label)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tail = dec.flush()
    completable = any(
        full.fullmatch(as_text(c)) for c in itertools.product(range(3), repeat=T) if list(c[: len(emitted)]) == emitted
    )
    assert bool(caught) == (not completable)  # warned exactly when the emitted labels cannot finish the task
    assert emitted + tail == best_agreeing(T, full if completable else prefix)

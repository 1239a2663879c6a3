"""The live notebook's steps (har_utils.live.notebook): the dataset to replay, a quick model, and a
live run plotted while it runs."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure

from har_utils.live.notebook import live_figure, quick_model, replay_dataset, run_live_plotted
from har_utils.live.runner import FeatureReplaySource, LiveOptions


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A simulated ECH dataset written by replay_dataset itself (no dataset given)."""
    return replay_dataset(None, seed=3, runs_per_operator=1, scale=0.2, folder=tmp_path_factory.mktemp("replay"))


@pytest.fixture(scope="module")
def fnn(small):
    return quick_model(small, "fnn", "2d", epochs=1, exclude=[small.recording_ids[-1]])


def test_replay_dataset_simulates_or_reads(small):
    assert small.task == "ech" and len(small.recording_ids) >= 2
    again = replay_dataset(small.path)
    assert again.recording_ids == small.recording_ids and again.path == small.path


def test_quick_model_trains_on_the_other_recordings(small, fnn):
    rid = small.recording_ids[-1]
    columns = [c for cols in small.feature_groups("2d").values() for c in cols]
    assert list(fnn.feature_names) == columns and list(fnn.class_names) == small.classes
    proba = fnn.predict_proba(small.recordings[rid].matrix(columns))
    assert proba.shape == (len(small.recordings[rid]), len(small.classes))
    np.testing.assert_allclose(proba.sum(axis=1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="no recording \\['nope'\\]"):
        quick_model(small, "fnn", "2d", epochs=1, exclude=["nope"])
    with pytest.raises(ValueError, match="no recording left to train on"):
        quick_model(small, "fnn", "2d", epochs=1, exclude=small.recording_ids)


def test_quick_model_refuses_unlabelled_recordings(small):
    unlabelled = replay_dataset(small.path)
    first = unlabelled.recording_ids[0]
    unlabelled.recordings[first].table["label"] = None  # as an unlabelled import reads
    with pytest.raises(ValueError, match=f"{first}.*unlabelled frames.*model_uri"):
        quick_model(unlabelled, "fnn", "2d", epochs=1, exclude=[unlabelled.recording_ids[-1]])


def test_run_live_plotted_collects_every_message_and_plots_the_end(small, fnn):
    rid = small.recording_ids[-1]
    source = FeatureReplaySource(small, rid, realtime=False, stop=40)
    plots = []
    live = run_live_plotted(source, fnn, LiveOptions(threads=1), on_plot=plots.append, plot_every=0.05, publish=False)
    assert live.summary.frames == 40 and len(live.messages) == 40 and not live.summary.interrupted
    assert plots and isinstance(plots[-1], Figure)
    ax, truth = plots[-1].axes[:2]
    frames = [m["frame"] for m in live.messages]
    labels = small.recordings[rid].table["label"].to_numpy()[:40]
    np.testing.assert_array_equal(truth.lines[0].get_ydata(), [small.classes.index(c) for c in labels])
    assert ax.get_title() == f"{rid} live — black: true label" and frames == list(range(40))
    assert live.headline().startswith("40 predictions, 0 gap messages; latency p50 ")
    # the final plot shows every message: the same figure as the run's own
    assert len(live.figure().axes[0].collections) == len(ax.collections) == len(small.classes)


def test_live_figure_needs_two_predictions_and_uses_argmax_without_labels(small, fnn):
    source = FeatureReplaySource(small, small.recording_ids[-1], realtime=False, stop=5)
    messages = run_live_plotted(source, fnn, publish=False).messages
    assert live_figure(messages[:1], source) is None
    source.labels = np.array([None] * len(source), dtype=object)  # an unlabelled recording
    fig = live_figure(messages, source, "no labels")
    assert fig.axes[0].get_title() == "no labels — black: argmax (no labels)"
    argmax = [int(np.argmax([m["probabilities"][c] for c in small.classes])) for m in messages]
    np.testing.assert_array_equal(fig.axes[1].lines[0].get_ydata(), argmax)


def test_run_live_plotted_reraises_the_run_error_and_stops_on_interrupt(small, fnn):
    source = FeatureReplaySource(small, small.recording_ids[-1], realtime=False)
    with pytest.raises(ValueError, match="unknown lstm_mode 'bogus'"):
        run_live_plotted(source, fnn, LiveOptions(lstm_mode="bogus"), publish=False)
    with pytest.raises(TypeError, match="on_message"):
        run_live_plotted(source, fnn, publish=False, on_message=print)

    realtime = FeatureReplaySource(small, small.recording_ids[-1], realtime=True)  # 13 fps: seconds long
    calls = []

    def interrupt_once(fig):  # what Ctrl-C / the kernel's interrupt does in a notebook
        calls.append(fig)
        if len(calls) == 1:
            raise KeyboardInterrupt

    live = run_live_plotted(realtime, fnn, on_plot=interrupt_once, plot_every=0.3, publish=False)
    assert live.summary.interrupted and 2 <= live.summary.frames < len(realtime)
    assert len(calls) == 2  # the interrupted redraw, then the final plot

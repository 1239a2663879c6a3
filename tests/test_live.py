"""The live runner end to end: replayed recordings -> model -> ZeroMQ messages, and what goes wrong live."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch
import zmq

from har_utils.cli import main as har
from har_utils.core.features import POSE2D, group_of, group_slices
from har_utils.core.paths import project_root
from har_utils.live.publish import DEFAULT_TOPIC, PredictionPublisher, validate_message
from har_utils.live.runner import FeatureFrame, FeatureReplaySource, LiveOptions, LiveSourceError, run_live
from har_utils.live.streaming import StreamingRecognizer
from har_utils.models.model_file import save_predictor
from har_utils.models.train import resolve_hparams
from har_utils.sim.simulator import write_synthetic_dataset
from live_models import TruthPoses, train_predictor

ANY_PORT = "tcp://127.0.0.1:*"
SUBSCRIBER = project_root() / "examples" / "subscriber.py"


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return write_synthetic_dataset(
        "ech", tmp_path_factory.mktemp("live") / "ds", seed=5, runs_per_operator=1, scale=0.3
    )


@pytest.fixture(scope="module")
def lstm(sim):
    return train_predictor(sim, "lstm1s", "all", window=6)


def _model_folder(ds, predictor, folder):
    """`lstm` as a model folder (models.model_file), what `har live --model FOLDER` reads."""
    return save_predictor(
        folder,
        predictor,
        model="lstm1s",
        groups=group_slices(ds.feature_groups("all")),
        hparams=resolve_hparams("lstm1s", {"epochs": 1, "threads": 1, "window": 6}, 0),
        info={"task": ds.task, "fps": ds.manifest.fps},
    )


class Collector(threading.Thread):
    """A subscriber in a thread: every message until `stop` is set and the socket is quiet."""

    def __init__(self, endpoint: str):
        super().__init__(daemon=True)
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.SUBSCRIBE, DEFAULT_TOPIC.encode())
        self.sock.connect(endpoint)
        self.messages: list[dict] = []
        self.stop = threading.Event()

    def run(self) -> None:
        while True:
            if self.sock.poll(200):
                self.messages.append(json.loads(self.sock.recv_multipart()[1]))
            elif self.stop.is_set():
                break
        self.sock.close(0)
        self.ctx.term()


class ScriptedSource:
    """Feature frames in a given order of frame numbers, with optional pauses or a failure (no real clock)."""

    def __init__(
        self, X: np.ndarray, columns, fps: float, order, pause_after: dict | None = None, fail_after: int | None = None
    ):
        self.X, self.columns, self.fps, self.order = X, list(columns), fps, list(order)
        self.pause_after, self.fail_after = pause_after or {}, fail_after
        self.realtime = False

    def __iter__(self):
        for n, i in enumerate(self.order):
            if self.fail_after is not None and n == self.fail_after:
                raise OSError("camera unplugged")
            yield FeatureFrame(index=int(i), time=i / self.fps, features=self.X[i].copy())
            time.sleep(self.pause_after.get(int(i), 0.0))

    def close(self) -> None:
        pass


def test_a_subscriber_receives_every_message_in_order_and_they_equal_offline(sim, lstm):
    source = FeatureReplaySource(sim, sim.recording_ids[1], realtime=False, stop=120)
    with PredictionPublisher(ANY_PORT, sndhwm=1000) as pub:
        sub = Collector(pub.endpoint)
        sub.start()
        # stall_periods: a loaded machine may take longer than 3 frame periods for the first frame (tested below)
        summary = run_live(
            source, lstm, LiveOptions(wait_for_subscribers=1, subscriber_timeout=10, stall_periods=1000), publish=pub
        )
        sub.stop.set()
        sub.join(20)
    msgs = sub.messages
    assert summary.frames == 120 and summary.sent == 120 and summary.frames_skipped == 0
    assert [m["seq"] for m in msgs] == list(range(120))
    assert [m["frame"] for m in msgs] == source.frames.tolist()
    for m in msgs:
        validate_message(m)
    proba = np.array([[m["probabilities"][c] for c in sim.classes] for m in msgs])
    X = sim.recordings[sim.recording_ids[1]].matrix(lstm.feature_names)[:120]
    np.testing.assert_allclose(proba, lstm.predict_proba(X), atol=1e-5, rtol=0)
    assert {"queue", "features", "model"} <= set(msgs[0]["stages_ms"])
    assert summary.latency_ms["n"] == 120 and summary.stages_ms["model"]["p50"] > 0


def test_realtime_replay_accounts_for_every_frame(sim, lstm):
    source = FeatureReplaySource(sim, sim.recording_ids[0], realtime=True, speed=4.0, stop=60)
    seen = []
    summary = run_live(source, lstm, publish=False, on_message=seen.append)
    assert summary.frames + summary.frames_skipped == 60
    assert summary.frames_skipped == summary.frames_dropped + summary.source_dropped
    assert summary.gap_messages == 0 and len(seen) == summary.frames
    assert summary.seconds >= 59 / (13 * 4) * 0.9  # paced, not as fast as possible


def test_a_killed_subscriber_does_not_stop_the_recogniser(sim, lstm):
    source = FeatureReplaySource(sim, sim.recording_ids[0], realtime=True, speed=5.0, stop=80)
    with PredictionPublisher(ANY_PORT) as pub:
        proc = subprocess.Popen(
            [sys.executable, str(SUBSCRIBER), "--endpoint", pub.endpoint, "--timeout", "30"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        killed_at = []

        def kill_at_10(message: dict) -> None:
            if message["seq"] == 10:
                proc.kill()
                killed_at.append(message["seq"])

        try:
            summary = run_live(
                source,
                lstm,
                LiveOptions(wait_for_subscribers=1, subscriber_timeout=20),
                publish=pub,
                on_message=kill_at_10,
            )
        finally:
            if proc.poll() is None:
                proc.kill()
            out, _ = proc.communicate(timeout=10)
        assert killed_at == [10] and proc.returncode == -9
        assert summary.frames + summary.frames_skipped == 80  # ran to the end of the replay
        assert summary.sent == summary.messages
        assert pub.wait_for_subscribers(1, timeout=0.2) is False and pub.subscribers == 0
    assert out.splitlines()[0].startswith("#0 ")  # it had been receiving


def test_a_stalled_source_gets_gap_messages_and_recovers(sim, lstm):
    X = sim.recordings[sim.recording_ids[0]].matrix(lstm.feature_names)
    fps = 50.0  # 20 ms periods: a 0.6 s stall is 30 periods
    source = ScriptedSource(X, lstm.feature_names, fps, range(40), pause_after={19: 0.6})
    msgs = []
    summary = run_live(source, lstm, LiveOptions(fps=fps, stall_periods=3), publish=False, on_message=msgs.append)
    for m in msgs:
        validate_message(m)
    gaps = [m for m in msgs if m["gap"]]
    assert summary.frames == 40 and summary.stalls == 1 and summary.gap_messages == len(gaps) >= 5
    first, last = msgs.index(gaps[0]), msgs.index(gaps[-1])
    assert [m["frame"] for m in msgs[:first]] == list(range(20))  # gaps only inside the stall
    assert all(m["frame"] == 19 and m["action"] is None for m in gaps) and not any(m["gap"] for m in msgs[last + 1 :])
    assert [m["frame"] for m in msgs[last + 1 :]] == list(range(20, 40))
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    assert gaps[0]["gap_seconds"] >= 3 / fps and gaps[-1]["gap_seconds"] > gaps[0]["gap_seconds"]
    # after the stall the windows restart: frame 20 is predicted like the first frame of a new stream
    fresh = StreamingRecognizer(lstm).proba(X[20])
    resumed = msgs[last + 1]
    np.testing.assert_allclose([resumed["probabilities"][c] for c in sim.classes], fresh, atol=1e-5)


def test_a_source_that_never_delivers_gets_gap_messages_until_the_time_limit(lstm):
    class Silent:
        columns, fps, realtime = lstm.feature_names, 50.0, True

        def __init__(self):
            self.closed = threading.Event()

        def __iter__(self):
            self.closed.wait(10)  # a camera that never sends
            return iter(())

        def close(self):
            self.closed.set()

    msgs = []
    summary = run_live(Silent(), lstm, LiveOptions(max_seconds=0.4), publish=False, on_message=msgs.append)
    assert summary.frames == 0 and summary.gap_messages == len(msgs) >= 3
    assert all(m["gap"] and m["frame"] is None for m in msgs)
    for m in msgs:
        validate_message(m)


def test_dropped_and_late_frames_are_counted_and_predicted_through(sim, lstm):
    X = sim.recordings[sim.recording_ids[0]].matrix(lstm.feature_names)
    source = ScriptedSource(X, lstm.feature_names, 13.0, [0, 1, 2, 5, 6, 4, 7])
    msgs = []
    summary = run_live(source, lstm, publish=False, on_message=msgs.append)
    assert [m["frame"] for m in msgs] == [0, 1, 2, 5, 6, 7]
    assert [m["frames_skipped"] for m in msgs] == [0, 0, 0, 2, 0, 0]
    assert summary.late_frames == 1 and summary.frames_skipped == 2 and summary.frames_dropped == 0


def test_ctrl_c_ends_the_run_cleanly_with_what_was_done(sim, lstm):
    X = sim.recordings[sim.recording_ids[0]].matrix(lstm.feature_names)

    def ctrl_c_at_frame_3(message):
        if message["frame"] == 3:
            raise KeyboardInterrupt

    summary = run_live(
        ScriptedSource(X, lstm.feature_names, 13.0, range(50)), lstm, publish=False, on_message=ctrl_c_at_frame_3
    )
    assert summary.interrupted and summary.frames == summary.messages == 4 and summary.latency_ms["n"] == 4


def test_a_failing_source_ends_the_run_with_the_frame_named(sim, lstm):
    X = sim.recordings[sim.recording_ids[0]].matrix(lstm.feature_names)
    source = ScriptedSource(X, lstm.feature_names, 13.0, range(20), fail_after=5)
    with pytest.raises(LiveSourceError, match="failed after frame 4: OSError: camera unplugged") as err:
        run_live(source, lstm, publish=False)
    assert err.value.summary.frames == 5


def test_missing_columns_are_named(sim):
    pred = train_predictor(sim, "fnn", "2d")
    source = FeatureReplaySource(sim, realtime=False, stop=5)
    source.columns = source.columns[2:]  # pose2d.nose.x/y missing
    with pytest.raises(ValueError, match=r"feature columns \['pose2d.nose.x', 'pose2d.nose.y'\]"):
        run_live(source, pred, publish=False)


def test_real_openpose_recording_with_frames_without_anyone(shared_data, sim, tmp_path):
    """A real OpenPose recording (assembly work place, some frames with nobody) through a 2-D model."""
    from har_utils.importers.openpose import import_openpose

    real = import_openpose(
        shared_data / "openpose_json" / "assembly_lab_testo1", tmp_path / "real", task="ech", image_size=(1920, 1080)
    )
    pred = train_predictor(sim, "lstm1s", "2d", window=4)
    source = FeatureReplaySource(real, realtime=False)
    msgs = []
    summary = run_live(source, pred, publish=False, on_message=msgs.append)
    table = real.recordings[real.recording_ids[0]].table
    pose = [c for c in table.columns if group_of(c) == POSE2D]
    nobody = table[pose].isna().all(axis=1).to_numpy()
    assert summary.frames == len(table) == 2280 and nobody.sum() == 30
    assert [m["no_person"] for m in msgs] == nobody.tolist()
    assert all(m["low_confidence"] for m, n in zip(msgs, nobody) if n)
    assert summary.no_person == 30
    np.testing.assert_allclose([sum(m["probabilities"].values()) for m in msgs], 1.0, atol=1e-5)


def test_har_live_runs_a_logged_model_folder_on_a_replay(sim, lstm, tmp_path, capsys):
    folder = _model_folder(sim, lstm, tmp_path / "model")
    summary_file = tmp_path / "summary.json"
    code = har(
        [
            "live",
            "--model",
            str(folder),
            "--source",
            f"replay:{sim.path}",
            "--recording",
            sim.recording_ids[1],
            "--as-fast-as-possible",
            "--no-publish",
            "--max-frames",
            "25",
            "--print",
            "--summary",
            str(summary_file),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    summary = json.loads(summary_file.read_text())
    assert summary["frames"] == 25 and summary["messages"] == 25 and summary["endpoint"] is None
    assert out.count(" frame ") >= 25 and "latency" in out

    assert har(["live", "--model", str(tmp_path / "nope"), "--source", f"replay:{sim.path}", "--no-publish"]) == 2
    assert "could not load the model" in capsys.readouterr().err
    assert (
        har(["live", "--model", str(folder), "--source", f"replay:{sim.path}", "--recording", "x", "--no-publish"]) == 2
    )
    assert "no recording 'x'" in capsys.readouterr().err


def test_the_camera_path_extracts_the_models_features_from_rgbd_frames(sim):
    from har_utils.capture.sources import SyntheticRGBDSource
    from har_utils.live.runner import FrameFeaturizer
    from har_utils.perception.objects import ColourMarkerDetector

    source = SyntheticRGBDSource("ech", seed=0, fps=13, size=(320, 240), scale=0.3)
    n = 130
    pieces = ["roller", "labyrinth_hanger", "shunt_bracket", "bumper_bracket", "anti_opening_device"]
    featurizer = FrameFeaturizer(
        TruthPoses(source, hide=range(60, 70)),
        ColourMarkerDetector("synthetic", pieces),
        pieces,
        threshold=0.85,
        image_size=(1920, 1080),
    )
    pred = train_predictor(sim, "lstm3s", "all", window=3)
    msgs, features = [], []
    summary = run_live(
        source,
        pred,
        LiveOptions(realtime=False, max_frames=n),
        features=_Tap(featurizer, features),
        publish=False,
        on_message=msgs.append,
    )
    assert summary.frames == n and summary.frames_skipped == 0
    assert {"queue", "pose", "operator", "depth", "objects", "model"} <= set(msgs[0]["stages_ms"])
    for m in msgs:
        validate_message(m)
    F = np.array(features)
    cols = featurizer.columns
    x = F[:, cols.index("pose2d.neck.x")]
    truth = np.array([source.truth(k)["joints_px"][1, 0] for k in range(n)]) * 1920 / 320
    seen = np.ones(n, bool)
    seen[60:70] = False
    np.testing.assert_allclose(x[seen], truth[seen], rtol=1e-6)  # scaled to the model's image size
    assert np.isnan(x[~seen]).all() and [m["no_person"] for m in msgs] == (~seen).tolist()
    z = F[:, cols.index("depth.neck")]
    z_true = np.array([source.truth(k)["joints_z_mm"][1] for k in range(n)])
    # the camera sees the body surface, about a neck radius (~0.05-0.1 m) in front of the joint; the wall is 4 m away
    assert np.isnan(z[~seen]).all() and np.nanmedian(np.abs(z[seen] - z_true[seen])) < 150
    roller = F[:, cols.index("obj.roller")]
    shows_roller = np.array(["roller" in source.truth(k)["pieces"] for k in range(n)])
    assert (roller[shows_roller] >= 0.85).mean() > 0.8 and (roller[~shows_roller] == 0).all()


class _Tap:
    """Wraps a featurizer and keeps every feature vector it returns."""

    def __init__(self, inner, out: list):
        self.inner, self.out = inner, out
        self.columns = inner.columns

    @property
    def last_stages_ms(self):
        return self.inner.last_stages_ms

    def __call__(self, frame):
        x = self.inner(frame)
        self.out.append(x)
        return x


def test_har_live_says_what_is_missing_for_a_camera_source(sim, lstm, tmp_path, capsys):
    import importlib.util

    folder = _model_folder(sim, lstm, tmp_path / "model")
    code = har(["live", "--model", str(folder), "--source", "synthetic:ech", "--no-publish", "--max-frames", "3"])
    err = capsys.readouterr().err
    assert code == 2 and "work-piece features" in err and "--objects" in err  # the lstm uses obj.*
    if importlib.util.find_spec("mediapipe") is None:
        code = har(
            [
                "live",
                "--model",
                str(folder),
                "--source",
                "synthetic:ech",
                "--objects",
                "markers",
                "--no-publish",
                "--max-frames",
                "3",
            ]
        )
        assert code == 2 and "mediapipe" in capsys.readouterr().err.lower()
    code = har(
        [
            "live",
            "--model",
            str(folder),
            "--source",
            "synthetic:ech",
            "--objects",
            "markers",
            "--pose",
            "openpose_json:/nope/keypoints",
            "--no-publish",
        ]
    )
    assert code == 2 and "/nope/keypoints" in capsys.readouterr().err
    # a bad --source is answered about sources (listing replay: too), before --objects is looked at
    code = har(["live", "--model", str(folder), "--source", "foo:bar", "--no-publish"])
    err = capsys.readouterr().err
    assert code == 2 and "unknown source 'foo:bar'" in err and "replay:DATASET" in err and "--objects" not in err
    # a camera that is not there is an error naming it, not a traceback (issue 11)
    if importlib.util.find_spec("mediapipe") is not None:  # the pose backend is made before the source
        code = har(["live", "--model", str(folder), "--source", "webcam:7", "--objects", "markers", "--no-publish"])
        err = capsys.readouterr().err
        assert code == 2 and "no camera at index 7" in err, err
    code = har(
        [
            "live",
            "--model",
            str(folder),
            "--source",
            "synthetic:ech",
            "--objects",
            "yolo:m.onnx,obj.names",
            "--no-publish",
        ]
    )
    assert code == 2 and "write yolo:m.onnx?names=obj.names" in capsys.readouterr().err


@pytest.mark.slow
def test_the_live_notebook_runs_on_a_simulated_replay(tmp_path):
    import nbformat
    import papermill as pm

    from notebook_checks import assert_figures_render

    out = tmp_path / "live.ipynb"
    pm.execute_notebook(
        str(project_root() / "notebooks" / "06_live.ipynb"),
        str(out),
        kernel_name="python3",
        progress_bar=False,
        parameters={"seconds": 2.0, "epochs": 1, "model": "fnn"},
    )
    nb = nbformat.read(out, as_version=4)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    text = "".join(o.get("text", "") for o in outputs)
    assert "frames in" in text and "predictions" in text
    assert any("image/png" in o.get("data", {}) for o in outputs)  # the probability plot
    assert_figures_render(out)


def test_run_live_restores_the_torch_thread_count(sim, lstm):
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        run_live(FeatureReplaySource(sim, realtime=False, stop=3), lstm, LiveOptions(threads=1), publish=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)

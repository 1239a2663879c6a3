"""The stream over MQTT with a real mosquitto: every frame as offline, retained segment and status, the
last will, refused logins, and a broker killed and restarted mid-stream."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from har_utils.live import broker
from har_utils.live.credentials import credentials
from har_utils.live.mqtt import MqttPublisher, topics
from har_utils.live.outlet import Outlets
from har_utils.live.runner import FeatureReplaySource, LiveOptions, run_live
from har_utils.live.stream_messages import SegmentTracker, validate_stream_message
from har_utils.live.targets import PUBLISH_TARGETS, open_outlets
from har_utils.sim.simulator import write_synthetic_dataset
from live_models import train_predictor
from mqtt_parts import Subscriber, running_broker

FRAMES = 120


@pytest.fixture
def mqtt_broker(tmp_path):
    with running_broker(tmp_path / "broker") as state:
        yield state


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return write_synthetic_dataset(
        "ech", tmp_path_factory.mktemp("mqtt") / "ds", seed=5, runs_per_operator=1, scale=0.3
    )


@pytest.fixture(scope="module")
def lstm(sim):
    return train_predictor(sim, "lstm1s", "all", window=6)


def _publisher(state, **kw) -> MqttPublisher:
    return MqttPublisher(
        "127.0.0.1",
        state.port,
        station="cell1",
        credentials=credentials("MQTT", "mqtt://x", user=state.user, environ={"HAR_MQTT_PASSWORD": state.password}),
        **kw,
    )


def _subscriber(state) -> Subscriber:
    sub = Subscriber(state.port, state.user, state.password)
    assert sub.subscribed.wait(10), sub.refused
    return sub


def test_every_frame_reaches_a_subscriber_as_offline_with_segments_and_status(sim, lstm, mqtt_broker):
    sub = _subscriber(mqtt_broker)
    rid = sim.recording_ids[1]
    source = FeatureReplaySource(sim, rid, realtime=False, stop=FRAMES)
    pub = _publisher(mqtt_broker, model_id="lstm-test", config={"lstm_mode": "staggered"})
    assert pub.wait_connected(10), pub.last_error
    seen: list[dict] = []
    summary = run_live(
        source,
        lstm,
        LiveOptions(stall_periods=1000, model_id="lstm-test"),
        publish=Outlets([pub]),
        on_message=seen.append,
    )
    pub.close()
    assert sub.wait(
        lambda _: len(sub.on("prediction")) >= FRAMES and any(m["state"] == "offline" for m in sub.on("status"))
    )
    preds = sub.on("prediction")
    assert summary.frames == FRAMES and pub.sent == FRAMES and pub.undelivered == 0
    assert [m["seq"] for m in preds] == list(range(FRAMES))  # no gaps, in order
    assert [m["frame"] for m in preds] == source.frames.tolist()
    proba = np.array([[m["probabilities"][c] for c in sim.classes] for m in preds])
    X = sim.recordings[rid].matrix(lstm.feature_names)[:FRAMES]
    np.testing.assert_allclose(proba, lstm.predict_proba(X), atol=1e-5, rtol=0)
    for m in preds + sub.on("segment") + sub.on("status"):
        validate_stream_message(m)
    tracker = SegmentTracker("cell1")
    expected = [s for s in (tracker.update(m) for m in seen) if s is not None]
    assert len(expected) >= 1
    got = sub.on("segment")
    assert [(s["segment"], s["action"], s["start_frame"]) for s in got] == [
        (s["segment"], s["action"], s["start_frame"]) for s in expected
    ]
    online = [m for m in sub.on("status") if m["state"] == "online"]
    assert online and online[0]["model_id"] == "lstm-test" and online[0]["config"] == {"lstm_mode": "staggered"}
    assert sub.on("status")[-1]["state"] == "offline" and sub.on("status")[-1]["delivery"]["sent"] == FRAMES
    sub.close()

    late = _subscriber(mqtt_broker)  # a subscriber that comes later gets the retained topics
    assert late.wait(lambda _: late.on("segment") and late.on("status"))
    assert all(retained for t, _, retained in late.messages)
    assert late.on("segment")[-1]["start_frame"] == expected[-1]["start_frame"]
    assert late.on("status")[-1]["state"] == "offline"
    assert not late.on("prediction")  # predictions are not retained
    late.close()


_CRASHER = """
import os, sys, time
from har_utils.live.mqtt import MqttPublisher
from har_utils.live.credentials import credentials
pub = MqttPublisher("127.0.0.1", int(sys.argv[1]), station="crash", keepalive=1,
                    credentials=credentials("MQTT", "mqtt://x"), model_id="crasher")
assert pub.wait_connected(10), pub.last_error
time.sleep(0.5)
print("ready", flush=True)
time.sleep(60)
"""


def test_a_late_subscriber_sees_the_last_will_of_a_recogniser_that_died(mqtt_broker):
    env = {**os.environ, "HAR_MQTT_USER": mqtt_broker.user, "HAR_MQTT_PASSWORD": mqtt_broker.password}
    proc = subprocess.Popen(
        [sys.executable, "-c", _CRASHER, str(mqtt_broker.port)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.kill()  # no goodbye: only the broker can tell
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    sub = Subscriber(mqtt_broker.port, mqtt_broker.user, mqtt_broker.password, topic="har/crash/status")
    assert sub.subscribed.wait(10)
    assert sub.wait(lambda _: sub.on("status") and sub.on("status")[-1]["state"] == "offline")
    last = validate_stream_message(sub.on("status")[-1])
    assert last["model_id"] == "crasher" and last["station"] == "crash"
    sub.close()


@pytest.mark.parametrize("user,password", [(None, None), ("har", "wrong"), ("nobody", "x")])
def test_the_broker_refuses_anonymous_and_wrong_passwords(mqtt_broker, user, password):
    creds = credentials("MQTT", "mqtt://x", user=user, environ={"HAR_MQTT_PASSWORD": password} if password else {})
    pub = MqttPublisher("127.0.0.1", mqtt_broker.port, credentials=creds, reconnect_min=1, reconnect_max=1)
    try:
        assert not pub.wait_connected(2)
        deadline = time.monotonic() + 10
        while pub.last_error is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "refused" in (pub.last_error or "")
        pub.send_bytes(b'{"gap": true}')
    finally:
        pub.close()
    assert pub.sent == 0 and pub.undelivered == 1  # counted, not lost silently


def test_a_password_in_the_target_url_is_refused_and_options_are_checked():
    with pytest.raises(ValueError, match="password in the URL is refused"):
        open_outlets(["mqtt://har:secret@127.0.0.1:1883"])
    with pytest.raises(ValueError, match="unknown option 'statoin'"):
        open_outlets(["mqtt://127.0.0.1?statoin=x"])
    assert {"zmq", "tcp", "mqtt", "mqtts", "opcua"} <= set(PUBLISH_TARGETS.names)
    assert topics("factory/hall2", "cell7")["segment"] == "factory/hall2/cell7/segment"


def _publishing_never_held_recognition_up(summary, outage_s: float, fps: float) -> None:
    """A publish that waited on the lost broker would cost recognition every frame of the outage
    (and show in the frame path's publish time); one or two frames can go to the scheduler when the
    2-core machine is busy with the broker's restart, so the bound is far from both."""
    assert summary.skipped_by.get("recognition", 0) <= 2 < outage_s * fps / 4, summary.skipped_by
    assert summary.publish_ms["max"] < 1000.0 * outage_s / 4, summary.publish_ms


def test_recognition_goes_on_while_the_broker_is_killed_and_restarted(sim, lstm, mqtt_broker, tmp_path):
    """Broker down mid-stream: no frame lost by recognition, losses counted, reconnection and retained
    status again once it is back."""
    sub = _subscriber(mqtt_broker)
    n = 160
    source = FeatureReplaySource(sim, sim.recording_ids[0], realtime=True, speed=2.0, stop=n)  # 26 fps
    pub = _publisher(mqtt_broker, reconnect_min=1, reconnect_max=2)
    assert pub.wait_connected(10)
    result: dict = {}
    runner = threading.Thread(
        target=lambda: result.update(
            summary=run_live(source, lstm, LiveOptions(stall_periods=1000), publish=Outlets([pub]))
        )
    )
    runner.start()
    assert sub.wait(lambda _: len(sub.on("prediction")) >= 20)
    os.kill(mqtt_broker.pid, signal.SIGKILL)  # killed, no goodbye; then the same port again
    os.waitpid(mqtt_broker.pid, 0)
    down_at = len(sub.on("prediction"))
    time.sleep(1.0)
    broker.start(mqtt_broker.dir, port=mqtt_broker.port, user=mqtt_broker.user, password=mqtt_broker.password)
    runner.join(60)
    assert not runner.is_alive()
    pub.close()
    summary = result["summary"]
    assert summary.frames + summary.frames_skipped == n
    _publishing_never_held_recognition_up(summary, outage_s=1.0, fps=26)
    assert pub.connects >= 2 and pub.undelivered > 0
    assert sub.wait(lambda _: any(m["state"] == "online" for m in sub.on("status")[1:]))  # re-announced
    again = [m for m in sub.on("status")[1:] if m["state"] == "online"][0]
    assert again["delivery"]["undelivered"] > 0 and again["delivery"]["reconnects"] >= 1  # losses told
    assert pub.sent + pub.undelivered == summary.messages
    assert sub.wait(lambda _: len(sub.on("prediction")) > down_at)  # the subscriber got messages again
    seqs = [m["seq"] for m in sub.on("prediction")]
    assert seqs == sorted(seqs) and max(seqs) > down_at and len(seqs) < summary.messages  # a gap: the loss
    sub.close()


def test_har_live_publishes_to_mqtt_and_zeromq_at_once(sim, lstm, mqtt_broker, tmp_path, capsys):
    import json

    import zmq

    from har_utils.cli import main
    from har_utils.core.features import group_slices
    from har_utils.live.publish import DEFAULT_TOPIC
    from har_utils.models.model_file import save_predictor
    from har_utils.models.train import resolve_hparams

    folder = save_predictor(
        tmp_path / "model",
        lstm,
        model="lstm1s",
        groups=group_slices(sim.feature_groups("all")),
        hparams=resolve_hparams("lstm1s", {"epochs": 1, "threads": 1, "window": 6}, 0),
        info={"task": sim.task, "fps": sim.manifest.fps},
    )
    sub = _subscriber(mqtt_broker)
    port = broker.free_port()
    ctx = zmq.Context()
    zsub = ctx.socket(zmq.SUB)
    zsub.setsockopt(zmq.SUBSCRIBE, DEFAULT_TOPIC.encode())
    zsub.connect(f"tcp://127.0.0.1:{port}")
    summary_file = tmp_path / "summary.json"
    target = (
        f"mqtt://127.0.0.1:{mqtt_broker.port}/har?station=cli&user={mqtt_broker.user}"
        f"&password_file={mqtt_broker.dir}/password"
    )
    code = main(
        [
            "live",
            "--model",
            str(folder),
            "--source",
            f"replay:{sim.path}",
            "--recording",
            sim.recording_ids[1],
            "--as-fast-as-possible",
            "--max-frames",
            "40",
            "--publish",
            target,
            "--publish",
            f"tcp://127.0.0.1:{port}",
            "--wait-subscribers",
            "1",
            "--summary",
            str(summary_file),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    summary = json.loads(summary_file.read_text())
    mqtt_row, zmq_row = summary["outlets"]
    assert mqtt_row["endpoint"].startswith("mqtt://") and mqtt_row["sent"] == 40 and mqtt_row["undelivered"] == 0
    assert zmq_row["sent"] == 40 and "undelivered" in out
    assert sub.wait(lambda _: len([m for t, m, _ in sub.messages if t == "har/cli/prediction"]) == 40)
    got = []
    while zsub.poll(2000):
        got.append(json.loads(zsub.recv_multipart()[1]))
        if len(got) == 40:
            break
    assert [m["seq"] for m in got] == list(range(40))
    zsub.close(0)
    ctx.term()
    sub.close()
    assert main(["live", "--model", str(folder), "--source", f"replay:{sim.path}", "--publish", "mqtt"]) == 2
    assert "give the" in capsys.readouterr().err


def test_har_broker_start_status_stop(tmp_path, capsys):
    from har_utils.cli import main
    from mqtt_parts import mosquitto_or_skip

    mosquitto_or_skip()
    folder = tmp_path / "b"
    port = str(broker.free_port())
    try:
        assert main(["broker", "start", "--dir", str(folder), "--port", port]) == 0
        assert f"mqtt://127.0.0.1:{port}" in capsys.readouterr().out
        assert main(["broker", "status", "--dir", str(folder)]) == 0
        assert "password" not in (folder / "mosquitto.conf").read_text().split("password_file")[0]
        assert oct((folder / "password").stat().st_mode)[-3:] == "600"
        sub = Subscriber(int(port), None, None)  # anonymous: refused
        assert not sub.subscribed.wait(2) and sub.refused
        sub.close()
    finally:
        assert main(["broker", "stop", "--dir", str(folder)]) == 0
    assert main(["broker", "status", "--dir", str(folder)]) == 3


class BlackHole(threading.Thread):
    """A TCP relay to the broker that can go silent: while `paused`, bytes in both directions are
    swallowed and the connections stay open, as when a switch or a cable between cell and broker fails."""

    def __init__(self, upstream_port: int):
        super().__init__(daemon=True)
        self.upstream_port = upstream_port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.paused = threading.Event()
        self.start()

    def run(self):
        while True:
            try:
                down, _ = self.listener.accept()
            except OSError:
                return
            up = socket.create_connection(("127.0.0.1", self.upstream_port))
            for a, b in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src, dst):
        try:
            while data := src.recv(65536):
                if not self.paused.is_set():
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.close()
                except OSError:
                    pass

    def close(self):
        self.listener.close()


def test_a_silent_network_drop_ends_in_the_last_will_and_a_reconnection(sim, lstm, mqtt_broker):
    """The network to the broker goes silent mid-stream: recognition goes on, the broker tells the
    subscribers offline (the last will, after 1.5 x keepalive), and the publisher comes back by itself."""
    sub = _subscriber(mqtt_broker)
    relay = BlackHole(mqtt_broker.port)
    pub = MqttPublisher(
        "127.0.0.1",
        relay.port,
        station="cell1",
        keepalive=1,
        reconnect_min=1,
        reconnect_max=1,
        credentials=credentials(
            "MQTT", "mqtt://x", user=mqtt_broker.user, environ={"HAR_MQTT_PASSWORD": mqtt_broker.password}
        ),
    )
    assert pub.wait_connected(10)
    n = 200
    source = FeatureReplaySource(sim, sim.recording_ids[0], realtime=True, speed=2.0, stop=n)
    result: dict = {}
    runner = threading.Thread(
        target=lambda: result.update(
            summary=run_live(source, lstm, LiveOptions(stall_periods=1000), publish=Outlets([pub]))
        )
    )
    runner.start()
    assert sub.wait(lambda _: len(sub.on("prediction")) >= 20)
    relay.paused.set()
    assert sub.wait(lambda _: any(m["state"] == "offline" for m in sub.on("status")))  # the will
    relay.paused.clear()
    runner.join(60)
    assert not runner.is_alive()
    assert sub.wait(lambda _: sub.on("status")[-1]["state"] == "online")  # back again
    pub.close()
    relay.close()
    summary = result["summary"]
    assert summary.frames + summary.frames_skipped == n
    _publishing_never_held_recognition_up(summary, outage_s=1.5, fps=26)
    assert pub.connects >= 2
    seqs = [m["seq"] for m in sub.on("prediction")]
    assert seqs == sorted(seqs) and len(seqs) < summary.messages and max(seqs) > 20
    sub.close()


def _tls_files(folder):
    """A CA and a server certificate for 127.0.0.1 signed by it (PEM files), made for the test."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)

    def cert(subject, issuer, key, sign_key, ca: bool, san=None):
        b = (
            x509.CertificateBuilder()
            .subject_name(subject)
            .issuer_name(issuer)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if san:
            b = b.add_extension(x509.SubjectAlternativeName(san), critical=False)
        return b.sign(sign_key, hashes.SHA256())

    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "har test CA")])
    ca = cert(ca_name, ca_name, ca_key, ca_key, True)
    server = cert(
        x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "127.0.0.1")]),
        ca_name,
        key,
        ca_key,
        False,
        [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))],
    )
    files = folder / "ca.pem", folder / "server.pem", folder / "server.key"
    files[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files[1].write_bytes(server.public_bytes(serialization.Encoding.PEM))
    files[2].write_bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return [str(f) for f in files]


def test_mqtts_checks_the_brokers_certificate(tmp_path, monkeypatch):
    from mqtt_parts import mosquitto_or_skip

    mosquitto_or_skip()
    folder = tmp_path / "tls-broker"
    folder.mkdir()
    ca, cert, key = _tls_files(folder)
    state = broker.start(folder, port=broker.free_port(), tls=(ca, cert, key))
    monkeypatch.setenv("HAR_MQTT_PASSWORD", state.password)
    try:
        trusted = open_outlets([f"mqtts://127.0.0.1:{state.port}/har?user={state.user}&ca={ca}"])
        untrusted = open_outlets([f"mqtts://127.0.0.1:{state.port}/har?user={state.user}"])  # the system's CAs
        try:
            assert trusted.outlets[0].wait_connected(10), trusted.outlets[0].last_error
            assert not untrusted.outlets[0].wait_connected(2)
            deadline = time.monotonic() + 10
            while untrusted.outlets[0].last_error is None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert "TLS" in (untrusted.outlets[0].last_error or "")
        finally:
            trusted.close()
            untrusted.close()
    finally:
        broker.stop(folder)

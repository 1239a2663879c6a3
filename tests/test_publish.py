"""The prediction stream: ZeroMQ publishing that never blocks, the readiness handshake, the message schema."""

from __future__ import annotations

import importlib.util
import inspect
import json
import re
import subprocess
import sys

import numpy as np
import pytest
import zmq

from har_utils.core.paths import project_root
from har_utils.live.publish import (
    DEFAULT_ENDPOINT,
    DEFAULT_TOPIC,
    SCHEMA_VERSION,
    PredictionPublisher,
    gap_message,
    load_schema,
    prediction_message,
    to_json,
    validate_message,
)
from har_utils.live.streaming import StreamStep

ANY_PORT = "tcp://127.0.0.1:*"
CLASSES = ["start_pose", "handover", "rollers"]
SUBSCRIBER = project_root() / "examples" / "subscriber.py"


def _step(frame: int = 0, proba=(0.1, 0.7, 0.2), **kw) -> StreamStep:
    p = np.asarray(proba, dtype=np.float32)
    k = int(p.argmax())
    base = dict(
        frame=frame,
        proba=p,
        action=CLASSES[k],
        action_index=k,
        confidence=float(p[k]),
        missing_fraction=0.0,
        no_person=False,
        low_confidence=False,
    )
    return StreamStep(**{**base, **kw})


def _prediction(seq: int = 0, **kw) -> dict:
    return prediction_message(
        seq=seq,
        frame=seq,
        stream_time=seq / 13,
        step=_step(seq),
        classes=CLASSES,
        model_id="runs:/abc/model",
        latency_ms=1.5,
        stages_ms={"model": 0.4},
        **kw,
    )


@pytest.fixture
def sub_socket():
    ctx = zmq.Context()
    socks = []

    def make(endpoint: str, rcvhwm: int | None = None) -> zmq.Socket:
        s = ctx.socket(zmq.SUB)
        s.setsockopt(zmq.LINGER, 0)
        if rcvhwm is not None:
            s.setsockopt(zmq.RCVHWM, rcvhwm)
        s.setsockopt(zmq.SUBSCRIBE, DEFAULT_TOPIC.encode())
        s.connect(endpoint)
        socks.append(s)
        return s

    yield make
    for s in socks:
        s.close(0)
    ctx.term()


def test_the_default_endpoint_is_this_machine_only():
    assert DEFAULT_ENDPOINT.startswith("tcp://127.0.0.1:")
    assert inspect.signature(PredictionPublisher).parameters["endpoint"].default == DEFAULT_ENDPOINT
    with PredictionPublisher(ANY_PORT) as pub:
        assert pub.endpoint.startswith("tcp://127.0.0.1:") and not pub.endpoint.endswith("*")


def test_handshake_then_every_message_arrives_in_order(sub_socket):
    # 300 messages in one burst: the queue must hold them all (the default 100 drops a burst's excess,
    # which a 13 fps stream never is)
    with PredictionPublisher(ANY_PORT, sndhwm=1000) as pub:
        assert pub.wait_for_subscribers(1, timeout=0.2) is False  # nobody yet: times out, says so
        sub = sub_socket(pub.endpoint)
        assert pub.wait_for_subscribers(1, timeout=10)
        assert pub.subscribers == 1
        for i in range(300):
            assert pub.publish(_prediction(i))
        got = []
        while len(got) < 300 and sub.poll(5000):
            topic, payload = sub.recv_multipart()
            assert topic == DEFAULT_TOPIC.encode()
            got.append(json.loads(payload))
        assert [m["seq"] for m in got] == list(range(300))
        assert pub.sent == 300 and pub.dropped == 0


def test_a_subscriber_that_never_reads_does_not_block_the_publisher(sub_socket):
    with PredictionPublisher(ANY_PORT, sndhwm=5) as pub:
        sub = sub_socket(pub.endpoint, rcvhwm=5)
        assert pub.wait_for_subscribers(1, timeout=10)
        big = "x" * 20000  # 20 kB each: far more than the socket buffers hold
        for i in range(3000):
            pub.publish({**_prediction(i), "padding": big})
        assert pub.sent == 3000  # every send returned at once
        received = 0
        while sub.poll(500):
            sub.recv_multipart()
            received += 1
        assert 0 < received < 3000  # the excess was dropped for this subscriber only


def test_unsubscribing_and_a_closed_subscriber_are_noticed(sub_socket):
    with PredictionPublisher(ANY_PORT) as pub:
        a = sub_socket(pub.endpoint)
        b = sub_socket(pub.endpoint)
        assert pub.wait_for_subscribers(2, timeout=10)
        a.setsockopt(zmq.UNSUBSCRIBE, DEFAULT_TOPIC.encode())
        b.close(0)
        deadline = 50
        while pub.subscribers and deadline:
            pub.wait_for_subscribers(99, timeout=0.1)  # just polls the notices for a while
            deadline -= 1
        assert pub.subscribers == 0
        assert pub.publish(_prediction(0))  # nobody listens: still fine


def test_a_busy_endpoint_is_a_clear_error():
    with PredictionPublisher(ANY_PORT) as pub:
        with pytest.raises(OSError, match=f"cannot bind the prediction stream to '{pub.endpoint}'"):
            PredictionPublisher(pub.endpoint)


def test_the_example_subscriber_prints_the_stream():
    with PredictionPublisher(ANY_PORT) as pub:
        proc = subprocess.Popen(
            [sys.executable, str(SUBSCRIBER), "--endpoint", pub.endpoint, "--count", "4", "--timeout", "20", "--json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert pub.wait_for_subscribers(1, timeout=20), proc.stderr.read() if proc.poll() is not None else ""
            for i in range(3):
                pub.publish(_prediction(i))
            pub.publish(gap_message(seq=3, last_frame=2, stream_time=0.5, gap_seconds=0.3, model_id="runs:/abc/model"))
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, err
    messages = [validate_message(line) for line in out.splitlines()]
    assert [m["seq"] for m in messages] == [0, 1, 2, 3] and messages[-1]["gap"] is True
    spec = importlib.util.spec_from_file_location("subscriber_example", SUBSCRIBER)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    line = example.describe(messages[1])
    assert "frame 1" in line and "handover" in line and "0.70" in line
    assert "GAP" in example.describe(messages[3])


# ----------------------------------------------------------------------------- schema


def test_messages_follow_the_schema():
    schema = load_schema()
    assert schema["properties"]["schema"]["const"] == SCHEMA_VERSION
    msg = validate_message(to_json(_prediction(7, frames_skipped=2, decoded_frame=3)))
    assert msg["probabilities"] == pytest.approx({"start_pose": 0.1, "handover": 0.7, "rollers": 0.2})
    assert msg["action"] == "handover" and msg["frames_skipped"] == 2 and msg["decoded"] is None
    decoded = _prediction(8, decoded_frame=2)
    assert decoded["decoded"] is None  # the step carries no decoded label
    step = _step(8, decoded_frame=2, decoded_action="start_pose", decoded_index=0)
    msg = prediction_message(
        seq=8,
        frame=120,
        stream_time=9.2,
        step=step,
        classes=CLASSES,
        model_id="m",
        latency_ms=2.0,
        stages_ms={},
        decoded_frame=114,
    )
    assert validate_message(msg)["decoded"] == {"frame": 114, "action": "start_pose"}
    gap = validate_message(gap_message(seq=9, last_frame=None, stream_time=1.0, gap_seconds=1.0, model_id="m"))
    assert gap["gap"] and gap["frame"] is None and gap["low_confidence"]


@pytest.mark.parametrize(
    "change, field",
    [
        ({"confidence": 1.5}, "confidence"),
        ({"seq": -1}, "seq"),
        ({"schema": "har.prediction/0"}, "schema"),
        ({"probabilities": {"rollers": "high"}}, "probabilities/rollers"),
        ({"gap": True}, "action"),  # a gap message carries no action
        ({"decoded": {"frame": 3}}, "decoded"),
    ],
)
def test_schema_violations_name_the_field(change, field):
    with pytest.raises(ValueError, match=f"field {field}"):
        validate_message({**_prediction(1), **change})
    missing = _prediction(1)
    del missing["model_id"]
    with pytest.raises(ValueError, match="model_id"):
        validate_message(missing)


def test_nan_is_not_sent_as_json():
    with pytest.raises(ValueError, match="latency_ms"):
        to_json({**_prediction(0), "latency_ms": float("nan")})
    msg = _prediction(0)
    msg["probabilities"]["rollers"] = float("inf")
    with pytest.raises(ValueError, match=r"\['probabilities.rollers'\]"):
        to_json(msg)


def test_the_schema_document_describes_every_field():
    doc = (project_root() / "docs" / "stream_schema.md").read_text()
    for name in load_schema()["properties"]:
        assert f"`{name}`" in doc, name
    assert SCHEMA_VERSION in doc and DEFAULT_ENDPOINT in doc
    examples = re.findall(r"```json\n(.*?)```", doc, flags=re.S)
    assert len(examples) == 2
    kinds = [validate_message(json.loads(e))["gap"] for e in examples]
    assert kinds == [False, True]

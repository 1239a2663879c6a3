"""Shared parts of the MQTT tests: a real mosquitto on a free loopback port, and a paho subscriber."""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time

import pytest

from har_utils.live import broker


def mosquitto_or_skip() -> None:
    try:
        broker.mosquitto_binary()
    except broker.BrokerError as e:
        if os.environ.get("HAR_REQUIRE_MOSQUITTO"):  # CI (.ci/run): the tests must run, not skip
            raise
        pytest.skip(str(e))


class Subscriber:
    """A paho client subscribed to `topic` that keeps every (topic, payload dict, retained) it gets."""

    def __init__(self, port: int, user: str | None, password: str | None, topic: str = "har/#"):
        import paho.mqtt.client as paho

        self.messages: list[tuple[str, dict, bool]] = []
        self.subscribed = threading.Event()
        self.refused: str | None = None
        self.client = paho.Client(paho.CallbackAPIVersion.VERSION2, protocol=paho.MQTTv311)
        if user is not None:
            self.client.username_pw_set(user, password)
        self.client.reconnect_delay_set(1, 1)

        def on_connect(client, userdata, flags, rc, properties=None):
            if rc.is_failure:
                self.refused = str(rc)
                return
            client.subscribe(topic, qos=1)

        self.client.on_connect = on_connect
        self.client.on_subscribe = lambda *a: self.subscribed.set()
        self.client.on_message = lambda c, u, m: self.messages.append((m.topic, json.loads(m.payload), m.retain))
        self.client.connect_async("127.0.0.1", port, keepalive=5)
        self.client.loop_start()

    def wait(self, predicate, timeout: float = 20.0) -> bool:
        """Wait until predicate(messages) holds (a bound for a loaded machine, not a timing assertion)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate(self.messages):
                return True
            time.sleep(0.05)
        return predicate(self.messages)

    def on(self, suffix: str) -> list[dict]:
        return [m for t, m, _ in self.messages if t.endswith("/" + suffix)]

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


@contextlib.contextmanager
def running_broker(folder):
    """A mosquitto of our own (har broker's code) on a free port, password file, anonymous off."""
    mosquitto_or_skip()
    state = broker.start(folder, port=broker.free_port())
    try:
        yield state
    finally:
        broker.stop(folder)

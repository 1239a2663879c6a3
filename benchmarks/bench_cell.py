"""The robot cell's transports: camera-to-subscriber latency over ZeroMQ, MQTT and OPC UA, and a broker restart.

    python benchmarks/bench_cell.py [--seconds 60] [--fps 30] [--figure docs/cell_latency.png] [--json out.json]

1. Latency: a 1S-LSTM (trained one epoch on simulated ECH; latency does not depend on its weights)
   recognises feature frames delivered as a camera delivers them at `--fps` (each frame at its
   time, a late one dropped) for `--seconds`, published by ONE `run_live` to all three transports at
   once, as a cell would run it: ZeroMQ (a SUB socket), MQTT QoS 0 through a local mosquitto
   (`har broker`'s code, loopback, password) to a paho subscriber, and our OPC UA server
   (Basic256Sha256 Sign & Encrypt) to an asyncua client with a data-change subscription on
   `CaptureTime` (publishing interval `--opcua-interval`, default 20 ms, sampling on every write).
   Latency per message: the subscriber's receive time minus the time the frame left the source
   (the message's `time` - `latency_ms`), same host clock. Also: frames skipped by recognition
   (target 0), and per transport messages received. Targets: p99 <= 70 ms MQTT, <= 100 ms OPC UA.
2. Broker restart: mid-stream mosquitto is killed (SIGKILL) and started again on the same port
   after `--down` s; messages lost at the subscriber (seq numbers never received) and the time from
   the broker listening again to the first prediction received.

On a shared machine p99 is set by the other processes: the load average is printed with the results.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zmq

from har_utils.capture.sources import Pacer
from har_utils.core.features import group_slices
from har_utils.live import broker
from har_utils.live.credentials import Credentials
from har_utils.live.mqtt import MqttPublisher
from har_utils.live.opcua import NAMESPACE, OpcUaServer
from har_utils.live.outlet import Outlets
from har_utils.live.publish import DEFAULT_TOPIC, PredictionPublisher
from har_utils.live.runner import FeatureFrame, LiveOptions, run_live
from har_utils.models.train import build_classifier
from har_utils.sim.simulator import write_synthetic_dataset

OPCUA_USER = Credentials("cell", "bench-password")


class CameraRate:
    """A recording's feature rows, looped, delivered at `fps` as a camera delivers (sources.Pacer)."""

    def __init__(self, X: np.ndarray, columns, fps: float, seconds: float):
        self.X, self.columns, self.fps, self.n = X, list(columns), float(fps), int(seconds * fps)
        self.realtime, self.nominal_fps = True, float(fps)
        self._pacer = None

    @property
    def dropped(self) -> int:
        return self._pacer.dropped if self._pacer else 0

    def __iter__(self):
        self._pacer = Pacer(1.0 / self.fps, 1.0)
        for i in range(self.n):
            if self._pacer.admit(i / self.fps):
                yield FeatureFrame(index=i, time=i / self.fps, features=self.X[i % len(self.X)].copy())

    def close(self) -> None:
        pass


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _left_source(msg: dict) -> float:
    return msg["time"] - (msg["latency_ms"] or 0.0) / 1000.0


class ZmqSubscriber(threading.Thread):
    def __init__(self, endpoint: str):
        super().__init__(daemon=True)
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.SUBSCRIBE, DEFAULT_TOPIC.encode())
        self.sock.connect(endpoint)
        self.latency, self.seqs, self.stop = [], [], threading.Event()
        self.start()

    def run(self):
        while not self.stop.is_set():
            if self.sock.poll(100):
                msg = json.loads(self.sock.recv_multipart()[1])
                if not msg["gap"]:
                    self.latency.append(1000 * (time.time() - _left_source(msg)))
                    self.seqs.append(msg["seq"])
        self.sock.close(0)
        self.ctx.term()


class MqttSubscriber:
    def __init__(self, port: int, user: str, password: str, topic: str = "har/+/prediction"):
        import paho.mqtt.client as paho

        self.latency, self.seqs, self.received_at = [], [], []
        self.subscribed = threading.Event()
        self.client = paho.Client(paho.CallbackAPIVersion.VERSION2)
        self.client.username_pw_set(user, password)
        self.client.reconnect_delay_set(1, 1)
        self.client.on_connect = lambda c, *a: c.subscribe(topic, qos=0)
        self.client.on_subscribe = lambda *a: self.subscribed.set()
        self.client.on_message = self._on_message
        self.client.connect_async("127.0.0.1", port, keepalive=5)
        self.client.loop_start()

    def _on_message(self, client, userdata, m):
        now = time.time()
        msg = json.loads(m.payload)
        if not msg["gap"]:
            self.latency.append(1000 * (now - _left_source(msg)))
            self.seqs.append(msg["seq"])
            self.received_at.append(time.monotonic())

    def close(self):
        self.client.disconnect()
        self.client.loop_stop()


class OpcUaSubscriber(threading.Thread):
    """An asyncua client in its own thread and loop: data changes of CaptureTime -> latency."""

    def __init__(self, url: str, cert_key, interval_ms: float):
        super().__init__(daemon=True)
        self.url, self.cert_key, self.interval_ms = url, cert_key, interval_ms
        self.latency, self.ready, self.stop = [], threading.Event(), threading.Event()
        self.start()

    def datachange_notification(self, node, value, data):
        now = time.time()
        if value.year > 1970:
            self.latency.append(1000 * (now - value.replace(tzinfo=__import__("datetime").UTC).timestamp()))

    async def _main(self):
        from asyncua import Client, ua
        from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256

        client = Client(self.url, timeout=20)
        client.application_uri = "urn:har-utils:bench-client"
        client.set_user(OPCUA_USER.user)
        client.set_password(OPCUA_USER.password)
        await client.set_security(
            SecurityPolicyBasic256Sha256,
            str(self.cert_key[0]),
            str(self.cert_key[1]),
            mode=ua.MessageSecurityMode.SignAndEncrypt,
        )
        async with client:
            idx = await client.get_namespace_index(NAMESPACE)
            station = await client.nodes.objects.get_child(f"{idx}:station1")
            sub = await client.create_subscription(self.interval_ms, self)
            await sub.subscribe_data_change(
                await station.get_child(f"{idx}:CaptureTime"), queuesize=1000, sampling_interval=0
            )
            self.ready.set()
            while not self.stop.is_set():
                await asyncio.sleep(0.1)

    def run(self):
        asyncio.run(self._main())


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    if not len(v):
        return {"n": 0}
    return {
        "n": int(len(v)),
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
    }


def _model(tmp: Path):
    ds = write_synthetic_dataset("ech", tmp / "ds", seed=5, runs_per_operator=1, scale=0.5)
    groups = ds.feature_groups("all")
    columns = [c for cols in groups.values() for c in cols]
    rec = ds.recordings[ds.recording_ids[0]]
    clf = build_classifier(
        "lstm1s",
        len(ds.classes),
        group_slices(groups),
        {"epochs": 1, "threads": 1, "window": 3},
        seed=0,
        class_names=ds.classes,
        feature_names=columns,
    )
    clf.fit([(rec.matrix(columns), rec.label_ids(ds.classes))], [], progress=False)
    return clf.predictor, rec.matrix(columns), columns


def _client_cert(folder: Path):
    from asyncua.crypto.cert_gen import setup_self_signed_certificate
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key, cert = folder / "client_key.pem", folder / "client_cert.der"
    asyncio.run(
        setup_self_signed_certificate(
            key,
            cert,
            "urn:har-utils:bench-client",
            "localhost",
            [ExtendedKeyUsageOID.CLIENT_AUTH],
            {"commonName": "bench"},
        )
    )
    return cert, key


def latency(tmp: Path, predictor, X, columns, state, seconds: float, fps: float, interval_ms: float) -> dict:
    zmq_pub = PredictionPublisher("tcp://127.0.0.1:*")
    mqtt_pub = MqttPublisher("127.0.0.1", state.port, credentials=Credentials(state.user, state.password))
    opcua_port = broker.free_port()
    opcua = OpcUaServer("127.0.0.1", opcua_port, credentials=OPCUA_USER, pki=tmp / "pki")
    zsub = ZmqSubscriber(zmq_pub.endpoint)
    msub = MqttSubscriber(state.port, state.user, state.password)
    osub = OpcUaSubscriber(opcua.endpoint, _client_cert(tmp), interval_ms)
    assert zmq_pub.wait_for_subscribers(1, 20) and msub.subscribed.wait(20) and osub.ready.wait(60)
    assert mqtt_pub.wait_connected(20)
    outlets = Outlets([zmq_pub, mqtt_pub, opcua])
    summary = run_live(
        CameraRate(X, columns, fps, seconds), predictor, LiveOptions(stall_periods=1000), publish=outlets
    )
    time.sleep(1.0)  # the last messages on their way
    osub.stop.set()
    osub.join(10)  # the OPC UA client leaves before its server closes
    outlets.close()
    zsub.stop.set()
    msub.close()
    zsub.join(5)
    return {
        "frames": summary.frames,
        "frames_skipped": summary.frames_skipped,
        "skipped_by": summary.skipped_by,
        "fps": summary.fps,
        "recognition_latency_ms": summary.latency_ms,
        "zeromq": _stats(zsub.latency),
        "mqtt": _stats(msub.latency),
        "opcua": _stats(osub.latency),
        "outlets": outlets.report(),
        "samples": {"zeromq": zsub.latency, "mqtt": msub.latency, "opcua": osub.latency},
    }


def broker_restart(predictor, X, columns, state, fps: float, down: float) -> dict:
    pub = MqttPublisher(
        "127.0.0.1", state.port, credentials=Credentials(state.user, state.password), reconnect_min=1, reconnect_max=2
    )
    sub = MqttSubscriber(state.port, state.user, state.password)
    assert pub.wait_connected(20) and sub.subscribed.wait(20)
    seconds = 6.0 + down + 6.0
    result = {}
    runner = threading.Thread(
        target=lambda: result.update(
            summary=run_live(
                CameraRate(X, columns, fps, seconds), predictor, LiveOptions(stall_periods=1000), publish=Outlets([pub])
            )
        )
    )
    runner.start()
    time.sleep(6.0)
    os.kill(state.pid, signal.SIGKILL)
    killed_at = time.monotonic()
    time.sleep(down)
    restarted = broker.start(state.dir, port=state.port, user=state.user, password=state.password)
    back_at = time.monotonic()
    runner.join(seconds + 30)
    pub.close()
    time.sleep(0.5)
    sub.close()
    summary = result["summary"]
    after = [t for t in sub.received_at if t > back_at]
    received = set(sub.seqs)
    published = summary.messages
    return {
        "down_s": round(back_at - killed_at, 2),
        "published": published,
        "received": len(received),
        "lost": published - len(received),
        "undelivered_counted": pub.undelivered,
        "recover_s": (after[0] - back_at) if after else None,
        "reconnects": max(0, pub.connects - 1),
        "frames_skipped_by_recognition": summary.skipped_by.get("recognition", 0),
        "pid": restarted.pid,
    }


def figure(samples: dict, path: Path, fps: float, seconds: float, interval_ms: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2))
    top = max(np.percentile(v, 99.5) for v in samples.values() if len(v))
    bins = np.linspace(0, top, 80)
    for name, v in samples.items():
        if len(v):
            ax.hist(
                v,
                bins=bins,
                histtype="step",
                linewidth=1.5,
                label=f"{name}: p50 {np.percentile(v, 50):.1f} ms, p99 {np.percentile(v, 99):.1f} ms",
            )
    ax.set_xlabel("camera -> subscriber latency (ms)")
    ax.set_ylabel("messages")
    ax.set_title(
        f"{fps:.0f} fps for {seconds:.0f} s, all three at once (OPC UA publishing interval {interval_ms:.0f} ms)",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=150)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--opcua-interval", type=float, default=20.0, help="OPC UA publishing interval, ms")
    ap.add_argument("--down", type=float, default=2.0, help="seconds the broker stays down")
    ap.add_argument("--figure", type=Path, default=None, help="write the latency histogram here (PNG)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        predictor, X, columns = _model(tmp)
        state = broker.start(tmp / "broker", port=broker.free_port())
        try:
            print(f"load average before: {load_average()}", flush=True)
            lat = latency(tmp, predictor, X, columns, state, args.seconds, args.fps, args.opcua_interval)
            print(
                f"1. camera -> subscriber at {args.fps:.0f} fps for {args.seconds:.0f} s, one run_live to all three "
                f"(OPC UA publishing interval {args.opcua_interval:.0f} ms); load average {load_average()}"
            )
            print(
                f"   frames {lat['frames']}, skipped {lat['frames_skipped']} {lat['skipped_by'] or ''}, "
                f"{lat['fps']:.1f} fps; recognition (source -> message built) p50 "
                f"{lat['recognition_latency_ms']['p50']:.2f} ms p99 {lat['recognition_latency_ms']['p99']:.2f} ms"
            )
            print(f"   {'transport':<10} {'received':>9} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}  target p99")
            for name, target in (("zeromq", None), ("mqtt", 70.0), ("opcua", 100.0)):
                s = lat[name]
                met = "ok" if s.get("p99", 1e9) <= (target or 0) else "MISSED"
                ok = "" if target is None else f"<= {target:.0f} {met}"
                print(
                    f"   {name:<10} {s['n']:>9} {s.get('p50', float('nan')):8.2f} {s.get('p99', float('nan')):8.2f} "
                    f"{s.get('max', float('nan')):8.2f}  {ok}"
                )
            for row in lat["outlets"]:
                print(f"   outlet {row}")
            if args.figure:
                figure(lat["samples"], args.figure, args.fps, args.seconds, args.opcua_interval)
                print(f"   figure: {args.figure}")
            rs = broker_restart(predictor, X, columns, state, args.fps, args.down)
            state = broker.BrokerState.load(tmp / "broker")
            print(
                f"2. broker killed (SIGKILL) mid-stream, down {rs['down_s']} s: {rs['lost']} of {rs['published']} "
                f"messages lost at the subscriber ({rs['undelivered_counted']} counted undelivered by the outlet), "
                f"first prediction {rs['recover_s']:.2f} s after the broker listened again, frames skipped by "
                f"recognition {rs['frames_skipped_by_recognition']}; load average {load_average()}"
                if rs["recover_s"] is not None
                else f"2. no message after the restart: {rs}"
            )
        finally:
            broker.stop(tmp / "broker")
    if args.json:
        lat.pop("samples")
        args.json.write_text(json.dumps({"latency": lat, "broker_restart": rs}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

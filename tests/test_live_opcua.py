"""The stream as an OPC UA server, with a real asyncua client: variables and ActionChanged events equal to
the offline predictions, Basic256Sha256 Sign & Encrypt with a user and password by default, anonymous,
wrong passwords and the unencrypted endpoint refused."""

from __future__ import annotations

import asyncio
import logging

import numpy as np
import pytest

from har_utils.live.broker import free_port
from har_utils.live.credentials import Credentials
from har_utils.live.mqtt import MqttPublisher
from har_utils.live.opcua import APPLICATION_URI, EVENT_TYPE, NAMESPACE, OpcUaServer
from har_utils.live.outlet import Outlets
from har_utils.live.runner import FeatureReplaySource, LiveOptions, run_live
from har_utils.live.stream_messages import SegmentTracker
from har_utils.live.targets import open_outlets
from har_utils.sim.simulator import write_synthetic_dataset
from live_models import train_predictor
from mqtt_parts import Subscriber, running_broker

asyncua = pytest.importorskip("asyncua")
from asyncua import Client, ua  # noqa: E402
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256  # noqa: E402

USER = Credentials("cell", "s3cret-pass")
FRAMES = 100


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    return write_synthetic_dataset(
        "ech", tmp_path_factory.mktemp("opcua") / "ds", seed=5, runs_per_operator=1, scale=0.3
    )


@pytest.fixture(scope="module")
def lstm(sim):
    return train_predictor(sim, "lstm1s", "all", window=6)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """One server certificate for the tests that do not test its making (an RSA key takes seconds)."""
    return tmp_path_factory.mktemp("server-pki") / "pki"


@pytest.fixture(scope="module")
def client_cert(tmp_path_factory):
    """A client application certificate (the Basic256Sha256 channel needs one on both sides)."""
    from asyncua.crypto.cert_gen import setup_self_signed_certificate
    from cryptography.x509.oid import ExtendedKeyUsageOID

    folder = tmp_path_factory.mktemp("client-pki")
    key, cert = folder / "key.pem", folder / "cert.der"
    asyncio.run(
        setup_self_signed_certificate(
            key,
            cert,
            "urn:har-utils:test-client",
            "localhost",
            [ExtendedKeyUsageOID.CLIENT_AUTH],
            {"commonName": "test client"},
        )
    )
    return cert, key


def _client(url: str, cert_key, user: Credentials | None = USER, secure: bool = True) -> Client:
    client = Client(url, timeout=10)
    client.application_uri = "urn:har-utils:test-client"
    if user is not None:
        client.set_user(user.user)
        client.set_password(user.password)
    client._har_secure = cert_key if secure else None
    return client


async def _connect(client: Client) -> None:
    if client._har_secure is not None:
        cert, key = client._har_secure
        await client.set_security(
            SecurityPolicyBasic256Sha256, str(cert), str(key), mode=ua.MessageSecurityMode.SignAndEncrypt
        )
    await client.connect()


class Handler:
    def __init__(self):
        self.changes: dict[str, list] = {}
        self.events: list = []

    def datachange_notification(self, node, value, data):
        self.changes.setdefault(self.names[node.nodeid], []).append(value)

    def event_notification(self, event):
        self.events.append({k: v.Value for k, v in event.get_event_props_as_fields_dict().items()})


@pytest.fixture
def mqtt_broker(tmp_path):
    with running_broker(tmp_path / "broker") as state:
        yield state


def test_one_replay_to_opcua_and_mqtt_reaches_both_clients_as_offline(sim, lstm, client_cert, pki, mqtt_broker):
    """One run_live published to both: an asyncua client (data changes and ActionChanged events) and a
    paho subscriber through a real mosquitto see every frame, each equal to the offline prediction."""
    port = free_port()
    server = OpcUaServer(
        "127.0.0.1", port, station="cell1", credentials=USER, pki=pki, model_id="lstm-test", queue_size=1000
    )
    state = mqtt_broker
    mqtt = MqttPublisher("127.0.0.1", state.port, station="cell1", credentials=Credentials(state.user, state.password))
    paho_sub = Subscriber(state.port, state.user, state.password)
    assert paho_sub.subscribed.wait(10) and mqtt.wait_connected(10)
    rid = sim.recording_ids[1]
    source = FeatureReplaySource(sim, rid, realtime=False, stop=FRAMES)
    seen: list[dict] = []

    async def scenario():
        client = _client(server.endpoint, client_cert)
        await _connect(client)
        try:
            idx = await client.get_namespace_index(NAMESPACE)
            station = await client.nodes.objects.get_child(f"{idx}:cell1")
            names = ["Frame", "Confidence", "ActionName", "RecognizerState"]
            nodes = [await station.get_child(f"{idx}:{n}") for n in names]
            handler = Handler()
            handler.names = {n.nodeid: name for n, name in zip(nodes, names, strict=True)}
            sub = await client.create_subscription(20, handler)
            await sub.subscribe_data_change(nodes, queuesize=1000)
            etype = await client.nodes.base_event_type.get_child(f"{idx}:{EVENT_TYPE}")
            await sub.subscribe_events(station, etype, queuesize=1000)
            await asyncio.sleep(0.3)  # the first publish of the subscription: initial values
            summary = await asyncio.get_running_loop().run_in_executor(
                None,
                lambda: run_live(
                    source,
                    lstm,
                    LiveOptions(stall_periods=1000, model_id="lstm-test"),
                    publish=Outlets([server, mqtt]),
                    on_message=seen.append,
                ),
            )
            for _ in range(200):  # until the last frame's notification arrived (a bound, not a timing)
                if handler.changes.get("Frame", [None])[-1] == int(source.frames[-1]):
                    break
                await asyncio.sleep(0.05)
            model_id = await (await station.get_child(f"{idx}:ModelId")).read_value()
            return summary, handler, model_id
        finally:
            await client.disconnect()

    try:
        summary, handler, model_id = asyncio.run(scenario())
        assert paho_sub.wait(lambda _: len(paho_sub.on("prediction")) >= FRAMES)
    finally:
        server.close()
        mqtt.close()
        paho_sub.close()
    assert paho_sub.on("prediction") == seen  # MQTT: the very messages, all of them
    assert summary.frames == FRAMES and server.sent == FRAMES and server.undelivered == 0
    frames = [f for f in handler.changes["Frame"] if f >= 0]
    assert frames == source.frames.tolist()  # every frame, in order
    X = sim.recordings[rid].matrix(lstm.feature_names)[:FRAMES]
    offline = lstm.predict_proba(X)
    confidences = handler.changes["Confidence"][-FRAMES:]
    np.testing.assert_allclose(confidences, offline.max(axis=1), atol=1e-5, rtol=0)
    assert handler.changes["ActionName"][-1] == sim.classes[int(offline[-1].argmax())]
    assert model_id == "lstm-test" and "running" in handler.changes["RecognizerState"]
    tracker = SegmentTracker("cell1")
    expected = [s for s in (tracker.update(m) for m in seen) if s is not None]
    assert [(e["Action"], e["StartFrame"], e["ResultId"]) for e in handler.events] == [
        (s["action"], s["start_frame"], f"cell1/{s['segment']}") for s in expected
    ]
    assert server.events == len(expected)


def test_the_server_makes_its_certificate_once_outside_the_repo_and_reuses_it(tmp_path):
    pki = tmp_path / "pki"
    OpcUaServer("127.0.0.1", free_port(), credentials=USER, pki=pki).close()
    first = (pki / "server_cert.der").read_bytes()
    assert oct((pki / "server_key.pem").stat().st_mode)[-3:] == "600"
    OpcUaServer("127.0.0.1", free_port(), credentials=USER, pki=pki).close()
    assert (pki / "server_cert.der").read_bytes() == first
    from cryptography import x509

    cert = x509.load_der_x509_certificate(first)
    uris = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value.get_values_for_type(
        x509.UniformResourceIdentifier
    )
    assert APPLICATION_URI in uris


@pytest.mark.parametrize("login", ["anonymous", "wrong password", "wrong user", "no security"])
def test_anonymous_wrong_passwords_and_the_unencrypted_endpoint_are_refused(client_cert, pki, login, monkeypatch):
    server = OpcUaServer("127.0.0.1", free_port(), credentials=USER, pki=pki)
    user = {
        "anonymous": None,
        "wrong password": Credentials("cell", "nope"),
        "wrong user": Credentials("root", USER.password),
    }.get(login, USER)

    async def attempt():
        client = _client(server.endpoint, client_cert, user=user, secure=login != "no security")
        if login == "no security":
            # asyncua's client would give up itself (no None endpoint is offered): make it insist, so that
            # it is the server that refuses a session on the unsecured channel
            monkeypatch.setattr(Client, "find_endpoint", staticmethod(lambda endpoints, mode, uri: endpoints[0]))
        try:
            await _connect(client)
        except Exception as e:
            return e
        finally:
            monkeypatch.undo()
        await client.disconnect()
        return None

    async def good():
        client = _client(server.endpoint, client_cert)
        await _connect(client)
        await client.disconnect()

    try:
        error = asyncio.run(attempt())
        asyncio.run(good())  # the server is still fine for the right login
    finally:
        server.close()
    assert error is not None, f"{login}: the server let the client in"
    expected = {"anonymous": "BadIdentityTokenRejected", "no security": "BadSecurityPolicyRejected"}.get(
        login, "BadUserAccessDenied"
    )
    assert expected in repr(error)


def test_security_none_is_a_lab_bench_option_named_loudly_in_the_log(client_cert, tmp_path, caplog):
    with caplog.at_level(logging.WARNING, logger="har_utils.live.opcua"):
        server = OpcUaServer("127.0.0.1", free_port(), credentials=USER, security="none", pki=tmp_path / "pki")
    try:
        assert any("SECURITY NONE" in r.getMessage() for r in caplog.records)

        async def plain():
            client = _client(server.endpoint, client_cert, secure=False)
            await _connect(client)
            await client.disconnect()

        asyncio.run(plain())
    finally:
        server.close()
    assert not (tmp_path / "pki").exists()  # no certificate made for an unencrypted server
    with pytest.raises(ValueError, match="anonymous logins are refused"):
        OpcUaServer("127.0.0.1", free_port(), credentials=Credentials(None, None))


def test_a_stuck_client_does_not_hold_up_recognition(sim, lstm, pki, monkeypatch):
    """A client that connects and never reads: every frame is still predicted and handed on. The server
    is opened as `har live --publish opcua://...` opens it, the password from the environment."""
    import socket

    monkeypatch.setenv("HAR_OPCUA_PASSWORD", USER.password)
    outlets = open_outlets([f"opcua://127.0.0.1:{free_port()}/har?user={USER.user}&pki={pki}&station=cell9"])
    server = outlets.outlets[0]
    assert isinstance(server, OpcUaServer) and server.endpoint.endswith("/har") and server.station == "cell9"
    stuck = socket.create_connection(("127.0.0.1", server.port))
    try:
        source = FeatureReplaySource(sim, sim.recording_ids[0], realtime=False, stop=60)
        summary = run_live(source, lstm, LiveOptions(stall_periods=1000), publish=outlets)
    finally:
        stuck.close()
        outlets.close()
    assert summary.frames == 60 and server.sent + server.undelivered == 60
    assert outlets.report()[0]["security"] == "basic256sha256"

"""Where `har live --publish TARGET` sends the stream: one registry of transports, by URL scheme.

    zmq | tcp://HOST:PORT            ZeroMQ PUB (publish.PredictionPublisher; the default of har live)
    mqtt://HOST[:PORT][/PREFIX]      an MQTT broker (mqtt.MqttPublisher); mqtts:// with TLS
    opcua://HOST[:PORT][/PATH]       an OPC UA server of our own (opcua.OpcUaServer)

`open_outlets(targets, model_id=..., config=...)` opens every target (several are allowed, of any
kinds) as one `outlet.Outlets`. Options follow the project's spec grammar (core/specs.py):
``mqtt://broker.cell:8883/factory?station=cell7&tls=1&ca=ca.pem``; credentials come from options
naming a file or from the environment, never from the URL (live/credentials.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any
from urllib.parse import urlsplit

from ..core.scheme_strings import BOOL, FLOAT, INT, PATH, STR, Option, Registry, SpecError, choice
from .credentials import credentials
from .outlet import Outlets

PUBLISH_TARGETS = Registry("publish target")


def _host_port_path(spec, default_port: int) -> tuple[str, int, str]:
    arg = spec.arg or ""
    if not arg.startswith("//"):
        raise SpecError(f"publish target {spec.text!r}: expected {spec.scheme}://HOST[:PORT][/PATH]")
    parts = urlsplit(f"{spec.scheme}:{arg}")
    try:
        port = parts.port or default_port
    except ValueError:
        raise SpecError(f"publish target {spec.text!r}: the port is not a number") from None
    return parts.hostname or "127.0.0.1", port, parts.path.strip("/")


def _zmq(spec, **context):
    from .publish import DEFAULT_ENDPOINT, PredictionPublisher

    endpoint = spec.text if spec.scheme == "tcp" else (spec.arg or context.get("endpoint") or DEFAULT_ENDPOINT)
    return PredictionPublisher(endpoint)


def _mqtt(spec, *, model_id: str | None = None, config: Mapping[str, Any] | None = None, **_):
    from .mqtt import DEFAULT_PORT, DEFAULT_PREFIX, DEFAULT_STATION, DEFAULT_TLS_PORT, MqttPublisher

    o = dict(spec.options)
    tls = spec.scheme == "mqtts" or bool(o.pop("tls", False))
    host, port, path = _host_port_path(spec, DEFAULT_TLS_PORT if tls else DEFAULT_PORT)
    creds = credentials("MQTT", spec.text, user=o.pop("user", None), password_file=o.pop("password_file", None))
    return MqttPublisher(
        host,
        port,
        prefix=path or DEFAULT_PREFIX,
        station=o.pop("station", DEFAULT_STATION),
        credentials=creds,
        tls=tls,
        model_id=model_id,
        config=config,
        **o,
    )


def _opcua(spec, *, model_id: str | None = None, config: Mapping[str, Any] | None = None, **_):
    from .opcua import DEFAULT_PORT, OpcUaServer

    o = dict(spec.options)
    host, port, path = _host_port_path(spec, DEFAULT_PORT)
    creds = credentials("OPCUA", spec.text, user=o.pop("user", None), password_file=o.pop("password_file", None))
    return OpcUaServer(host, port, path=path, credentials=creds, model_id=model_id, config=config, **o)


PUBLISH_TARGETS.register("zmq", _zmq, "ZeroMQ PUB socket on the default endpoint tcp://127.0.0.1:5556 (or --endpoint)")
PUBLISH_TARGETS.register("tcp", _zmq, "ZeroMQ PUB socket bound to this endpoint", url=True)

_MQTT_OPTIONS = {
    "station": Option(STR, "the station's name, the topic level after the prefix", default="station1"),
    "user": Option(STR, "broker user (or HAR_MQTT_USER)"),
    "password_file": Option(
        PATH, "file whose first line is the password (or HAR_MQTT_PASSWORD[_FILE])", metavar="FILE"
    ),
    "tls": Option(BOOL, "TLS (mqtts:// implies it; default port 8883)", default="0"),
    "ca": Option(PATH, "CA certificate(s) to check the broker with (default: the system's)", metavar="FILE"),
    "cert": Option(PATH, "client certificate (TLS client authentication)", metavar="FILE"),
    "key": Option(PATH, "its private key", metavar="FILE"),
    "client_id": Option(STR, "MQTT client id (default har-live-<station>-<host>-<n>)"),
    "keepalive": Option(INT, "seconds; the broker fires the last will after 1.5 x this without us", default="5"),
    "queue_size": Option(INT, "messages waiting for the broker before the oldest is dropped", default="256"),
    "status_every": Option(FLOAT, "seconds between status messages (with the delivery counters)", default="10"),
}
for _scheme, _help in (
    (
        "mqtt",
        "an MQTT broker: PREFIX/STATION/prediction (QoS 0), .../segment and .../status "
        "(retained, QoS 1; last will offline)",
    ),
    ("mqtts", "the same over TLS"),
):
    PUBLISH_TARGETS.register(
        _scheme,
        _mqtt,
        _help,
        arg="//HOST[:PORT][/PREFIX]",
        arg_required=True,
        arg_help="the broker and the topic prefix (default har)",
        options=_MQTT_OPTIONS,
    )

PUBLISH_TARGETS.register(
    "opcua",
    _opcua,
    "an OPC UA server (opc.tcp) with one object per station and an ActionChanged event; "
    "Basic256Sha256 Sign & Encrypt and a user name and password by default",
    arg="//HOST[:PORT][/PATH]",
    arg_required=True,
    arg_help="where the server listens (default 127.0.0.1:4840)",
    options={
        "station": Option(STR, "the station's name, the object's browse name", default="station1"),
        "user": Option(STR, "the user clients log in as (or HAR_OPCUA_USER)"),
        "password_file": Option(
            PATH, "file whose first line is that user's password (or HAR_OPCUA_PASSWORD[_FILE])", metavar="FILE"
        ),
        "security": Option(
            choice("basic256sha256", "none"),
            "basic256sha256 (Sign & Encrypt, the default) or none (a lab bench only: logged as a warning)",
            default="basic256sha256",
        ),
        "pki": Option(
            PATH,
            "folder of the server's certificate and key, made on first start "
            "(default ~/.local/share/har_utils/opcua, or HAR_OPCUA_PKI)",
            metavar="DIR",
        ),
        "queue_size": Option(INT, "messages waiting for the server loop before the oldest is dropped", default="256"),
    },
)


def open_outlets(
    targets: Sequence[str],
    *,
    model_id: str | None = None,
    config: Mapping[str, Any] | None = None,
    endpoint: str | None = None,
) -> Outlets:
    """Every target opened (checked first, all of them, so a typo in the last opens nothing)."""
    for text in targets:
        PUBLISH_TARGETS.parse(text)
    opened: list = []
    try:
        for text in targets:
            opened.append(PUBLISH_TARGETS.open(text, model_id=model_id, config=config, endpoint=endpoint))
    except BaseException:
        for outlet in opened:
            outlet.close()
        raise
    return Outlets(opened)


__all__ = ["PUBLISH_TARGETS", "open_outlets"]

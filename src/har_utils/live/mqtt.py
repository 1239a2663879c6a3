"""The prediction stream on an MQTT broker (paho-mqtt 2), for the shop floor's existing clients.

Topics, under ``<prefix>/<station>/`` (docs/stream_schema.md, "MQTT"):

=================  ======  ========  ==========================================================
topic              QoS     retained  payload
=================  ======  ========  ==========================================================
``prediction``     0       no        every message of `har live` (har.prediction/1), as ZeroMQ's
``segment``        1       yes       the current segment (har.segment/1), when it changes
``status``         1       yes       har.status/1: ``online`` with model and configuration; the
                                     last will (set at connect) is ``offline``
=================  ======  ========  ==========================================================

Documented choices:

* Off the frame path (outlet.QueuedOutlet): the runner only queues; this outlet's worker thread
  parses and publishes, paho's network thread (``loop_start``) talks to the broker.
* Reconnects on its own: paho retries with exponential back-off from `reconnect_min` to
  `reconnect_max` seconds (1 -> 2 -> 4 ... 30 s by default). While there is no connection a
  prediction (QoS 0) is not kept: it is counted as undelivered (a late prediction is of no use to a
  robot). On every (re)connect the status ``online`` and the current segment are published again,
  so a retained topic is right as soon as the broker is back.
* A clean stop publishes ``offline`` itself (a clean disconnect does not fire the last will); a
  crash or a lost network leaves it to the broker, once the keep-alive (`keepalive`, default 5 s)
  runs out (1.5 x keepalive).
* The status is re-published every `status_every` seconds with the delivery counters (sent,
  undelivered, reconnects), so an integrator sees losses without reading our logs.
* A refused login (wrong user or password) is logged once as an error and kept in `last_error`;
  paho keeps retrying, so fixing the broker's password file needs no restart of the recogniser.
"""

from __future__ import annotations

import json
import logging
import socket
import ssl
import threading
import time
from collections.abc import Mapping
from typing import Any

from .credentials import Credentials
from .outlet import QueuedOutlet
from .publish import to_json
from .stream_messages import SegmentTracker, status_message

log = logging.getLogger(__name__)

DEFAULT_PORT = 1883
DEFAULT_TLS_PORT = 8883
DEFAULT_PREFIX = "har"
DEFAULT_STATION = "station1"


def topics(prefix: str, station: str) -> dict[str, str]:
    base = f"{prefix.strip('/')}/{station}" if prefix.strip("/") else station
    return {"prediction": f"{base}/prediction", "segment": f"{base}/segment", "status": f"{base}/status"}


class MqttPublisher(QueuedOutlet):
    """Publishes the stream to an MQTT broker at host:port (module docstring)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        prefix: str = DEFAULT_PREFIX,
        station: str = DEFAULT_STATION,
        credentials: Credentials | None = None,
        tls: bool = False,
        ca: str | None = None,
        cert: str | None = None,
        key: str | None = None,
        client_id: str | None = None,
        keepalive: int = 5,
        queue_size: int = 256,
        model_id: str | None = None,
        config: Mapping[str, Any] | None = None,
        status_every: float = 10.0,
        reconnect_min: float = 1.0,
        reconnect_max: float = 30.0,
    ):
        import paho.mqtt.client as paho

        scheme = "mqtts" if tls else "mqtt"
        super().__init__(f"{scheme}://{host}:{port}/{prefix}?station={station}", queue_size=queue_size)
        self._paho = paho
        self.station, self.model_id, self.config = station, model_id, dict(config or {})
        self.topics = topics(prefix, station)
        self.status_every = float(status_every)
        self.tracker = SegmentTracker(station)
        self.connected = threading.Event()
        self.connects = 0
        self.last_error: str | None = None
        self.started = time.time()
        self._last_status = 0.0
        self._segment_payload: bytes | None = None
        self._lock = threading.Lock()  # segment payload: worker thread vs paho's thread
        client_id = client_id or f"har-live-{station}-{socket.gethostname()}-{id(self) & 0xFFFF:x}"
        self.client = paho.Client(
            paho.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=paho.MQTTv311, clean_session=True
        )
        if credentials is not None and credentials.user:
            self.client.username_pw_set(credentials.user, credentials.password)
        if tls or ca or cert:
            self.client.tls_set(
                ca_certs=ca,
                certfile=cert,
                keyfile=key,
                cert_reqs=ssl.CERT_REQUIRED,
                tls_version=ssl.PROTOCOL_TLS_CLIENT,
            )
        # The last will: what the broker publishes for us when we vanish without saying goodbye.
        self.client.will_set(self.topics["status"], self._status_payload("offline"), qos=1, retain=True)
        self.client.reconnect_delay_set(min_delay=max(1, int(reconnect_min)), max_delay=max(1, int(reconnect_max)))
        self.client.max_queued_messages_set(64)  # QoS 1 segment/status kept while offline, bounded
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_connect_fail = self._on_connect_fail
        self.client.connect_async(host, int(port), keepalive=int(keepalive))
        self.client.loop_start()  # paho's thread: connect, retries, keep-alive
        self.start_worker()

    # ------------------------------------------------------------------ paho's thread
    def _on_connect(self, client, userdata, flags, reason_code, properties=None) -> None:
        if reason_code.is_failure:
            error = f"the broker refused the connection: {reason_code}"
            if error != self.last_error:
                log.error("MQTT %s: %s", self.endpoint, error)
            self.last_error = error
            return
        self.connects += 1
        self.last_error = None
        self.connected.set()
        if self.connects > 1:
            log.warning("MQTT %s: reconnected (%d connects)", self.endpoint, self.connects)
        client.publish(self.topics["status"], self._status_payload("online"), qos=1, retain=True)
        with self._lock:
            segment = self._segment_payload
        if segment is not None:
            client.publish(self.topics["segment"], segment, qos=1, retain=True)

    def _on_connect_fail(self, client, userdata) -> None:
        """No connection at all (broker down, network, TLS handshake refused): paho retries with back-off."""
        error = "cannot connect to the broker (down, unreachable, or the TLS handshake failed)"
        if error != self.last_error:
            log.error("MQTT %s: %s; retrying with back-off", self.endpoint, error)
        self.last_error = error

    def _on_disconnect(self, client, userdata, flags, reason_code, properties=None) -> None:
        if self.connected.is_set() and not self._closed:
            log.warning("MQTT %s: connection lost (%s); reconnecting with back-off", self.endpoint, reason_code)
        self.connected.clear()

    # ------------------------------------------------------------------ the worker
    def _status_payload(self, state: str) -> bytes:
        return to_json(
            status_message(
                state,
                station=self.station,
                model_id=self.model_id,
                config=self.config,
                counters=self.counters(),
                started=self.started,
            )
        )

    def counters(self) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "undelivered": self.undelivered,
            "queue_dropped": self.queue_dropped,
            "reconnects": max(0, self.connects - 1),
            "connected": self.connected.is_set(),
        }

    def deliver(self, payload: bytes) -> bool:
        info = self.client.publish(self.topics["prediction"], payload, qos=0)
        segment = self.tracker.update(json.loads(payload))
        if segment is not None:
            seg_payload = to_json(segment)
            with self._lock:
                self._segment_payload = seg_payload
            if self.connected.is_set():  # else _on_connect sends it
                self.client.publish(self.topics["segment"], seg_payload, qos=1, retain=True)
        return info.rc == self._paho.MQTT_ERR_SUCCESS

    def idle(self) -> None:
        if self.connected.is_set() and time.monotonic() - self._last_status >= self.status_every:
            self._last_status = time.monotonic()
            self.client.publish(self.topics["status"], self._status_payload("online"), qos=1, retain=True)

    def shutdown(self) -> None:
        if self.connected.is_set():  # say goodbye: a clean disconnect fires no will
            info = self.client.publish(self.topics["status"], self._status_payload("offline"), qos=1, retain=True)
            try:
                info.wait_for_publish(timeout=1.0)
            except (RuntimeError, ValueError):
                pass
        self.client.disconnect()
        self.client.loop_stop()

    def wait_connected(self, timeout: float = 5.0) -> bool:
        return self.connected.wait(timeout)

    def report(self) -> dict[str, Any]:
        row = {"endpoint": self.endpoint, **self.counters()}
        if self.last_error:
            row["last_error"] = self.last_error
        return row


__all__ = ["DEFAULT_PORT", "DEFAULT_PREFIX", "DEFAULT_STATION", "MqttPublisher", "topics"]

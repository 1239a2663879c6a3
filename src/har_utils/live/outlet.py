"""The one interface every way out of `har live` shares (ZeroMQ, MQTT, OPC UA), and a fan-out to several.

An outlet is what `run_live(publish=...)` calls per message: ``send_bytes(payload) -> bool`` (one
JSON message, docs/stream_schema.md; never blocks), ``endpoint`` (where it goes), ``sent``,
``subscribers``, ``wait_for_subscribers(n, timeout)`` and ``close()``. `publish.PredictionPublisher`
(ZeroMQ) is one as it is; `QueuedOutlet` is the base of those that talk to a network peer which can be
slow or gone (an MQTT broker, OPC UA clients), and `Outlets` sends each message to several.

Documented choices (the robot cell must never slow the recogniser):

* Off the frame path: `QueuedOutlet.send_bytes` only appends to a bounded queue; a worker thread
  per outlet parses and delivers. When the queue is full the OLDEST message is dropped: for a robot
  the newest prediction is the one that matters.
* Everything that could not be delivered is counted (`queue_dropped`: pushed out of the full queue;
  `undelivered`: the peer was not reachable, queue drops included) and reported by `report()`,
  which `har live` prints under its summary.
* `close()` waits for the worker at most `close_timeout` seconds, so Ctrl-C is never held up by a
  dead peer.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from .options import LiveError

_STOP = object()


@runtime_checkable
class Outlet(Protocol):
    endpoint: str
    sent: int

    def send_bytes(self, payload: bytes) -> bool: ...

    def close(self) -> None: ...


class QueuedOutlet:
    """A bounded queue and a worker thread that calls `deliver(payload)` for each message in order.

    Subclasses implement `deliver(payload) -> bool` (True: handed to the peer) and may override
    `idle()` (called when no message came for `idle_seconds`) and `shutdown()` (after the last
    message, in the worker thread).
    """

    idle_seconds = 1.0

    def __init__(self, endpoint: str, *, queue_size: int = 256, close_timeout: float = 2.0):
        if not isinstance(queue_size, int) or queue_size < 1:
            raise LiveError(f"queue_size must be a positive int, got {queue_size!r}")
        self.endpoint = endpoint
        self.close_timeout = float(close_timeout)
        self.sent = 0  # messages handed to the peer (counted by the worker)
        self.failed = 0  # messages the worker could not hand to the peer (not connected, error)
        self.queue_dropped = 0  # messages pushed out of the full queue (counted by the frame path)
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._closed = False
        self._worker = threading.Thread(target=self._run, name=f"har-outlet-{endpoint.split(':', 1)[0]}", daemon=True)

    def start_worker(self) -> None:
        self._worker.start()

    # ------------------------------------------------------------------ the frame path
    def send_bytes(self, payload: bytes) -> bool:
        """Queue one message without blocking; False when an older message had to make room."""
        if self._closed:
            raise RuntimeError(f"outlet {self.endpoint} is closed")
        made_room = False
        while True:
            try:
                self._q.put_nowait(payload)
                return not made_room
            except queue.Full:
                try:
                    self._q.get_nowait()
                except queue.Empty:
                    continue
                self.queue_dropped += 1
                made_room = True

    def publish(self, message: dict) -> bool:
        from .publish import to_json

        return self.send_bytes(to_json(message))

    @property
    def undelivered(self) -> int:
        """Messages that did not get to the peer: queue drops + failed deliveries (each counter has one writer)."""
        return self.queue_dropped + self.failed

    @property
    def subscribers(self) -> int:
        return 0

    def wait_for_subscribers(self, n: int = 1, timeout: float = 5.0) -> bool:
        return True

    # ------------------------------------------------------------------ the worker
    def deliver(self, payload: bytes) -> bool:
        raise NotImplementedError

    def idle(self) -> None:
        pass

    def shutdown(self) -> None:
        pass

    def _run(self) -> None:
        last_idle = time.monotonic()
        while True:
            try:
                item = self._q.get(timeout=self.idle_seconds)
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                try:
                    ok = self.deliver(item)
                except Exception:  # a peer's error must not end the outlet: count it, go on
                    ok = False
                if ok:
                    self.sent += 1
                else:
                    self.failed += 1
            if time.monotonic() - last_idle >= self.idle_seconds:
                last_idle = time.monotonic()
                try:
                    self.idle()
                except Exception:
                    pass
        try:
            self.shutdown()
        except Exception:
            pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + self.close_timeout
        while self._worker.is_alive():
            try:
                self._q.put(_STOP, timeout=0.05)
                break
            except queue.Full:  # the worker is stuck: make room for the stop mark
                try:
                    self._q.get_nowait()
                    self.queue_dropped += 1
                except queue.Empty:
                    pass
            if time.monotonic() > deadline:
                break
        self._worker.join(max(0.0, deadline - time.monotonic()))

    def report(self) -> dict[str, Any]:
        return {
            "endpoint": self.endpoint,
            "sent": self.sent,
            "undelivered": self.undelivered,
            "queue_dropped": self.queue_dropped,
        }

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Outlets:
    """Several outlets as one: each message goes to every one of them (`har live --publish` repeated)."""

    def __init__(self, outlets: Sequence[Any]):
        if not outlets:
            raise LiveError("Outlets needs at least one outlet")
        self.outlets = list(outlets)
        self.endpoint = ", ".join(o.endpoint for o in self.outlets)
        self.sent = 0  # messages handed to all outlets (each outlet counts its own deliveries)
        self._final: list[dict[str, Any]] | None = None

    def send_bytes(self, payload: bytes) -> bool:
        ok = True
        for outlet in self.outlets:
            ok = bool(outlet.send_bytes(payload)) and ok
        self.sent += 1
        return ok

    def publish(self, message: dict) -> bool:
        from .publish import to_json

        return self.send_bytes(to_json(message))

    @property
    def subscribers(self) -> int:
        return sum(int(getattr(o, "subscribers", 0) or 0) for o in self.outlets)

    def wait_for_subscribers(self, n: int = 1, timeout: float = 5.0) -> bool:
        """The ZeroMQ handshake where there is a ZeroMQ outlet (MQTT and OPC UA peers have none)."""
        deadline = time.monotonic() + timeout
        return all(
            o.wait_for_subscribers(n, max(0.0, deadline - time.monotonic()))
            for o in self.outlets
            if hasattr(o, "wait_for_subscribers")
        )

    def close(self) -> None:
        if self._final is not None:
            return
        for outlet in self.outlets:
            outlet.close()
        self._final = self.report(live=True)  # a closed ZeroMQ socket cannot be asked any more

    def report(self, live: bool = False) -> list[dict[str, Any]]:
        """One entry per outlet: where, sent, and what could not be delivered (as at close, once closed)."""
        if self._final is not None and not live:
            return self._final
        rows = []
        for o in self.outlets:
            if hasattr(o, "report"):
                rows.append(o.report())
            else:  # publish.PredictionPublisher (ZeroMQ)
                rows.append(
                    {
                        "endpoint": o.endpoint,
                        "sent": o.sent,
                        "undelivered": getattr(o, "dropped", 0),
                        "subscribers": o._subscriptions,
                    }
                )
        return rows

    def table(self) -> str:
        lines = [f"{'outlet':<44} {'sent':>8} {'undelivered':>12}  notes"]
        for r in self.report():
            notes = ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("endpoint", "sent", "undelivered"))
            lines.append(f"{r['endpoint']:<44} {r['sent']:>8} {r['undelivered']:>12}  {notes}")
        return "\n".join(lines)

    def __enter__(self) -> Outlets:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Outlet", "Outlets", "QueuedOutlet"]

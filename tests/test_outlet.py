"""The outlet interface every transport shares: the frame path only queues, a full queue drops its
oldest message and counts it, a stuck peer never holds up close()."""

from __future__ import annotations

import threading

from har_utils.live.outlet import Outlets, QueuedOutlet
from har_utils.live.publish import PredictionPublisher


class Stuck(QueuedOutlet):
    """A peer that takes the first message and then hangs until released."""

    def __init__(self, queue_size: int):
        super().__init__("stuck://peer", queue_size=queue_size, close_timeout=0.5)
        self.entered, self.release, self.got = threading.Event(), threading.Event(), []
        self.start_worker()

    def deliver(self, payload: bytes) -> bool:
        self.entered.set()
        self.release.wait(30)
        self.got.append(payload)
        return True


def test_a_stuck_peer_costs_the_oldest_messages_counted_never_a_wait():
    outlet = Stuck(queue_size=3)
    assert outlet.send_bytes(b"0")
    assert outlet.entered.wait(10)  # the worker holds message 0
    results = [outlet.send_bytes(str(i).encode()) for i in range(1, 11)]
    assert results == [True] * 3 + [False] * 7  # from the 4th on, each one pushed an older one out
    assert outlet.queue_dropped == 7 and outlet.undelivered == 7
    outlet.release.set()
    outlet.close()
    assert outlet.got == [b"0", b"8", b"9", b"10"]  # the newest kept, in order
    assert outlet.sent == 4 and outlet.report()["undelivered"] == 7


def test_close_gives_up_on_a_peer_that_never_returns():
    outlet = Stuck(queue_size=2)
    outlet.send_bytes(b"x")
    assert outlet.entered.wait(10)
    for _ in range(5):
        outlet.send_bytes(b"y")
    closer = threading.Thread(target=outlet.close)
    closer.start()
    closer.join(30)  # bounded by close_timeout (0.5 s), so Ctrl-C is never held up
    assert not closer.is_alive()
    outlet.release.set()


def test_outlets_send_every_message_to_each_and_report_per_outlet():
    a, b = Stuck(queue_size=10), Stuck(queue_size=10)
    a.release.set()
    b.release.set()
    zmq = PredictionPublisher("tcp://127.0.0.1:*")
    outlets = Outlets([a, b, zmq])
    for i in range(5):
        outlets.send_bytes(str(i).encode())
    outlets.close()
    assert a.got == b.got == [str(i).encode() for i in range(5)]
    rows = outlets.report()
    assert [r["sent"] for r in rows] == [5, 5, 5] and rows[2]["endpoint"] == zmq.endpoint
    assert "stuck://peer" in outlets.table() and outlets.sent == 5

"""A minimal subscriber to the live prediction stream of `har live` (what a robot controller would run).

    python examples/subscriber.py [--endpoint tcp://127.0.0.1:5556] [--count N] [--timeout S] [--json]

Prints one line per message: sequence number, frame, action and confidence, or GAP while the
camera is silent; `--json` prints each message as received instead. It needs only pyzmq and the
standard library (no har_utils), so it runs on the controller's machine as is. Message fields:
docs/stream_schema.md. Messages sent before this subscriber connected are not delivered (ZeroMQ
PUB/SUB); the publisher can wait for it (`har live --wait-subscribers 1`).
"""

from __future__ import annotations

import argparse
import json
import sys

import zmq

TOPIC = b"har.prediction"
SCHEMA = "har.prediction/1"


def describe(msg: dict) -> str:
    if msg["gap"]:
        return f"#{msg['seq']:<6} GAP      no frame for {msg['gap_seconds']:.2f} s (last frame {msg['frame']})"
    flag = "  (low confidence)" if msg["low_confidence"] else ""
    return f"#{msg['seq']:<6} frame {msg['frame']:<6} {msg['action']:<22} {msg['confidence']:.2f}{flag}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--endpoint", default="tcp://127.0.0.1:5556")
    p.add_argument("--count", type=int, default=0, help="exit after this many messages (0: run until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=0, help="exit with code 1 after this many seconds of silence")
    p.add_argument("--json", action="store_true", help="print the raw JSON of each message")
    args = p.parse_args(argv)

    ctx = zmq.Context()
    sock = ctx.socket(zmq.SUB)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SUBSCRIBE, TOPIC)
    sock.connect(args.endpoint)
    expected_seq = None
    received = 0
    try:
        while args.count <= 0 or received < args.count:
            if args.timeout and not sock.poll(int(args.timeout * 1000)):
                print(f"no message for {args.timeout} s on {args.endpoint}", file=sys.stderr)
                return 1
            topic, payload = sock.recv_multipart()
            msg = json.loads(payload)
            if msg.get("schema") != SCHEMA:
                print(
                    f"skipping a message of schema {msg.get('schema')!r} (this subscriber reads {SCHEMA})",
                    file=sys.stderr,
                )
                continue
            if expected_seq is not None and msg["seq"] != expected_seq:
                print(f"lost {msg['seq'] - expected_seq} message(s) before #{msg['seq']}", file=sys.stderr)
            expected_seq = msg["seq"] + 1
            received += 1
            print(payload.decode() if args.json else describe(msg), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sock.close(0)
        ctx.term()
    return 0


if __name__ == "__main__":
    sys.exit(main())

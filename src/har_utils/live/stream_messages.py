"""The two messages a robot cell needs beside the per-frame prediction: the current segment and the status.

Every outlet that has the notion (MQTT topics, OPC UA variables and events) builds them from the
prediction stream itself, so they are the same wherever they are read (docs/stream_schema.md,
"Segment and status"):

* ``har.segment/1``: the action being performed now, from the frame it started on. A segment is a
  run of prediction messages with the same ``action``; gap messages neither end nor start one (they
  carry no observation). Its ``confidence`` is that of the frame that started it.
* ``har.status/1``: ``online`` with the model and the recogniser's configuration while running,
  ``offline`` when it stopped (sent by the recogniser, or by the broker as its last will), with the
  outlet's delivery counters.

Each kind has its JSON Schema beside the prediction's (``schemas/``); `validate_stream_message`
checks any of the three by its ``schema`` field.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from functools import cache
from pathlib import Path
from typing import Any

from .options import LiveError
from .publish import SCHEMA_VERSION, validate_message

SEGMENT_SCHEMA = "har.segment/1"
STATUS_SCHEMA = "har.status/1"
_SCHEMA_FILES = {SEGMENT_SCHEMA: "segment_message.schema.json", STATUS_SCHEMA: "status_message.schema.json"}


class SegmentTracker:
    """Follows prediction messages and says when the current segment changes (`update` -> the new
    segment message, else None). `current` is the latest segment message (None before the first)."""

    def __init__(self, station: str):
        self.station = station
        self.current: dict | None = None
        self._count = 0

    def update(self, message: Mapping[str, Any]) -> dict | None:
        if message.get("gap") or message.get("action") is None:
            return None
        if self.current is not None and self.current["action"] == message["action"]:
            return None
        classes = list(message.get("probabilities") or {})
        action = message["action"]
        self.current = {
            "schema": SEGMENT_SCHEMA,
            "station": self.station,
            "segment": self._count,
            "action": action,
            "action_id": classes.index(action) if action in classes else None,
            "start_frame": int(message["frame"]),
            "start_stream_time": float(message["stream_time"]),
            "start_time": float(message["time"]),
            "confidence": float(message["confidence"]),
            "seq": int(message["seq"]),
            "model_id": message["model_id"],
        }
        self._count += 1
        return self.current


def status_message(
    state: str,
    *,
    station: str,
    model_id: str | None,
    config: Mapping[str, Any] | None = None,
    counters: Mapping[str, Any] | None = None,
    started: float | None = None,
) -> dict:
    """`online` (running), `offline` (stopped or gone: also the last will)."""
    if state not in ("online", "offline"):
        raise LiveError(f"status state must be online or offline, got {state!r}")
    return {
        "schema": STATUS_SCHEMA,
        "state": state,
        "station": station,
        "time": time.time(),
        "started": started,
        "model_id": model_id,
        "config": dict(config or {}),
        "delivery": dict(counters or {}),
    }


@cache
def _validator(schema_name: str):
    import jsonschema

    path = Path(__file__).resolve().parent / "schemas" / _SCHEMA_FILES[schema_name]
    schema = json.loads(path.read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema, format_checker=cls.FORMAT_CHECKER)


def validate_stream_message(message: dict | bytes | str) -> dict:
    """Check a prediction, segment or status message against its JSON Schema (by its `schema` field);
    returns it as a dict, raises ValueError naming the field that breaks the schema."""
    msg = json.loads(message) if isinstance(message, (bytes, str)) else message
    kind = msg.get("schema") if isinstance(msg, dict) else None
    if kind == SCHEMA_VERSION:
        return validate_message(msg)
    if kind not in _SCHEMA_FILES:
        raise LiveError(f"unknown stream message schema {kind!r}; expected one of {[SCHEMA_VERSION, *_SCHEMA_FILES]}")
    errors = sorted(_validator(kind).iter_errors(msg), key=lambda e: list(e.path))
    if errors:
        e = errors[0]
        where = "/".join(str(p) for p in e.path) or "(message)"
        raise LiveError(f"{kind} message field {where}: {e.message}")
    return msg


__all__ = ["SEGMENT_SCHEMA", "STATUS_SCHEMA", "SegmentTracker", "status_message", "validate_stream_message"]

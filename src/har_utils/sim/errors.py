"""The simulator's one error: a setting (operators, runs, scale, variant, realistic edits) out of range."""

from __future__ import annotations

from ..core.errors import HarError


class SimulatorError(HarError, ValueError):
    """A simulator setting the user gave is out of range or unknown; the message names it."""

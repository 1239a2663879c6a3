"""The settings of a live run, importable without torch or MLflow (the CLI's parser reads them)."""
from __future__ import annotations

LSTM_MODES = ("staggered", "window", "carried")
DEFAULT_STALL_PERIODS = 3.0

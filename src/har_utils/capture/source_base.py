"""What every frame source shares: its errors, the pacing rule of replayed streams (`Pacer`) and the
base class (description, camera model, dropped frames, use as a context manager); sources.py's
module docstring describes the sources themselves."""

from __future__ import annotations

import importlib
import time

from ..core.camera import CameraModel
from ..core.errors import HarError


class SourceError(HarError, RuntimeError):
    """A source cannot deliver frames; the message names the source."""


class SourceSettingError(HarError, ValueError):
    """A source's option out of range or unknown (a ValueError, as it always was)."""


class DeviceNotFoundError(SourceError):
    """The camera SDK is installed but no (matching) camera is connected."""


class SDKMissingError(HarError, ImportError):
    """The Python package of a camera SDK is not installed; the message says how to install it."""


def _require_sdk(module: str, camera: str, install: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise SDKMissingError(
            f"{camera} needs the Python package '{module}', which cannot be imported ({e}). Install: {install}"
        ) from e


class Pacer:
    """Releases frames at their timestamps in wall-clock time and drops those whose deadline passed.

    One per pass over a stream: the first ``admit`` anchors stream time 0 to the wall clock.
    """

    def __init__(self, period_s: float, speed: float = 1.0, drop_late: bool = True):
        if not period_s > 0 or not speed > 0:
            raise SourceSettingError(f"need a positive frame period and speed, got {period_s}, {speed}")
        self.period, self.speed, self.drop_late = float(period_s), float(speed), bool(drop_late)
        self._origin: float | None = None
        self.dropped = 0

    def admit(self, t: float) -> bool:
        """Wait until stream time ``t`` is due; False (frame dropped) if its deadline already passed."""
        now = time.monotonic()
        if self._origin is None:
            self._origin = now - t / self.speed
        due = self._origin + t / self.speed
        if self.drop_late and now > due + self.period / self.speed:
            self.dropped += 1
            return False
        if due > now:
            time.sleep(due - now)
        return True


class _SourceBase:
    """What every source here shares: a description, a camera model, and use as a context manager."""

    device: str = "unknown"
    nominal_fps: float | None = None
    camera: CameraModel | None = None
    spec: str | None = None
    _pacing: tuple[float, float, bool] | None = None  # (period s, speed, drop_late) when realtime
    _pacer: Pacer | None = None

    def _start_pacing(self) -> Pacer | None:
        """A fresh pacer for a new pass over the stream (None when not realtime)."""
        self._pacer = Pacer(*self._pacing) if self._pacing else None
        return self._pacer

    @property
    def dropped(self) -> int:
        """Frames dropped in the current (or last) pass because their deadline had passed."""
        return self._pacer.dropped if self._pacer is not None else 0

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

"""User name and password for a publish target, never from the command line in plain text.

Looked up in this order: the target's ``user=`` option (or the URL's ``user@``), then the
environment (``HAR_<KIND>_USER``); the password from the target's ``password_file=FILE`` (its first
line), then ``HAR_<KIND>_PASSWORD``, then ``HAR_<KIND>_PASSWORD_FILE``. A password written into the
target URL itself (``mqtt://user:secret@host``) is refused: it would show in ``ps`` and in the shell's
history.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote, urlsplit

from .options import LiveError


@dataclass(frozen=True)
class Credentials:
    user: str | None
    password: str | None

    def __repr__(self) -> str:  # never print a password
        return f"Credentials(user={self.user!r}, password={'***' if self.password else None})"


def _first_line(path: str, what: str) -> str:
    p = Path(path).expanduser()
    if not p.is_file():
        raise LiveError(f"{what}: password file {p} not found")
    lines = p.read_text().splitlines()
    if not lines or not lines[0]:
        raise LiveError(f"{what}: password file {p} is empty")
    return lines[0]


def credentials(
    kind: str,
    url: str,
    *,
    user: str | None = None,
    password_file: str | None = None,
    environ: os._Environ | dict | None = None,
) -> Credentials:
    """The credentials for a `kind` target (MQTT, OPCUA) at `url` (module docstring)."""
    env = os.environ if environ is None else environ
    what = f"{kind.lower()} target {url.split('?', 1)[0]}"
    parts = urlsplit(url if "://" in url else f"x://{url}")
    if parts.password:
        raise LiveError(
            f"{what}: a password in the URL is refused (visible in ps and the shell history); "
            f"use ?password_file=FILE or HAR_{kind}_PASSWORD"
        )
    user = user or (unquote(parts.username) if parts.username else None) or env.get(f"HAR_{kind}_USER") or None
    password = None
    if password_file:
        password = _first_line(password_file, what)
    elif env.get(f"HAR_{kind}_PASSWORD"):
        password = env[f"HAR_{kind}_PASSWORD"]
    elif env.get(f"HAR_{kind}_PASSWORD_FILE"):
        password = _first_line(env[f"HAR_{kind}_PASSWORD_FILE"], what)
    if password is not None and not user:
        raise LiveError(f"{what}: a password without a user name; give ?user=NAME or HAR_{kind}_USER")
    return Credentials(user, password)


__all__ = ["Credentials", "credentials"]

"""A local MQTT broker for development and the tests: mosquitto (the Debian package) on loopback.

``har broker start|stop|status`` keeps everything in one folder (``.broker/`` of the project;
``HAR_BROKER_DIR`` or ``--dir`` moves it): ``mosquitto.conf``, ``passwd`` (the broker's password
file), ``password`` (the user's password alone, for ``--publish mqtt://...?password_file=``), ``state.json``
(port, user, password, pid; both mode 0600) and ``mosquitto.log``.

Documented choices:

* Listens on 127.0.0.1 only, anonymous access off, one user (``har``) with a random password.
  A user's own broker is the normal case; this one exists so that `har live --publish mqtt://...`
  and the tests have a real broker without configuring one.
* The password file is written here, in mosquitto's own PBKDF2-SHA512 format (``$7$``), rather than
  with ``mosquitto_passwd -b``, which would put the password on a command line (visible in ``ps``).
* mosquitto runs as the current user (``user`` in the config): as root it would otherwise switch
  to the ``mosquitto`` user, which cannot read a root-owned folder.
"""

from __future__ import annotations

import base64
import getpass
import hashlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..core.atomic import write_text_atomic
from ..core.errors import HarError
from ..core.paths import project_root

HOST = "127.0.0.1"
DEFAULT_PORT = 1883
DEFAULT_USER = "har"
_PBKDF2_ITERATIONS = 101  # mosquitto_passwd's own default for $7$ hashes


class BrokerError(HarError, RuntimeError):
    """The broker cannot be started or stopped; the message says why and what to do."""


def broker_dir(path: str | os.PathLike | None = None) -> Path:
    return Path(path or os.environ.get("HAR_BROKER_DIR") or project_root() / ".broker").resolve()


def mosquitto_binary() -> str:
    for candidate in (shutil.which("mosquitto"), "/usr/sbin/mosquitto"):
        if candidate and Path(candidate).is_file():
            return candidate
    raise BrokerError("mosquitto is not installed: apt-get install -y mosquitto (as root), or `make mosquitto`")


def password_line(user: str, password: str) -> str:
    """One line of a mosquitto 2 password file for `user` (PBKDF2-SHA512, as mosquitto_passwd writes)."""
    salt = secrets.token_bytes(12)
    digest = hashlib.pbkdf2_hmac("sha512", password.encode(), salt, _PBKDF2_ITERATIONS, 64)
    return f"{user}:$7${_PBKDF2_ITERATIONS}${base64.b64encode(salt).decode()}${base64.b64encode(digest).decode()}\n"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _accepting(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex((HOST, port)) == 0


def _alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass
class BrokerState:
    dir: str
    port: int
    user: str
    password: str
    pid: int | None = None

    @property
    def url(self) -> str:
        return f"mqtt://{HOST}:{self.port}"

    def save(self) -> None:
        path = Path(self.dir) / "state.json"
        write_text_atomic(path, json.dumps(asdict(self), indent=2))
        os.chmod(path, 0o600)  # it holds the password

    @classmethod
    def load(cls, directory: Path) -> BrokerState | None:
        path = directory / "state.json"
        return cls(**json.loads(path.read_text())) if path.is_file() else None


def start(
    directory: str | os.PathLike | None = None,
    *,
    port: int | None = None,
    user: str = DEFAULT_USER,
    password: str | None = None,
    tls: tuple[str, str, str] | None = None,
    timeout: float = 10.0,
) -> BrokerState:
    """Start mosquitto on 127.0.0.1:`port` (default 1883, or the port it had) and return its state;
    a broker already running from this folder is returned as it is. `tls` = (CA file, server
    certificate, server key) makes the listener TLS only (for testing mqtts:// clients)."""
    folder = broker_dir(directory)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    state = BrokerState.load(folder)
    if state is not None and _alive(state.pid) and _accepting(state.port):
        return state
    port = port or (state.port if state else DEFAULT_PORT)
    if _accepting(port):
        raise BrokerError(f"port {port} on {HOST} is taken by another process: choose one with --port")
    state = BrokerState(
        dir=str(folder),
        port=int(port),
        user=user,
        password=password or (state.password if state and state.user == user else None) or secrets.token_urlsafe(18),
    )
    secret = folder / "password"
    write_text_atomic(secret, state.password + "\n")
    os.chmod(secret, 0o600)
    passwd = folder / "passwd"
    write_text_atomic(passwd, password_line(state.user, state.password))
    os.chmod(passwd, 0o600)
    conf = folder / "mosquitto.conf"
    write_text_atomic(
        conf,
        "\n".join(
            [
                f"listener {state.port} {HOST}",
                *([f"cafile {tls[0]}", f"certfile {tls[1]}", f"keyfile {tls[2]}"] if tls else []),
                "allow_anonymous false",
                f"password_file {passwd}",
                "persistence false",
                f"pid_file {folder / 'mosquitto.pid'}",
                f"log_dest file {folder / 'mosquitto.log'}",
                "log_type error",
                "log_type warning",
                "log_type notice",
                f"user {getpass.getuser()}",
                "",
            ]
        ),
    )
    log = open(folder / "mosquitto.out", "ab")
    proc = subprocess.Popen(
        [mosquitto_binary(), "-c", str(conf)],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )  # Ctrl-C of the caller spares it
    log.close()
    deadline = time.monotonic() + timeout
    while not _accepting(state.port):
        if proc.poll() is not None:
            raise BrokerError(f"mosquitto exited with {proc.returncode}; see {folder / 'mosquitto.log'}")
        if time.monotonic() > deadline:
            proc.kill()
            raise BrokerError(f"mosquitto did not listen on {HOST}:{state.port} within {timeout:.0f} s")
        time.sleep(0.05)
    state.pid = proc.pid
    state.save()
    return state


def stop(directory: str | os.PathLike | None = None, timeout: float = 10.0) -> bool:
    """Stop the broker of this folder; False when none was running."""
    state = BrokerState.load(broker_dir(directory))
    if state is None or not _alive(state.pid):
        return False
    os.kill(state.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while _alive(state.pid) and time.monotonic() < deadline:
        try:  # our own child (the tests): reap it, or it stays a zombie
            os.waitpid(state.pid, os.WNOHANG)
        except ChildProcessError:
            pass
        time.sleep(0.05)
    if _alive(state.pid):
        os.kill(state.pid, signal.SIGKILL)
    state.pid = None
    state.save()
    return True


def status(directory: str | os.PathLike | None = None) -> dict:
    folder = broker_dir(directory)
    state = BrokerState.load(folder)
    up = bool(state and _alive(state.pid) and _accepting(state.port))
    return {
        "dir": str(folder),
        "up": up,
        "url": state.url if state else None,
        "user": state.user if state else None,
        "password_file": str(folder / "state.json") if state else None,
    }


def command(action: str, directory: str | os.PathLike | None = None, port: int | None = None) -> int:
    """`har broker start|stop|status`: prints what it did; the exit code (0 ok/up, 2 error, 3 down)."""
    import sys

    try:
        if action == "start":
            state = start(directory, port=port)
            secret = Path(state.dir) / "password"
            print(f"MQTT broker {state.url} (mosquitto, pid {state.pid}); user {state.user!r}, password in {secret}")
            print(f"  har live ... --publish '{state.url}/har?user={state.user}&password_file={secret}'")
        elif action == "stop":
            print("stopped" if stop(directory) else "no broker was running")
        else:
            st = status(directory)
            print(f"{st['url'] or 'no broker'} ({st['dir']}): {'up' if st['up'] else 'down'}")
            return 0 if st["up"] else 3
    except BrokerError as e:
        print(f"har broker {action}: error: {e}", file=sys.stderr)
        return 2
    return 0


__all__ = [
    "BrokerError",
    "BrokerState",
    "DEFAULT_PORT",
    "broker_dir",
    "command",
    "free_port",
    "password_line",
    "start",
    "status",
    "stop",
]

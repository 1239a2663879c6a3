"""A team tracking server: PostgreSQL (the Debian package) + ``mlflow server``, both on loopback.

``har server start|stop|status`` (``make server``) keeps everything in one folder
(``.server/`` of the project; ``HAR_SERVER_DIR`` or ``--dir`` moves it):

- ``pg/``         the PostgreSQL cluster (initdb on first start). PostgreSQL refuses to run as
                  root, so under root initdb/pg_ctl run as the ``postgres`` user the Debian
                  package creates (``HAR_SERVER_USER`` picks another); the folder is given to it.
- ``artifacts/``  what ``mlflow server --artifacts-destination`` stores. Clients upload through
                  the server (``mlflow-artifacts:/``), so remote workers need no shared disk.
- ``state.json``  ports, the database password, the server's pid: what stop/status read.
- ``mlflow.log``  the MLflow server's output.

With ``auth=True`` the server runs MLflow's basic-auth app (``--app-name basic-auth``): its users
live in a second PostgreSQL database, the admin user is created on first start with a random
password kept in ``state.json`` (mode 0600), and every request must carry HTTP basic credentials
(``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD`` on the client side).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path

from ..core.atomic import write_text_atomic
from ..core.errors import HarError
from ..core.paths import project_root

HOST = "127.0.0.1"
DEFAULT_PORT = 5001  # `make ui` (the local SQLite store) keeps 5000
DB_USER = "mlflow"
DB_NAME = "mlflow"
AUTH_DB_NAME = "mlflow_auth"
ADMIN_USER = "admin"


class ServerError(HarError, RuntimeError):
    """The server cannot be started/stopped; the message says why and what to do."""


def server_dir(path: str | os.PathLike | None = None) -> Path:
    return Path(path or os.environ.get("HAR_SERVER_DIR") or project_root() / ".server").resolve()


def default_port() -> int:
    text = os.environ.get("HAR_SERVER_PORT")
    if not text:
        return DEFAULT_PORT
    try:
        return int(text)
    except ValueError:
        raise ServerError(f"HAR_SERVER_PORT={text!r} is not a port number") from None


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def port_in_use(port: int, host: str = HOST) -> bool:
    with socket.socket() as s:
        return s.connect_ex((host, port)) == 0


def pg_bindir() -> Path:
    """The newest PostgreSQL server binaries (Debian keeps them off PATH, in /usr/lib/postgresql/<ver>/bin)."""
    found = sorted(
        Path("/usr/lib/postgresql").glob("*/bin/initdb"), key=lambda p: int(p.parts[-3]) if p.parts[-3].isdigit() else 0
    )
    if found:
        return found[-1].parent
    on_path = shutil.which("initdb")
    if on_path:
        return Path(on_path).parent
    raise ServerError(
        "PostgreSQL server binaries (initdb, pg_ctl) not found: install the Debian package "
        "with `apt-get install -y postgresql` (it puts them in /usr/lib/postgresql/<version>/bin)"
    )


def _service_user() -> str | None:
    """The user PostgreSQL runs as: None = the current one, unless that is root (which initdb refuses)."""
    if os.geteuid() != 0:
        return None
    user = os.environ.get("HAR_SERVER_USER", "postgres")
    import pwd

    try:
        pwd.getpwnam(user)
    except KeyError:
        raise ServerError(
            f"PostgreSQL refuses to run as root and user {user!r} does not exist: install the "
            f"Debian package (it creates 'postgres') or set HAR_SERVER_USER"
        ) from None
    return user


def _as_service_user(cmd: list, user: str | None, **kw) -> subprocess.CompletedProcess:
    if user is not None:
        kw.update(user=user, group=_group_of(user), extra_groups=[])
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)


def _group_of(user: str) -> int:
    import pwd

    return pwd.getpwnam(user).pw_gid


@dataclass
class ServerState:
    dir: Path
    pg_port: int
    port: int
    password: str
    auth: bool = False
    admin_password: str | None = None
    artifacts: str | None = None
    pid: int | None = None

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}"

    # the driver is named: SQLAlchemy 2.1 maps a bare postgresql:// to psycopg 3, the lock ships psycopg2
    @property
    def backend_uri(self) -> str:
        return f"postgresql+psycopg2://{DB_USER}:{self.password}@{HOST}:{self.pg_port}/{DB_NAME}"

    @property
    def auth_db_uri(self) -> str:
        return f"postgresql+psycopg2://{DB_USER}:{self.password}@{HOST}:{self.pg_port}/{AUTH_DB_NAME}"

    @property
    def pg_dir(self) -> Path:
        return self.dir / "pg"

    def save(self) -> None:
        data = {k: v for k, v in self.__dict__.items() if k != "dir"}
        path = self.dir / "state.json"
        write_text_atomic(path, json.dumps(data, indent=2))
        os.chmod(path, 0o600)  # it holds the database and admin passwords

    @classmethod
    def load(cls, directory: Path) -> ServerState | None:
        path = directory / "state.json"
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text())
            return cls(dir=directory, **data)
        except (ValueError, TypeError) as e:
            raise ServerError(f"{path}: unreadable server state ({e}); stop what runs and remove the folder") from e


def start(
    directory: str | os.PathLike | None = None,
    port: int | None = None,
    auth: bool = False,
    artifacts: str | None = None,
    timeout: float = 120.0,
    echo=print,
) -> ServerState:
    """Start PostgreSQL and the MLflow server (initialising the cluster on first use); idempotent."""
    d = server_dir(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = ServerState.load(d)
    if state is None:
        state = ServerState(
            dir=d,
            pg_port=free_port(),
            port=port or default_port(),
            password=secrets.token_urlsafe(18),
            auth=auth,
            artifacts=artifacts,
        )
    else:
        state.port = port or (default_port() if os.environ.get("HAR_SERVER_PORT") else state.port)
        state.artifacts = artifacts or state.artifacts
        if auth != state.auth and _mlflow_alive(state):
            raise ServerError(f"the server in {d} runs with auth={state.auth}; `har server stop` first to change it")
        state.auth = auth
    if state.auth and not state.admin_password:
        state.admin_password = secrets.token_urlsafe(18)
    state.save()
    user = _service_user()
    _start_postgres(state, user, echo)
    if _mlflow_alive(state):
        echo(f"MLflow server already running (pid {state.pid}) at {state.url}")
        return state
    if port_in_use(state.port):
        raise ServerError(
            f"port {state.port} on {HOST} is taken by another program: choose another with --port or HAR_SERVER_PORT"
        )
    _start_mlflow(state, timeout)
    echo(
        f"MLflow server (PostgreSQL backend, artifacts {state.artifacts or (d / 'artifacts')}) at {state.url}"
        f"{' with basic auth' if state.auth else ''}; pid {state.pid}, log {d / 'mlflow.log'}"
    )
    echo(f"  export MLFLOW_TRACKING_URI={state.url}")
    if state.auth:
        echo(
            f"  export MLFLOW_TRACKING_USERNAME={ADMIN_USER} MLFLOW_TRACKING_PASSWORD=<admin_password in "
            f"{d / 'state.json'}>"
        )
    return state


def _start_postgres(state: ServerState, user: str | None, echo) -> None:
    bindir = pg_bindir()
    pg = state.pg_dir
    if not (pg / "PG_VERSION").is_file():
        if pg.exists() and any(pg.iterdir()):
            raise ServerError(f"{pg} exists but is not a PostgreSQL cluster (no PG_VERSION): remove it or use --dir")
        pg.mkdir(parents=True, exist_ok=True)
        os.chmod(pg, 0o700)
        if user is not None:
            shutil.chown(pg, user, _group_of(user))
            probe = _as_service_user(["test", "-w", pg], user)
            if probe.returncode != 0:
                raise ServerError(
                    f"user {user!r} cannot write {pg}: a parent folder is not traversable for it "
                    f"(e.g. /root is 0700). Put the server elsewhere: --dir or HAR_SERVER_DIR, e.g. "
                    f"/srv/har-server"
                )
        pwfile = state.dir / ".pg-password"  # initdb wants an empty data folder
        pwfile.touch(mode=0o600)
        pwfile.write_text(state.password + "\n")
        if user is not None:
            shutil.chown(pwfile, user, _group_of(user))
        try:
            r = _as_service_user(
                [
                    bindir / "initdb",
                    "-D",
                    pg,
                    "-U",
                    DB_USER,
                    f"--pwfile={pwfile}",
                    "--auth=scram-sha-256",
                    "--encoding=UTF8",
                    "--locale=C",
                ],
                user,
            )
        finally:
            pwfile.unlink(missing_ok=True)
        if r.returncode != 0:
            raise ServerError(f"initdb {pg} failed:\n{r.stdout}{r.stderr}")
        # loopback only, on our own port, no Unix socket (its default folder needs root to create)
        with open(pg / "postgresql.conf", "a") as f:
            f.write(
                f"\n# har server\nlisten_addresses = '{HOST}'\nport = {state.pg_port}\nunix_socket_directories = ''\n"
            )
        echo(f"PostgreSQL cluster created in {pg} (user {user or 'current'}, port {state.pg_port})")
    if _pg_ready(bindir, state):
        return
    if port_in_use(state.pg_port):
        raise ServerError(
            f"PostgreSQL's port {state.pg_port} (in {pg}/postgresql.conf) is taken by another "
            f"program: edit `port` there, and `pg_port` in {state.dir / 'state.json'}"
        )
    r = _as_service_user([bindir / "pg_ctl", "-D", pg, "-l", pg / "postgresql.log", "-w", "-t", "60", "start"], user)
    if r.returncode != 0:
        log = (pg / "postgresql.log").read_text()[-2000:] if (pg / "postgresql.log").is_file() else ""
        raise ServerError(f"PostgreSQL did not start ({pg}):\n{r.stdout}{r.stderr}{log}")
    env = {**os.environ, "PGPASSWORD": state.password}
    for db in (DB_NAME, AUTH_DB_NAME):
        exists = subprocess.run(
            [
                str(bindir / "psql"),
                "-h",
                HOST,
                "-p",
                str(state.pg_port),
                "-U",
                DB_USER,
                "-d",
                "postgres",
                "-tAc",
                f"SELECT 1 FROM pg_database WHERE datname = '{db}'",
            ],
            capture_output=True,
            text=True,
            env=env,
        )
        if exists.returncode != 0:
            raise ServerError(f"cannot query PostgreSQL on port {state.pg_port}: {exists.stderr.strip()}")
        if exists.stdout.strip() != "1":
            r = subprocess.run(
                [str(bindir / "createdb"), "-h", HOST, "-p", str(state.pg_port), "-U", DB_USER, db],
                capture_output=True,
                text=True,
                env=env,
            )
            if r.returncode != 0:
                raise ServerError(f"createdb {db} failed: {r.stderr.strip()}")


def _pg_ready(bindir: Path, state: ServerState) -> bool:
    r = subprocess.run([str(bindir / "pg_isready"), "-h", HOST, "-p", str(state.pg_port), "-q"])
    return r.returncode == 0 and (state.pg_dir / "postmaster.pid").is_file()


def _auth_config(state: ServerState) -> Path:
    path = state.dir / "basic_auth.ini"
    write_text_atomic(
        path,
        "[mlflow]\ndefault_permission = READ\n"
        f"database_uri = {state.auth_db_uri}\nadmin_username = {ADMIN_USER}\n"
        "authorization_function = mlflow.server.auth:authenticate_request_basic_auth\n"
        # each request's PBKDF2 check costs ~1 s on a busy 2-core machine; a verified password
        # is cached for 60 s per server worker (a changed password can work that much longer)
        "auth_cache_ttl_seconds = 60\n",
    )
    os.chmod(path, 0o600)
    return path


def _start_mlflow(state: ServerState, timeout: float) -> None:
    artifacts = state.artifacts or str(state.dir / "artifacts")
    cmd = [
        sys.executable,
        "-m",
        "mlflow",
        "server",
        "--artifacts-destination",
        artifacts,
        "--host",
        HOST,
        "--port",
        str(state.port),
        "--workers",
        "2",
    ]
    env = dict(os.environ)
    env["MLFLOW_BACKEND_STORE_URI"] = state.backend_uri  # = --backend-store-uri, without the password in `ps`
    for k in ("MLFLOW_TRACKING_URI", "MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD"):
        env.pop(k, None)
    if state.auth:
        cmd += ["--app-name", "basic-auth"]
        env["MLFLOW_AUTH_CONFIG_PATH"] = str(_auth_config(state))
        env["MLFLOW_AUTH_ADMIN_PASSWORD"] = state.admin_password  # used only when the admin does not exist yet
        env.setdefault("MLFLOW_FLASK_SERVER_SECRET_KEY", state.password)
    log = open(state.dir / "mlflow.log", "ab")
    # its own session: `har server stop` ends the server and its workers as one process group
    proc = subprocess.Popen(
        cmd,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=env,
        cwd=state.dir,
        start_new_session=True,
    )
    log.close()
    state.pid = proc.pid
    state.save()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ServerError(
                f"mlflow server exited with {proc.returncode}; its log {state.dir / 'mlflow.log'}:\n"
                + _tail(state.dir / "mlflow.log")
            )
        if _health(state):
            return
        time.sleep(0.5)
    _kill_group(proc.pid)
    raise ServerError(
        f"mlflow server did not answer on {state.url} within {timeout:.0f} s; log:\n" + _tail(state.dir / "mlflow.log")
    )


def _tail(path: Path, n: int = 3000) -> str:
    return path.read_text(errors="replace")[-n:] if path.is_file() else ""


def _health(state: ServerState) -> bool:
    try:
        with urllib.request.urlopen(f"{state.url}/health", timeout=2) as r:
            return r.status == 200
    except (urllib.error.URLError, OSError):
        return False


def _pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (exited, not yet reaped) is not a running server
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


def _mlflow_alive(state: ServerState) -> bool:
    return _pid_alive(state.pid) and _health(state)


def _kill_group(pid: int, timeout: float = 20.0) -> None:
    try:
        os.killpg(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and _pid_alive(pid):
        time.sleep(0.2)
    if _pid_alive(pid):
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def stop(directory: str | os.PathLike | None = None, echo=print) -> None:
    d = server_dir(directory)
    state = ServerState.load(d)
    if state is None:
        echo(f"no server in {d}")
        return
    if _pid_alive(state.pid):
        _kill_group(state.pid)
        echo(f"MLflow server (pid {state.pid}) stopped")
    state.pid = None
    state.save()
    if (state.pg_dir / "postmaster.pid").is_file():
        r = _as_service_user([pg_bindir() / "pg_ctl", "-D", state.pg_dir, "-m", "fast", "-w", "stop"], _service_user())
        if r.returncode != 0:
            raise ServerError(f"pg_ctl stop failed ({state.pg_dir}):\n{r.stdout}{r.stderr}")
        echo(f"PostgreSQL ({state.pg_dir}) stopped")


def client_env(directory: str | os.PathLike | None = None) -> dict[str, str]:
    """The environment a client needs for this server (tracking URI, and credentials with auth)."""
    d = server_dir(directory)
    state = ServerState.load(d)
    if state is None:
        raise ServerError(f"no server in {d}: `har server start` first")
    env = {"MLFLOW_TRACKING_URI": state.url}
    if state.auth:
        env.update(MLFLOW_TRACKING_USERNAME=ADMIN_USER, MLFLOW_TRACKING_PASSWORD=state.admin_password)
    return env


def status(directory: str | os.PathLike | None = None) -> dict:
    """What runs: {'dir', 'url', 'postgres': bool, 'mlflow': bool, 'auth': bool}."""
    d = server_dir(directory)
    state = ServerState.load(d)
    if state is None:
        return {"dir": str(d), "url": None, "postgres": False, "mlflow": False, "auth": False}
    try:
        pg = _pg_ready(pg_bindir(), state)
    except ServerError:
        pg = False
    return {
        "dir": str(d),
        "url": state.url,
        "postgres": pg,
        "mlflow": _mlflow_alive(state),
        "auth": state.auth,
        "pg_port": state.pg_port,
    }

"""Where grid cells run: a registry of executors, chosen by name (``har grid --executor NAME``).

- ``local`` (default): a thread pool in this process; each thread drives one papermill kernel.
  Needs nothing beyond the base install.
- ``ray``: every cell is a Ray task with its CPU request, on a cluster (``address``: ``auto``,
  ``HOST:6379``, ``ray://HOST:10001``) or on a private single-node Ray started here
  (``address=None``). Ray is an optional extra (``make cluster``, environment-cluster.lock) and is
  imported only here, only when this executor is built. A task whose worker process dies is
  retried by Ray (``max_retries``); the grid makes that retry idempotent (see grid.execute_cell).

An executor maps a picklable function over jobs and yields ``(job, result_or_exception)`` as
each finishes, so the driver can report progress while cells run.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Any

from ..core.errors import HarError

# What a worker needs to reach the tracking server and its artifact store; shipped with each task
# because workers on other machines do not share the driver's environment.
TRACKING_ENV = (
    "MLFLOW_TRACKING_URI",
    "MLFLOW_TRACKING_USERNAME",
    "MLFLOW_TRACKING_PASSWORD",
    "MLFLOW_TRACKING_TOKEN",
    "MLFLOW_TRACKING_INSECURE_TLS",
    "MLFLOW_S3_ENDPOINT_URL",
    "AWS_ACCESS_KEY_ID",
    "AWS_SECRET_ACCESS_KEY",
    "AWS_DEFAULT_REGION",
    "HAR_ROOT",
    "HAR_PARAMS",
)


class ExecutorError(HarError, RuntimeError):
    """The executor cannot be used here (its engine is missing or its cluster unreachable)."""


class LocalExecutor:
    """Cells in threads of this process (each thread runs its own papermill kernel)."""

    name = "local"
    remote_workers = False

    def __init__(self, workers: int | None = None):
        self.slots = max(1, int(workers or os.cpu_count() or 1))

    @classmethod
    def create(cls, workers: int | None = None, address: str | None = None) -> LocalExecutor:
        if address:
            raise ValueError("--address is for the ray executor; the local executor runs on this machine")
        return cls(workers)

    def describe(self) -> str:
        return f"local pool of {self.slots} workers"

    def map(self, fn: Callable, jobs: Iterable, cpus: int = 1) -> Iterator[tuple[object, object]]:
        jobs = list(jobs)
        with ThreadPoolExecutor(max_workers=self.slots) as pool:
            futures = {pool.submit(fn, job): job for job in jobs}
            for fut in as_completed(futures):
                try:
                    yield futures[fut], fut.result()
                except Exception as e:  # surfaced to the driver as that job's failure
                    yield futures[fut], e

    def close(self) -> None:
        pass


def _with_env(fn: Callable, env: dict, job):
    """Runs on the Ray worker: the driver's tracking settings first (kernels it starts inherit them)."""
    os.environ.update(env)
    return fn(job)


class RayExecutor:
    """Cells as Ray tasks (``num_cpus`` each), retried when their worker dies."""

    name = "ray"

    def __init__(self, address: str | None = None, max_retries: int = 3, num_cpus: int | None = None):
        try:
            import ray
        except ImportError:  # "No module named 'ray'" adds nothing to how to install it (from None below)
            raise ExecutorError(
                "the ray executor needs Ray, an optional extra: `make cluster` (installs "
                "environment-cluster.lock into .venv) or `pip install -r environment-cluster.lock`"
            ) from None
        self._ray = ray
        self.address = address
        self.max_retries = max_retries
        self._owns = False
        if not ray.is_initialized():
            kw: dict[str, Any] = {"num_cpus": num_cpus} if address is None and num_cpus else {}
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=False, **kw)
            except ConnectionError as e:
                raise ExecutorError(
                    f"cannot reach the Ray cluster at {address!r}: {e}. Start one with `ray start "
                    f"--head` (then --address auto), or omit --address for a private local Ray"
                ) from e
            self._owns = True
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        self.nodes = len(nodes)
        self.slots = int(ray.cluster_resources().get("CPU", 1))
        local_ips = _local_addresses() | {ray.util.get_node_ip_address()}  # the address Ray uses for this machine
        # Another machine may join a cluster we connected to by address at any time; a private Ray
        # started here has only this machine. Simulated multi-node clusters count as remote too.
        self.remote_workers = (
            address not in (None, "local")
            or len(nodes) > 1
            or any(n.get("NodeManagerAddress") not in local_ips for n in nodes)
        )

    @classmethod
    def create(cls, workers: int | None = None, address: str | None = None) -> RayExecutor:
        return cls(address=address, num_cpus=workers)

    def describe(self) -> str:
        where = self.address or "a private local Ray"
        return f"Ray ({where}: {self.nodes} node(s), {self.slots} CPUs)"

    def map(self, fn: Callable, jobs: Iterable, cpus: int = 1) -> Iterator[tuple[object, object]]:
        ray = self._ray
        env = {k: os.environ[k] for k in TRACKING_ENV if k in os.environ}
        task = ray.remote(_with_env).options(
            num_cpus=cpus, max_retries=self.max_retries, retry_exceptions=False, name=getattr(fn, "__name__", "cell")
        )
        pending = {task.remote(fn, env, job): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                job = pending.pop(ref)
                try:
                    yield job, ray.get(ref)
                except Exception as e:  # the worker died more than max_retries times, or fn raised
                    yield job, e

    def close(self) -> None:
        if self._owns:
            self._ray.shutdown()
            self._owns = False


def _local_addresses() -> set[str]:
    out = {"127.0.0.1", "localhost", "::1"}
    try:
        host = socket.gethostname()
        out.add(host)
        out |= {info[4][0] for info in socket.getaddrinfo(host, None)}
    except OSError:
        pass
    return out


EXECUTORS: dict[str, type] = {"local": LocalExecutor, "ray": RayExecutor}


def make_executor(name: str = "local", workers: int | None = None, address: str | None = None):
    """An executor by registry name; `workers` sizes the local pool (or a private Ray's CPUs)."""
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r} (known: {sorted(EXECUTORS)})")
    return EXECUTORS[name].create(workers=workers, address=address)

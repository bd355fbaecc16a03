"""Runs independent jobs (trainings, collections) as Ray tasks: a local Ray by default, a cluster given its address."""

from __future__ import annotations

import logging
import os
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from host._extras import need

EXTRA = "cluster"  # pyproject.toml's extra that brings in ray[tune]


def need_ray(subject: str = "this") -> None:
    """One clear line (MissingExtra) when ray is not installed, before any work starts."""
    need("ray", EXTRA, subject)


class ClusterError(RuntimeError):
    """A Ray cluster that cannot be reached, or cannot run the jobs asked of it; one line saying what to check."""


CONNECT_SECONDS = 5.0  # how long a HOST:PORT --address gets to accept a TCP connection before Ray is asked


def _host_port(address: str) -> tuple[str, int] | None:
    """(host, port) of a "HOST:PORT" or "ray://HOST:PORT" address ("[::1]:6379" too); None for "auto" or anything
    else, which Ray itself interprets."""
    rest = address[len("ray://"):] if address.startswith("ray://") else address
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or "/" in rest:
        return None
    return host.strip("[]"), int(port)


def _reachable(address: str) -> None:
    """A ClusterError at once when nothing accepts a TCP connection at the address's HOST:PORT, rather than after
    Ray's own retries (minutes)."""
    target = _host_port(address)
    if target is None:
        return
    try:
        socket.create_connection(target, timeout=CONNECT_SECONDS).close()
    except OSError as exc:
        reason = "no answer in {:g} s".format(CONNECT_SECONDS) if isinstance(exc, TimeoutError) else \
            (exc.strerror or _first_line(exc)).lower()
        raise ClusterError(f"cannot join the Ray cluster at '{address}' (nothing accepts a connection at "
                           f"{target[0]}:{target[1]}: {reason}): is it up (`ray status` on its head), and is that "
                           "its address and port?") from None


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


@dataclass
class Engine:
    """A Ray session for the length of a `with` block.

    Locally (no address) Ray starts on this machine with `workers` CPUs (None: all of them), so at most `workers`
    one-CPU jobs run at once. With an `address` ("ray://host:10001", "host:6379" or "auto") it joins that cluster;
    `workers` then caps the jobs in flight (None: as many as the cluster fits). The driver's `host` package is
    shipped to the cluster's workers (runtime_env py_modules), so they run this checkout's code; they need the
    same Python packages installed (pip install 'tendon-compliance[cluster]')."""

    workers: int | None = None
    address: str | None = None
    started_seconds: float = field(default=0.0, init=False)  # how long ray.init took (0 when Ray was already up)
    _owned: bool = field(default=False, init=False)

    def __post_init__(self):
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers must be at least 1, not {self.workers}")

    def __enter__(self) -> "Engine":
        need_ray()
        import ray

        began = time.perf_counter()
        if not ray.is_initialized():  # a library caller's own Ray session is used as it is, and left running
            common = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
            if self.address:
                _reachable(self.address)
                try:
                    ray.init(address=self.address, runtime_env={"py_modules": [str(Path(__file__).parents[1])]},
                             **common)
                except (ConnectionError, RuntimeError, ray.exceptions.RaySystemError) as exc:
                    raise ClusterError(f"cannot join the Ray cluster at '{self.address}' ({_first_line(exc)}): is it "
                                       "up (`ray status` on its head), and where it uses token authentication, does "
                                       "this machine have its token (RAY_AUTH_MODE=token, ~/.ray/auth_token)?") from None
            else:
                # Ray starts its workers at niceness 15, so beside any busy process on this machine the jobs it
                # was asked to run get a few percent of a core; a local session's jobs are the user's own work
                ray.init(num_cpus=self.workers or os.cpu_count(), _system_config={"worker_niceness": 0}, **common)
            self._owned = True
        self.started_seconds = time.perf_counter() - began
        return self

    def __exit__(self, *exc) -> None:
        import ray

        if self._owned:
            ray.shutdown()  # for a cluster: disconnects, the cluster keeps running
            self._owned = False

    def slots(self) -> int:
        """How many one-CPU jobs run at once."""
        import ray

        cpus = int(ray.cluster_resources().get("CPU", 1))
        return max(1, min(cpus, self.workers) if self.workers else cpus)

    def check_cpus(self, cpus: int) -> None:
        """A ClusterError unless a job of `cpus` CPUs (--threads) can run: Ray would keep it waiting for a node that
        big forever. Locally --workers is the CPUs Ray has; on a cluster (or a Ray session already running) the
        largest node decides."""
        if cpus <= 1:
            return
        if self.address is None and self.workers is not None and cpus > self.workers:
            raise ClusterError(f"--threads {cpus} needs {cpus} CPUs per job; --workers {self.workers} gives "
                               f"{self.workers}")
        import ray

        if not ray.is_initialized():
            return
        largest = max((n.get("Resources", {}).get("CPU", 0) for n in ray.nodes() if n.get("Alive", True)), default=0)
        if cpus > largest:
            where = f"the Ray cluster at '{self.address}'" if self.address else "this machine's Ray"
            raise ClusterError(f"--threads {cpus} needs {cpus} CPUs per job; the largest node of {where} has "
                               f"{largest:g}")

    def map(self, fn: Callable, items: Sequence, *, shared: Any = None, cpus: int = 1,
            cost: Callable[[Any], float] | None = None,
            on_result: Callable[[int, Any], None] | None = None) -> list:
        """[fn(item, shared) for item in items], each call a Ray task of `cpus` CPUs, results in the items' order.

        `shared` (e.g. a Dataset) goes into Ray's object store once, not once per task. Jobs are submitted costliest
        first when `cost` estimates them, which shortens the whole run when the jobs differ in length. `on_result`
        sees (index, result) as each job finishes. A job's exception is raised here as itself."""
        import ray

        self.check_cpus(cpus)
        task = ray.remote(num_cpus=cpus, max_retries=0)(_call)
        shared_ref = ray.put(shared)
        order = sorted(range(len(items)), key=lambda i: -cost(items[i])) if cost else list(range(len(items)))
        limit = max(1, self.slots() // max(1, cpus))
        results: list = [None] * len(items)
        pending: dict = {}
        waiting = list(order)
        try:
            while waiting or pending:
                while waiting and len(pending) < limit:
                    i = waiting.pop(0)
                    pending[task.remote(fn, items[i], shared_ref)] = i
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i = pending.pop(ref)
                    results[i] = _get(ref)
                    if on_result:
                        on_result(i, results[i])
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return results


def _call(fn: Callable, item: Any, shared: Any) -> Any:
    return fn(item, shared)


def _get(ref):
    import ray

    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:  # the job's own exception, without Ray's wrapping
        raise (exc.cause if exc.cause is not None else exc) from None


class Serial:
    """The same `map` in this process, one job after another: what a run without --workers (or without ray) uses."""

    started_seconds = 0.0

    def __enter__(self) -> "Serial":
        return self

    def __exit__(self, *exc) -> None:
        pass

    def slots(self) -> int:
        return 1

    def check_cpus(self, cpus: int) -> None:
        pass

    def map(self, fn: Callable, items: Sequence, *, shared: Any = None, cpus: int = 1,
            cost: Callable[[Any], float] | None = None,
            on_result: Callable[[int, Any], None] | None = None) -> list:
        results = []
        for i, item in enumerate(items):
            results.append(fn(item, shared))
            if on_result:
                on_result(i, results[-1])
        return results


"""Where the study's independent jobs run: this process, a local process pool, or Dask.

With a `DaskRunner` (a Dask distributed address, or "local" for a LocalCluster on the
loopback) the Monte Carlo chunks (offline_synth.analysis, given `DaskRunner.executor()`) and
the truth-check flights (`run_jobs`) run on Dask workers. The jobs and the order of every sum
are fixed before anything is submitted, and `run_jobs` returns its results in job order, so
the result is the same bit for bit wherever the jobs ran. Dask is imported in
`connect_scheduler` only.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any, TypeVar

from study.errors import SchedulerError

DASK_CONNECT_TIMEOUT_S = 5.0

J = TypeVar("J", bound=Hashable)  # one job's argument
R = TypeVar("R")  # one job's result
Job = Callable[[J, dict[str, Any]], R]  # job(argument, shared payload) -> result

_SHARED: dict[str, Any] = {}  # the payload for forked workers (GainFile does not pickle)


@dataclass
class DaskRunner:
    """A Dask distributed client, and the LocalCluster it started (address "local")."""

    client: Any
    cluster: Any = None

    def executor(self) -> Executor:
        """A `concurrent.futures.Executor` on the cluster (what the Monte Carlo is given)."""
        return self.client.get_executor()  # type: ignore[no-any-return]

    def share(self, obj: Any) -> Any:
        """Send obj to every worker once; the returned future stands for it in task arguments."""
        return self.client.scatter([obj], broadcast=True, hash=False)[0]

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def connect_scheduler(
    address: str, workers: int | None = None, timeout_s: float = DASK_CONNECT_TIMEOUT_S
) -> DaskRunner:
    """Connect to a Dask scheduler at `address` ("tcp://host:8786"), or with "local" start a
    LocalCluster: `workers` processes (default 2), one thread each, no dashboard, bound to
    127.0.0.1. An unreachable address is a SchedulerError within about timeout_s."""
    try:
        from dask.distributed import Client, LocalCluster
        from distributed.comm import resolve_address
    except ImportError:
        raise SchedulerError("--scheduler needs Dask distributed (pip install 'windgpc[dask]')") from None
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # the connection retries log warnings; the error is one line
    try:
        if address == "local":
            cluster = LocalCluster(
                n_workers=workers or 2,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            return DaskRunner(Client(cluster, set_as_default=False), cluster)
        try:
            resolve_address(address)  # a malformed or unknown address fails here, before any Client
            client = Client(address, timeout=timeout_s, set_as_default=False)
        except Exception as exc:  # ValueError (bad address), OSError (no such host, timeout), ...
            why = " ".join(str(exc).split()) or type(exc).__name__
            raise SchedulerError(f"cannot reach the Dask scheduler at {address!r}: {why}") from None
        return DaskRunner(client)
    finally:
        quiet.setLevel(level)


def _forked(job: Job[J, R], arg: J) -> R:
    """A job in a forked worker: the payload is the parent's _SHARED, inherited at fork."""
    return job(arg, _SHARED)


def run_jobs(
    job: Job[J, R],
    args: Sequence[J],
    shared: dict[str, Any],
    *,
    workers: int | None = None,
    runner: DaskRunner | None = None,
    on_result: Callable[[R], None] | None = None,
) -> list[R]:
    """job(a, shared) for every a of args: on Dask workers with `runner` (shared is sent to
    every worker once), in this process with workers <= 1, else on a forked process pool
    (workers default min(cpu count, 8); shared is inherited, never pickled). `on_result` sees
    each result as it completes; the list returned is in the order of args."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    workers = workers or min(os.cpu_count() or 1, 8)
    done: dict[J, R] = {}

    def finish(a: J, r: R) -> None:
        done[a] = r
        if on_result is not None:
            on_result(r)

    if runner is not None:
        payload = runner.share(shared)
        ex = runner.executor()
        futs = {ex.submit(job, a, payload): a for a in args}
        for fut in as_completed(futs):
            finish(futs[fut], fut.result())
    elif workers <= 1:
        for a in args:
            finish(a, job(a, shared))
    else:
        import multiprocessing

        _SHARED.clear()
        _SHARED.update(shared)
        ctx = multiprocessing.get_context("fork")  # workers inherit _SHARED
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            pfuts = {pool.submit(_forked, job, a): a for a in args}
            for fut in as_completed(pfuts):
                finish(pfuts[fut], fut.result())
    return [done[a] for a in args]

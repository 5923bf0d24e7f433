"""`DaskExecutor`: units on a dask.distributed cluster, local or remote (the only module that
imports dask; it is an optional dependency, `pip install -e '.[dask]'`).

`DaskExecutor.local(workers)` starts a `LocalCluster` of worker processes (one thread each)
whose scheduler, workers and their HTTP health endpoints listen on 127.0.0.1 only, with the
dashboard disabled.
`DaskExecutor.connect(address, timeout_s)` joins a running scheduler. `shared` data is
scattered once to every worker instead of travelling with each unit. Each unit runs in one
torch thread (`certify.executor.base.call_unit`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from certify.executor.base import ExecutorError, call_unit
from rccm_verify.errors import InputError

__all__ = ["DASK_MISSING", "DaskExecutor"]

R = TypeVar("R")
DASK_MISSING = "the dask backend needs dask.distributed: pip install -e '.[dask]'"
LOOPBACK = "127.0.0.1"


def _distributed() -> Any:
    """The `distributed` module, or `InputError` saying how to install it."""
    try:
        import dask  # noqa: F401
        import distributed
    except ImportError:
        raise InputError(DASK_MISSING) from None
    return distributed


class DaskExecutor:
    """A dask client (and the local cluster it owns, if any); `map` keeps unit order."""

    name = "dask"

    def __init__(self, client: Any, cluster: Any = None) -> None:
        self._client, self._cluster = client, cluster
        self.address = client.scheduler.address
        self.workers = max(len(client.scheduler_info().get("workers", {})), 1)

    @classmethod
    def local(cls, workers: int) -> "DaskExecutor":
        """Start a `LocalCluster` of `workers` processes bound to 127.0.0.1, no dashboard."""
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers must be an integer >= 1, got {workers!r}")
        dist = _distributed()
        # dashboard_address=None disables the dashboard; the scheduler still serves /health
        # over HTTP, here on 127.0.0.1 at a free port (not 8787, which another cluster may hold).
        cluster = dist.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                    host=LOOPBACK, dashboard_address=None,
                                    worker_dashboard_address=None,
                                    scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"},
                                    silence_logs=logging.ERROR)
        try:
            return cls(dist.Client(cluster), cluster)
        except BaseException:
            cluster.close()
            raise

    @classmethod
    def connect(cls, address: str, timeout_s: float = 10.0) -> "DaskExecutor":
        """Join the scheduler at `address` (`tcp://HOST:PORT`); `InputError` naming it if it
        does not answer within `timeout_s` seconds."""
        dist = _distributed()
        try:
            client = dist.Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(f"cannot reach the dask scheduler at {address} within "
                             f"{timeout_s:g} s ({reason})") from None
        return cls(client)

    def map(self, fn: Callable[..., R], units: Sequence[Any], *, shared: Any = None,
            on_done: Callable[[], None] | None = None) -> list[R]:
        """`fn` over `units` on the cluster, results in unit order (see `Executor.map`)."""
        if self._client is None:
            raise ExecutorError("the dask executor is closed")
        dist = _distributed()
        client = self._client
        futures: list[Any] = []
        token = None
        try:
            if shared is not None:
                token = client.scatter([shared], broadcast=True, hash=False)[0]
            futures = [client.submit(call_unit, fn, token, u, pure=False) for u in units]
            for f in dist.as_completed(futures):
                if f.status == "error":
                    f.result()  # re-raises the unit's own exception
                if on_done is not None:
                    on_done()
            return client.gather(futures)
        except dist.KilledWorker:
            raise ExecutorError("a dask worker died during the run (a unit killed its worker "
                                "more often than the scheduler allows): no results kept") from None
        except (OSError, dist.comm.CommClosedError) as exc:
            raise ExecutorError(f"lost the dask scheduler at {self.address} during the run "
                                f"({type(exc).__name__}): no results kept") from None
        finally:
            for f in futures + ([] if token is None else [token]):
                f.release()

    def close(self) -> None:
        """Close the client and the local cluster it started (idempotent)."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> "DaskExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

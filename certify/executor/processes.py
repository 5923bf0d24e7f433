"""`ProcessExecutor`: units on a pool of local worker processes (`concurrent.futures`).

Workers are started with the `spawn` context: each is a fresh interpreter, so no OpenMP or
torch thread pool of the parent is inherited in a half-copied state (the hazard of `fork`
once torch has run), and `spawn` behaves the same on Linux, macOS and Windows (`forkserver`
is Unix-only and would only save the start-up of the few long-lived workers). Each unit runs
in one torch thread (`certify.executor.base.call_unit`).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from certify.executor.base import ExecutorError, call_unit
from rccm_verify.errors import InputError

__all__ = ["ProcessExecutor"]

R = TypeVar("R")


def _init_worker() -> None:
    """Worker start-up: one torch thread (the workers share the machine's cores), and Ctrl-C
    ignored: a terminal's SIGINT reaches the whole process group, and the parent, not its
    workers, decides how a run stops (between batches, its finished work kept)."""
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)


class ProcessExecutor:
    """`workers` spawned processes; `map` keeps the order of the units."""

    name = "processes"

    def __init__(self, workers: int) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise InputError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker)

    def map(self, fn: Callable[..., R], units: Sequence[Any], *, shared: Any = None,
            on_done: Callable[[], None] | None = None) -> list[R]:
        """`fn` over `units` on the pool, results in unit order (see `Executor.map`)."""
        if self._pool is None:
            raise ExecutorError("the process executor is closed")
        try:
            futures = [self._pool.submit(call_unit, fn, shared, u) for u in units]
            try:
                for f in as_completed(futures):
                    f.result()  # the first failure stops the run
                    if on_done is not None:
                        on_done()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
            return [f.result() for f in futures]
        except BrokenProcessPool:
            self.close()
            raise ExecutorError(f"a worker process died during the run ({self.workers} "
                                "workers; out of memory or killed?): no results kept") from None

    def close(self) -> None:
        """Shut the pool down, cancelling units not yet started (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "ProcessExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

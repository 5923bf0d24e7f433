"""The executor seam: run independent work units and get their results back in order.

An `Executor` maps a pure top-level function over picklable units and returns the results in
the order of the units. Every backend calls the same function on the same units, and results
travel back by pickling (which preserves every bit of a float64 tensor), so the results are
identical across backends for the same units as long as each unit is computed in one torch
thread: the parallel backends run each unit in one thread (`call_unit`), and the serial
backend in the caller's own thread setting (the project runs with `OMP_NUM_THREADS=1`).

Units and results cross process boundaries by `pickle`: they are our own in-memory objects
passed between processes we started, never files read from outside.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar, runtime_checkable

from rccm_verify.errors import UserError

__all__ = ["Executor", "ExecutorError", "call_unit"]

U = TypeVar("U")
R = TypeVar("R")


class ExecutorError(UserError):
    """A parallel run failed as a whole (a worker died, the scheduler went away): one line,
    and no partial results."""


@runtime_checkable
class Executor(Protocol):
    """Runs `fn` over units; a context manager that always shuts its workers down."""

    name: str
    workers: int

    def map(self, fn: Callable[..., R], units: Sequence[Any], *, shared: Any = None,
            on_done: Callable[[], None] | None = None) -> list[R]:
        """`[fn(u) for u in units]` (or `fn(shared, u)` when `shared` is not None), in the
        order of `units`. `fn` must be a top-level function; `units` and `shared` picklable.
        `on_done` is called in the caller's process once per finished unit (progress bars).
        Raises `ExecutorError` if a worker is lost; never returns partial results."""
        ...

    def close(self) -> None:
        """Shut the workers down (idempotent)."""
        ...

    def __enter__(self) -> "Executor":
        ...

    def __exit__(self, *exc: Any) -> None:
        ...


def call_unit(fn: Callable[..., R], shared: Any, unit: Any) -> R:
    """Run one unit in a worker in one torch thread: `fn(unit)`, or `fn(shared, unit)`."""
    import torch

    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return fn(unit) if shared is None else fn(shared, unit)

"""`SerialExecutor`: every unit in the caller's process, one after the other (the default and
the reference the parallel backends are tested against)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

__all__ = ["SerialExecutor"]

R = TypeVar("R")


class SerialExecutor:
    """Runs `fn` over the units in order in this process; sets no torch state."""

    name = "serial"
    workers = 1

    def map(self, fn: Callable[..., R], units: Sequence[Any], *, shared: Any = None,
            on_done: Callable[[], None] | None = None) -> list[R]:
        """`[fn(u) for u in units]` (or `fn(shared, u)`), calling `on_done` after each."""
        out = []
        for unit in units:
            out.append(fn(unit) if shared is None else fn(shared, unit))
            if on_done is not None:
                on_done()
        return out

    def close(self) -> None:
        """Nothing to shut down."""

    def __enter__(self) -> "SerialExecutor":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

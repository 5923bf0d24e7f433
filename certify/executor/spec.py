"""`ExecutorSpec`, the executor setting as one frozen dataclass, and `make_executor`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from certify.executor.base import Executor
from certify.executor.processes import ProcessExecutor
from certify.executor.serial import SerialExecutor
from rccm_verify.errors import ConfigError

__all__ = ["BACKENDS", "ExecutorSpec", "make_executor"]

BACKENDS = ("serial", "processes", "dask-local", "dask")


@dataclass(frozen=True)
class ExecutorSpec:
    """`backend` one of `BACKENDS`; `workers` for "processes" and "dask-local"; `scheduler`
    (`tcp://HOST:PORT`) and `timeout_s` (seconds to reach it) for "dask"."""

    backend: str = "serial"
    workers: int = 1
    scheduler: str | None = None
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"executor backend must be one of {', '.join(BACKENDS)}, "
                              f"got {self.backend!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) \
                or self.workers < 1:
            raise ConfigError(f"executor workers must be an integer >= 1, got {self.workers!r}")
        if (self.backend == "dask") != (self.scheduler is not None):
            raise ConfigError("a scheduler address is needed by, and only by, backend 'dask'")
        if self.scheduler is not None and (not isinstance(self.scheduler, str)
                                           or "://" not in self.scheduler):
            raise ConfigError(f"scheduler must look like tcp://HOST:PORT, got {self.scheduler!r}")
        if not (isinstance(self.timeout_s, (int, float)) and math.isfinite(self.timeout_s)
                and self.timeout_s > 0):
            raise ConfigError(f"executor timeout_s must be a positive number, "
                              f"got {self.timeout_s!r}")


def make_executor(spec: ExecutorSpec) -> Executor:
    """The executor `spec` names, started (use it as a context manager)."""
    if spec.backend == "serial":
        return SerialExecutor()
    if spec.backend == "processes":
        return ProcessExecutor(spec.workers)
    from certify.executor.dask_backend import DaskExecutor

    if spec.backend == "dask-local":
        return DaskExecutor.local(spec.workers)
    return DaskExecutor.connect(str(spec.scheduler), spec.timeout_s)

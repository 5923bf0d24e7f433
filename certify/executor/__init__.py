"""Executors for independent work units: serial, local processes, dask (optional).

`make_executor(ExecutorSpec(...))` builds one; every backend returns the same results, in the
order of the units (`certify.executor.base`).
"""

from certify.executor.base import Executor, ExecutorError, call_unit
from certify.executor.processes import ProcessExecutor
from certify.executor.serial import SerialExecutor
from certify.executor.spec import BACKENDS, ExecutorSpec, make_executor

__all__ = ["BACKENDS", "Executor", "ExecutorError", "ExecutorSpec", "ProcessExecutor",
           "SerialExecutor", "call_unit", "make_executor"]

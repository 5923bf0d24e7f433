"""`certify run --workers / --dask local / --scheduler`: the flags choose the executor, bad
values are one line, and the certificate's numbers do not depend on the backend."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from certify.cli.run import add_arguments, executor_spec
from certify.executor import make_executor
from certify.pipeline import certify_checkpoint
from certify.report.certificate import certificate_arrays
from certify.run_config import CertifyConfig
from rccm_verify.errors import ConfigError
from tests.certify.test_every_system import SMALL, example_checkpoint


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(["ckpt.pt", *argv])


@pytest.mark.parametrize("argv, backend, workers", [
    ((), "serial", 1),
    (("--workers", "1"), "serial", 1),
    (("--workers", "3"), "processes", 3),
    (("--dask", "local"), "dask-local", 2),
    (("--dask", "local", "--workers", "4"), "dask-local", 4),
    (("--scheduler", "tcp://127.0.0.1:8786"), "dask", 1),
])
def test_flags_choose_the_backend(argv, backend, workers):
    spec = executor_spec(_args(*argv))
    assert (spec.backend, spec.workers) == (backend, workers)


def test_without_flags_every_core_gets_a_worker(monkeypatch):
    from certify.cli.run import WORKERS_ENV

    monkeypatch.delenv(WORKERS_ENV, raising=False)
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 3)
    spec = executor_spec(_args())
    assert (spec.backend, spec.workers) == ("processes", 3)
    monkeypatch.setenv(WORKERS_ENV, "1")
    assert executor_spec(_args()).backend == "serial"
    assert executor_spec(_args("--workers", "2")).workers == 2  # the flag wins


@pytest.mark.parametrize("value", ["0", "two", "-3"])
def test_a_bad_worker_count_in_the_environment_is_one_line(monkeypatch, value):
    from certify.cli.run import WORKERS_ENV

    monkeypatch.setenv(WORKERS_ENV, value)
    with pytest.raises(ConfigError, match=f"{WORKERS_ENV}: expected a positive integer"):
        executor_spec(_args())


def test_bad_values_are_refused():
    with pytest.raises(ConfigError, match="--workers"):
        executor_spec(_args("--workers", "0"))
    with pytest.raises(SystemExit):
        _args("--dask", "local", "--scheduler", "tcp://127.0.0.1:1")


@pytest.mark.slow
def test_processes_give_the_serial_numbers(tmp_path):
    _, ckpt = example_checkpoint("linear", tmp_path)
    cfg = CertifyConfig(**{**SMALL, "grid": False, "tube": False, "points": 3000})
    serial = certify_checkpoint(ckpt, cfg)
    with make_executor(executor_spec(_args("--workers", "2"))) as ex:
        parallel = certify_checkpoint(ckpt, cfg, executor=ex)
    assert parallel.backend != serial.backend
    a, b = certificate_arrays(serial), certificate_arrays(parallel)
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key], equal_nan=True), key
    assert serial.gain.closed.alpha_star == parallel.gain.closed.alpha_star

"""The executor seam (`certify.executor`): order, bitwise equality across backends, the
errors of an unreachable scheduler, a missing dask and a lost worker; point evaluation through
every backend against the serial assembly."""

from __future__ import annotations

import importlib.util

import socket
import sys
import time
from pathlib import Path

import pytest
import torch

from certify.executor import (Executor, ExecutorError, ExecutorSpec, ProcessExecutor, SerialExecutor,
                              make_executor)
from certify.executor.dask_backend import DASK_MISSING, DaskExecutor
from certify.sampling.evaluate import POINT_KEYS, _blocks, evaluate_points
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.io.checkpoint import load_checkpoint
from tests.certify.executor_units import die_on, refuse, scaled, square_sum
from tests.certify.test_every_system import example_checkpoint

ROOT = Path(__file__).resolve().parents[2]
NEEDS_DASK = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason="the dask backend needs the dask extra "
                                "(pip install -e '.[dask]')")


@pytest.fixture(scope="module")
def processes():
    with ProcessExecutor(2) as ex:
        yield ex


@pytest.fixture(scope="module")
def dask_local():
    pytest.importorskip("distributed", reason="the dask backend needs the dask extra "
                        "(pip install -e '.[dask]')")
    with DaskExecutor.local(2) as ex:
        yield ex


@pytest.fixture(params=["serial", "processes", "dask"])
def executor(request, processes):
    if request.param == "dask":
        return request.getfixturevalue("dask_local")
    return {"serial": SerialExecutor(), "processes": processes}[request.param]


def _unused_loopback_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_every_backend_is_an_executor(executor):
    assert isinstance(executor, Executor) and executor.workers >= 1


def test_map_keeps_the_order_of_the_units(executor):
    # Unequal sizes, so units finish out of order on the parallel backends.
    units = [(i, 200_000 if i % 3 == 0 else 10) for i in (5, 0, 9, 3, 7, 1, 6)]
    calls = []
    out = executor.map(square_sum, units, on_done=lambda: calls.append(1))
    assert [i for i, _ in out] == [5, 0, 9, 3, 7, 1, 6]
    assert out == [square_sum(u) for u in units]  # bit for bit: floats compared with ==
    assert len(calls) == len(units)


def test_shared_data_reaches_every_unit(executor):
    shared = torch.linspace(0.0, 1.0, 7, dtype=torch.float64)
    out = executor.map(scaled, [3, 1, 2], shared=shared)
    assert all(torch.equal(o, shared * k) for o, k in zip(out, (3, 1, 2)))


def test_a_units_own_error_reaches_the_caller(executor):
    with pytest.raises(InputError, match="unit 2 is refused"):
        executor.map(refuse, [0, 1, 2, 3])


def _direct_assembly(ckpt, samples, lam, chunk):
    """The blocks chunk by chunk in this process, without the executor code path."""
    out = {k: [] for k in ("Ccm", "M", "C1", "W_eig")}
    with torch.no_grad():
        for s in range(0, samples.x.shape[0], chunk):
            sl = slice(s, s + chunk)
            blk = _blocks(ckpt, samples.x[sl], samples.x_star[sl], samples.u_star[sl],
                          samples.w[sl], lam)
            out["Ccm"].append(blk.Ccm), out["M"].append(blk.M), out["C1"].append(blk.C1)
            out["W_eig"].append(torch.linalg.eigvalsh(blk.W))
    return {k: torch.cat(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def linear_case(tmp_path_factory):
    _, ckpt = example_checkpoint("linear", tmp_path_factory.mktemp("lin"))
    samples = ckpt.domain.sample(2500, torch.Generator().manual_seed(3), torch.float64)
    return ckpt, samples


def test_points_are_bitwise_equal_on_every_backend(linear_case, executor):
    ckpt, samples = linear_case
    ref = evaluate_points(ckpt, samples, 0.5, chunk=512, progress=False)
    got = evaluate_points(ckpt, samples, 0.5, chunk=512, progress=False, executor=executor)
    assert got.n == 2500
    for key in POINT_KEYS:
        assert torch.equal(getattr(got, key), getattr(ref, key)), key
    direct = _direct_assembly(ckpt, samples, 0.5, 512)
    for key, value in direct.items():
        assert torch.equal(getattr(ref, key), value), key


def test_units_hold_at_least_1000_points(linear_case):
    ckpt, samples = linear_case
    seen = []

    class Recording(SerialExecutor):
        def map(self, fn, units, **kw):
            seen.extend(len(u[0]) for u in units)
            return super().map(fn, units, **kw)

    evaluate_points(ckpt, samples, 0.5, chunk=300, progress=False, executor=Recording())
    assert seen == [1200, 1200, 100]  # 4 chunks of 300 per unit; the last unit the rest


@pytest.mark.slow
def test_shipped_checkpoint_points_are_bitwise_equal(processes, dask_local):
    ckpt = load_checkpoint(ROOT / "checkpoints" / "quadrotor_rccm.pt", torch.float64)
    samples = ckpt.domain.sample(3000, torch.Generator().manual_seed(11), torch.float64)
    ref = evaluate_points(ckpt, samples, ckpt.lam, progress=False)
    for ex in (processes, dask_local):
        got = evaluate_points(ckpt, samples, ckpt.lam, progress=False, executor=ex)
        for key in POINT_KEYS:
            assert torch.equal(getattr(got, key), getattr(ref, key)), (ex.name, key)


def test_a_local_cluster_listens_on_loopback_only_without_dashboard(dask_local):
    import urllib.error
    import urllib.request

    import psutil

    me = psutil.Process()
    listening = {(c.laddr.ip, c.laddr.port) for p in (me, *me.children(recursive=True))
                 for c in p.net_connections("inet") if c.status == psutil.CONN_LISTEN}
    assert listening and {ip for ip, _ in listening} == {"127.0.0.1"}
    http = dask_local._client.scheduler_info()["services"]["dashboard"]  # health endpoint only
    with pytest.raises(urllib.error.HTTPError, match="404"):
        urllib.request.urlopen(f"http://127.0.0.1:{http}/status", timeout=5)


def test_an_unreachable_scheduler_is_one_line_naming_it_within_the_timeout():
    address = f"tcp://127.0.0.1:{_unused_loopback_port()}"
    t0 = time.perf_counter()
    with pytest.raises(InputError) as info:
        make_executor(ExecutorSpec("dask", scheduler=address, timeout_s=1.0))
    assert time.perf_counter() - t0 < 10.0
    text = str(info.value)
    assert address in text and "\n" not in text


def test_a_missing_dask_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    for spec in (ExecutorSpec("dask-local", workers=2),
                 ExecutorSpec("dask", scheduler="tcp://127.0.0.1:1")):
        with pytest.raises(InputError) as info:
            make_executor(spec)
        assert str(info.value) == DASK_MISSING and "pip install -e '.[dask]'" in DASK_MISSING


def test_a_dead_worker_is_an_error_not_partial_results():
    with ProcessExecutor(2) as ex:
        with pytest.raises(ExecutorError, match="worker process died") as info:
            ex.map(die_on, list(range(8)))
        assert "\n" not in str(info.value)
        with pytest.raises(ExecutorError, match="closed"):
            ex.map(square_sum, [(0, 3)])


@pytest.mark.slow
@NEEDS_DASK
def test_a_dead_dask_worker_is_an_error_not_partial_results():
    with DaskExecutor.local(2) as ex:
        with pytest.raises(ExecutorError, match="dask worker died") as info:
            ex.map(die_on, list(range(8)))
        assert "\n" not in str(info.value)


@NEEDS_DASK
def test_executors_shut_down_on_leaving_the_context():
    with make_executor(ExecutorSpec("processes", workers=1)) as ex:
        assert ex.map(square_sum, [(1, 4)]) == [square_sum((1, 4))]
    with pytest.raises(ExecutorError, match="closed"):
        ex.map(square_sum, [(1, 4)])
    with make_executor(ExecutorSpec("dask-local", workers=1)) as dx:
        address = dx.address
        assert address.startswith("tcp://127.0.0.1:")
    with pytest.raises(InputError, match="cannot reach"):
        DaskExecutor.connect(address, 1.0)  # the local cluster went with the context


@pytest.mark.parametrize("kwargs, match", [
    ({"backend": "threads"}, "backend must be one of"),
    ({"backend": "processes", "workers": 0}, "workers"),
    ({"backend": "dask"}, "scheduler address"),
    ({"backend": "serial", "scheduler": "tcp://127.0.0.1:1"}, "scheduler address"),
    ({"backend": "dask", "scheduler": "127.0.0.1:1"}, "tcp://HOST:PORT"),
    ({"backend": "dask", "scheduler": "tcp://h:1", "timeout_s": 0}, "timeout_s"),
])
def test_bad_executor_settings_are_refused(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ExecutorSpec(**kwargs)

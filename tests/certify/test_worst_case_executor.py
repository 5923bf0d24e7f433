"""The branch and bound on the executor seam and its frontier file (`certify.worst_case`).

- Every backend (serial, 2 spawned processes, a 2-worker dask LocalCluster) gives the same
  result, every float equal, on the planted-bump model just below its closed-form gain, where
  R2 fails (counterexamples) while Ccm is certified on some cells and undecided on others.
- A run stopped by a lost worker keeps its finished rounds in the frontier; resuming gives the
  result of a run never stopped. A completed run removes the frontier.
- A corrupt, tampered, foreign or missing frontier is refused with one line.
"""

from __future__ import annotations

import numpy as np
import pytest

from certify.executor import ExecutorError, ProcessExecutor, SerialExecutor
from certify.worst_case import worst_case
from certify.worst_case.frontier import load_frontier
from rccm_verify.errors import InputError
from tests.certify.test_worst_case_models import LAM, _closed_form, _save

BUDGET = 300  # cells: 9 rounds on the bump model, Ccm still undecided on a third (measured)


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory):
    """(bump model, its gain 1 % below the closed form, the constant model)."""
    folder = tmp_path_factory.mktemp("wc_exec")
    constant, bumped = _save(folder), _save(folder, bump=True)
    c, mu, alpha = _closed_form(constant)
    return bumped, (LAM, c, mu * 0.99, alpha * 0.99), constant


def _run(models, **kwargs):
    ckpt, gain, _ = models
    return worst_case(ckpt, ckpt.domain, *gain, max_cells=BUDGET, batch=40, **kwargs)


def _numbers(res) -> dict:
    d = res.to_dict()
    for key in ("seconds", "backend", "resumed_cells"):
        d.pop(key)
    return d


@pytest.fixture(scope="module")
def serial_result(models):
    return _run(models)


def test_the_serial_run_is_not_trivial(serial_result):
    ccm = serial_result.conditions[0]
    assert serial_result.cells["rounds"] > 3 and serial_result.counterexamples > 0
    assert ccm.name == "ccm" and ccm.certified > 0.1 and ccm.undecided > 0.1


def test_local_processes_give_the_same_result(models, serial_result):
    with ProcessExecutor(2) as ex:
        got = _run(models, executor=ex)
    assert got.backend == "processes"
    assert _numbers(got) == _numbers(serial_result)


def test_dask_gives_the_same_result(models, serial_result):
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    from certify.executor.dask_backend import DaskExecutor

    with DaskExecutor.local(2) as ex:
        got = _run(models, executor=ex)
    assert got.backend == "dask"
    assert _numbers(got) == _numbers(serial_result)


class _LosesAWorker(SerialExecutor):
    """Serial, except that map number `fail_at` fails as a lost worker does."""

    def __init__(self, fail_at: int) -> None:
        self.calls, self.fail_at = 0, fail_at

    def map(self, fn, units, *, shared=None, on_done=None):
        self.calls += 1
        if self.calls == self.fail_at:
            raise ExecutorError("a worker process died during the run")
        return super().map(fn, units, shared=shared, on_done=on_done)


def test_a_stopped_run_resumes_to_the_result_of_an_unstopped_one(models, serial_result,
                                                                 tmp_path):
    frontier = tmp_path / "frontier.npz"
    with pytest.raises(ExecutorError):
        _run(models, executor=_LosesAWorker(fail_at=6), frontier=frontier)
    assert frontier.is_file()  # the root and four rounds are kept
    resumed = _run(models, frontier=frontier, resume=True)
    assert resumed.resumed_cells > 1
    assert _numbers(resumed) == _numbers(serial_result)
    assert resumed.stopped_by == "cells" and not frontier.exists()  # the budget is spent


def test_a_complete_run_removes_its_frontier(models, tmp_path):
    _, (lam, c, mu, alpha), ckpt = models
    frontier = tmp_path / "frontier.npz"
    frontier.write_bytes(b"stale")
    res = worst_case(ckpt, ckpt.domain, lam, c, mu * 1.02, alpha * 1.02, max_cells=10**4,
                     frontier=frontier)
    assert res.stopped_by == "complete" and not frontier.exists()


@pytest.fixture
def stopped(models, tmp_path):
    """A frontier written by a run that lost a worker."""
    frontier = tmp_path / "frontier.npz"
    with pytest.raises(ExecutorError):
        _run(models, executor=_LosesAWorker(fail_at=4), frontier=frontier)
    return frontier


def test_a_time_stop_keeps_the_frontier_and_a_spent_budget_removes_it(models, tmp_path):
    frontier = tmp_path / "frontier.npz"
    res = _run(models, frontier=frontier, time_cap_s=1e-9)
    assert res.stopped_by == "time" and frontier.is_file()
    res = _run(models, frontier=frontier, resume=True)
    assert res.stopped_by == "cells" and not frontier.exists()


def _one_line(excinfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text
    return text


def test_a_truncated_frontier_is_refused(models, stopped):
    stopped.write_bytes(stopped.read_bytes()[:500])
    with pytest.raises(InputError) as excinfo:
        _run(models, frontier=stopped, resume=True)
    assert "unreadable" in _one_line(excinfo) and "--resume" in str(excinfo.value)


def test_a_tampered_frontier_is_refused(models, stopped):
    with np.load(stopped, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["status"][arrays["leaf"]] = 1  # every leaf "certified"
    with open(stopped, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(InputError) as excinfo:
        _run(models, frontier=stopped, resume=True)
    assert "SHA-256" in _one_line(excinfo)


def test_a_frontier_of_other_settings_is_refused(models, stopped):
    ckpt, (lam, c, mu, alpha), _ = models
    with pytest.raises(InputError) as excinfo:
        worst_case(ckpt, ckpt.domain, lam, c, mu, alpha * 1.1, max_cells=BUDGET, batch=40,
                   frontier=stopped, resume=True)
    assert "other settings (alpha)" in _one_line(excinfo)


def test_a_missing_frontier_is_refused(models, tmp_path):
    with pytest.raises(InputError, match="nothing to resume"):
        _run(models, frontier=tmp_path / "none.npz", resume=True)


def test_the_frontier_holds_no_pickle(stopped):
    with np.load(stopped, allow_pickle=False) as z:  # raises on any object array
        assert all(z[k].dtype != object for k in z.files)


def test_load_checks_that_the_leaves_tile_the_box(models, stopped, tmp_path):
    """A frontier whose digest was recomputed after dropping a leaf is still refused."""
    from certify.frontier_file import write_arrays
    from certify.worst_case.frontier import FORMAT, read_frontier

    settings, arrays = read_frontier(stopped)
    assert settings["format"] == FORMAT
    arrays["leaf"][np.nonzero(arrays["leaf"])[0][0]] = False
    write_arrays(stopped, settings, arrays)  # a fresh, valid digest over the edited tree
    model_dims = (2, 1, 1)
    with pytest.raises(InputError, match="do not tile the box"):
        load_frontier(stopped, settings, model_dims)



def test_a_frontier_of_another_round_size_is_refused(models, stopped):
    """The round size orders the refinement, so it is part of the run's settings."""
    with pytest.raises(InputError) as excinfo:
        _run(models, frontier=stopped, resume=True, round_parents=64)
    assert "other settings (round_parents)" in _one_line(excinfo)

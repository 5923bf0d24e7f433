"""The gridding's frontier file (`certify.gridding.frontier`): a run stopped by its wall-time
cap, Ctrl-C or a lost worker and resumed from the file ends with the result of the same run
never stopped, field for field (serially and on processes); the file is written between waves,
removed when the run completes or spends its budget, holds no pickle, and is refused with one
line when missing, truncated, corrupt, foreign or inconsistent.

Independent reference: the same run never stopped, in this process without an executor.
"""

from __future__ import annotations

import json
import shutil
import types

import numpy as np
import pytest
import torch

import certify.gridding.run as grid_run
from certify.executor import SerialExecutor
from certify.frontier_file import write_arrays
from certify.gridding.result import CellStatus
from certify.gridding.run import grid_c1
from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from tests.certify.test_gridding import LAM, WIDE_BOX, _built_metric
from tests.certify.test_gridding_executor import (  # noqa: F401 (fixtures)
    _assert_same_bits, _c1_run, _FastClock, _metric_run, processes, small)


class _FailingAt:
    """An executor (`inner`'s) whose wave number `at` (from 0) raises `error` instead: a lost
    worker (an exception from the executor) or Ctrl-C (KeyboardInterrupt)."""

    def __init__(self, at: int, inner, error: BaseException | None) -> None:
        self.at, self.inner, self.error, self.waves = at, inner, error, 0
        self.units: list[tuple[int, int]] = []  # (first place, cells) of each unit mapped

    def map(self, fn, units, *, shared=None, on_done=None):
        self.waves += 1
        if self.waves - 1 == self.at:
            raise self.error
        self.units += [(u.first, len(u.c)) for u in units]
        return self.inner.map(fn, units, shared=shared, on_done=on_done)


@pytest.fixture(scope="module")
def references(small):
    """The runs never stopped (no executor, no frontier)."""
    return {"c1": _c1_run(), "metric": _metric_run(small)}


def _arrays(path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _slow_machine(monkeypatch) -> None:
    monkeypatch.setattr(grid_run, "time",
                        types.SimpleNamespace(perf_counter=_FastClock().perf_counter))


@pytest.mark.parametrize("backend, caps", [("serial", (15500.0, 3500.0)),
                                            ("processes", (14500.0, 1500.0))])
def test_c1_stopped_by_the_time_cap_twice_resumes_to_the_whole_run(
        monkeypatch, tmp_path, references, processes, backend, caps):
    # Each clock reading is 1000 s later: a cap of 15500 s stops a run after 15 waves. Waves of
    # 100 cells serially (23 of them), of rounds or 1000 cells on processes (16).
    _slow_machine(monkeypatch)
    kw = {"executor": processes, "wave_units": 1} if backend == "processes" else {}
    path = tmp_path / "grid_c1.frontier.npz"
    cut = _c1_run(time_budget_s=caps[0], frontier=path, **kw)
    assert cut.stopped_by == "time" and int(_arrays(path)["evaluated"]) == cut.n_evaluated
    again = _c1_run(time_budget_s=caps[1], frontier=path, resume=True, **kw)
    assert again.stopped_by == "time" and cut.n_evaluated < again.n_evaluated < 2300
    # One of the stops fell inside a round: the frontier keeps where in it the run was.
    assert int(_arrays(path)["round_left"]) > 0
    done = _c1_run(time_budget_s=1e9, frontier=path, resume=True, **kw)
    assert done.stopped_by == "cells" and not path.exists()
    _assert_same_bits(references["c1"], done)


@pytest.mark.parametrize("backend", ["serial", "processes"])
def test_metric_bound_after_a_lost_worker_resumes_to_the_whole_run(
        tmp_path, references, small, processes, backend):
    inner = SerialExecutor() if backend == "serial" else processes
    path = tmp_path / "grid_metric.frontier.npz"
    with pytest.raises(RuntimeError, match="worker lost"):
        _metric_run(small, executor=_FailingAt(6, inner, RuntimeError("worker lost")),
                    wave_units=1, frontier=path)
    kept = _arrays(path)  # every wave before the lost one, the lost one's cells still queued
    assert 0 < int(kept["evaluated"]) < 1201
    done = _metric_run(small, executor=inner, frontier=path, resume=True)
    assert not path.exists()
    ref = references["metric"]
    assert ref.n_counterexample > 0 and ref.outside_violated > 0  # the outside test mattered
    _assert_same_bits(ref, done)


def test_ctrl_c_keeps_the_frontier_and_a_resume_on_processes_ends_the_same(
        tmp_path, references, processes):
    path = tmp_path / "grid_c1.frontier.npz"
    cut = _c1_run(executor=_FailingAt(9, SerialExecutor(), KeyboardInterrupt()), frontier=path)
    assert cut.stopped_by == "interrupted" and path.exists()
    assert int(_arrays(path)["evaluated"]) == cut.n_evaluated
    done = _c1_run(executor=processes, frontier=path, resume=True)  # another backend
    _assert_same_bits(references["c1"], done)


def test_a_run_resumed_inside_a_round_cuts_the_units_of_the_whole_run(tmp_path):
    # Waves of one unit (1000 cells, or a round's end): Ctrl-C at wave 15 stops the run inside
    # a round of 1055 cells; the resumed run must first end that round, as the whole run does.
    whole = _FailingAt(-1, SerialExecutor(), None)
    ref = _c1_run(max_cells=4000, executor=whole, wave_units=1)
    path = tmp_path / "f.npz"
    _c1_run(max_cells=4000, executor=_FailingAt(15, SerialExecutor(), KeyboardInterrupt()),
            wave_units=1, frontier=path)
    assert int(_arrays(path)["round_left"]) > 0
    rest = _FailingAt(-1, SerialExecutor(), None)
    done = _c1_run(max_cells=4000, executor=rest, wave_units=1, frontier=path, resume=True)
    assert rest.units == whole.units[len(whole.units) - len(rest.units):]
    assert rest.units[0][1] < 1000 and len(rest.units) > 1  # the round's end, then more
    _assert_same_bits(ref, done)


class _Watching(SerialExecutor):
    """A serial executor that reads the frontier's `evaluated` before each wave."""

    def __init__(self, path) -> None:
        self.path, self.seen, self.mapped = path, [], 0

    def map(self, fn, units, *, shared=None, on_done=None):
        self.seen.append((int(_arrays(self.path)["evaluated"]) if self.path.exists() else None,
                          self.mapped))
        self.mapped += sum(len(u.c) for u in units)
        return super().map(fn, units, shared=shared, on_done=on_done)


def test_the_frontier_is_written_between_waves_and_removed_at_the_budget(tmp_path):
    path = tmp_path / "f.npz"
    watch = _Watching(path)
    result = _c1_run(max_cells=700, executor=watch, wave_units=1, frontier=path,
                     save_every_s=0.0)
    # With save_every_s 0 each wave is saved: before wave k the file holds the waves before it.
    assert watch.seen[0] == (None, 0) and len(watch.seen) > 5
    assert all(saved == mapped for saved, mapped in watch.seen[1:])
    assert result.stopped_by == "cells" and not path.exists()


def test_a_completed_run_removes_a_stale_frontier(tmp_path):
    path = tmp_path / "f.npz"
    _c1_run(executor=_FailingAt(3, SerialExecutor(), KeyboardInterrupt()), frontier=path)
    assert path.exists()
    _c1_run(max_cells=50, frontier=path)  # a fresh run (no resume) overwrites, then removes
    assert not path.exists()


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    """A frontier of the C1 run stopped by Ctrl-C after 9 waves."""
    path = tmp_path_factory.mktemp("frontier") / "grid_c1.frontier.npz"
    _c1_run(executor=_FailingAt(9, SerialExecutor(), KeyboardInterrupt()), frontier=path)
    return path


def _refused(path, match: str, **kw) -> None:
    with pytest.raises(InputError, match=match) as info:
        _c1_run(frontier=path, resume=True, **kw)
    assert "\n" not in str(info.value)


def test_the_file_is_plain_arrays_with_exact_settings(stopped):
    arrays = _arrays(stopped)  # allow_pickle=False: no object arrays anywhere
    assert not any(a.dtype.hasobject for a in arrays.values())
    settings = json.loads(str(arrays["settings"]))
    assert settings["condition"] == "C1" and settings["seed"] == 4
    assert float.fromhex(settings["parameters"]["lam"]) == LAM
    assert settings["max_cells"] == 2300 and settings["batch_cells"] == 100
    status = torch.from_numpy(arrays["leaf_status"])
    assert len(arrays["cex_xi"]) == int((status == CellStatus.COUNTEREXAMPLE).sum()) > 0


def test_a_missing_truncated_or_corrupt_frontier_is_refused(stopped, tmp_path):
    _refused(tmp_path / "none.npz", "no frontier file")
    data = stopped.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    _refused(cut, "unreadable")
    arrays = _arrays(stopped)
    arrays["leaf_value"][0] += 1.0  # stored with the old digest
    tampered = tmp_path / "tampered.npz"
    np.savez(tampered, **arrays)
    _refused(tampered, r"do not match its SHA-256 \(corrupt\)")
    with pytest.raises(InputError, match="resume needs a frontier file"):
        _c1_run(resume=True)
    with pytest.raises(InputError, match="save_every_s must be >= 0"):
        _c1_run(frontier=tmp_path / "f.npz", save_every_s=-1.0)


def _rewritten(stopped, tmp_path, change) -> object:
    """A copy of the frontier whose arrays `change` edits, with a digest that matches."""
    arrays = _arrays(stopped)
    settings = json.loads(str(arrays.pop("settings")))
    arrays.pop("digest")
    change(arrays, settings)
    path = tmp_path / "edited.npz"
    write_arrays(path, settings, arrays)
    return path


def _c1_with(metric=None, lam: float = LAM, seed: int = 4, **kw):
    """`_c1_run` with another metric, rate or seed."""
    return grid_c1(_built_metric() if metric is None else metric, Quadrotor(), lam, WIDE_BOX,
                   seed=seed, batch_cells=100, progress=False, **{"max_cells": 2300, **kw})


def test_a_foreign_frontier_is_refused(stopped, tmp_path):
    copy = tmp_path / "copy.npz"
    shutil.copy(stopped, copy)
    metric = _built_metric()  # the network with one weight moved by one ulp
    with torch.no_grad():
        bias = metric.theta.layers[1].bias
        bias[0] = torch.nextafter(bias[0], torch.tensor(10.0, dtype=bias.dtype))
    for other, diff in ((dict(seed=5), "seed"), (dict(max_cells=2301), "max_cells"),
                        (dict(lam=LAM * (1 + 2**-52)), "condition_sha256, parameters"),
                        (dict(metric=metric), "condition_sha256")):
        with pytest.raises(InputError, match=rf"other settings \({diff}\)") as info:
            _c1_with(frontier=copy, resume=True, **other)
        assert "\n" not in str(info.value)
    assert _c1_with(frontier=copy, resume=True).n_evaluated == 2300  # the same run resumes
    kind = _rewritten(stopped, tmp_path, lambda a, s: s.update(format="another frontier 1"))
    _refused(kind, "not a frontier of this kind")


def test_an_inconsistent_frontier_is_refused(stopped, tmp_path):
    def fewer_evaluated(a, s):
        a["evaluated"] = np.array(len(a["leaf_c"]) - 1, dtype=np.int64)

    def a_queued_cell_less(a, s):  # its round one cell shorter too
        a["q_c"], a["q_h"] = a["q_c"][1:], a["q_h"][1:]
        a["q_sizes"][0] -= 1
        a["round_left"] = np.minimum(a["round_left"], len(a["q_c"]))

    def bad_sizes(a, s):
        a["q_sizes"] = a["q_sizes"] + 1

    def wrong_type(a, s):
        a["leaf_status"] = a["leaf_status"].astype(np.int64)

    for change, why in ((fewer_evaluated, "inconsistent cells or counts"),
                        (bad_sizes, "inconsistent cells or counts"),
                        (a_queued_cell_less, "do not tile the box"),
                        (wrong_type, "array leaf_status has shape")):
        _refused(_rewritten(stopped, tmp_path, change), why)
    # The same rewrite without a change resumes: the checks refuse the edits, not the rewrite.
    same = _rewritten(stopped, tmp_path, lambda a, s: None)
    assert _c1_run(max_cells=2300, frontier=same, resume=True).n_evaluated == 2300


def test_frontier_files_take_plain_arrays_only(tmp_path):
    with pytest.raises(ValueError, match="plain arrays"):
        write_arrays(tmp_path / "x.npz", {"format": "f"}, {"a": np.array([object()])})
    with pytest.raises(ValueError, match="may not be named"):
        write_arrays(tmp_path / "x.npz", {"format": "f"}, {"digest": np.zeros(1)})
    assert not (tmp_path / "x.npz").exists()

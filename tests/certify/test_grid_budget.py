"""A gridding run is defined by its cell budget: the same settings give the same cells and
numbers whatever the clock says, a wall-time cap only stops a run early (`stopped_by` "time"),
and the settings, the verdict and the certificate read the budget."""

from __future__ import annotations

import dataclasses
import math
import types

import pytest
import torch

import certify.gridding.run as grid_run
from certify.gridding.result import CellStatus, StopReason
from certify.gridding.run import grid_c1, grid_metric_upper
from certify.run_config import CertifyConfig
from certify.verdict import strength_shortfalls
from rccm_verify.errors import ConfigError
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from tests.certify.small_checkpoint import small_checkpoint
from tests.certify.test_cli_run import _error, ckpt_path, pipeline  # noqa: F401 (fixtures)
from tests.certify.test_gridding import LAM, WIDE_BOX, _built_metric

_CLOCK_FIELDS = ("elapsed_s", "cells_per_second")  # the only fields the clock may change


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return load_checkpoint(small_checkpoint(tmp_path_factory.mktemp("ck") / "small.pt"))


def _assert_same_run(a, b, *, skip: tuple[str, ...] = ()) -> None:
    """Every field but the timings (and `skip`) equal, tensors bit for bit (NaN equal to NaN)."""
    for f in dataclasses.fields(a):
        if f.name in _CLOCK_FIELDS + skip:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor):
            torch.testing.assert_close(x, y, rtol=0, atol=0, equal_nan=True, msg=f.name)
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), f.name
        else:
            assert x == y, f.name


class _FastClock:
    """A clock that runs 1000 s ahead at every reading (a very slow machine, as the run sees
    it)."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 1000.0
        return self.now


def _c1(max_cells: int = 600, **kw):
    """The hand-built metric over the wide box: counterexamples (some found by the seeded
    probes) and undecided cells, many batches."""
    return grid_c1(_built_metric(), Quadrotor(), LAM, WIDE_BOX, max_cells=max_cells, seed=4,
                   batch_cells=64, progress=False, **kw)


def _slow_machine(monkeypatch) -> None:
    monkeypatch.setattr(grid_run, "time",
                        types.SimpleNamespace(perf_counter=_FastClock().perf_counter))


def test_generous_wall_caps_give_identical_runs(monkeypatch):
    quick = _c1(time_budget_s=120.0)
    assert quick.stopped_by == "cells" and quick.n_evaluated == 600
    assert quick.n_counterexample > 0 and quick.n_uncertified > 0  # decided and undecided cells
    long = _c1(time_budget_s=3600.0)
    # A machine so slow that each batch reads 1000 s later: a cap of 1e9 s still never binds.
    _slow_machine(monkeypatch)
    slow = _c1(time_budget_s=1e9)
    _assert_same_run(quick, long)
    _assert_same_run(quick, slow)


def test_a_tiny_wall_cap_stops_by_time_and_reports_the_undecided_volume():
    result = _c1(time_budget_s=1e-9)
    assert result.stopped is StopReason.TIME_BUDGET and result.stopped_by == "time"
    assert result.n_evaluated == 0 and result.max_cells == 600
    assert result.undecided_volume_fraction == 1.0  # the whole box, never evaluated
    summary = result.summary()
    assert summary["stopped_by"] == "time" and summary["max_cells"] == 600
    assert summary["undecided_volume_fraction"] == 1.0


def test_a_cap_that_cuts_a_run_gives_the_run_of_that_many_cells(monkeypatch):
    # Readings 1000, 2000, ...: the start reads 1000 and batches start at 2000, 3000, 4000; at
    # 5000 the cap of 3500 s has passed, so three batches ran.
    _slow_machine(monkeypatch)
    cut = _c1(time_budget_s=3500.0)
    assert cut.stopped_by == "time" and 0 < cut.n_evaluated < 600
    same = _c1(max_cells=cut.n_evaluated, time_budget_s=1e9)
    assert same.stopped_by == "cells"
    _assert_same_run(cut, same, skip=("stopped", "max_cells"))
    assert cut.undecided_volume_fraction > _c1(time_budget_s=1e9).undecided_volume_fraction


def test_undecided_volume_is_the_uncertified_leaves_share():
    result = _c1(time_budget_s=600.0)
    lo, hi = result.box.tensors()
    side = torch.where(hi > lo, hi - lo, torch.ones_like(hi))
    share = torch.prod(2 * result.half_widths / side, dim=1)
    expected = float(share[result.status == CellStatus.UNCERTIFIED].sum())
    assert result.undecided_volume_fraction == pytest.approx(expected, rel=1e-12)
    total = (result.certified_volume_fraction + result.counterexample_volume_fraction
             + result.outside_volume_fraction + result.undecided_volume_fraction)
    assert total == pytest.approx(1.0, abs=1e-12)


def test_a_run_that_decides_every_cell_is_complete(ckpt):
    # The small metric's lambda_max(W) stays far below a threshold of 1e6: one cell decides.
    result = grid_metric_upper(ckpt.metric, 1e-6, ckpt.domain, max_cells=100,
                               time_budget_s=60.0, progress=False)
    assert result.stopped_by == "complete" and result.undecided_volume_fraction == 0.0
    assert result.summary()["stopped_by"] == "complete"


def test_settings_hold_cell_budgets_and_the_verdict_reads_them():
    ref = CertifyConfig()
    assert ref.grid_cells > 0 and ref.metric_grid_cells > 0
    with pytest.raises(ConfigError, match="metric_grid_cells"):
        CertifyConfig(metric_grid_cells=0)
    low = dataclasses.replace(ref, metric_grid_cells=ref.metric_grid_cells - 1)
    assert any("--metric-grid-cells" in s for s in strength_shortfalls(low, True, 1e-6, True))
    assert not any("--metric-grid-cells" in s for s in strength_shortfalls(low, True, 1e-6, False))
    # The wall-time cap is no strength: a lower cap alone is no shortfall ...
    capped = dataclasses.replace(ref, metric_grid_time_s=1.0)
    assert strength_shortfalls(capped, True, 1e-6, True) == []
    # ... but a metric gridding the cap cut short of its budget is.
    cut = strength_shortfalls(capped, True, 1e-6, True, metric_grid_stopped_by="time")
    assert len(cut) == 1 and "wall-time cap" in cut[0]
    assert strength_shortfalls(ref, True, 1e-6, True, metric_grid_stopped_by="cells") == []


def test_decide_reads_a_metric_gridding_cut_short_by_its_cap():
    from certify.verdict import Verdict, decide
    from rccm_verify.systems.quadrotor.domain import default_domain
    from tests.certify.test_verdict import _evidence

    full = CertifyConfig(tube=False, progress=False)
    ok = decide(_evidence(metric_grid_stopped_by="cells"), full, 1e-4, True, default_domain())
    assert ok.verdict is Verdict.CERTIFIED_ON_SAMPLES
    cut = decide(_evidence(metric_grid_stopped_by="time"), full, 1e-4, True, default_domain())
    assert cut.verdict is Verdict.INCOMPLETE and "wall-time cap" in cut.incomplete[0]


def test_cell_budget_flags_reach_the_config(tmp_path, capsys, ckpt_path, pipeline):  # noqa: F811
    from certify.cli.main import main

    assert main(["run", str(ckpt_path), "--out", str(tmp_path / "a"), "--grid-cells", "1234",
                 "--metric-grid-cells", "567"]) == 2
    assert "stand-in pipeline reached" in _error(capsys)
    assert (pipeline[0].grid_cells, pipeline[0].metric_grid_cells) == (1234, 567)
    assert pipeline[0].grid_time_s == CertifyConfig().grid_time_s  # the caps untouched
    assert main(["run", str(ckpt_path), "--out", str(tmp_path / "b"),
                 "--metric-grid-cells", "0"]) == 2
    assert _error(capsys) == "error: --metric-grid-cells: expected a positive integer, got 0"

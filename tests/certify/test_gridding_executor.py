"""Gridding through the executor seam (`certify.executor`): every backend and wave size gives
the same bits, units are whole batches of at least 1000 cells, the cell budget is exact under
waves, a wall-time cap and Ctrl-C stop between waves, and the probes are counter-based.

Independent references: the serial run in this process (no executor) for every backend, a
pure-Python splitmix64 for the probes' uniforms, and the box volume for the leaves' partition.
"""

from __future__ import annotations

import dataclasses
import math
import types

import pytest
import torch

import certify.gridding.run as grid_run
from certify.executor import ProcessExecutor, SerialExecutor
from certify.gridding.probes import counter_uniforms
from certify.gridding.run import _refine, box_from_domain, grid_c1, grid_metric_upper
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from tests.certify.small_checkpoint import small_checkpoint
from tests.certify.test_grid_outside import DOMAINS
from tests.certify.test_gridding import LAM, WIDE_BOX, _built_metric

DT = torch.float64
_CLOCK_FIELDS = ("elapsed_s", "cells_per_second")  # the only fields the clock may change


@pytest.fixture(scope="module")
def processes():
    with ProcessExecutor(2) as ex:
        yield ex


@pytest.fixture(scope="module")
def dask_local():
    pytest.importorskip("distributed", reason="the dask backend needs dask.distributed")
    from certify.executor.dask_backend import DaskExecutor

    with DaskExecutor.local(2) as ex:
        yield ex


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small random quadrotor checkpoint and the largest centre value of `W` near the
    centre of its domain's box (a threshold there leaves cells undecided and violated)."""
    ckpt = load_checkpoint(small_checkpoint(tmp_path_factory.mktemp("ck") / "small.pt"))
    probe = grid_metric_upper(ckpt.metric, 0.3, ckpt.domain, max_cells=100, progress=False)
    return ckpt, probe.max_centre_value


class _Corner:
    """Stand-in condition of the angles over a domain's cover box: a cell certifies once each
    angle half-width is at most `h_stop (3,)`, and a point violates where every angle exceeds
    `corner (3,)` in modulus (the cover box's far corners, outside the domain)."""

    name, threshold, lipschitz, strict = "corner", 0.0, 1.0, True
    active = (False,) * 3 + (True,) * 3

    def __init__(self, h_stop: torch.Tensor, corner: tuple[float, float, float]) -> None:
        self.h_stop, self.corner = h_stop, torch.tensor(corner, dtype=DT)

    def limits(self) -> tuple[float, float]:
        return 0.0, 0.0

    def evaluate(self, c: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, ...]:
        small = (h[:, 3:] <= self.h_stop).all(dim=1)
        value = torch.full((len(c),), -1.0, dtype=DT)
        bound = torch.where(small, 0.5, 3.0).to(DT)
        return value, torch.zeros_like(value), bound, torch.zeros(len(c), dtype=bool), c

    def values(self, xi: torch.Tensor) -> tuple[torch.Tensor, ...]:
        value = torch.full((len(xi),), -1.0, dtype=DT)
        return value, torch.zeros_like(value), xi

    def violated(self, xi: torch.Tensor, *_: object) -> torch.Tensor:
        return (xi[:, 3:6].abs() > self.corner).all(dim=1)


def _corner_run(**kw):
    """The stand-in over the shipped model's attitude boxes: certified and outside leaves, and
    rounds of cells proved free of domain states after the others."""
    domain = DOMAINS[0]
    box = box_from_domain(domain)
    lo, hi = box.tensors()
    cond = _Corner((hi - lo)[3:] / 2 / 16, corner=(0.8, 0.4, 0.5))
    return _refine(cond, box, 600.0, kw.pop("max_cells", 20000), 0, kw.pop("batch_cells", 100),
                   False, domain, **kw)


def _c1_run(**kw):
    """C1 of the hand-built metric over the wide box: counterexamples found by the probes, and a
    round of more than 1000 cells (a wave of two units)."""
    kw = {"max_cells": 2300, "batch_cells": 100, **kw}
    return grid_c1(_built_metric(), Quadrotor(), LAM, WIDE_BOX, seed=4, progress=False, **kw)


def _metric_run(small, **kw):
    """The small metric's bound at its centre value: undecided cells, counterexamples in and
    out of the domain, violations at points free of domain states."""
    ckpt, top = small
    kw = {"max_cells": 1201, "batch_cells": 100, **kw}
    return grid_metric_upper(ckpt.metric, 1.0 / top, ckpt.domain, seed=1, progress=False, **kw)


def _assert_same_bits(a, b, *, skip: tuple[str, ...] = ()) -> None:
    """Every field but the timings (and `skip`) equal; float tensors bit for bit (their int64
    views: NaN payloads and signed zeros too), other tensors by `torch.equal`."""
    for f in dataclasses.fields(a):
        if f.name in _CLOCK_FIELDS + skip:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            if x.dtype == DT:
                x, y = x.contiguous().view(torch.int64), y.contiguous().view(torch.int64)
            assert torch.equal(x, y), f.name
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), f.name
        else:
            assert x == y, f.name


@pytest.fixture(scope="module")
def runs(small, processes, dask_local):
    """Each case run in this process without an executor (the reference) and through the
    parallel backends; the cheap stand-in also serially and with other wave sizes."""
    backends = {"processes": dict(executor=processes), "dask-local": dict(executor=dask_local)}
    waves = {"serial": dict(executor=SerialExecutor()),
             "serial, waves of 3": dict(executor=SerialExecutor(), wave_units=3),
             "processes, waves of 1": dict(executor=processes, wave_units=1)}
    cases = {"c1": (_c1_run, backends), "metric": (lambda **kw: _metric_run(small, **kw), backends),
             "corner": (_corner_run, {**backends, **waves})}
    return {name: (run(), {b: run(**kw) for b, kw in variants.items()})
            for name, (run, variants) in cases.items()}


def test_the_cases_reach_every_kind_of_leaf(runs):
    c1, metric, corner = (runs[k][0] for k in ("c1", "metric", "corner"))
    assert c1.stopped_by == "cells" and c1.n_evaluated == 2300
    assert c1.n_counterexample > 0 and c1.n_uncertified > 0
    assert metric.n_counterexample > 0 and metric.outside_violated > 0
    assert 0 < int(metric.counterexample_in_domain.sum()) < metric.n_counterexample
    assert corner.stopped_by == "complete" and corner.n_certified > 0 and corner.n_outside > 0
    # Its last rounds are of cells proved free of domain states, after every other cell.
    rec = _Recording()
    _assert_same_bits(corner, _corner_run(executor=rec))
    known = [bool(u.known_out.all()) for wave in rec.waves for u in wave]
    assert not known[0] and known[-1] and known == sorted(known)


@pytest.mark.parametrize("case", ["c1", "metric", "corner"])
def test_every_backend_and_wave_gives_the_same_bits(runs, case):
    reference, by_backend = runs[case]
    for backend, result in by_backend.items():
        try:
            _assert_same_bits(reference, result)
        except AssertionError as exc:
            raise AssertionError(f"{backend}: {exc}") from None


class _Recording(SerialExecutor):
    """A serial executor that records the units of each wave."""

    def __init__(self) -> None:
        self.waves: list[list] = []

    def map(self, fn, units, *, shared=None, on_done=None):
        self.waves.append(list(units))
        return super().map(fn, units, shared=shared, on_done=on_done)


def test_units_are_whole_batches_of_1000_cells_and_the_budget_is_exact():
    rec = _Recording()
    result = _corner_run(max_cells=4321, batch_cells=64, executor=rec, wave_units=2)
    assert result.n_evaluated == 4321 and result.stopped_by == "cells"
    places = 0
    for wave in rec.waves:
        assert 1 <= len(wave) <= 2
        for unit in wave:
            assert unit.first == places and unit.batch_cells == 64
            assert len(unit.c) <= 1024  # 16 batches of 64: the fewest whole batches >= 1000
            places += len(unit.c)
        # Only a wave's last unit may be short (the end of a round, or of the budget).
        assert all(len(u.c) == 1024 for u in wave[:-1])
    assert places == 4321  # never a cell past the budget
    assert max(len(w) for w in rec.waves) == 2
    _assert_same_bits(result, _corner_run(max_cells=4321, batch_cells=64))


def test_the_batch_size_moves_only_the_rounding():
    # The queue's order and each cell's probe depend on the cell's place alone, so the cells,
    # statuses and counterexample points are the same for any batch size; the values and bounds
    # move by the eigensolver's rounding only, which depends on a matrix's place in its batch
    # (measured: relative 1e-14; 1e-12 allowed).
    ref = _c1_run(max_cells=900, batch_cells=4096)
    for batch_cells in (64, 100):
        other = _c1_run(max_cells=900, batch_cells=batch_cells)
        for name in ("centres", "half_widths", "status", "counterexample_xi"):
            assert torch.equal(getattr(ref, name), getattr(other, name)), name
        for name in ("centre_values", "bounds", "counterexample_values"):
            torch.testing.assert_close(getattr(other, name), getattr(ref, name), rtol=1e-12,
                                       atol=0.0, equal_nan=True, msg=name)


class _FastClock:
    """A clock that runs 1000 s ahead at every reading."""

    def __init__(self) -> None:
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 1000.0
        return self.now


def test_a_wall_cap_stops_between_waves(monkeypatch, processes):
    # Readings 1000 (start), 2000, 3000, 4000 before waves, 5000 past the cap of 3500 s: three
    # waves ran, and the result is that of a budget of as many cells.
    monkeypatch.setattr(grid_run, "time",
                        types.SimpleNamespace(perf_counter=_FastClock().perf_counter))
    rec = _Recording()
    cut = _c1_run(max_cells=100_000, time_budget_s=3500.0, executor=rec, wave_units=1)
    assert cut.stopped_by == "time" and len(rec.waves) == 3
    assert cut.n_evaluated == sum(len(u.c) for w in rec.waves for u in w)
    same = _c1_run(max_cells=cut.n_evaluated, time_budget_s=1e9, executor=processes)
    assert same.stopped_by == "cells"
    _assert_same_bits(cut, same, skip=("stopped", "max_cells"))


class _InterruptedAt(SerialExecutor):
    """A serial executor whose wave number `at` (from 0) is stopped by Ctrl-C."""

    def __init__(self, at: int) -> None:
        self.at, self.waves = at, 0

    def map(self, fn, units, *, shared=None, on_done=None):
        self.waves += 1
        if self.waves - 1 == self.at:
            raise KeyboardInterrupt
        return super().map(fn, units, shared=shared, on_done=on_done)


def test_ctrl_c_during_a_wave_keeps_its_cells_undecided():
    result = _corner_run(executor=_InterruptedAt(at=9), wave_units=1)
    assert result.stopped_by == "interrupted" and result.n_evaluated > 0
    # The interrupted wave's cells are leaves that were never evaluated, and the leaves still
    # partition the box.
    lo, hi = result.box.tensors()
    share = torch.prod(2 * result.half_widths / (hi - lo).clamp(min=1e-300), dim=1)
    assert float(share.sum()) == pytest.approx(1.0, abs=1e-12)
    assert int(torch.isnan(result.centre_values).sum()) > 0
    same = _corner_run(max_cells=result.n_evaluated)
    _assert_same_bits(result, same, skip=("stopped", "max_cells"))


def test_probes_are_splitmix64_of_seed_and_place():
    mask = 2**64 - 1

    def mix(z: int) -> int:  # the reference splitmix64 output for state z (before its step)
        z = (z + 0x9E3779B97F4A7C15) & mask
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        return z ^ (z >> 31)

    for seed in (0, 1, 2**63 + 5):
        ids = torch.tensor([0, 1, 7, 2**40 + 3])
        got = counter_uniforms(seed, ids, 6)
        want = [[(mix((mix(seed) + i * 6 + k) & mask) >> 11) * 2.0**-53 for k in range(6)]
                for i in ids.tolist()]
        assert got.tolist() == want
    # A function of (seed, place): any order or split of the places gives the same rows.
    ids = torch.arange(5000)
    whole = counter_uniforms(3, ids, 6)
    perm = torch.randperm(5000, generator=torch.Generator().manual_seed(0))
    assert torch.equal(counter_uniforms(3, ids[perm], 6), whole[perm])
    assert torch.equal(torch.cat([counter_uniforms(3, ids[:123], 6),
                                  counter_uniforms(3, ids[123:], 6)]), whole)
    assert not torch.equal(counter_uniforms(4, ids, 6), whole)
    # Uniform on [0, 1): 30000 draws, mean within 5 standard errors (0.29 / sqrt(30000)).
    assert float(whole.min()) >= 0.0 and float(whole.max()) < 1.0
    assert abs(float(whole.mean()) - 0.5) < 5 * math.sqrt(1 / 12 / whole.numel())


def test_bad_wave_settings_are_input_errors():
    with pytest.raises(InputError, match="wave_units must be an integer >= 1"):
        _c1_run(executor=SerialExecutor(), wave_units=0)
    with pytest.raises(InputError, match="seed must be below 2"):
        grid_c1(_built_metric(), Quadrotor(), LAM, WIDE_BOX, seed=2**64, progress=False)
    with pytest.raises(InputError, match="ids must be"):
        counter_uniforms(0, torch.tensor([-1]), 6)

"""The segment search between the scaled optimum c* M and an SDP's corrected metric c M + N.

Checked against a dense grid of the same segment evaluated by the tolerance-free numpy sign
test of `gain_problems` (independent of `fixed_metric_gain`), and on the Jordan example of
test_sdp whose corrected optimum is far below the scaled one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from certify.gain.closed_form import closed_form_gain, corrected_blocks, fixed_metric_gain
from certify.gain.problem import GainProblem
from certify.gain.pool import Pool
from certify.gain.metric_segment import segment_gain, segment_metric
from certify.gain.sdp import rich_sdp
from rccm_verify.errors import InputError
from tests.certify.gain_problems import Problem, brute_force_fixed_gain, random_problem

# The search stops when its bracket is below 1e-6 in theta; the gain along the segment is
# Lipschitz with a constant of order alpha itself on these problems, so 1e-5 relative covers
# the bracket with a wide margin and is far below any difference the tests look for.
REL = 1e-5


def _t(pr: Problem) -> tuple[torch.Tensor, ...]:
    return tuple(torch.as_tensor(a) for a in (pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.Acal))


def _gp(pr: Problem) -> GainProblem:
    return GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal)


def _jordan(k: float = 0.5, lam: float = 0.1) -> Problem:
    """A = [[-1, k], [0, -1]], M = I, w -> x2, z = x1 (as in test_sdp)."""
    A = np.array([[[-1.0, k], [0.0, -1.0]]])
    M = np.eye(2)[None]
    Ccm = A.transpose(0, 2, 1) + A + 2 * lam * M
    return Problem(Ccm=Ccm, M=M, E_w=np.array([[[0.0], [1.0]]]), Ccal=np.array([[[1.0, 0.0]]]),
                   Acal=A, lam=lam)


def _corrected_problem(pr: Problem, c: float, N: np.ndarray) -> Problem:
    NA = N @ pr.Acal
    Ccm = c * pr.Ccm + NA + NA.transpose(0, 2, 1) + 2 * pr.lam * N
    return Problem(Ccm, c * pr.M + N, pr.E_w, pr.Ccal, pr.Acal, pr.lam)


def _grid_min(pr: Problem, c0: float, c1: float, N1: np.ndarray, n: int = 101) -> float:
    """Least gain over `n` evenly spaced theta, each by the numpy brute force (no certify)."""
    best = math.inf
    for theta in np.linspace(0.0, 1.0, n):
        c, N = segment_metric(float(theta), c0, c1, N1)
        best = min(best, brute_force_fixed_gain(_corrected_problem(pr, c, N)))
    return best


def test_segment_metric_is_the_affine_path():
    N1 = np.arange(4.0).reshape(2, 2)
    assert segment_metric(0.0, 2.0, 5.0, N1)[0] == 2.0
    c, N = segment_metric(0.25, 2.0, 6.0, N1)
    assert c == pytest.approx(3.0) and np.allclose(N, 0.25 * N1)


@pytest.mark.parametrize("seed", [3, 4])
def test_segment_reaches_the_grid_minimum_and_never_exceeds_its_start(seed):
    pr = random_problem(seed, n=12)
    cf = closed_form_gain(_gp(pr))
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((4, 4))
    N1 = 0.3 * B @ B.T  # an arbitrary PSD correction: the segment's end need not be good
    seg = segment_gain(_gp(pr), cf.c_star, 0.5 * cf.c_star, N1, tol=1e-6)
    assert seg.alpha <= cf.alpha_star * (1 + 1e-12)
    assert seg.alpha <= _grid_min(pr, cf.c_star, 0.5 * cf.c_star, N1) * (1 + REL)
    # The reported gain is the gain of the reported metric, recomputed here.
    Cp, Mp = corrected_blocks(*_t(pr)[:2], pr.lam, seg.c, torch.as_tensor(seg.N), _t(pr)[4])
    mu, alpha = fixed_metric_gain(Cp, Mp, *_t(pr)[2:4], pr.lam)
    assert (mu, alpha) == (seg.mu, seg.alpha)


@pytest.mark.parametrize("seed", [9, 10])
def test_cutting_planes_over_the_points_reach_the_full_set_optimum(seed):
    """With an active set of 2 points per end at first, the rounds must add points until the
    active set's optimum is the full set's: the same answer as the search on every point. The
    segment ends at twice the SDP's correction, so its optimum (theta ~ 0.5) is interior and
    ~14 % below c* M."""
    pr = random_problem(seed, n=300)
    cf = closed_form_gain(_gp(pr))
    r = rich_sdp(_gp(pr))
    N1 = 2.0 * np.asarray(r.N_corr)
    every = segment_gain(_gp(pr), cf.c_star, r.c, N1, tol=1e-6, k=10_000)
    few = segment_gain(_gp(pr), cf.c_star, r.c, N1, tol=1e-6, k=2)
    assert 0.3 < every.theta < 0.7 and every.alpha < 0.9 * cf.alpha_star
    assert few.evaluations > every.evaluations  # it did need more than one round
    assert few.alpha == pytest.approx(every.alpha, rel=REL)
    assert few.alpha <= _grid_min(pr, cf.c_star, r.c, N1) * (1 + REL)
    Cp, Mp = corrected_blocks(*_t(pr)[:2], pr.lam, few.c, torch.as_tensor(few.N), _t(pr)[4])
    assert fixed_metric_gain(Cp, Mp, *_t(pr)[2:4], pr.lam) == (few.mu, few.alpha)


def test_segment_goes_to_the_sdp_metric_when_it_is_better():
    pr = _jordan(0.5)
    cf = closed_form_gain(_gp(pr))
    r = rich_sdp(_gp(pr))
    assert r.verified and r.alpha < 0.5 * cf.alpha_star  # as in test_sdp
    seg = segment_gain(_gp(pr), cf.c_star, r.c, r.N_corr, tol=1e-6)
    assert seg.theta > 1 - 1e-5
    assert seg.alpha == pytest.approx(r.alpha, rel=REL)


def test_segment_whose_end_breaks_contraction_stays_near_its_start():
    """N1 = -big I makes Ccm' indefinite beyond a small theta: both golden probes are then
    infinite at first, and the search must keep the finite part next to theta = 0."""
    pr = random_problem(5, n=8)
    cf = closed_form_gain(_gp(pr))
    N1 = -50.0 * cf.c_star * np.eye(4)  # c M + N is not even positive definite at theta = 1
    seg = segment_gain(_gp(pr), cf.c_star, cf.c_star, N1, tol=1e-6)
    assert math.isfinite(seg.alpha) and seg.theta < 0.05
    assert seg.alpha <= cf.alpha_star * (1 + 1e-12)
    assert seg.alpha <= _grid_min(pr, cf.c_star, cf.c_star, N1, n=2001) * (1 + REL)


def test_segment_rejects_bad_input():
    pr = random_problem(1, n=4)
    cf = closed_form_gain(_gp(pr))
    with pytest.raises(InputError, match="N1"):
        segment_gain(_gp(pr), cf.c_star, 1.0, np.zeros((3, 3)))
    with pytest.raises(InputError, match="c0"):
        segment_gain(_gp(pr), 0.0, 1.0, np.zeros((4, 4)))
    bad = np.zeros((4, 4))
    bad[0, 0] = math.nan
    with pytest.raises(InputError, match="N1"):
        segment_gain(_gp(pr), cf.c_star, 1.0, bad)


def _pool(pr: Problem) -> Pool:
    return Pool(_gp(pr), pr.Ccm.shape[0], None)


def test_gain_stage_correction_never_reports_worse_than_the_scaled_metric(monkeypatch):
    """An SDP metric worse than c* M (as Clarabel's "inaccurate" answers on the shipped pool can
    be) never makes the corrected family look worse than its member c* M."""
    import dataclasses

    import certify.gain.corrected_metric as cm

    pr = _jordan(0.5)
    pool = _pool(pr)
    cf = closed_form_gain(_gp(pr))
    good = cm.corrected_gain(pool, None, pr.lam, cf, 50)
    assert good.verified and good.theta > 1 - 1e-2
    assert good.alpha == pytest.approx(good.sdp.alpha, rel=1e-3)

    real = rich_sdp

    def spoiled(*args, **kw):  # the SDP's metric pushed far past its optimum
        r = real(*args, **kw)
        N = 3.0 * np.asarray(r.N_corr)
        c = r.c
        Cp, Mp = corrected_blocks(*_t(pr)[:2], pr.lam, c, torch.as_tensor(N), _t(pr)[4])
        mu, alpha = fixed_metric_gain(Cp, Mp, *_t(pr)[2:4], pr.lam)
        return dataclasses.replace(r, N_corr=N, mu=mu, alpha=alpha)

    monkeypatch.setattr(cm, "rich_sdp", spoiled)
    bad = cm.corrected_gain(pool, None, pr.lam, cf, 50)
    assert bad.sdp.alpha > cf.alpha_star  # the spoiled end is worse than c* M ...
    assert bad.verified and bad.alpha < cf.alpha_star  # ... the segment is not
    assert bad.alpha >= good.alpha * (1 - 1e-6)  # and never beats the true optimum


def test_gain_stage_keeps_the_sdp_metric_when_the_segment_cannot_start(monkeypatch):
    """A segment that cannot start (c* M without a finite gain) must not abort the run: the
    SDP's own metric and its checked values are kept, with no segment position."""
    import certify.gain.corrected_metric as cm

    pr = _jordan(0.5)
    cf = closed_form_gain(_gp(pr))

    def refuse(*args, **kw):
        raise InputError("the segment's start c0 M has no finite gain at these points")

    monkeypatch.setattr(cm, "segment_gain", refuse)
    cor = cm.corrected_gain(_pool(pr), None, pr.lam, cf, 50)
    assert cor.theta is None and cor.alpha == cor.sdp.alpha and cor.verified == cor.sdp.verified

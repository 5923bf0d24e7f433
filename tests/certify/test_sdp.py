"""SDP gain (cvxpy + Clarabel): agreement with the closed form and brute force, cutting plane,
the richer metric family c M + N, and failure statuses. Answers are checked by eigenvalues."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from certify.gain.problem import GainProblem
from certify.gain.closed_form import closed_form_gain
from certify.gain.sdp import SdpStatus, rich_sdp, scaling_sdp
from certify.gain.sdp_active_set import BOUNDS_RTOL
from rccm_verify.errors import InputError
from tests.certify.gain_problems import Problem, brute_force_gain, full_r1_r2_ok, random_problem

# Clarabel's default feasibility and gap tolerances are 1e-8; 1e-6 relative is the agreement the
# certificate requires between the SDP and the closed form (gain_stage.METHODS_RTOL).
AGREE = 1e-6
# Inflating (mu, alpha) by this factor turns exact saturation into strict feasibility, so the
# tolerance-free sign test of gain_problems can confirm the answers independently.
MARGIN = 1 + 1e-9


def _gp(pr) -> GainProblem:
    return GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal)


def _corrected(pr: Problem, c: float, N: np.ndarray) -> Problem:
    """The problem for the metric c M + N, written from the formula in numpy."""
    NA = N @ pr.Acal
    Ccm = c * pr.Ccm + NA + NA.transpose(0, 2, 1) + 2 * pr.lam * N
    return Problem(Ccm, c * pr.M + N, pr.E_w, pr.Ccal, pr.Acal, pr.lam)


def _jordan(k: float, lam: float = 0.1) -> Problem:
    """One point of a linear system with A = [[-1, k], [0, -1]], M = I, w -> x2, z = x1."""
    A = np.array([[[-1.0, k], [0.0, -1.0]]])
    M = np.eye(2)[None]
    Ccm = A.transpose(0, 2, 1) + A + 2 * lam * M
    return Problem(Ccm, M, np.array([[[0.0], [1.0]]]), np.array([[[1.0, 0.0]]]), A, lam)


@pytest.mark.parametrize("seed", [0, 1])
def test_scaling_sdp_equals_closed_form(seed):
    pr = random_problem(seed, n=12)
    cf = closed_form_gain(_gp(pr))
    r = scaling_sdp(_gp(pr))
    assert r.status is SdpStatus.OPTIMAL and r.verified and r.converged
    assert r.alpha == pytest.approx(cf.alpha_star, rel=AGREE)
    assert r.alpha_solver == pytest.approx(cf.alpha_star, rel=AGREE)
    assert r.mu == pytest.approx(cf.mu_star, rel=AGREE)
    assert r.c == pytest.approx(cf.c_star, rel=AGREE)
    assert full_r1_r2_ok(pr, r.c, r.mu * MARGIN, r.alpha * MARGIN)
    assert r.check is not None and r.check.all_ok and r.n_failed == 0


def test_brute_force_agrees_with_sdp():
    pr = random_problem(5, n=10)
    alpha_bf, c_bf = brute_force_gain(pr)
    r = scaling_sdp(_gp(pr))
    assert r.alpha == pytest.approx(alpha_bf, rel=AGREE) and r.c == pytest.approx(c_bf, rel=AGREE)


def test_cutting_plane_adds_violators_and_converges():
    pr = random_problem(3, n=80)
    cf = closed_form_gain(_gp(pr))
    r = scaling_sdp(_gp(pr), initial=[0], k_add=2)  # start from a point that binds nothing
    assert cf.argmax_mu0 != 0 and cf.argmax_alpha0 != 0
    assert r.converged and r.verified and r.iterations > 1
    assert r.active.size < 80
    assert r.alpha == pytest.approx(cf.alpha_star, rel=AGREE)
    assert {cf.argmax_mu0, cf.argmax_alpha0} <= set(r.active.tolist())


def test_full_active_set_stops_unconverged_but_still_verified():
    pr = random_problem(4, n=40)
    cf = closed_form_gain(_gp(pr))
    r = scaling_sdp(_gp(pr), k_init=1, max_active=1)
    # One point cannot fix both U0 and A0 here, so the loop must stop with violators left.
    assert cf.argmax_mu0 != cf.argmax_alpha0
    assert not r.converged and "active set full" in r.message
    # The reported gain is still the tightest for the returned c over every point: valid, and
    # never below the true optimum.
    assert r.verified and r.alpha >= cf.alpha_star * (1 - 1e-12)
    assert full_r1_r2_ok(pr, r.c, r.mu * MARGIN, r.alpha * MARGIN)


@pytest.mark.parametrize("seed", [6, 7])
def test_rich_family_never_worse_than_scaling(seed):
    pr = random_problem(seed, n=10)
    cf = closed_form_gain(_gp(pr))
    r = rich_sdp(_gp(pr))
    assert r.verified and r.converged and r.N_corr is not None
    assert r.alpha <= cf.alpha_star * (1 + AGREE)
    assert np.linalg.eigvalsh(r.N_corr)[0] >= -1e-9 * np.linalg.norm(r.N_corr)
    assert full_r1_r2_ok(_corrected(pr, r.c, r.N_corr), 1.0, r.mu * MARGIN, r.alpha * MARGIN)


def test_rich_family_strictly_better_on_non_normal_example():
    # M = I is far from the best constant metric of this non-normal system; the rich family
    # contains that metric, the scaling family does not.
    pr = _jordan(0.5)
    cf = closed_form_gain(_gp(pr))
    r = rich_sdp(_gp(pr))
    assert cf.alpha_star == pytest.approx(scaling_sdp(_gp(pr)).alpha, rel=AGREE)
    assert r.verified and r.alpha < 0.5 * cf.alpha_star
    assert full_r1_r2_ok(_corrected(pr, r.c, r.N_corr), 1.0, r.mu * MARGIN, r.alpha * MARGIN)


def test_rich_family_optimum_scales_with_output_and_repairs_ccm():
    # A_k = D A_1 D^-1 with D = diag(k, 1), w enters x2 unchanged and z = x1 = k z1: over all
    # constant metrics (which c I + N covers) the best gain is exactly k times that of k = 1.
    # At k = 3, Ccm of M = I is indefinite: the scaling family has no gain, the rich one has.
    base = rich_sdp(_gp(_jordan(1.0))).alpha
    for k in (2.0, 3.0):
        pr = _jordan(k)
        r = rich_sdp(_gp(pr))
        assert r.verified and r.alpha == pytest.approx(k * base, rel=AGREE)
    assert np.linalg.eigvalsh(_jordan(3.0).Ccm)[0, -1] > 0
    assert math.isinf(closed_form_gain(_gp(_jordan(3.0))).alpha_star)


def _eig_metric(pr: Problem, r) -> np.ndarray:
    return np.linalg.eigvalsh(r.c * pr.M + r.N_corr)


def _within(ev: np.ndarray, low: float, high: float) -> bool:
    slack = BOUNDS_RTOL * ev.max()  # Clarabel meets the LMIs to ~1e-8 of their scale
    return bool(ev.min() >= low - slack and ev.max() <= high + slack)


def test_rich_family_fixed_metric_bounds():
    pr = random_problem(8, n=8)
    cf = closed_form_gain(_gp(pr))
    free = rich_sdp(_gp(pr))
    # Bounds that hold for c* M (so the scaling optimum stays in the family) but not for the
    # unbounded rich optimum (so they bind).
    ev_cf = np.linalg.eigvalsh(cf.c_star * pr.M)
    m_low, m_up = 0.9 * ev_cf.min(), 1.1 * ev_cf.max()
    assert not _within(_eig_metric(pr, free), m_low, m_up)
    r = rich_sdp(_gp(pr), m_low=m_low, m_up=m_up, scale_bounds=False)
    assert r.verified and r.converged and r.bound_scale == 1.0
    ev = _eig_metric(pr, r)
    assert _within(ev, m_low, m_up)
    assert (r.m_low_attained, r.m_up_attained) == pytest.approx((ev.min(), ev.max()), rel=1e-12)
    assert free.alpha * (1 - AGREE) <= r.alpha <= cf.alpha_star * (1 + AGREE)


def test_rich_family_scaled_metric_bounds_keep_the_ratio():
    pr = random_problem(8, n=8)
    free = rich_sdp(_gp(pr))
    ev_free = _eig_metric(pr, free)
    ratio = 0.95 * ev_free.max() / ev_free.min()  # tighter than the free optimum's
    r = rich_sdp(_gp(pr), m_low=1.0, m_up=ratio, scale_bounds=True)
    assert r.verified and r.converged and r.bound_scale > 0
    assert _within(_eig_metric(pr, r), r.bound_scale, r.bound_scale * ratio)
    assert r.alpha >= free.alpha * (1 - AGREE)


@pytest.mark.parametrize("opts", [{"max_iter": 0}, {"no_such_setting": 1}])
def test_solver_failure_is_a_status_not_an_exception(opts):
    pr = random_problem(9, n=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = scaling_sdp(_gp(pr), solver_opts=opts)
    assert r.status is SdpStatus.FAILED and not r.verified and math.isinf(r.alpha)
    assert r.message and "\n" not in r.message


def test_indefinite_ccm_is_never_verified():
    pr = random_problem(10, n=6)
    Ccm = pr.Ccm.copy()
    Ccm[3] += 40 * np.eye(4)
    r = scaling_sdp(GainProblem(Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam))
    # Whatever the solver's status (it may call c ~ 1e-11 "optimal" within its tolerances), the
    # eigenvalue check must refuse: no c > 0 makes c Ccm <= 0 at that point.
    assert not r.verified and math.isinf(r.alpha) and r.n_failed > 0


def test_bad_input_raises_input_error():
    pr = random_problem(11, n=4)
    with pytest.raises(InputError, match="Acal"):
        rich_sdp(GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam))
    with pytest.raises(InputError, match="m_low"):
        rich_sdp(_gp(pr), m_low=2.0, m_up=1.0)
    with pytest.raises(InputError, match="initial"):
        scaling_sdp(_gp(pr), initial=[7])
    with pytest.raises(InputError, match="float64"):
        scaling_sdp(GainProblem(pr.Ccm.astype(np.float32), pr.M, pr.E_w, pr.Ccal, pr.lam))


def _ill_conditioned(seed: int, cond: float = 1e3, n: int = 10) -> Problem:
    """Points with cond(M) and cond(-Ccm) ~ cond and the quadrotor's E_w pattern (q=9, p=6)."""
    rng = np.random.default_rng(seed)
    q, p, l = 9, 6, 7

    def pd() -> np.ndarray:
        Q, _ = np.linalg.qr(rng.standard_normal((n, q, q)))
        ev = np.geomspace(1, cond, q) * np.exp(rng.uniform(-0.3, 0.3, (n, q)))
        return Q @ (ev[:, :, None] * Q.transpose(0, 2, 1))

    E = np.zeros((n, q, p))
    E[:, 3:, :] = np.eye(p)
    return Problem(-pd(), pd(), E, rng.standard_normal((n, l, q)), rng.standard_normal((n, q, q)),
                   0.3)


@pytest.mark.parametrize("seed", [0, 2])
def test_sdp_agrees_on_ill_conditioned_metric(seed):
    # Regression: scaling both LMIs by the metric's Cholesky factor (seed 2: 3e-3 off) or not
    # scaling them (the reference model's pool: 8e-7 off, "inaccurate") missed 1e-6.
    pr = _ill_conditioned(seed)
    cf = closed_form_gain(_gp(pr))
    r = scaling_sdp(_gp(pr))
    assert r.verified and r.alpha_solver == pytest.approx(cf.alpha_star, rel=AGREE / 10)
    assert r.alpha == pytest.approx(cf.alpha_star, rel=AGREE / 10)


def test_solver_failure_mid_loop_keeps_the_last_metric_and_checks_it(monkeypatch):
    import certify.gain.sdp as sdp_module

    pr = random_problem(3, n=80)
    cf = closed_form_gain(_gp(pr))
    real, calls = sdp_module._solve_active, []

    def fail_after_first(*a, **k):
        calls.append(1)
        return real(*a, **k) if len(calls) == 1 else (SdpStatus.FAILED, {}, "injected")

    monkeypatch.setattr(sdp_module, "_solve_active", fail_after_first)
    r = scaling_sdp(_gp(pr), initial=[0], k_add=2)
    assert len(calls) == 2 and r.status is SdpStatus.FAILED and not r.converged
    # The first metric, re-derived over all 80 points, is a valid (if not optimal) gain.
    assert r.verified and r.alpha >= cf.alpha_star * (1 - 1e-12)
    assert full_r1_r2_ok(pr, r.c, r.mu * MARGIN, r.alpha * MARGIN)

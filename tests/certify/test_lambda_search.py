"""Lambda search: the spectral shortcut against direct recomputation, the feasibility edge, the
optimum against a hand-solved scalar case and a dense sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest

import certify.gain.lambda_search as ls
from certify.gain.problem import GainProblem
from certify.gain.closed_form import closed_form_gain
from certify.gain.lambda_search import lambda_search, max_feasible_lambda, shift_lambda
from rccm_verify.errors import InputError
from tests.certify.gain_problems import random_problem


def _gp(pr) -> GainProblem:
    return GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal)


def _direct_alpha(pr, lam_new: float) -> float:
    """alpha*(lam_new) from the closed form on Ccm + 2 (lam_new - lam) M, built here."""
    Ccm = pr.Ccm + 2.0 * (lam_new - pr.lam) * pr.M
    return closed_form_gain(GainProblem(Ccm, pr.M, pr.E_w, pr.Ccal, lam_new)).alpha_star


def test_shift_lambda_formula():
    pr = random_problem(0, n=3)
    np.testing.assert_allclose(shift_lambda(pr.Ccm, pr.M, 0.5, 0.8).numpy(),
                               pr.Ccm + 0.6 * pr.M, rtol=1e-15)


def test_curve_matches_direct_closed_form():
    pr = random_problem(1, n=30, q=6, p=3, l=4)
    r = lambda_search(_gp(pr), n_grid=15)
    direct = np.array([_direct_alpha(pr, float(x)) for x in r.curve_lam])
    # Eigendecomposition route vs Cholesky route; near lam_sup -Ccm(lambda) becomes singular
    # (cond ~ 1e6 at the top grid point), so the last point gets cond * eps ~ 1e-9 slack.
    np.testing.assert_allclose(r.curve_alpha[:-1], direct[:-1], rtol=1e-10)
    np.testing.assert_allclose(r.curve_alpha[-1], direct[-1], rtol=1e-8)
    assert r.alpha_star == pytest.approx(_direct_alpha(pr, r.lam_star), rel=1e-10)
    assert r.gain is not None and r.gain.lam == r.lam_star


def test_lam_sup_is_the_edge_of_ccm_negative_definite():
    pr = random_problem(2, n=20)
    sup = max_feasible_lambda(_gp(pr))
    below = closed_form_gain(_gp(pr).at_rate(sup * (1 - 1e-6)))
    above = closed_form_gain(_gp(pr).at_rate(sup * (1 + 1e-6)))
    assert below.all_ccm_ok and not above.all_ccm_ok


def test_scalar_case_optimum_by_hand():
    # q = p = l = 1, -Ccm(lambda) = a' - 2 lambda m with a' = a + 2 lam0 m:
    # alpha*^2 = (m^2 e^2 / (a' - 2 lambda m)) (k^2 / (2 lambda m)), minimal at lambda = a'/(4m).
    a, m, e, k, lam0 = 3.0, 0.8, 1.3, 2.0, 0.4
    arr = lambda v: np.array([[[v]]])  # noqa: E731
    r = lambda_search(GainProblem(arr(-a), arr(m), arr(e), arr(k), lam0))
    a_p = a + 2 * lam0 * m
    lam_hand = a_p / (4 * m)
    alpha_hand = math.sqrt(m**2 * e**2 / (a_p - 2 * lam_hand * m) * k**2 / (2 * lam_hand * m))
    assert r.feasible and r.converged
    assert r.lam_sup == pytest.approx(a_p / (2 * m), rel=1e-14)
    # Golden section stops at relative width 1e-8 in lambda; alpha is flat to second order.
    assert r.lam_star == pytest.approx(lam_hand, rel=1e-6)
    assert r.alpha_star == pytest.approx(alpha_hand, rel=1e-12)


def test_search_beats_a_dense_sweep_and_is_a_local_minimum():
    pr = random_problem(3, n=25)
    r = lambda_search(_gp(pr))
    lo, hi = r.bracket
    sweep = min(_direct_alpha(pr, float(x)) for x in np.geomspace(lo, hi, 300))
    assert r.alpha_star <= sweep * (1 + 1e-12)
    for s in (1 - 1e-4, 1 + 1e-4):
        assert _direct_alpha(pr, r.lam_star * s) >= r.alpha_star


def test_n_tried_counts_every_evaluation(monkeypatch):
    pr = random_problem(4, n=10)
    seen: list[float] = []
    orig = ls._Spectral.alpha_star

    def counting(self, lam_new):
        seen.append(lam_new)
        return orig(self, lam_new)

    monkeypatch.setattr(ls._Spectral, "alpha_star", counting)
    r = lambda_search(_gp(pr), n_grid=11)
    assert r.n_tried == len(seen) > 11
    assert r.curve_lam.shape == r.curve_alpha.shape == (11,)


def test_user_bracket_is_respected_and_clipped():
    pr = random_problem(5, n=10)
    sup = max_feasible_lambda(_gp(pr))
    r = lambda_search(_gp(pr), bracket=(0.5 * sup, 10 * sup))
    assert r.bracket[0] == 0.5 * sup and r.bracket[1] < sup
    assert 0.5 * sup <= r.lam_star < sup and np.isfinite(r.curve_alpha).all()


def test_no_feasible_lambda():
    pr = random_problem(6, n=5)
    Ccm = pr.Ccm.copy()
    Ccm[1] += 100 * np.eye(4)  # needs lambda < 0 to become negative definite
    r = lambda_search(GainProblem(Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam))
    assert not r.feasible and math.isnan(r.lam_star) and math.isinf(r.alpha_star)
    assert r.gain is None and r.lam_sup <= 0 and r.n_tried == 0


def test_bad_input():
    pr = random_problem(7, n=5)
    with pytest.raises(InputError, match="bracket"):
        lambda_search(_gp(pr), bracket=(1.0, 0.5))
    with pytest.raises(InputError, match="n_grid"):
        lambda_search(_gp(pr), n_grid=2)
    with pytest.raises(InputError, match="positive definite"):
        lambda_search(GainProblem(pr.Ccm, -pr.M, pr.E_w, pr.Ccal, pr.lam))

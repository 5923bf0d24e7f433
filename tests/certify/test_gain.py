"""Closed-form gain: mu0, alpha0, (alpha*, mu*, c*) and the full-matrix eigenvalue check."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import torch

from certify.gain.problem import GainProblem
from certify.gain.closed_form import (
    GainStatus,
    alpha0,
    check_gain,
    closed_form_gain,
    corrected_blocks,
    fixed_metric_gain,
    mu0,
)
from rccm_verify.errors import InputError
from tests.certify.gain_problems import brute_force_gain, full_r1_r2_ok, random_problem


def _gp(pr) -> GainProblem:
    return GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mu0_matches_explicit_inverse(seed):
    pr = random_problem(seed, n=20, q=9, p=6)
    got = mu0(pr.Ccm, pr.M, pr.E_w).numpy()
    X = pr.E_w.transpose(0, 2, 1) @ pr.M @ np.linalg.inv(-pr.Ccm) @ pr.M @ pr.E_w
    want = np.linalg.eigvalsh(X)[:, -1]
    # Two float64 routes (Cholesky + Gram eigvalsh vs explicit inverse + eigvalsh), cond <= ~1e3.
    np.testing.assert_allclose(got, want, rtol=1e-10)


@pytest.mark.parametrize("seed", [0, 1])
def test_alpha0_matches_scipy_generalized_eigenvalue(seed):
    pr = random_problem(seed, n=15, q=9, l=7, lam=0.3)
    got = alpha0(pr.Ccal, pr.M, pr.lam).numpy()
    want = [scipy.linalg.eigh(C.T @ C, 2 * pr.lam * M, eigvals_only=True)[-1]
            for C, M in zip(pr.Ccal, pr.M)]
    np.testing.assert_allclose(got, want, rtol=1e-10)  # LAPACK sygv vs Cholesky + Gram eigvalsh


def test_scalar_problem_closed_form():
    # q = p = l = 1: mu0 = m^2 e^2 / a, alpha0 = k^2 / (2 lam m), by hand.
    a, m, e, k, lam = np.array([2.0, 3.0]), np.array([1.5, 0.5]), np.array([0.7, 2.0]), \
        np.array([1.0, 4.0]), 0.25
    r = closed_form_gain(GainProblem(-a[:, None, None], m[:, None, None], e[:, None, None],
                                     k[:, None, None], lam))
    mu0_hand, a0_hand = m**2 * e**2 / a, k**2 / (2 * lam * m)
    np.testing.assert_allclose(r.mu0.numpy(), mu0_hand, rtol=1e-14)
    np.testing.assert_allclose(r.alpha0.numpy(), a0_hand, rtol=1e-14)
    U0, A0 = mu0_hand.max(), a0_hand.max()
    assert r.alpha_star == pytest.approx(math.sqrt(U0 * A0), rel=1e-14)
    assert r.c_star == pytest.approx(math.sqrt(A0 / U0), rel=1e-14)
    assert r.mu_star == pytest.approx(r.c_star * U0, rel=1e-14)  # alpha >= mu binds
    assert (r.argmax_mu0, r.argmax_alpha0) == (int(np.argmax(mu0_hand)), int(np.argmax(a0_hand)))
    assert r.status is GainStatus.OPTIMAL


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_closed_form_matches_brute_force_bisection(seed):
    pr = random_problem(seed, n=10, q=4, p=2, l=3)
    r = closed_form_gain(_gp(pr))
    alpha_bf, c_bf = brute_force_gain(pr)
    # The bisection ends at float resolution; 1e-6 is the agreement the certificate requires.
    assert r.alpha_star == pytest.approx(alpha_bf, rel=1e-6)
    assert r.c_star == pytest.approx(c_bf, rel=1e-6)


def test_closed_form_passes_and_is_tight():
    pr = random_problem(7, n=30, q=9, p=6, l=7)
    r = closed_form_gain(_gp(pr))
    chk = check_gain(_gp(pr), r.c_star, r.mu_star, r.alpha_star)
    assert chk.all_ok and not torch.isnan(chk.max_eig_r1).any()
    # Tight: 1e-6 less of each, or moving c by 1e-6 either way, breaks a condition somewhere.
    d = 1e-6
    worse = [
        check_gain(_gp(pr), r.c_star, r.mu_star * (1 - d), r.alpha_star * (1 - d)),
        check_gain(_gp(pr), r.c_star * (1 + d), r.mu_star, r.alpha_star),
        check_gain(_gp(pr), r.c_star * (1 - d), r.mu_star, r.alpha_star),
    ]
    assert [w.all_ok for w in worse] == [False, False, False]
    assert not bool(worse[1].r1_ok[r.argmax_mu0]) and not bool(worse[2].r2_ok[r.argmax_alpha0])
    # mu above alpha violates the (alpha - mu) I block of R2 at every point.
    assert not bool(check_gain(_gp(pr), r.c_star, r.mu_star * 1.01, r.alpha_star).r2_ok.any())


def test_check_gain_agrees_with_exact_signs_away_from_the_boundary():
    pr = random_problem(8, n=25)
    r = closed_form_gain(_gp(pr))
    for s in (0.9, 1.1):
        args = (r.c_star, r.mu_star * s, r.alpha_star * s)
        assert check_gain(_gp(pr), *args).all_ok == full_r1_r2_ok(pr, *args)


def test_failing_points_masked_and_gain_on_passing_subset():
    pr = random_problem(9, n=12)
    Ccm = pr.Ccm.copy()
    Ccm[[2, 5]] += 50.0 * np.eye(pr.Ccm.shape[1])  # positive definite there
    r = closed_form_gain(GainProblem(Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam))
    assert r.status is GainStatus.ON_PASSING_SUBSET and not r.all_ccm_ok
    assert r.ccm_ok.tolist() == [i not in (2, 5) for i in range(12)]
    assert torch.isnan(r.mu0[[2, 5]]).all() and r.worst_ccm_eig > 0
    keep = [i for i in range(12) if i not in (2, 5)]
    sub = closed_form_gain(GainProblem(Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam).subset(keep))
    assert r.alpha_star == sub.alpha_star and r.c_star == sub.c_star
    np.testing.assert_allclose(r.ccm_max_eig.numpy(), np.linalg.eigvalsh(Ccm)[:, -1], rtol=1e-12)
    bad = [2, 5]
    everything_bad = closed_form_gain(
        GainProblem(Ccm[bad], pr.M[bad], pr.E_w[bad], pr.Ccal[bad], pr.lam))
    assert everything_bad.status is GainStatus.INFEASIBLE
    assert everything_bad.alpha_star == math.inf


def test_zero_disturbance_input_is_not_attained():
    pr = random_problem(10)
    r = closed_form_gain(GainProblem(pr.Ccm, pr.M, 0.0 * pr.E_w, pr.Ccal, pr.lam))
    assert r.status is GainStatus.NOT_ATTAINED and r.alpha_star == 0.0 and r.c_star == math.inf


def test_corrected_blocks_match_definition_on_linear_data():
    # Ccm = Mdot + Acal^T M + M Acal + 2 lam M; for M' = c M + N (d/dt M' = c Mdot) the block
    # from the definition must equal corrected_blocks' formula.
    rng = np.random.default_rng(11)
    pr = random_problem(11, n=6, q=5)
    Mdot = rng.standard_normal((6, 5, 5))
    Mdot = Mdot + Mdot.transpose(0, 2, 1)
    AtM = pr.Acal.transpose(0, 2, 1) @ pr.M
    Ccm = Mdot + AtM + AtM.transpose(0, 2, 1) + 2 * pr.lam * pr.M
    B = rng.standard_normal((5, 5))
    N, c = B @ B.T, 0.7
    Mp = c * pr.M + N
    AtMp = pr.Acal.transpose(0, 2, 1) @ Mp
    want = c * Mdot + AtMp + AtMp.transpose(0, 2, 1) + 2 * pr.lam * Mp
    Cp, Mp_got = corrected_blocks(Ccm, pr.M, pr.lam, c, N, pr.Acal)
    np.testing.assert_allclose(Cp.numpy(), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Mp_got.numpy(), Mp, rtol=1e-15)


def test_fixed_metric_gain_is_closed_form_at_c_one():
    pr = random_problem(12, n=20)
    r = closed_form_gain(_gp(pr))
    mu, alpha = fixed_metric_gain(r.c_star * pr.Ccm, r.c_star * pr.M, pr.E_w, pr.Ccal, pr.lam)
    mu_direct, alpha_direct = fixed_metric_gain(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam)
    assert mu == pytest.approx(r.mu_star, rel=1e-12) and alpha == pytest.approx(r.alpha_star,
                                                                                 rel=1e-12)
    assert mu_direct == pytest.approx(r.U0, rel=1e-14)
    assert alpha_direct == pytest.approx(max(r.U0, r.A0), rel=1e-14)


@pytest.mark.parametrize("bad, match", [
    (lambda pr: (pr.Ccm.astype(np.float32), pr.M, pr.E_w, pr.Ccal, pr.lam), "float64"),
    (lambda pr: (pr.Ccm[:, :3], pr.M, pr.E_w, pr.Ccal, pr.lam), "Ccm and M"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w[:4], pr.Ccal, pr.lam), "E_w"),
    (lambda pr: (np.where(np.eye(4) > 0, np.nan, pr.Ccm), pr.M, pr.E_w, pr.Ccal, pr.lam),
     "non-finite"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, pr.Ccal, -1.0), "lambda"),
    (lambda pr: (pr.Ccm, -pr.M, pr.E_w, pr.Ccal, pr.lam), "not positive definite"),
    (lambda pr: (pr.Ccm[:0], pr.M[:0], pr.E_w[:0], pr.Ccal[:0], pr.lam), "no points"),
])
def test_bad_input_raises_input_error(bad, match):
    with pytest.raises(InputError, match=match):
        closed_form_gain(GainProblem(*bad(random_problem(13))))


def test_check_gain_rejects_bad_scalars_and_missing_acal():
    pr = random_problem(14)
    with pytest.raises(InputError, match="alpha > 0"):
        check_gain(_gp(pr), 1.0, 1.0, 0.0)
    with pytest.raises(InputError, match="Acal"):
        check_gain(GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam), 1.0, 1.0, 1.0, np.eye(4))


def test_check_gain_chunking_is_invisible(monkeypatch):
    import certify.gain.closed_form as gain_module

    pr = random_problem(15, n=23)
    r = closed_form_gain(_gp(pr))
    args = (_gp(pr), r.c_star, r.mu_star * 0.999, r.alpha_star)
    whole = check_gain(*args)
    monkeypatch.setattr(gain_module, "_CHUNK", 5)
    parts = check_gain(*args)
    for name in ("max_eig_r1", "min_eig_r2", "tol_r1", "tol_r2", "ok"):
        assert torch.equal(getattr(whole, name), getattr(parts, name)), name
    assert not whole.all_ok  # mu below mu* must fail somewhere, chunked or not

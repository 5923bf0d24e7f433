"""Scenario bound: against scipy's binomial CDF, the d = 1 closed form, large N, union bound."""

from __future__ import annotations

import math

import pytest
from scipy.stats import binom

from certify.gain.scenario import eps, log_binomial_tail
from rccm_verify.errors import InputError


@pytest.mark.parametrize("N", [5, 20, 100, 1000])
@pytest.mark.parametrize("d", [1, 3, 5])
@pytest.mark.parametrize("confidence", [0.9, 1 - 1e-6])
def test_eps_solves_the_binomial_equation(N, d, confidence):
    e = eps(N, d, confidence)
    beta = 1 - confidence
    if d > N:
        assert e == 1.0
        return
    # Bisection to relative width 1e-14 in eps; the CDF slope keeps the residual far below 1e-8.
    assert binom.cdf(d - 1, N, e) == pytest.approx(beta, rel=1e-8)
    assert binom.cdf(d - 1, N, e) <= beta * (1 + 1e-12)  # the upper end: never optimistic


@pytest.mark.parametrize("N", [1, 10, 1000, 100000])
def test_d_one_closed_form(N):
    # sum over i < 1 is (1 - eps)^N = beta, so eps = 1 - beta^(1/N).
    beta = 1e-6
    assert eps(N, 1, 1 - beta) == pytest.approx(-math.expm1(math.log(beta) / N), rel=1e-10)


@pytest.mark.parametrize("N", [10**5, 10**6])
def test_large_n_is_finite_and_matches_scipy(N):
    e = eps(N, 3, 1 - 1e-6)
    assert 0 < e < 1e-3
    assert binom.cdf(2, N, e) == pytest.approx(1e-6, rel=1e-8)
    # Bounds in closed form: the d = 1 root is below (the tail grows with d), and the classical
    # sufficient sample size N >= (2 / eps) (ln(1 / beta) + d) gives eps <= 2 (ln(1/beta) + d) / N.
    assert -math.expm1(math.log(1e-6) / N) < e < 2 * (math.log(1e6) + 3) / N


def test_monotone_in_every_argument():
    base = eps(5000, 3, 0.99)
    assert eps(10000, 3, 0.99) < base < eps(2500, 3, 0.99)
    assert eps(5000, 2, 0.99) < base < eps(5000, 4, 0.99)
    assert eps(5000, 3, 0.9) < base < eps(5000, 3, 0.999)
    assert base < eps(5000, 3, 0.99, n_hypotheses=50)


def test_union_bound_divides_beta():
    assert eps(3000, 3, 1 - 1e-6, n_hypotheses=40) == pytest.approx(
        eps(3000, 3, 1 - 1e-6 / 40), rel=1e-12)


def test_log_tail_matches_direct_sum():
    N, d, e = 50, 4, 0.07
    direct = sum(math.comb(N, i) * e**i * (1 - e) ** (N - i) for i in range(d))
    assert log_binomial_tail(N, d, e) == pytest.approx(math.log(direct), rel=1e-13)


@pytest.mark.parametrize("args", [(-1, 3, 0.9), (10, 0, 0.9), (10, 3, 1.0), (10, 3, 0.0),
                                  (10.5, 3, 0.9), (10, 3, 0.9, 0), (True, 3, 0.9)])
def test_bad_input(args):
    with pytest.raises(InputError):
        eps(*args)

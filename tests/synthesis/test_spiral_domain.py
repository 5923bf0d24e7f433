"""The spiral benchmark's ranges (synthesis.spiral_domain) and the spiral config's domain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from synthesis.config import load_train_config
from synthesis.spiral_domain import (
    injected_disturbance, spiral_position, spiral_ranges, spiral_reference, ude_estimate,
    ude_residual,
)

CONFIGS = Path(__file__).resolve().parents[2] / "synthesis" / "configs"
T = np.linspace(0.0, 15.0, 15001)
# The benchmark's start: the reference implementation's seed-0 state on the spiral.
X0 = [0.3863079741, 3.2131033879, 0.5524491868, 0.5703016352, 0.1193267318, 2.8436908762,
      0.9994058032, -0.0163160997, 0.0303615765, 0.0266893223, 0.9237259548, -0.3821230699,
      -0.0218110182, 0.3827063435, 0.9236125455]


def _points(f_hat: np.ndarray | None) -> tuple[torch.Tensor, ...]:
    ref = spiral_reference(T, f_hat)
    x_star = np.concatenate([ref["p"], ref["v"], ref["R"].reshape(-1, 9)], axis=1)
    u_star = np.concatenate([ref["thrust"][:, None], ref["omega"]], axis=1)
    w = injected_disturbance(T)
    return tuple(torch.from_numpy(a) for a in (x_star, u_star, w))


def test_nominal_thrust_range_matches_closed_form() -> None:
    """|p'' - g_I| = sqrt(9 + g^2 - 6 g sin t): extremes g - 3 and g + 3 at sin t = +-1."""
    rng = spiral_ranges(dt=1e-3)["nominal"]["thrust"]
    # rounded to 4 decimals; the grid hits sin t = +-1 within dt^2 / 2 in t
    assert rng["min"][0] == pytest.approx(9.81 - 3.0, abs=1e-4)
    assert rng["max"][0] == pytest.approx(9.81 + 3.0, abs=1e-4)


def test_reference_satisfies_the_dynamics() -> None:
    """v*' (analytic) = g_I + (thrust/m) R* e3 + f_hat, and R*' = R* hat(omega) (central FD)."""
    f_hat = ude_estimate(T)
    ref = spiral_reference(T, f_hat)
    _, v, acc = spiral_position(T)
    thrust_vec = ref["thrust"][:, None] * ref["R"][:, :, 2]
    # a float64 identity: only rounding, ~1e-14
    np.testing.assert_allclose(acc, np.array([0, 0, -9.81]) + thrust_vec + f_hat, atol=1e-12)
    dt = T[1] - T[0]
    R_dot = (ref["R"][2:] - ref["R"][:-2]) / (2 * dt)
    om = ref["omega"][1:-1]
    hat = np.zeros((om.shape[0], 3, 3))
    hat[:, 0, 1], hat[:, 0, 2], hat[:, 1, 2] = -om[:, 2], om[:, 1], -om[:, 0]
    hat -= hat.transpose(0, 2, 1)
    # both sides are second-order FD of the same smooth R*: error ~ dt^2 |R'''| ~ 1e-6
    np.testing.assert_allclose(R_dot, ref["R"][1:-1] @ hat, atol=1e-5)


def test_numerical_body_rates_match_the_planners_closed_form() -> None:
    planner = pytest.importorskip("rccm_verify.systems.quadrotor.planner")
    t = torch.from_numpy(T)
    plan = planner.plan(planner.Spiral()(t))
    ref = spiral_reference(T)
    np.testing.assert_allclose(plan.u_star[:, 0].numpy(), ref["thrust"], atol=1e-12)
    np.testing.assert_allclose(plan.x_star[:, 6:].numpy(), ref["R"].reshape(-1, 9), atol=1e-12)
    # np.gradient is second order: error ~ dt^2 |omega''| / 6 ~ 1e-7; 1e-5 leaves room
    np.testing.assert_allclose(plan.u_star[:, 1:].numpy(), ref["omega"], atol=1e-5)


def test_ude_estimate_follows_the_first_order_filter() -> None:
    """For a constant f_d the filter is f_d (1 - exp(-0.5 t)); check the ODE residual instead."""
    f_hat = ude_estimate(T)
    f_dot = np.gradient(f_hat, T, axis=0, edge_order=2)
    residual = f_dot - 0.5 * (injected_disturbance(T)[:, :3] - f_hat)
    assert np.abs(residual).max() < 1e-5  # FD error of a smooth signal at dt = 1e-3


def _ideal_estimate_closed_form(t: np.ndarray, lam: float = 0.5) -> np.ndarray:
    """phi of phi' = lam (s - phi), phi(0) = 0, s = 0.8 + 0.2 sin(om t), om = 0.2 pi, solved by
    hand: phi = 0.8 + a (lam sin(om t) - om cos(om t)) + C exp(-lam t), a = 0.2 lam / (lam^2 +
    om^2), C = a om - 0.8."""
    om = 0.2 * np.pi
    a = 0.2 * lam / (lam**2 + om**2)
    periodic = a * (lam * np.sin(om * t) - om * np.cos(om * t))
    return 0.8 + periodic + (a * om - 0.8) * np.exp(-lam * t)


def test_ude_residual_range_matches_closed_form() -> None:
    """The printed residual range is (s - phi) d from the hand-solved filter; nominal has none."""
    ranges = spiral_ranges(dt=1e-3)
    assert "w_residual" not in ranges["nominal"]
    got = ranges["ude"]["w_residual"]
    gap = (0.8 + 0.2 * np.sin(0.2 * np.pi * T)) - _ideal_estimate_closed_form(T)
    d = np.array([0.6, 0.7, 0.3])
    # ranges are rounded to 4 decimals and RK4 at dt = 1e-3 has global error ~dt^4 = 1e-12: 6e-5
    # covers the rounding (5e-5) and nothing else
    np.testing.assert_allclose(got["min"][:3], gap.min() * d, atol=6e-5)
    np.testing.assert_allclose(got["max"][:3], gap.max() * d, atol=6e-5)
    assert gap.min() < 0  # the estimate overshoots while s falls: the residual changes sign
    np.testing.assert_array_equal(got["min"][3:], ranges["ude"]["w"]["min"][3:])
    np.testing.assert_array_equal(got["max"][3:], ranges["ude"]["w"]["max"][3:])


def test_ude_residual_subtracts_the_estimate_from_the_force_only() -> None:
    w = injected_disturbance(T)
    f_hat = ude_estimate(T)
    res = ude_residual(w, f_hat)
    np.testing.assert_array_equal(res[:, :3], w[:, :3] - f_hat)
    np.testing.assert_array_equal(res[:, 3:], w[:, 3:])


@pytest.mark.parametrize("config", ["quadrotor_rccm_spiral", "quadrotor_rccm_certify",
                                    "quadrotor_rccm_worst"])
def test_rccm_domain_contains_the_ude_residual(config: str) -> None:
    """An RCCM's conditions read w, and with the UDE the closed loop sees the residual."""
    x_star, u_star, _ = _points(ude_estimate(T))
    res = torch.from_numpy(ude_residual(injected_disturbance(T), ude_estimate(T)))
    spiral = load_train_config(CONFIGS / f"{config}.toml").domain
    assert bool(spiral.contains(x_star, x_star, u_star, res).all())


@pytest.mark.parametrize("config", ["quadrotor_rccm_spiral", "quadrotor_rccm_certify",
                                    "quadrotor_rccm_worst", "quadrotor_ccm_certify"])
@pytest.mark.parametrize("case", ["nominal", "ude"])
def test_spiral_domain_contains_the_benchmark(case: str, config: str) -> None:
    x_star, u_star, w = _points(None if case == "nominal" else ude_estimate(T))
    spiral = load_train_config(CONFIGS / f"{config}.toml").domain
    assert bool(spiral.contains(x_star, x_star, u_star, w).all())
    x0 = torch.tensor(X0, dtype=torch.float64)[None]
    assert bool(spiral.contains(x0, x_star[:1], u_star[:1], w[:1]).all())
    paper = load_train_config(CONFIGS / "quadrotor_rccm.toml").domain
    inside = paper.contains(x_star, x_star, u_star, w).double().mean()
    assert float(inside) < 0.5  # the published domain misses most of the spiral

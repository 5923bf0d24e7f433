"""Gain floor at an equilibrium: closed forms, finite differences and the axis decomposition."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from certify.gain.floor import (
    FLOOR_RTOL,
    EquilibriumData,
    equilibrium_data,
    floor_summary,
    gain_floor,
    hover_point,
)
from rccm_verify.systems.quadrotor.domain import Box, default_domain
from rccm_verify.errors import InputError
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.systems.quadrotor.dynamics import Quadrotor

# Clarabel stops at a relative duality gap and feasibility of ~1e-8; on these well-scaled small
# problems that moves the optimum by well under 1e-6 relative, so 1e-5 is a safe bound that
# still catches any modelling error (those change the floor at the percent level).
RTOL = 1e-5


def _scalar_floor(a: float, b: float, c: float, d: float, lam: float) -> float:
    """Closed form for xdot = a x + b u + w, z = (c x, d u) with W = w > 0, K = k:
    R1 needs mu >= 1 / (2 sigma w) with sigma = -(a + b k + lam) > 0, R2 needs
    alpha >= w (c^2 + d^2 k^2) / (2 lam); minimising over w gives
    alpha(k) = sqrt((c^2 + d^2 k^2) / (4 lam sigma)), minimal at
    k* = (s - sqrt(s^2 + b^2 c^2 / d^2)) / b, s = -(a + lam) (b > 0, d > 0)."""
    s = -(a + lam)
    k = (s - math.sqrt(s * s + b * b * c * c / (d * d))) / b
    return math.sqrt((c * c + d * d * k * k) / (4 * lam * (s - b * k)))


def _linear(A, B, Bw, C, D) -> LinearSystem:
    return LinearSystem(A=A, B=B, Bw=Bw, C=C, D=D)


@pytest.mark.parametrize("a, b, c, d, lam", [
    (0.0, 1.0, 1.0, 0.1, 0.5), (1.5, 2.0, 1.0, 0.5, 0.2), (-1.0, 0.5, 2.0, 1.0, 1.0),
])
def test_scalar_system_matches_the_closed_form(a, b, c, d, lam) -> None:
    m = lambda *rows: np.array(rows, dtype=np.float64)  # noqa: E731
    data = EquilibriumData(x=m(0.0), u_star=m(0.0), S0=m([a]), E=m([b]), E_w=m([1.0]),
                           CS=m([c], [0.0]), D=m([0.0], [d]))
    floor = gain_floor(data, lam)
    assert floor.status == "optimal" and floor.residual < 1e-6
    assert floor.alpha == pytest.approx(_scalar_floor(a, b, c, d, lam), rel=RTOL)
    assert floor.alpha <= _scalar_floor(a, b, c, d, lam)  # rounded down: stays a floor


def test_hover_data_match_finite_differences_of_the_dynamics() -> None:
    """At a zero of xdot its linearisation is chart-free: S0 = P_S^T dxdot/dx S, E = P_S^T B,
    E_w = P_S^T B_w, CS = dg/dx S, D = dg/du, here from central differences in the embedding
    (xdot and g are polynomial in x, so h = 1e-5 gives ~1e-10 truncation error)."""
    system = Quadrotor()
    x, u = hover_point(system)
    data = equilibrium_data(system, x, u)
    X, U = x.reshape(1, -1), u.reshape(1, -1)
    S, PT = system.S(X)[0], system.P_S(X)[0].T
    w0, h = torch.zeros(1, 6, dtype=torch.float64), 1e-5
    cols, gcols = [], []
    for j in range(system.q):
        dx = h * S[:, j].reshape(1, -1)
        cols.append(PT @ ((system.xdot(X + dx, U, w0) - system.xdot(X - dx, U, w0))[0] / (2 * h)))
        gcols.append((system.g(X + dx, U) - system.g(X - dx, U))[0] / (2 * h))
    np.testing.assert_allclose(data.S0, torch.stack(cols, 1).numpy(), atol=1e-8)
    np.testing.assert_allclose(data.CS, torch.stack(gcols, 1).numpy(), atol=1e-8)
    np.testing.assert_allclose(data.E, (PT @ system.B(X)[0]).numpy(), atol=1e-12)
    np.testing.assert_allclose(data.E_w, (PT @ system.B_w(X)[0]).numpy(), atol=1e-12)
    du = [(system.g(X, U + h * e) - system.g(X, U - h * e))[0] / (2 * h)
          for e in torch.eye(4, dtype=torch.float64)]
    np.testing.assert_allclose(data.D, torch.stack(du, 1).numpy(), atol=1e-8)


def test_quadrotor_floor_is_the_worst_of_its_decoupled_axes() -> None:
    """At hover the linearisation splits into the z axis (p_z, v_z; thrust), two lateral axes
    (p, v, tilt; one body rate) and yaw (one body rate). Flipping the signs of one axis' states,
    inputs, disturbances and outputs leaves the SDP invariant, so averaging any solution over
    these flips gives a block-diagonal one: the floor is the largest of the axes' floors. The axes
    are written down by hand (unit tangent scale: s = sqrt(2) on rotation rows, coupling g / s);
    yaw is scalar with c = 0, whose closed form is d / b at every rate."""
    system = Quadrotor()
    g, s = system.params.gravity, math.sqrt(2.0)
    data = equilibrium_data(system, *hover_point(system))
    z_axis = _linear([[0, 1], [0, 0]], [[0], [1]], [[0], [1]], [[1, 0], [0, 0]], [[0], [0.1]])
    lateral = _linear([[0, 1, 0], [0, 0, g / s], [0, 0, 0]], [[0], [0], [s]],
                      [[0, 0], [1, 0], [0, s]], [[1, 0, 0], [0, 0, 0]], [[0], [0.5]])
    for lam in (0.2, 0.5, 1.0):
        axes = [gain_floor(equilibrium_data(sys_, torch.zeros(sys_.n), torch.zeros(1)), lam).alpha
                for sys_ in (z_axis, lateral)]
        yaw = 0.5 / s
        assert gain_floor(data, lam).alpha == pytest.approx(max(*axes, yaw), rel=RTOL)


def test_floor_summary_on_the_default_domain() -> None:
    system, domain = Quadrotor(), default_domain()
    summary = floor_summary(system, domain, 0.5, 5.0)
    assert summary["applicable"] and summary["consistent"] is True
    assert summary["alpha_floor"] == pytest.approx(gain_floor(
        equilibrium_data(system, *hover_point(system, domain)), 0.5).alpha, rel=1e-12)
    curve = [a for _, a in summary["curve"] if a is not None]
    assert summary["min_alpha_floor"] == min(curve)
    assert floor_summary(system, domain, 0.5, 1.0)["consistent"] is False  # below 1.19
    assert FLOOR_RTOL < RTOL


def test_domains_without_hover_have_no_floor() -> None:
    system = Quadrotor()
    for field, box in (("u_star", Box((10.5, -0.1, -0.1, -0.1), (12.0, 0.1, 0.1, 0.1))),
                       ("w", Box((0.1,) * 6, (0.2,) * 6)),
                       ("ref_rpy", Box((0.1, -0.2, -0.2), (0.3, 0.2, 0.2)))):
        domain = default_domain()
        domain = type(domain)(**{**domain.boxes(), field: box})
        assert hover_point(system, domain) is None
        assert floor_summary(system, domain, 0.5, 2.0)["applicable"] is False
    double_integrator = _linear([[0, 1], [0, 0]], [[0], [1]], [[0], [1]], [[1, 0]], [[0]])
    assert floor_summary(double_integrator, None, 0.5, 1.0)["applicable"] is False


def test_a_point_that_is_not_an_equilibrium_is_refused() -> None:
    system = Quadrotor()
    x, u = hover_point(system)
    with pytest.raises(InputError, match="equilibrium"):
        equilibrium_data(system, x, u + torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))
    with pytest.raises(InputError, match="rate"):
        gain_floor(equilibrium_data(system, x, u), 0.0)


def test_hover_with_a_yaw_box_away_from_zero_keeps_the_floor() -> None:
    """Yaw is taken at the box point nearest 0; hover is symmetric about the vertical axis, so
    the floor must not change (rotating the lateral axes maps one SDP onto the other)."""
    system, domain = Quadrotor(), default_domain()
    yawed = type(domain)(**{**domain.boxes(), "ref_rpy": Box((-0.1, -0.1, 0.4), (0.1, 0.1, 0.9))})
    x, u = hover_point(system, yawed)
    R = x[6:15].reshape(3, 3)
    assert float(torch.atan2(R[1, 0], R[0, 0])) == pytest.approx(0.4, abs=1e-12)
    assert torch.allclose(R[:, 2], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    level = gain_floor(equilibrium_data(system, *hover_point(system)), 0.5).alpha
    assert gain_floor(equilibrium_data(system, x, u), 0.5).alpha == pytest.approx(level, rel=RTOL)

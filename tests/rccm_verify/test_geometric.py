"""Geometric controller: hand-computed point, zero error, heading recovery, closed loops."""

from __future__ import annotations

import math

import pytest
import torch

from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.geometric import GeometricController, GeometricGains, geometric_control, heading_from_attitude
from rccm_verify.systems.quadrotor.planner import Circle, Hover, Spiral, plan
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from rccm_verify.systems.quadrotor.simulation import PlannedReference, perturb, simulate
from rccm_verify.lie.so3 import from_euler

G = 9.81


def test_hand_computed_position_error_at_hover() -> None:
    """x* hover (R* = I, u* = (g, 0, 0, 0)), x = x* + (1, 0, 0): a_des = (-0.5, 0, g), thrust g,
    R_des = Ry(theta) with sin(theta) = -0.5/|a_des|, e_R = (0, -sin(theta), 0) at R = I, so
    omega = (0, 2.4 sin(theta), 0): pitch back towards the reference."""
    ref = plan(Hover(position=(0.0, 0.0, 1.0))(torch.zeros(1)))
    x = ref.x_star.clone()
    x[0, 0] += 1.0
    u = geometric_control(x, ref.x_star, ref.u_star)
    sin_theta = -0.5 / math.hypot(0.5, G)
    expected = torch.tensor([[G, 0.0, 2.4 * sin_theta, 0.0]], dtype=torch.float64)
    assert torch.allclose(u, expected, atol=1e-14)


def test_hand_computed_attitude_error() -> None:
    """Pure attitude error R = R* exp(0.2 e1) at hover: R_des = R* so e_R = (sin 0.2, 0, 0) and
    omega = R^T R* omega* - 2.4 e_R with omega* = 0; thrust = g (a_des = g e3 = g R* e3)."""
    ref = plan(Hover()(torch.zeros(1)))
    x = perturb(ref.x_star, torch.zeros(1, 3), torch.zeros(1, 3), torch.tensor([[0.2, 0.0, 0.0]]))
    u = geometric_control(x, ref.x_star, ref.u_star, GeometricGains(kr=2.4))
    expected = torch.tensor([[G, -2.4 * math.sin(0.2), 0.0, 0.0]], dtype=torch.float64)
    assert torch.allclose(u, expected, atol=1e-14)


@pytest.mark.parametrize("traj", [Spiral(), Circle(yaw_rate=0.6)])
def test_zero_error_gives_the_reference_input(traj) -> None:
    ref = plan(traj(torch.linspace(0.0, 10.0, 25)), torch.tensor([0.2, -0.3, 0.1]))
    u = geometric_control(ref.x_star, ref.x_star, ref.u_star)
    assert (u - ref.u_star).abs().max() < 1e-13


def test_heading_recovered_from_reference_attitude() -> None:
    flat = Circle(yaw_rate=0.9)(torch.linspace(0.0, 6.0, 30))
    ref = plan(flat, torch.tensor([0.4, 0.1, -0.2]))
    x_c = heading_from_attitude(ref.x_star[:, 6:15].reshape(-1, 3, 3))
    expected = torch.stack((torch.cos(flat.psi), torch.sin(flat.psi), 0 * flat.psi), -1)
    assert (x_c - expected).abs().max() < 1e-14


@pytest.mark.slow
def test_stays_on_reference_with_zero_error_continuous_time() -> None:
    """No disturbance, x0 = x*(0), control evaluated at every RK stage: the closed loop follows
    the reference up to the RK4 error (dt = 0.01, spiral of 1 rad/s: ~1e-10), so < 1e-9."""
    reference = PlannedReference(Spiral())
    x0 = reference(torch.zeros(1)).x_star
    run = simulate(Quadrotor(), GeometricController(), reference, x0, t_final=15.0, hold=False)
    final_ref = reference(torch.tensor([15.0], dtype=torch.float64)).x_star
    assert (run.x_final - final_ref).abs().max() < 1e-9
    assert run.z_err_norm.max() < 1e-9


@pytest.mark.parametrize(
    "traj, hold", [pytest.param(Spiral(), False, marks=pytest.mark.slow), (Hover(), True)]
)
def test_converges_from_an_initial_error(traj, hold: bool) -> None:
    """No disturbance, 0.5 m / 0.2 m/s / 0.1 rad initial error. The translational loop
    s^2 + s + 0.5 decays like exp(-t/2) (factor ~5e-4 over 15 s), so the final error must be
    below 1% of the initial one; a sign error in any loop diverges instead. On the spiral this
    needs continuous-time control: a zero-order hold of the time-varying u* leaves an O(dt)
    residual (see test_simulation's zero-order-hold test); at hover u* is constant and the
    100 Hz hold converges too."""
    reference = PlannedReference(traj)
    x_star0 = reference(torch.zeros(1)).x_star
    x0 = perturb(x_star0, torch.tensor([[0.5, -0.5, 0.3]]), torch.tensor([[0.2, -0.2, 0.1]]),
                 torch.tensor([[0.1, -0.1, 0.1]]))
    system = Quadrotor()
    run = simulate(system, GeometricController(), reference, x0, t_final=15.0, hold=hold)
    err = system.eps(run.x[0], run.x_star[0]).norm(dim=-1)
    final = system.eps(run.x_final, reference(torch.tensor([15.0])).x_star).norm()
    assert final < 1e-2 * err[0]
    assert err[-100:].max() < 1e-2 * err[0]


def test_free_fall_command_is_refused() -> None:
    ref = plan(Hover()(torch.zeros(1)))
    x = ref.x_star.clone()
    x[0, 2] += 2 * G  # Kp e_p cancels gravity exactly: a_des = 0
    with pytest.raises(InputError):
        geometric_control(x, ref.x_star, ref.u_star)


def test_from_euler_convention_used_by_the_attitude_test() -> None:
    """The attitude test relies on from_euler((a, 0, 0)) being a rotation about e1 by a."""
    R = from_euler(torch.tensor([0.2, 0.0, 0.0], dtype=torch.float64))
    assert math.isclose(float(R[2, 1]), math.sin(0.2), abs_tol=1e-15)

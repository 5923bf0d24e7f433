"""Flatness planner: analytic derivatives, closed forms, and consistency with the dynamics."""

from __future__ import annotations

import math

import pytest
import torch

from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.planner import Circle, Hover, Spiral, make_trajectory, plan
from rccm_verify.systems.quadrotor.dynamics import Quadrotor

# Central differences with step H have truncation error H^2/6 |f'''| (<= ~1e-8 here for
# derivatives of size <= 30) and rounding error ~1e-16/H (1e-12): 1e-6 leaves a wide margin
# while any wrong formula is off by O(1).
H = 1e-4
TOL_FD = 1e-6
TIMES = torch.linspace(0.05, 14.9, 40, dtype=torch.float64)


def _central(fn, t: torch.Tensor) -> torch.Tensor:
    return (fn(t + H) - fn(t - H)) / (2 * H)


@pytest.mark.parametrize("traj", [Spiral(), Spiral(rate=1.3, radius=2.0, speed=0.2), Circle(yaw_rate=0.4), Hover()])
def test_flat_output_derivatives_match_central_differences(traj) -> None:
    out = traj(TIMES)
    pairs = [("p", "v"), ("v", "a"), ("a", "j"), ("psi", "psi_dot")]
    for name, deriv in pairs:
        fd = _central(lambda t: getattr(traj(t), name), TIMES)
        assert torch.allclose(fd, getattr(out, deriv), atol=TOL_FD, rtol=0.0), (name, deriv)


def _time_varying_estimate(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth force estimate and its exact rate."""
    f = torch.stack((0.4 * torch.sin(t), 0.2 * t, 0.3 * torch.cos(2 * t)), -1)
    f_dot = torch.stack((0.4 * torch.cos(t), 0.2 + 0 * t, -0.6 * torch.sin(2 * t)), -1)
    return f, f_dot


CASES = {
    "spiral": (Spiral(), None, 1.0),
    "spiral_constant_estimate": (Spiral(), torch.tensor([0.3, -0.5, 0.2]), 1.0),
    # A lateral (x) estimate at psi = 0 is where the yaw rate formula of Faessler et al.
    # (written for x_B _|_ y_C) is not consistent with y_B _|_ x_C.
    "spiral_lateral_estimate_heavy": (Spiral(), torch.tensor([0.8, 0.0, 0.0]), 1.7),
    "circle_yawing_constant_estimate": (Circle(yaw_rate=0.4), torch.tensor([0.3, -0.5, 0.2]), 1.0),
    "spiral_time_varying_estimate": (Spiral(), "tv", 1.0),
    "circle_yawing_time_varying_estimate": (Circle(yaw_rate=-0.3), "tv", 1.0),
    "hover_constant_estimate": (Hover(), torch.tensor([0.1, 0.2, 0.5]), 1.0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_reference_satisfies_the_dynamics(case: str) -> None:
    """d/dt x* (central difference) == f(x*) + B(x*) u* + B_w(x*) w* along the reference."""
    traj, f_hat, mass = CASES[case]
    from rccm_verify.systems.quadrotor.dynamics import QuadrotorParams

    system = Quadrotor(QuadrotorParams(mass=mass))

    def reference(t: torch.Tensor):
        if isinstance(f_hat, str):
            f, f_dot = _time_varying_estimate(t)
            return plan(traj(t), f, f_dot, mass=mass)
        return plan(traj(t), f_hat, mass=mass)

    ref = reference(TIMES)
    xdot_fd = _central(lambda t: reference(t).x_star, TIMES)
    xdot = system.xdot(ref.x_star, ref.u_star, ref.w_star)
    assert torch.isfinite(xdot).all()
    assert (xdot_fd - xdot).abs().max() < TOL_FD


def test_reference_attitude_is_a_rotation_with_the_heading_constraint() -> None:
    flat = Circle(yaw_rate=0.7)(TIMES)
    ref = plan(flat, torch.tensor([0.2, -0.1, 0.4]))
    R = ref.x_star[:, 6:15].reshape(-1, 3, 3)
    eye = torch.eye(3, dtype=R.dtype)
    assert (R.transpose(1, 2) @ R - eye).abs().max() < 1e-14
    assert (torch.linalg.det(R) - 1).abs().max() < 1e-14
    x_c = torch.stack((torch.cos(flat.psi), torch.sin(flat.psi), 0 * flat.psi), -1)
    assert ((R[:, :, 1] * x_c).sum(-1)).abs().max() < 1e-15  # y_B _|_ x_C
    assert ((R[:, :, 0] * x_c).sum(-1) > 0).all()  # x_B points along the heading


def test_hover_closed_form() -> None:
    """Hover with no estimate: R* = I, u* = (g, 0, 0, 0), w* = 0; with a vertical estimate the
    thrust drops by f_z/m."""
    ref = plan(Hover(position=(1.0, 2.0, 3.0))(TIMES[:3]), mass=2.0, gravity=9.81)
    assert torch.equal(ref.x_star[:, 6:15], torch.eye(3, dtype=torch.float64).reshape(1, 9).expand(3, 9))
    assert torch.allclose(ref.u_star, torch.tensor([[9.81, 0.0, 0.0, 0.0]]).expand(3, 4), atol=1e-15)
    lifted = plan(Hover()(TIMES[:3]), torch.tensor([0.0, 0.0, 2.0]), mass=2.0)
    assert torch.allclose(lifted.u_star[:, 0], torch.full((3,), 9.81 - 1.0), atol=1e-14)
    assert torch.allclose(lifted.w_star, torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]).expand(3, 6))


def test_spiral_thrust_and_roll_rate_closed_form() -> None:
    """Spiral, psi = 0, no estimate: a = (0, -r w^2 cos, 9.81 - r w^2 sin), so the thrust is |a|
    and the body stays in the y-z plane (x_B = e1); omega_x = -y_B . j / |a|, omega_y = omega_z = 0
    with y_B = (0, a_z, -a_y)/|a| written out by hand."""
    r, w, g = 3.0, 1.0, 9.81
    t = TIMES
    ay, az = -r * w**2 * torch.cos(w * t), g - r * w**2 * torch.sin(w * t)
    jy, jz = r * w**3 * torch.sin(w * t), -r * w**3 * torch.cos(w * t)
    norm = torch.sqrt(ay**2 + az**2)
    ref = plan(Spiral()(t))
    assert torch.allclose(ref.u_star[:, 0], norm, atol=1e-13)
    omega_x = -(az * jy - ay * jz) / norm**2
    assert torch.allclose(ref.u_star[:, 1], omega_x, atol=1e-13)
    assert ref.u_star[:, 2:].abs().max() < 1e-14
    assert torch.allclose(ref.x_star[:, 6:9], torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64).expand(len(t), 3), atol=1e-15)


def test_scalar_time_and_presets() -> None:
    assert plan(Spiral()(0.0)).x_star.shape == (1, 15)
    assert make_trajectory("circle", radius=2.0) == Circle(radius=2.0)
    assert math.isclose(float(plan(Spiral()(torch.zeros(1))).x_star[0, 1]), 3.0)


@pytest.mark.parametrize(
    "call",
    [
        lambda: make_trajectory("figure8"),
        lambda: make_trajectory("spiral", wobble=1.0),
        lambda: plan(Hover()(TIMES[:2]), torch.tensor([0.0, 0.0, 9.81])),  # free fall
        lambda: plan(Hover()(TIMES[:2]), torch.tensor([-9.81, 0.0, 9.81])),  # z_B parallel to x_C
        lambda: plan(Hover()(TIMES[:2]), torch.zeros(2, 2)),
        lambda: Spiral()(torch.zeros(2, 2)),
    ],
)
def test_bad_input_raises_input_error(call) -> None:
    with pytest.raises(InputError):
        call()

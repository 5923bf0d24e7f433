"""Emulation of the reference implementation's UDE case: the sampled estimator against its closed
form, the planner's rates against the reference's published formula, and why ours is the right
default (the reference's re-planned rates violate the attitude kinematics)."""

from __future__ import annotations

import math

import pytest
import torch

from studies.quadrotor_spiral.reference_emulation import ReferenceSpiral, ReferenceUDE
from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.geometric import GeometricController
from rccm_verify.systems.quadrotor.planner import Hover, Spiral, plan
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, QuadrotorParams
from rccm_verify.systems.quadrotor.simulation import ConstantDisturbance, PlannedReference, simulate
from rccm_verify.lie.so3 import exp, vee

G = 9.81
F_HAT = torch.tensor([0.48, 0.56, 0.24], dtype=torch.float64)  # f_hat/m ~ the case study's f_d/m


def test_sampled_estimator_is_the_forward_euler_filter() -> None:
    """Drive the update with a plant of constant acceleration a = g_I + R e3 u0 + f_d/m (fixed R,
    u0): then f_hat_1 = lambda m v_0 and f_hat_{k+1} - f_d = (1 - lambda dt)(f_hat_k - f_d), a
    closed form derived by hand from the recursion. 1e-12: ~100 steps of O(10) sums in float64."""
    mass, lam, dt = 1.5, 0.5, 0.01
    ude = ReferenceUDE(lambda_d=lam, mass=mass)
    R = exp(torch.tensor([0.2, -0.3, 0.5], dtype=torch.float64))
    u = torch.tensor([[10.3, 0.0, 0.0, 0.0]], dtype=torch.float64)
    f_d = torch.tensor([0.4, -0.7, 0.2], dtype=torch.float64)
    acc = torch.tensor([0.0, 0.0, -G]) + R[:, 2] * u[0, 0] + f_d / mass
    v0 = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    state = ude.initial_state(torch.zeros(1, 15))
    estimates = []
    for k in range(100):
        estimates.append(ude.estimate(state)[0])
        x = torch.cat((torch.zeros(3), v0 + k * dt * acc, R.reshape(9)))[None]
        state = ude.update(k, dt, x, u, state)
    assert estimates[0].abs().max() == 0.0
    for k in range(1, 100):
        expected = f_d + (1 - lam * dt) ** (k - 1) * (lam * mass * v0 - f_d)
        assert torch.allclose(estimates[k], expected, atol=1e-12, rtol=0), k


def test_simulator_applies_the_sampled_estimate_one_sample_later() -> None:
    """In closed loop: f_hat is 0 at t_0 and lambda m v(0) at t_1 (exactly, by the update rule),
    and the re-planned reference carries w* = [f_hat/m, 0]. At hover the velocity vanishes, so the
    estimate converges to f_d: the error decays like (1 - lambda dt)^k ~ exp(-lambda t), ~6e-4 of
    the initial error after 15 s, hence the 1e-2 bound relative to |f_d|."""
    mass, lam = 1.5, 0.5
    system = Quadrotor(QuadrotorParams(mass=mass))
    reference = PlannedReference(Hover(), mass=mass)
    x0 = reference(torch.zeros(1)).x_star.clone()
    x0[0, 3:6] = torch.tensor([0.3, -0.2, 0.1])
    w = (0.3, -0.2, 0.4, 0.0, 0.0, 0.0)
    run = simulate(system, GeometricController(), reference, x0, t_final=15.0,
                   disturbance=ConstantDisturbance(w), estimator=ReferenceUDE(lam, mass))
    assert run.f_hat[0, 0].abs().max() == 0.0
    assert torch.allclose(run.f_hat[0, 1], lam * mass * x0[0, 3:6], atol=1e-15, rtol=0)
    assert torch.allclose(run.w_star[0, :, 0:3], run.f_hat[0] / mass, atol=1e-15)
    f_d = mass * torch.tensor(w[:3], dtype=torch.float64)
    assert (run.f_hat[0, -1] - f_d).norm() < 1e-2 * f_d.norm()


def test_without_an_estimate_the_emulation_is_our_planner() -> None:
    """On the spiral x_B* = e1 and j_x = 0, so both the reference's pitch rate and ours vanish,
    and z_B* . x_C = 0 makes our yaw rate 0 too: identical references (the other cases agree)."""
    t = torch.linspace(0.0, 15.0, 301, dtype=torch.float64)
    ours, emulated = plan(Spiral()(t)), ReferenceSpiral()(t)
    assert torch.equal(ours.x_star, emulated.x_star)
    assert torch.allclose(ours.u_star, emulated.u_star, atol=1e-15, rtol=0)


def test_emulated_pitch_rate_is_the_reference_closed_form() -> None:
    """The reference planner's closed form, derived there for the spiral p = (v t, r cos wt,
    r sin wt) with estimate d: s3 = -d2 - w^2 r cos, s4 = g - d3 - w^2 r sin, s2 = |(s3, s4)|,
    s1 = |(d1, s3, s4)|, q = d1 w^3 r (g cos - d3 cos + d2 sin) / (s1 s2), r_rate = 0."""
    rate, radius = 1.3, 2.0
    t = torch.linspace(0.0, 10.0, 201, dtype=torch.float64)
    emulated = ReferenceSpiral(Spiral(rate=rate, radius=radius))(t, F_HAT)
    d1, d2, d3 = F_HAT
    c, s = torch.cos(rate * t), torch.sin(rate * t)
    s3, s4 = -d2 - rate**2 * radius * c, G - d3 - rate**2 * radius * s
    s2 = torch.sqrt(s3**2 + s4**2)
    s1 = torch.sqrt(d1**2 + s2**2)
    q = d1 * rate**3 * radius * (G * c - d3 * c + d2 * s) / (s1 * s2)
    assert torch.allclose(emulated.u_star[:, 2], q, atol=1e-13, rtol=0)
    assert emulated.u_star[:, 3].abs().max() == 0.0
    # thrust and roll rate are unchanged: the same closed form gives p = -w^3 r (s4 s + s3 c)/(s1 s2)
    p = -rate**3 * radius * (s4 * s + s3 * c) / (s1 * s2)
    assert torch.allclose(emulated.u_star[:, 1], p, atol=1e-13, rtol=0)
    assert torch.allclose(emulated.u_star[:, 0], s1, atol=1e-13, rtol=0)


@pytest.mark.parametrize("planner, consistent", [(PlannedReference(Spiral()), True),
                                                 (ReferenceSpiral(), False)])
def test_only_our_rates_satisfy_the_attitude_kinematics(planner, consistent: bool) -> None:
    """Body rate from the planned attitude by central difference, vee(R*^T (R*(t+h) - R*(t-h)))
    / 2h (error O(h^2) ~ 1e-9 at h = 1e-5, rounding ~1e-11): ours matches u* to 1e-6; the
    reference's pitch rate is off by (1 + c)|omega_y| (c ~ 9.8), over 1e-2 rad/s here."""
    t = torch.linspace(0.0, 15.0, 61, dtype=torch.float64)
    h = 1e-5
    ref = planner(t, F_HAT)
    R_plus = planner(t + h, F_HAT).x_star[:, 6:15].reshape(-1, 3, 3)
    R_minus = planner(t - h, F_HAT).x_star[:, 6:15].reshape(-1, 3, 3)
    R = ref.x_star[:, 6:15].reshape(-1, 3, 3)
    A = R.transpose(-1, -2) @ (R_plus - R_minus) / (2 * h)
    omega_fd = 0.5 * vee(A - A.transpose(-1, -2))
    error = (omega_fd - ref.u_star[:, 1:4]).abs().max()
    assert math.isfinite(float(error))
    assert (error < 1e-6) if consistent else (error > 1e-2)


def test_bad_input_raises() -> None:
    with pytest.raises(InputError):
        ReferenceSpiral(Hover())
    with pytest.raises(InputError):
        ReferenceUDE(lambda_d=0.0)

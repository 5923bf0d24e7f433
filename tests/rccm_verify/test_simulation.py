"""Simulator: Lie-group RK4 order and accuracy, SO(3) invariance, zero-order hold, domain flags."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain
from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.geometric import GeometricController
from rccm_verify.networks import Controller, default_quadrotor_specs
from rccm_verify.systems.quadrotor.planner import Hover, Spiral
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from rccm_verify.systems.quadrotor.simulation import (
    ConstantDisturbance,
    NeuralController,
    PlannedReference,
    case_study_disturbance,
    lie_rk4_step,
    perturb,
    simulate,
)
from rccm_verify.lie.so3 import exp, from_euler, hat, log
from rccm_verify.systems.quadrotor.ude import UDE


def _field(t: float, e: torch.Tensor, R: torch.Tensor):
    """A smooth test field on R^3 x SO(3) whose body rate depends on both e and R."""
    omega = torch.stack((torch.sin(e[:, 0]), 0.5 * torch.cos(e[:, 1]), e[:, 2]), -1) + 0.3 * R[:, 2, :]
    e_dot = (R @ torch.tensor([0.5, -0.2, 0.1], dtype=e.dtype)) - 0.1 * e + math.cos(t)
    return e_dot, omega


E0 = torch.tensor([[0.3, -0.4, 0.8]], dtype=torch.float64)
R0 = exp(torch.tensor([[0.4, -1.1, 0.7]], dtype=torch.float64))
T_END = 2.0


def _integrate(h: float) -> tuple[torch.Tensor, torch.Tensor]:
    e, R = E0, R0
    for k in range(round(T_END / h)):
        e, R = lie_rk4_step(_field, k * h, e, R, h)
    return e, R


def _error(a, b) -> float:
    return float((a[0] - b[0]).abs().max() + log(b[1].transpose(-1, -2) @ a[1]).abs().max())


def test_lie_rk4_is_fourth_order() -> None:
    """Halving h divides the global error by 2^4 = 16; accepted 13..19 (the next error term)."""
    fine = _integrate(0.1 / 64)
    errors = [_error(_integrate(h), fine) for h in (0.1, 0.05, 0.025)]
    ratios = [errors[i] / errors[i + 1] for i in range(2)]
    assert all(13.0 < r < 19.0 for r in ratios), (errors, ratios)


def test_lie_rk4_matches_an_independent_ambient_solver() -> None:
    """The same ODE as e' = F, vec(R)' = vec(R hat(omega)) in R^12 by scipy's DOP853 at
    rtol 1e-12: the two agree to the Lie-RK4 error at h = 0.01 (~1e-10), checked at 1e-8."""

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        e = torch.as_tensor(y[None, :3])
        R = torch.as_tensor(y[3:].reshape(1, 3, 3))
        e_dot, omega = _field(t, e, R)
        return np.concatenate((e_dot[0].numpy(), (R @ hat(omega))[0].reshape(9).numpy()))

    y0 = np.concatenate((E0[0].numpy(), R0[0].reshape(9).numpy()))
    sol = solve_ivp(rhs, (0.0, T_END), y0, method="DOP853", rtol=1e-12, atol=1e-13)
    ours = _integrate(0.01)
    assert np.abs(ours[0][0].numpy() - sol.y[:3, -1]).max() < 1e-8
    assert np.abs(ours[1][0].reshape(9).numpy() - sol.y[3:, -1]).max() < 1e-8
    eye = torch.eye(3, dtype=torch.float64)
    assert (ours[1][0].T @ ours[1][0] - eye).abs().max() < 1e-14


def test_closed_loop_order_with_substeps() -> None:
    """Zero-order hold at 20 Hz, integrated with 1, 2 and 4 RK4 substeps against 32: the samples
    are taken at the same times, so the error still shrinks ~16x per halving (accepted 12..20)."""
    reference = PlannedReference(Spiral())
    x0 = perturb(reference(torch.zeros(1)).x_star, torch.tensor([[0.3, -0.2, 0.1]]),
                 torch.tensor([[0.1, 0.0, -0.1]]), torch.tensor([[0.05, -0.05, 0.05]]))

    def final(substeps: int) -> torch.Tensor:
        return simulate(Quadrotor(), GeometricController(), reference, x0, t_final=2.0, dt=0.05,
                        substeps=substeps, disturbance=case_study_disturbance).x_final

    fine = final(32)
    errors = [float((final(s) - fine).abs().max()) for s in (1, 2, 4)]
    ratios = [errors[i] / errors[i + 1] for i in range(2)]
    assert all(12.0 < r < 20.0 for r in ratios), (errors, ratios)


def test_rotation_stays_on_so3_over_the_case_study() -> None:
    reference = PlannedReference(Spiral())
    x0 = perturb(reference(torch.zeros(1)).x_star, torch.tensor([[0.5, 0.5, -0.5]]),
                 torch.zeros(1, 3), torch.tensor([[0.1, 0.1, -0.1]]))
    run = simulate(Quadrotor(), GeometricController(), reference, x0, t_final=15.0,
                   disturbance=case_study_disturbance)
    assert run.rotation_drift < 1e-12
    assert torch.isfinite(run.x).all() and torch.isfinite(run.z_err).all()


class _Recorder:
    """Controller wrapper recording the times it is called at."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def __call__(self, t, x, x_star, u_star):
        self.times.append(t)
        return GeometricController()(t, x, x_star, u_star)


def test_zero_order_hold_samples_once_per_step() -> None:
    reference = PlannedReference(Spiral())
    x0 = reference(torch.zeros(1)).x_star
    recorder = _Recorder()
    run = simulate(Quadrotor(), recorder, reference, x0, t_final=0.5, dt=0.01, substeps=3,
                   disturbance=case_study_disturbance)
    assert np.allclose(recorder.times, 0.01 * np.arange(50), rtol=0, atol=1e-15)
    assert torch.equal(run.w[0], case_study_disturbance(run.t))
    assert torch.allclose(run.x_star[0], reference(run.t).x_star, atol=0, rtol=0)
    assert run.x.shape == (1, 50, 15) and run.u.shape == (1, 50, 4) and run.z_err.shape == (1, 50, 7)


@pytest.mark.slow
def test_zero_order_hold_residual_is_first_order_in_dt() -> None:
    """Holding the time-varying u* over a step is a bias of ~dt/2 u*': starting on the spiral
    with no disturbance, the deviation at 15 s halves with dt (accepted ratio 1.8..2.2)."""
    reference = PlannedReference(Spiral())
    x0 = reference(torch.zeros(1)).x_star

    def residual(dt: float) -> float:
        run = simulate(Quadrotor(), GeometricController(), reference, x0, t_final=15.0, dt=dt)
        return float(run.z_err_norm[0, -200:].max())

    ratio = residual(0.01) / residual(0.005)
    assert 1.8 < ratio < 2.2, ratio


def _random_controller(system: Quadrotor) -> Controller:
    torch.manual_seed(3)
    specs = default_quadrotor_specs(hidden=(32, 32))
    return Controller(specs.k1, specs.k2, system).double()


def test_neural_controller_stays_on_hover_under_zero_order_hold() -> None:
    """u(x*, x*, u*) = u* exactly and u* is constant at hover, so nothing can move the state."""
    system = Quadrotor()
    reference = PlannedReference(Hover())
    x0 = reference(torch.zeros(1)).x_star
    run = simulate(system, NeuralController(_random_controller(system)), reference, x0, t_final=5.0)
    assert (run.x_final - x0).abs().max() < 1e-12
    assert run.z_err_norm.max() < 1e-12


@pytest.mark.slow
def test_neural_controller_stays_on_the_spiral_with_zero_error() -> None:
    """Continuous-time control, no disturbance, x0 = x*(0): error < 1e-9 after 15 s.

    A random network is no stabilising controller, so nothing damps the integration error
    (open loop it reaches ~5e-9 at h = 0.01 over 15 s). The run therefore uses h = 0.005
    (2 substeps, 16x less RK4 error) and scales K1's output layer by 1e-2 so that the random
    feedback u - u* = K1 tanh(K2 eps) cannot amplify it; u(x*, x*, u*) = u* is what is tested."""
    system = Quadrotor()
    controller = _random_controller(system)
    with torch.no_grad():
        controller.k1.layers[-1].weight.mul_(1e-2)
        controller.k1.layers[-1].bias.mul_(1e-2)
    reference = PlannedReference(Spiral())
    x0 = reference(torch.zeros(1)).x_star
    run = simulate(system, NeuralController(controller), reference, x0, t_final=15.0,
                   substeps=2, hold=False)
    final_ref = reference(torch.tensor([15.0], dtype=torch.float64)).x_star
    assert (run.x_final - final_ref).abs().max() < 1e-9


def _domain(err_pos: float = 10.0, w_force: float = 10.0) -> QuadrotorDomain:
    """A domain wide in everything but the position-error and disturbance-force boxes."""
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731
    return QuadrotorDomain(
        ref_pos=sym(10, 10, 10), ref_vel=sym(10, 10, 10), ref_rpy=sym(1.5, 1.5, math.pi),
        err_pos=sym(err_pos, err_pos, err_pos), err_vel=sym(10, 10, 10), err_rpy=sym(1, 1, 1),
        u_star=Box((0.0, -5, -5, -5), (20.0, 5, 5, 5)),
        w=sym(w_force, w_force, w_force, 1, 1, 1),
    )


def test_domain_flags_follow_the_position_error() -> None:
    """Hover with a 0.5 m error converging: flagged inside exactly when |p - p*|_inf <= 0.2."""
    reference = PlannedReference(Hover())
    x0 = perturb(reference(torch.zeros(1)).x_star, torch.tensor([[0.5, 0.0, 0.0]]),
                 torch.zeros(1, 3), torch.zeros(1, 3))
    run = simulate(Quadrotor(), GeometricController(), reference, x0, t_final=8.0,
                   domain=_domain(err_pos=0.2))
    by_hand = (run.x[0, :, 0:3] - run.x_star[0, :, 0:3]).abs().amax(-1) <= 0.2
    assert not bool(run.in_domain[0, 0]) and bool(run.in_domain[0, -1])
    assert torch.equal(run.in_domain[0], by_hand)


def test_domain_flags_use_the_disturbance_relative_to_the_replanned_reference() -> None:
    """A constant force w_f = 0.3 e1 against a +-0.05 force box: the plain run is never inside;
    with the UDE the point (x, x*, u*, w - w*) enters once |f_hat - f_d|_inf / m <= 0.05."""
    reference = PlannedReference(Hover())
    x0 = reference(torch.zeros(1)).x_star
    kwargs = dict(t_final=8.0, disturbance=ConstantDisturbance((0.3, 0.0, 0.0, 0.0, 0.0, 0.0)),
                  domain=_domain(w_force=0.05))
    plain = simulate(Quadrotor(), GeometricController(), reference, x0, **kwargs)
    assert not bool(plain.in_domain.any())
    ude = simulate(Quadrotor(), GeometricController(), reference, x0, estimator=UDE(), **kwargs)
    by_hand = ude.f_err[0].abs().amax(-1) <= 0.05
    assert bool(by_hand[-1]) and not bool(by_hand[0])
    assert torch.equal(ude.in_domain[0], by_hand)


def test_perturb_composes_the_euler_error_on_the_right() -> None:
    x_star = PlannedReference(Spiral())(torch.tensor([1.3])).x_star
    rpy = torch.tensor([[0.1, -0.2, 0.3]], dtype=torch.float64)
    x = perturb(x_star, torch.ones(1, 3), -torch.ones(1, 3), rpy)
    R, R_star = x[0, 6:].reshape(3, 3), x_star[0, 6:].reshape(3, 3)
    assert torch.allclose(R_star.T @ R, from_euler(rpy[0]), atol=1e-15)
    expected = torch.tensor([1.0, 1, 1, -1, -1, -1], dtype=torch.float64)
    assert torch.allclose(x[0, :6] - x_star[0, :6], expected, atol=1e-15, rtol=0)


@pytest.mark.parametrize(
    "x0, kwargs",
    [
        (torch.ones(15, dtype=torch.float64), {}),  # R is no rotation
        (torch.zeros(14, dtype=torch.float64), {}),
        (None, {"t_final": 1.005, "dt": 0.01}),
        (None, {"substeps": 0}),
        (None, {"dt": -0.01}),
    ],
)
def test_bad_input_raises_input_error(x0, kwargs) -> None:
    reference = PlannedReference(Hover())
    if x0 is None:
        x0 = reference(torch.zeros(1)).x_star
    with pytest.raises(InputError):
        simulate(Quadrotor(), GeometricController(), reference, x0, **kwargs)


def test_a_reflected_initial_attitude_says_what_is_wrong_and_how_to_fix_it() -> None:
    reference = PlannedReference(Hover())
    x0 = reference(torch.zeros(1)).x_star.clone()
    x0[0, 6:15] = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=x0.dtype)).reshape(9)
    with pytest.raises(InputError, match=r"x0\[0, 6:15\] .*det R = -1 \(a reflection\); "
                                         r"project it onto SO\(3\)"):
        simulate(Quadrotor(), GeometricController(), reference, x0)

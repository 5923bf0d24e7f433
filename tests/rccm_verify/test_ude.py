"""UDE: exponential convergence at rate lambda_d, re-planning removes the steady-state error."""

from __future__ import annotations

import math

import pytest
import torch

from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.geometric import GeometricController
from rccm_verify.systems.quadrotor.planner import Hover
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, QuadrotorParams
from rccm_verify.systems.quadrotor.simulation import ConstantDisturbance, PlannedReference, simulate
from rccm_verify.systems.quadrotor.ude import UDE

MASS = 1.5
W_CONST = (0.3, -0.2, 0.4, 0.0, 0.0, 0.0)  # f_d/m and no body-rate disturbance


def _run(estimator: UDE | None, t_final: float):
    system = Quadrotor(QuadrotorParams(mass=MASS))
    reference = PlannedReference(Hover(), mass=MASS)
    x0 = reference(torch.zeros(1)).x_star
    return simulate(system, GeometricController(), reference, x0, t_final=t_final,
                    disturbance=ConstantDisturbance(W_CONST), estimator=estimator)


@pytest.mark.parametrize("lambda_d", [0.5, 2.0])
def test_estimate_converges_at_rate_lambda(lambda_d: float) -> None:
    """Constant force f_d: in continuous time f_hat - f_d = -f_d exp(-lambda_d t) whatever the
    controller does. The simulator integrates xi with RK4 alongside the state; m v - xi obeys the
    closed linear ODE y' = f_d - lambda_d y at every stage (the thrust terms cancel), whose RK4
    error per step is ~(lambda_d dt)^5/120 <= 3e-11 relative, so 1e-9 is a safe bound."""
    run = _run(UDE(lambda_d=lambda_d, mass=MASS), t_final=5.0)
    f_d = MASS * torch.tensor(W_CONST[:3], dtype=torch.float64)
    expected = -f_d * torch.exp(-lambda_d * run.t)[:, None]
    assert torch.isfinite(run.f_err).all()
    assert (run.f_err[0] - expected).abs().max() < 1e-9
    # the decay rate read off the log of the error, independently of the closed form above
    rate = -(torch.log(run.f_err[0, -1].abs()) - torch.log(run.f_err[0, 100].abs())) / (run.t[-1] - run.t[100])
    assert torch.allclose(rate, torch.full((3,), lambda_d, dtype=torch.float64), atol=1e-6)


def _steady_state_error_without_ude() -> torch.Tensor:
    """Equilibrium of the geometric controller at hover under a constant w_f, by hand: the thrust
    vector (a_des . e3) z_des must equal n = g e3 - w_f, with z_des = a_des/|a_des|, so
    a_des = k n with k = |n| / n_z; then e_p = (g e3 - a_des) / Kp (Kp = 0.5)."""
    g = 9.81
    n = torch.tensor([-W_CONST[0], -W_CONST[1], g - W_CONST[2]], dtype=torch.float64)
    a_des = n * (n.norm() / n[2])
    return (torch.tensor([0.0, 0.0, g], dtype=torch.float64) - a_des) / 0.5


@pytest.mark.slow
def test_replanning_with_the_estimate_removes_the_steady_state_error() -> None:
    """Without the UDE the hover settles at the hand-computed offset (within 1e-3 relative after
    15 s: the loop's transient decays like exp(-t/2)); with the UDE feeding the planner the
    offset vanishes (the remaining error decays like exp(-lambda_d t))."""
    plain = _run(None, t_final=15.0)
    offset = plain.x_final[0, 0:3] - plain.x_star[0, -1, 0:3]
    expected = _steady_state_error_without_ude()
    assert (offset - expected).norm() < 1e-3 * expected.norm()
    with_ude = _run(UDE(lambda_d=0.5, mass=MASS), t_final=15.0)
    residual = (with_ude.x_final[0, 0:3] - with_ude.x_star[0, -1, 0:3]).norm()
    assert residual < 2e-2 * expected.norm()
    # the re-planned reference carries w* = [f_hat/m, 0]
    assert torch.allclose(with_ude.w_star[0, :, 0:3], with_ude.f_hat[0] / MASS, atol=1e-15)


def test_initial_state_reproduces_a_given_estimate() -> None:
    ude = UDE(lambda_d=0.7, mass=2.0)
    x = torch.randn(4, 15, dtype=torch.float64)
    f0 = torch.randn(4, 3, dtype=torch.float64)
    assert torch.allclose(ude.estimate(x, ude.initial_state(x, f0)), f0, atol=1e-14)
    assert ude.estimate(x, ude.initial_state(x)).abs().max() == 0.0


def test_state_derivative_closed_form() -> None:
    """xi' = m g_I + R e3 m u_0 + f_hat at a hand-made point (R = Rz(90 deg): R e3 = e3)."""
    ude = UDE(lambda_d=0.5, mass=2.0, gravity=10.0)
    R = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    x = torch.cat((torch.zeros(3), torch.tensor([1.0, 2.0, 3.0]), R.reshape(9))).double()[None]
    xi = torch.tensor([[0.0, 1.0, 2.0]], dtype=torch.float64)
    u = torch.tensor([[11.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    f_hat = 0.5 * (2.0 * torch.tensor([1.0, 2.0, 3.0]) - xi[0])
    expected = torch.tensor([0.0, 0.0, -20.0 + 22.0]) + f_hat
    assert torch.allclose(ude.state_derivative(x, u, xi)[0], expected.double(), atol=1e-14)


@pytest.mark.parametrize("kwargs", [{"lambda_d": 0.0}, {"lambda_d": -1.0}, {"mass": math.inf},
                                    {"gravity": float("nan")}])
def test_bad_parameters_raise(kwargs) -> None:
    with pytest.raises(InputError):
        UDE(**kwargs)

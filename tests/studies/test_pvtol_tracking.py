"""The planar quadrotor's tracking study (`studies.pvtol_tracking`) against independent
computations: the reference's time derivative by autograd against the plant's field, the
simulator's closed-form field against `PVTOL.xdot`, its group RK4 against an adaptive solver of
the peer's Euclidean angle model, the zero-order hold's first-order error, and the plug-in's
output rendered by the report. (That the embedded model and the Euclidean angle model have the
same trajectories is `test_trajectories_agree_with_the_euclidean_angle_model` in
tests/rccm_verify/test_pvtol.py.)
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from certify.plugins import case_study_for
from certify.report.figures import make_figures
from certify.report.render import render_documents
from rccm_verify.errors import InputError
from rccm_verify.lie import so2
from rccm_verify.systems.pvtol.domain import chart_coordinates, default_domain
from rccm_verify.systems.pvtol.dynamics import PVTOL
from studies.pvtol_tracking.case_study import run_tracking_study
from studies.pvtol_tracking.reference import Manoeuvre
from studies.pvtol_tracking.simulation import (PlanarField, SinusoidalDisturbance, from_state,
                                               rk4_step, simulate, to_state)
from tests.certify.report_fixtures import make_certificate
from tests.certify.test_every_system import example_checkpoint
from tests.rccm_verify.test_pvtol import peer_B, peer_Bw, peer_f

f64 = torch.float64
# float64 rounding of the closed-form reference: entries of size ~10 through a few dozen
# operations; 1e-11 is ~100 ulp of the largest entry
ROUNDING = 1e-11


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pvtol_ckpts")
    return example_checkpoint("pvtol", folder)[1], example_checkpoint("pvtol", folder, seed=1)[1]


def test_reference_is_dynamically_feasible_and_starts_at_the_benchmark_hover():
    system, man = PVTOL(), Manoeuvre()
    times = torch.linspace(0.0, 10.0, 41, dtype=f64)
    ref = man(times)
    jac = torch.stack([torch.autograd.functional.jacobian(
        lambda s: man(s.reshape(1)).x_star[0], t.reshape(())) for t in times])  # (T, 9)
    field = system.xdot(ref.x_star, ref.u_star, torch.zeros(41, 1, dtype=f64))
    torch.testing.assert_close(jac, field, rtol=0, atol=ROUNDING)
    assert float(jac[:, 8].abs().max()) > 0.01  # the attitude really turns
    bench = system.benchmark(default_domain())
    torch.testing.assert_close(ref.x_star[0], torch.from_numpy(bench.x0_star), rtol=0,
                               atol=ROUNDING)
    torch.testing.assert_close(chart_coordinates(ref.x_star), ref.chart, rtol=0, atol=ROUNDING)


def test_reference_stays_in_the_peers_reference_and_input_boxes():
    domain = default_domain()
    # periods pi / omega = 10 s and 5 s: [0, 10] is a whole period of the path
    t = torch.linspace(0.0, 10.0, 2001, dtype=f64)
    zero_w = torch.zeros(t.numel(), 1, dtype=f64)
    ref = Manoeuvre()(t)
    assert bool(domain.contains(ref.x_star, ref.x_star, ref.u_star, zero_w, tol=0.0).all())
    fast = Manoeuvre(amplitude=(8.0, 1.0))(t)  # twice as far in the same time: v_x > 2 m/s
    assert not bool(domain.contains(fast.x_star, fast.x_star, fast.u_star, zero_w).all())


def test_the_simulators_field_is_the_plants():
    system = PVTOL()
    gen = torch.Generator().manual_seed(3)
    theta = torch.rand(30, 6, generator=gen, dtype=f64) * 4.0 - 2.0
    x = PVTOL().chart_to_state(theta)
    u = torch.rand(30, 2, generator=gen, dtype=f64) * 4.0
    w = torch.rand(30, 1, generator=gen, dtype=f64) * 2.0 - 1.0
    xd = system.xdot(x, u, w)
    e, rot = from_state(x.numpy())
    got = PlanarField.of(system.params)(e, rot, u.numpy(), w[:, 0].numpy())
    np.testing.assert_allclose(got, xd[:, [0, 1, 2, 3, 8]].numpy(), rtol=0, atol=1e-12)
    R = x[:, 4:8].reshape(-1, 2, 2)
    omega = so2.vee(R.transpose(-1, -2) @ xd[:, 4:8].reshape(-1, 2, 2))
    np.testing.assert_allclose(e[:, 4], omega.numpy(), rtol=0, atol=1e-12)  # theta' = phi_dot
    # the round trip through the angle atan2(R10 - R01, R00 + R11) costs an ulp or two
    np.testing.assert_allclose(to_state(e, rot), x.numpy(), rtol=0, atol=1e-15)


def _inputs(t: float) -> tuple[np.ndarray, float]:
    hover = 0.486 * 9.81 / 2
    return np.array([hover + 0.3 * math.sin(2 * t), hover + 0.3 * math.sin(2 * t + 0.05)]), \
        0.8 * math.cos(3 * t)


def _group_rk4(x0: np.ndarray, dt: float, t_final: float) -> np.ndarray:
    field = PlanarField.of(PVTOL().params)
    e, rot = from_state(x0[None])
    for k in range(round(t_final / dt)):
        def inputs(s: float):
            u, w = _inputs(s)
            return u[None], np.array([w])
        e, rot = rk4_step(field, e, rot, k * dt, dt, inputs)
    return to_state(e, rot)[0]


@pytest.mark.parametrize("phi0", [0.0, -2.5])
def test_group_rk4_matches_the_euclidean_angle_model(phi0: float):
    s0 = np.array([-3.0, 1.0, phi0, 0.5, -0.4, 1.5])  # peer order (p, phi, v, phi_dot)
    T = 2.0
    def peer(t: float, s: np.ndarray) -> np.ndarray:
        u, w = _inputs(t)
        return peer_f(s) + peer_B() @ u + peer_Bw(s)[:, 0] * w

    path = solve_ivp(peer, (0.0, T), s0, method="DOP853", rtol=1e-13, atol=1e-13,
                     t_eval=np.linspace(0.0, T, 201)).y
    exact = path[:, -1]
    x0 = PVTOL().chart_to_state(torch.from_numpy(s0)[None])[0].numpy()
    errors = []
    for dt in (0.02, 0.01):
        x = _group_rk4(x0, dt, T)
        assert abs(float(np.sum(x[[4, 6]] ** 2)) - 1.0) < 1e-15  # R on SO(2) to rounding
        s = PVTOL().state_to_chart(torch.from_numpy(x)[None])[0].numpy()
        d = s - exact
        d[2] = np.remainder(d[2] + math.pi, 2 * math.pi) - math.pi  # phi vs atan2(R10, R00)
        errors.append(np.abs(d).max())
    # the attitude moves by more than 2 rad and stays in |phi| < pi
    assert abs(exact[2] - phi0) > 2.0 and np.abs(path[2]).max() < math.pi
    # RK4 is fourth order: halving dt divides the error by ~16 (and it is small)
    assert errors[1] < 1e-6 and 10.0 < errors[0] / errors[1] < 22.0


def test_reference_is_reproduced_by_integration_and_the_hold_is_first_order():
    """From `x*(0)` without disturbance: fed `u*(t)` at every RK stage the plant follows x*
    to RK4's fourth-order error; fed `u* (t_k)` held over each step (`simulate` with the
    feed-forward controller `u = u*`) to the hold's first-order error."""
    man, field = Manoeuvre(), PlanarField.of(PVTOL().params)
    staged, held = [], []
    for dt in (0.02, 0.01):
        steps = round(1.0 / dt)
        ref = man(torch.arange(steps + 1, dtype=f64) * dt)
        e, rot = from_state(ref.x_star[:1].numpy())
        for k in range(steps):
            e, rot = rk4_step(field, e, rot, k * dt, dt, lambda s: (
                man(torch.tensor([s], dtype=f64)).u_star.numpy(), np.zeros(1)))
        staged.append(np.abs(to_state(e, rot)[0] - ref.x_star[-1].numpy()).max())
        run = simulate(field, lambda x, xs, us: us, ref.x_star, ref.u_star,
                       ref.x_star[0].numpy(), dt, lambda s: 0.0)
        held.append(np.abs(run.x[0] - run.x_star).max())
    assert staged[1] < 1e-8 and 10.0 < staged[0] / staged[1] < 22.0
    assert 1.7 < held[0] / held[1] < 2.3


def test_study_summary_is_that_of_its_deviations_and_tube(checkpoints):
    rccm, ccm = checkpoints
    alpha, lam, beta, dt = 0.8, 0.5, 3.0, 0.01
    study = run_tracking_study(rccm, ccm, alpha=alpha, lam=lam, beta=beta, t_final=2.0)
    assert set(study.runs) == {"rccm", "ccm"} and study.t.shape == (200,)
    wbar = 1.0  # the peer's w box [-1, 1]
    bound = np.sqrt(alpha**2 * wbar**2 + beta * np.exp(-2 * lam * study.t))
    np.testing.assert_allclose(study.bound, bound, rtol=1e-15)
    for name, s in study.summaries.items():
        dev, inside = study.devs[name], study.in_domain[name]
        assert dev[0] == pytest.approx(math.sqrt(6.0), abs=1e-12)  # the error box's corner
        assert (s.max_dev, s.final_dev) == (dev.max(), dev[-1])
        assert s.time_outside_domain_s == pytest.approx(dt * np.sum(~inside))
        assert s.time_in_tube_s == pytest.approx(dt * np.sum(dev <= alpha * wbar))
        assert s.under_bound == bool(np.all(dev <= bound))
        assert s.max_dev_after_7s is None and s.max_dev_after_3s is None
    prov = study.provenance
    assert prov["start"] == "benchmark" and prov["reference_in_domain"]
    assert prov["rotation_drift"] < 1e-14
    w = study.runs["rccm"].w[0]
    assert np.abs(w).max() == pytest.approx(1.0, abs=1e-3) and np.abs(w).max() <= 1.0


def test_study_refuses_bad_input(checkpoints, tmp_path):
    with pytest.raises(InputError, match="t_final"):
        run_tracking_study(checkpoints[0], t_final=0.015)
    with pytest.raises(InputError, match="alpha"):
        run_tracking_study(checkpoints[0], alpha=-1.0)
    with pytest.raises(InputError, match="pvtol checkpoint"):
        run_tracking_study(example_checkpoint("linear", tmp_path)[1])
    with pytest.raises(InputError, match="w box"):
        SinusoidalDisturbance.of_box(SimpleNamespace(low=(0.0, 0.0), high=(1.0, 1.0)))


def test_plugin_is_registered_and_the_report_renders_its_output(checkpoints):
    rccm = checkpoints[0]
    plugin = case_study_for("pvtol")
    assert plugin is not None
    bench = rccm.system.benchmark(rccm.domain)
    # the tube's gain, not the closed form's, goes with the tube's offset
    tube = {"alpha": 0.9, "lambda": 0.4,
            "default": {"beta": 0.7, "x0": bench.x0.tolist(), "x0star": bench.x0_star.tolist()}}
    result = SimpleNamespace(ckpt=rccm, domain=rccm.domain, tube=tube,
                             gain=SimpleNamespace(closed=SimpleNamespace(alpha_star=2.0), lam=0.1))
    summary, arrays = plugin.run(result, None)
    assert set(summary["cases"]) == {"rccm"} and summary["beta"] == 0.7
    assert (summary["alpha_star"], summary["lambda"]) == (0.9, 0.4)
    t = arrays["sim_t"]
    assert t.shape == (1000,) and arrays["sim_rccm_dev"].shape == t.shape  # 10 s at 100 Hz
    np.testing.assert_allclose(arrays["sim_bound"], np.sqrt(0.81 + 0.7 * np.exp(-0.8 * t)))
    data, base = make_certificate()
    data["simulation"] = summary
    arrays = {**{k: v for k, v in base.items() if not k.startswith("sim_")}, **arrays}
    figures = {f.name: f for f in make_figures(data, arrays)}
    assert figures["simulation"].png is not None, figures["simulation"].note
    markdown, html = render_documents(data, list(figures.values()))
    row = next(line for line in markdown.splitlines() if line.startswith("| rccm |"))
    assert "n/a" not in row.split("|")[2] and "rccm" in html
    # a tube of another start gives no offset: the radius only
    result.tube = {"default": {"beta": 0.7, "x0": (bench.x0 + 1).tolist(),
                               "x0star": bench.x0_star.tolist()}}
    summary, arrays = plugin.run(result, None)
    assert summary["beta"] is None and "sim_bound" not in arrays
    assert (summary["alpha_star"], summary["lambda"]) == (2.0, 0.1)  # no tube gain: closed form
    assert arrays["sim_radius"] == pytest.approx(2.0)

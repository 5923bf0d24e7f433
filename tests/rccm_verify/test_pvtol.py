"""Physics of the planar quadrotor (`rccm_verify.systems.pvtol.dynamics`) against independent
computations: the published peer's equations in its Euclidean chart `(p_x, p_z, phi, v_x, v_z,
phi_dot)` (written out below from its description, not from the module), central differences,
and trajectories of both models integrated by RK4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rccm_verify.conditions.terms import system_terms
from rccm_verify.lie import so2
from rccm_verify.systems.base import SystemParamsError, StateError, make_system
from rccm_verify.systems.pvtol.domain import chart_coordinates, states_from_chart
from rccm_verify.systems.pvtol.dynamics import PVTOL, PVTOLParams

f64 = torch.float64
M, J, G, L = 0.486, 0.00383, 9.81, 0.25  # the peer's parameters
PEER_OF_CHART = [0, 1, 3, 4, 2, 5]  # chart (p, v, phi, rate) entry k is peer entry PEER_OF_CHART[k]


def peer_f(s: np.ndarray) -> np.ndarray:
    """The peer's drift at `s = (p_x, p_z, phi, v_x, v_z, phi_dot)`."""
    _, _, phi, vx, vz, w = s
    c, sn = math.cos(phi), math.sin(phi)
    return np.array([vx * c - vz * sn, vx * sn + vz * c, w, vz * w - G * sn, -vx * w - G * c, 0.0])


def peer_B() -> np.ndarray:
    B = np.zeros((6, 2))
    B[4, :] = 1.0 / M
    B[5, 0], B[5, 1] = L / J, -L / J
    return B


def peer_Bw(s: np.ndarray) -> np.ndarray:
    return np.array([[0.0], [0.0], [0.0], [math.cos(s[2])], [-math.sin(s[2])], [0.0]])


def _peer_to_chart(s: np.ndarray) -> np.ndarray:
    return s[..., PEER_OF_CHART]


def _chart_to_peer(c: np.ndarray) -> np.ndarray:
    out = np.empty_like(c)
    out[..., PEER_OF_CHART] = c
    return out


@pytest.fixture
def system() -> PVTOL:
    return PVTOL()


def _states(n: int = 40, seed: int = 0) -> torch.Tensor:
    """Random states on the manifold, angles over the whole circle."""
    gen = torch.Generator().manual_seed(seed)
    theta = torch.rand(n, 6, generator=gen, dtype=f64) * 4.0 - 2.0
    theta[:, 4] = (torch.rand(n, generator=gen, dtype=f64) * 2.0 - 1.0) * math.pi
    return states_from_chart(theta)


def test_fields_in_the_chart_are_the_peers(system: PVTOL) -> None:
    x = _states()
    P_ST = system.P_S(x).transpose(1, 2)
    chart = chart_coordinates(x).numpy()
    f_int, B_int, Bw_int = P_ST @ system.f(x)[..., None], P_ST @ system.B(x), P_ST @ system.B_w(x)
    for k in range(x.shape[0]):
        s = _chart_to_peer(chart[k])
        np.testing.assert_allclose(_chart_to_peer(f_int[k, :, 0].numpy()), peer_f(s), atol=1e-12)
        np.testing.assert_allclose(B_int[k].numpy()[np.argsort(PEER_OF_CHART)], peer_B(),
                                   atol=1e-12)
        np.testing.assert_allclose(Bw_int[k].numpy()[np.argsort(PEER_OF_CHART)], peer_Bw(s),
                                   atol=1e-12)


def test_fields_are_tangent_and_factor_through_S(system: PVTOL) -> None:
    x = _states()
    S, P_ST = system.S(x), system.P_S(x).transpose(1, 2)
    torch.testing.assert_close(P_ST @ S, torch.eye(6, dtype=f64).expand(40, 6, 6), rtol=0,
                               atol=1e-15)
    # B = S E and B_w = S E_w exactly: each product is one entry times 1 plus zeros
    torch.testing.assert_close(system.B(x), S @ system.E(x), rtol=0, atol=0)
    torch.testing.assert_close(system.B_w(x), S @ system.E_w(x), rtol=0, atol=0)
    f = system.f(x)[..., None]
    torch.testing.assert_close(S @ (P_ST @ f), f, rtol=0, atol=1e-13)  # f in the range of S
    # the constraint's derivative along every field and basis vector vanishes (tangency)
    for field in (system.f, lambda y: system.S(y)[..., 4]):
        _, dh = torch.func.jvp(system.h, (x,), (field(x),))
        assert float(dh.abs().max()) <= 1e-14
    E, Ep = system.E(x), system.E_perp(x)
    torch.testing.assert_close(Ep.transpose(1, 2) @ E, torch.zeros(40, 4, 2, dtype=f64),
                               rtol=0, atol=0)
    torch.testing.assert_close(Ep.transpose(1, 2) @ Ep, torch.eye(4, dtype=f64).expand(40, 4, 4),
                               rtol=0, atol=0)


def _central_jacobian(fn, x: torch.Tensor, h: float) -> torch.Tensor:
    """`d fn / dx (B, *out, n)` by central differences, one coordinate at a time."""
    cols = []
    for j in range(x.shape[1]):
        d = torch.zeros_like(x)
        d[:, j] = h
        cols.append((fn(x + d) - fn(x - d)) / (2.0 * h))
    return torch.stack(cols, -1)


def test_field_jacobians_match_central_differences(system: PVTOL) -> None:
    x = _states(20)
    terms = system_terms(system, x, robust=True, full_jacobian=True)  # the path lmi uses
    fields = lambda y: torch.cat((system.f(y)[:, None], system.B(y).transpose(1, 2),  # noqa: E731
                                  system.B_w(y).transpose(1, 2)), 1)
    torch.testing.assert_close(terms.fields, fields(x), rtol=0, atol=0)
    # Every field is a polynomial of degree <= 2 in x, so the central difference has no
    # truncation error; rounding is about eps |v| / h = 2.2e-16 * 30 / 1e-5 < 1e-9.
    fd = _central_jacobian(fields, x, 1e-5)
    torch.testing.assert_close(terms.field_jac, fd, rtol=0, atol=1e-8)


def test_output_jacobian_matches_central_differences(system: PVTOL) -> None:
    x = _states(20)
    u = torch.zeros(20, 2, dtype=f64)
    # g is smooth near the manifold (atan2 away from its branch cut is not hit: the angle of
    # x + h e_j moves by O(h) only); truncation O(h^2) = 1e-10, rounding eps / h = 2e-11.
    fd = _central_jacobian(lambda y: system.g(y, u), x, 1e-5)
    wrapped = torch.remainder(fd + math.pi / 1e-5, 2 * math.pi / 1e-5) - math.pi / 1e-5
    torch.testing.assert_close(system.C(x, u), wrapped, rtol=0, atol=1e-8)
    torch.testing.assert_close(system.C(x, u) @ system.S(x), torch.eye(6, dtype=f64).expand(20, 6, 6),
                               rtol=0, atol=1e-14)  # the peer's C = I6 in the chart
    pos = PVTOL(PVTOLParams(output="position"))
    assert pos.l == 2 and pos.g(x, u).shape == (20, 2)
    torch.testing.assert_close(pos.C(x, u) @ pos.S(x), torch.eye(6, dtype=f64)[:2].expand(20, 2, 6))
    assert float(system.D(x, u).abs().max()) == 0.0


def test_eps_is_the_peers_chart_difference(system: PVTOL) -> None:
    gen = torch.Generator().manual_seed(3)
    ref = torch.rand(30, 6, generator=gen, dtype=f64) * 2.0 - 1.0
    err = torch.rand(30, 6, generator=gen, dtype=f64) * 2.0 - 1.0
    err[:, 4] *= 3.0  # angle errors up to 3 rad, both signs
    got = system.eps(states_from_chart(ref + err), states_from_chart(ref))
    torch.testing.assert_close(got, err, rtol=0, atol=1e-12)
    x = _states(5)
    assert float(system.eps(x, x).abs().max()) == 0.0


def _rk4(fn, y0: np.ndarray, dt: float, steps: int) -> np.ndarray:
    ys, y = [y0], y0
    for i in range(steps):
        t = i * dt
        k1 = fn(t, y)
        k2 = fn(t + dt / 2, y + dt / 2 * k1)
        k3 = fn(t + dt / 2, y + dt / 2 * k2)
        k4 = fn(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ys.append(y)
    return np.stack(ys)


def _inputs(t: float) -> tuple[np.ndarray, float]:
    hover = M * G / 2
    return np.array([hover + 0.3 * math.sin(2 * t), hover + 0.3 * math.sin(2 * t + 0.004)]), \
        0.8 * math.cos(3 * t)


def _peer_rhs(t: float, s: np.ndarray) -> np.ndarray:
    u, w = _inputs(t)
    return peer_f(s) + peer_B() @ u + peer_Bw(s)[:, 0] * w


def _ours_rhs(system: PVTOL):
    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        u, w = _inputs(t)
        x = torch.from_numpy(y)[None]
        return system.xdot(x, torch.from_numpy(u)[None], torch.tensor([[w]], dtype=f64))[0].numpy()
    return rhs


@pytest.mark.parametrize("phi0", [0.0, 0.9, -2.0, 3.0])
def test_trajectories_agree_with_the_euclidean_angle_model(system: PVTOL, phi0: float) -> None:
    s0 = np.array([-3.0, 1.0, phi0, 0.5, -0.4, 1.5])
    x0 = states_from_chart(torch.from_numpy(_peer_to_chart(s0))[None])[0].numpy()
    T = 2.0
    runs = {}
    for dt in (0.01, 0.005):
        steps = round(T / dt)
        peer = _rk4(_peer_rhs, s0, dt, steps)[::steps // 20]
        ours = _rk4(_ours_rhs(system), x0, dt, steps)[::steps // 20]
        runs[dt] = (peer, chart_coordinates(torch.from_numpy(ours)).numpy())
    (peer, ours), (peer2, ours2) = runs[0.01], runs[0.005]
    wrap = lambda a: np.remainder(a + math.pi, 2 * math.pi) - math.pi  # noqa: E731
    diff = _peer_to_chart(peer) - ours
    diff[:, 4] = wrap(diff[:, 4])
    # RK4's global error is O(dt^4); Richardson's estimate of each run's error at dt is
    # |y_dt - y_dt/2| * 16/15. The exact solutions agree, so the two runs differ by at most the
    # sum of their errors; a factor 2 covers the estimate's own higher-order error.
    est_peer = np.abs(peer - peer2).max() * 16 / 15
    d_ours = ours - ours2
    d_ours[:, 4] = wrap(d_ours[:, 4])
    est_ours = np.abs(d_ours).max() * 16 / 15
    assert est_peer < 1e-6 and est_ours < 1e-6
    assert np.abs(diff).max() <= 2.0 * (est_peer + est_ours) + 1e-12
    assert np.abs(peer[-1, 2] - phi0) > 0.1  # the attitude moved: a real test of the rotation


def test_hover_is_a_fixed_point_and_the_hook_respects_the_domain(system: PVTOL) -> None:
    from rccm_verify.systems.pvtol.domain import default_domain

    x, u = system.equilibrium(default_domain())
    xdot = system.xdot(x[None], u[None], torch.zeros(1, 1, dtype=f64))
    assert float(xdot.abs().max()) <= 1e-15
    assert float(u.sum()) == pytest.approx(M * G, abs=1e-12)
    far = default_domain().__class__(**{**default_domain().boxes(),
                                        "u_star": default_domain().u_star.__class__((0.0, 0.0), (1.0, 1.0))})
    assert system.equilibrium(far) is None


def test_manifold_checks_projection_and_params(system: PVTOL) -> None:
    x = _states(6)
    assert float(system.h(x).abs().max()) <= 1e-15
    system.check_state(x)
    bad = x.clone()
    bad[2, 4:8] = torch.tensor([1.0, 0.0, 0.0, -1.0], dtype=f64)  # a reflection
    with pytest.raises(StateError, match="rows 2"):
        system.check_state(bad)
    noisy = x.clone()
    noisy[:, 4:8] *= 1.1
    torch.testing.assert_close(system.project(noisy), x, rtol=0, atol=1e-14)
    assert make_system("pvtol", system.params_dict()).params == system.params
    with pytest.raises(SystemParamsError, match="PVTOLParams.mass"):
        make_system("pvtol", {"mass": -1.0})
    with pytest.raises(SystemParamsError, match="PVTOLParams.output"):
        make_system("pvtol", {"output": "all"})
    with pytest.raises(SystemParamsError, match="unknown pvtol parameter 'l'"):
        make_system("pvtol", {"l": 0.25})
    assert so2.is_rotation(x[:, 4:8].reshape(6, 2, 2)).all()


def test_closed_form_P_S_is_the_generic_solve_and_training_blocks_agree(system: PVTOL) -> None:
    from rccm_verify.conditions.lmi import assemble
    from rccm_verify.networks import Controller, DualMetric, MLPSpec
    from rccm_verify.systems.base import ControlAffineSystem
    from rccm_verify.systems.pvtol.domain import default_domain

    x = _states(10)
    torch.testing.assert_close(system.P_S(x), ControlAffineSystem.P_S(system, x), rtol=0,
                               atol=1e-15)
    torch.manual_seed(0)
    idx = (2, 4, 6)
    metric = DualMetric(MLPSpec(idx, (8,), 6, 6), q=6, m_up=10.0).double()
    ctrl = Controller(MLPSpec(idx, (8,), 2, 12, paired=True),
                      MLPSpec(idx, (8,), 12, 6, paired=True), system).double()
    s = default_domain().sample(10, torch.Generator().manual_seed(1))
    full, tangent = (assemble(system, metric, ctrl, *s, lam=0.5, alpha=1.0, mu=0.5,
                              full_jacobian=fj) for fj in (True, False))
    # the training mode restricts A and K to tangent vectors and leaves every block unchanged;
    # the two routes sum in other orders: float64 round-off on entries up to ~1e3, far below 1e-10
    for name in ("Ccm", "R1", "R2", "C1", "C3", "Ccal", "Acal"):
        torch.testing.assert_close(getattr(tangent, name), getattr(full, name), rtol=1e-10,
                                   atol=1e-10)
    S = system.S(s.x)
    torch.testing.assert_close(tangent.A @ S, full.A @ S, rtol=1e-10, atol=1e-10)

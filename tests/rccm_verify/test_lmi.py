"""RCCM assembly against independent computations.

- closed forms on a linear system with an affine metric and a linear controller (numpy);
- every derivative against central finite differences along curves that stay on the quadrotor's
  manifold (`R exp(t omega)` for the rotation);
- E_perp^T (dual contraction) E_perp == C1 + sum u_i C2_i + sum w_j C3_j;
- congruence and equal inertia of the primal and dual forms;
- the exact transformation of every block between `tangent_scale` conventions;
- gradients into network parameters (finite difference on one parameter, float32 vs float64).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rccm_verify.errors import InputError
from rccm_verify.systems.linear import LinearSystem
from rccm_verify.conditions.lmi import (
    RCCMBlocks,
    _metric_directions,
    assemble,
    assemble_chunks,
    c1_block,
    system_terms,
)
from rccm_verify.networks import Controller, DualMetric, MLPSpec
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, QuadrotorParams, state_from
from rccm_verify.lie.so3 import exp, vee
from rccm_verify.conditions.terms import _jvp_field_terms

LAM, ALPHA, MU = 0.7, 3.0, 1.5
# Closed forms: O(1) data, a 4x4 inverse and a few products in float64; 1e-11 leaves ~1e4 ulp
# for the conditioning of W (cond < 20 here).
TOL_CLOSED = 1e-11
# Central differences with h = 1e-5 in float64: truncation h^2 |f'''| / 6 ~ 1e-10 * |f'''| and
# rounding eps |f| / h ~ 1e-11 |f|, with |f|, |f'''| = O(10) for these small tanh networks.
FD_H, FD_TOL = 1e-5, 1e-7
# Identities that hold exactly in exact arithmetic (same quantities combined two ways).
TOL_IDENTITY = 1e-12
BLOCK_NAMES = tuple(RCCMBlocks.__dataclass_fields__)


# --------------------------------------------------------------------------------------------
# Linear system: closed forms
# --------------------------------------------------------------------------------------------
class AffineMetric(torch.nn.Module):
    """`W(x) = W0 + sum_k x_k W_k` with symmetric `W_k`; PD near the origin."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        super().__init__()
        G = rng.normal(size=(n, n))
        self.W0 = torch.tensor(G @ G.T + n * np.eye(n))
        Wk = 0.1 * rng.normal(size=(n, n, n))
        self.Wk = torch.tensor(Wk + Wk.transpose(0, 2, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.W0 + torch.einsum("bk,kij->bij", x, self.Wk)


def _linear_case(seed: int = 1, batch: int = 6):
    rng = np.random.default_rng(seed)
    n, m, p, l = 4, 2, 1, 3  # noqa: E741
    mats = {"A": rng.normal(size=(n, n)), "B": rng.normal(size=(n, m)),
            "Bw": rng.normal(size=(n, p)), "C": rng.normal(size=(l, n)),
            "D": rng.normal(size=(l, m))}
    K0 = torch.tensor(rng.normal(size=(m, n)))
    metric = AffineMetric(n, rng)

    def controller(x, x_star, u_star):
        return (x - x_star) @ K0.T + u_star

    x = 0.3 * torch.tensor(rng.normal(size=(batch, n)))
    pts = (x, 0.3 * torch.tensor(rng.normal(size=(batch, n))),
           torch.tensor(rng.normal(size=(batch, m))), torch.tensor(rng.normal(size=(batch, p))))
    return LinearSystem(**mats), mats, K0.numpy(), metric, controller, pts


def _closed_forms(mats, K0, metric, pts, robust: bool) -> dict[str, np.ndarray]:
    """Every block for one point set, computed per point in numpy from the definitions."""
    A, Bm, Bw, C, D = (mats[k] for k in ("A", "B", "Bw", "C", "D"))
    if not robust:
        Bw = np.zeros_like(Bw)
    W0, Wk = metric.W0.numpy(), metric.Wk.numpy()
    x, xs, us, w = (t.numpy() for t in pts)
    n, m = Bm.shape
    p = Bw.shape[1]
    Ep = np.linalg.svd(Bm)[0][:, m:]
    out: dict[str, list] = {}
    for b in range(x.shape[0]):
        u = K0 @ (x[b] - xs[b]) + us[b]
        xdot = A @ x[b] + Bm @ u + Bw @ w[b]
        W = W0 + np.einsum("k,kij->ij", x[b], Wk)
        dW = lambda v: np.einsum("k,kij->ij", v, Wk)  # noqa: E731  (W is affine)
        Wdot = dW(xdot)
        Mi = np.linalg.inv(W)
        Mdot = -Mi @ Wdot @ Mi
        Acal, Ccal = A + Bm @ K0, C + D @ K0
        Ccm = Mdot + Acal.T @ Mi + Mi @ Acal + 2 * LAM * Mi
        R1 = np.block([[Ccm, Mi @ Bw], [Bw.T @ Mi, -MU * np.eye(p)]])
        R2 = np.block([[2 * LAM * Mi - Ccal.T @ Ccal / ALPHA, np.zeros((n, p))],
                       [np.zeros((p, n)), (ALPHA - MU) * np.eye(p)]])
        dual = -Wdot + Acal @ W + W @ Acal.T + 2 * LAM * W
        # For the constant fields b_i, b_wj the Jacobian and d P_S vanish, so S_v = 0.
        C1 = Ep.T @ (-dW(A @ x[b]) + A @ W + W @ A.T + 2 * LAM * W) @ Ep
        C2 = np.stack([-Ep.T @ dW(Bm[:, i]) @ Ep for i in range(m)])
        C3 = np.stack([-Ep.T @ dW(Bw[:, j]) @ Ep for j in range(p)])
        values = dict(W=W, M=Mi, Wdot=Wdot, Mdot=Mdot, A=A, K=K0, u=u, xdot=xdot, Acal=Acal,
                      Ccal=Ccal, Ccm=Ccm, R1=R1, R2=R2, dual_ccm=dual,
                      dual_R1=np.block([[dual, Bw], [Bw.T, -MU * np.eye(p)]]),
                      C1=C1, C2=C2, C3=C3, E_w=Bw)
        for k, v in values.items():
            out.setdefault(k, []).append(v)
    return {k: np.stack(v) for k, v in out.items()}


@pytest.mark.parametrize("robust", [True, False])
def test_linear_system_matches_closed_forms(robust: bool) -> None:
    system, mats, K0, metric, controller, pts = _linear_case()
    blocks = assemble(system, metric, controller, *pts, LAM, ALPHA, MU, robust=robust)
    expected = _closed_forms(mats, K0, metric, pts, robust)
    assert set(expected) == set(BLOCK_NAMES)
    for name in BLOCK_NAMES:
        got = getattr(blocks, name).numpy()
        assert got.shape == expected[name].shape, name
        scale = max(1.0, np.abs(expected[name]).max())
        assert np.abs(got - expected[name]).max() <= TOL_CLOSED * scale, name


# --------------------------------------------------------------------------------------------
# Quadrotor: random networks and points
# --------------------------------------------------------------------------------------------
def _quad_nets(system: Quadrotor, hidden=(16, 16), seed: int = 0, metric_inputs=tuple(range(15))):
    """Small random networks; by default both read the whole state, so every direction matters."""
    torch.manual_seed(seed)
    everything = tuple(range(15))
    metric = DualMetric(MLPSpec(metric_inputs, hidden, 9, 9), system.q, m_up=5.0)
    k1 = MLPSpec(everything, hidden, 4, 6, paired=True)
    k2 = MLPSpec(everything, hidden, 6, 9, paired=True)
    return metric.double(), Controller(k1, k2, system).double()


def _quad_points(batch: int, seed: int = 3, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=dtype)  # noqa: E731
    x = state_from(r(batch, 3), r(batch, 3), exp(r(batch, 3)))
    x_star = state_from(r(batch, 3), r(batch, 3), exp(r(batch, 3)))
    return x, x_star, torch.cat([9.81 + r(batch, 1), r(batch, 3)], 1), r(batch, 6)


def _curve(x: torch.Tensor, v: torch.Tensor, t: float) -> torch.Tensor:
    """A curve through `x` with velocity `v` (tangent) at t = 0 that stays on R^6 x SO(3)."""
    R = x[:, 6:].reshape(-1, 3, 3)
    omega = vee(R.transpose(1, 2) @ v[:, 6:].reshape(-1, 3, 3))  # v_R = R hat(omega)
    return state_from(x[:, :3] + t * v[:, :3], x[:, 3:6] + t * v[:, 3:6], R @ exp(t * omega))


def _fd(fn, x: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (fn(_curve(x, v, FD_H)) - fn(_curve(x, v, -FD_H))) / (2 * FD_H)


def _close(got: torch.Tensor, ref: torch.Tensor, tol: float) -> bool:
    got, ref = got.detach(), ref.detach()
    scale = max(1.0, float(ref.abs().max()))
    return bool(torch.isfinite(got).all()) and float((got - ref).abs().max()) <= tol * scale


@pytest.fixture(scope="module")
def quad():
    system = Quadrotor()
    metric, controller = _quad_nets(system)
    return system, metric, controller, _quad_points(5)


def test_quadrotor_curve_is_tangent_to_the_fields(quad) -> None:
    """The test's curve has the requested velocity (so the differences below mean something)."""
    system, _, _, (x, *_) = quad
    v = system.B(x)[:, :, 2]
    assert _close(_fd(lambda y: y, x, v), v, FD_TOL)
    assert float(system.h(_curve(x, v, 0.3)).abs().max()) < 1e-13


def test_field_terms_match_finite_differences(quad) -> None:
    """S_v = (d_v P_S^T + P_S^T dv/dx) S from differences of P_S^T along v and of v along S e_k."""
    system, _, _, (x, *_) = quad
    terms = system_terms(system, x)
    tangent = system_terms(system, x, full_jacobian=False)  # along the columns of S only
    fields = torch.cat([system.f(x)[:, :, None], system.B(x), system.B_w(x)], 2)
    S, PST = system.S(x), system.P_S(x).transpose(1, 2)
    for k in range(fields.shape[2]):
        def field(y: torch.Tensor, k: int = k) -> torch.Tensor:
            return torch.cat([system.f(y)[:, :, None], system.B(y), system.B_w(y)], 2)[:, :, k]

        dPST = _fd(lambda y: system.P_S(y).transpose(1, 2), x, fields[:, :, k])
        JS = torch.stack([_fd(field, x, S[:, :, j]) for j in range(system.q)], 2)
        assert _close(terms.S_fields[:, k], dPST @ S + PST @ JS, FD_TOL), k
        assert _close(terms.field_jac[:, k] @ S, JS, FD_TOL), k
        assert _close(tangent.S_fields[:, k], dPST @ S + PST @ JS, FD_TOL), k
        assert _close(tangent.field_jac[:, k], JS, FD_TOL), k


@pytest.mark.parametrize("scale", ["unit", "paper"])
@pytest.mark.parametrize("robust", [True, False])
@pytest.mark.parametrize("full_jacobian", [True, False])
def test_quadrotor_closed_form_field_terms_equal_forward_mode(scale: str, robust: bool,
                                                             full_jacobian: bool) -> None:
    """Quadrotor.field_terms (what system_terms uses) against the generic jvp path."""
    system = Quadrotor(QuadrotorParams(tangent_scale=scale))
    x = _quad_points(32, seed=21)[0]
    closed = system.field_terms(x, robust, full_jacobian)
    generic = _jvp_field_terms(system, x, robust, full_jacobian)
    F = 1 + system.m + (system.p if robust else 0)
    assert closed.S_fields.shape == (32, F, 9, 9)
    for name, got, ref in zip(closed._fields, closed, generic):
        assert got.shape == ref.shape, name
        assert _close(got, ref, TOL_IDENTITY), name
    # S_v is not trivially zero: b_0 and the rotation fields have non-zero blocks.
    assert float(closed.S_fields[:, 1:].abs().amax()) > 0.5


@pytest.mark.parametrize("robust", [True, False])
@pytest.mark.parametrize("metric_inputs", ["all", "paper"])
def test_quadrotor_blocks_match_finite_differences(quad, robust: bool, metric_inputs: str) -> None:
    """"paper": W reads x[3:15] only, so the metric is differentiated along the 6 columns of S
    that touch v and R (robust, 11 fields) or along the 5 fields (plain), not all 9 columns."""
    system, metric, controller, (x, xs, us, w) = quad
    if metric_inputs == "paper":
        metric = _quad_nets(system, seed=13, metric_inputs=tuple(range(3, 15)))[0]
        dirs, _ = _metric_directions(metric, system_terms(system, x, robust))
        assert dirs.shape[1] == (6 if robust else 5)
    blocks = assemble(system, metric, controller, x, xs, us, w, LAM, ALPHA, MU, robust=robust)
    w_eff = w if robust else torch.zeros_like(w)
    u = controller(x, xs, us)
    xdot = system.xdot(x, u, w_eff)
    S, PST, E = system.S(x), system.P_S(x).transpose(1, 2), system.E(x)
    ctrl = lambda y: controller(y, xs, us)  # noqa: E731
    dyn = lambda y: system.xdot(y, u, w_eff)  # noqa: E731  (u, w frozen: A = d xdot / dx)
    KS = torch.stack([_fd(ctrl, x, S[:, :, j]) for j in range(system.q)], 2)
    AS = torch.stack([_fd(dyn, x, S[:, :, j]) for j in range(system.q)], 2)
    Wdot = _fd(metric, x, xdot)
    Mdot = _fd(lambda y: torch.linalg.inv(metric(y)), x, xdot)
    Acal = _fd(lambda y: system.P_S(y).transpose(1, 2), x, xdot) @ S + PST @ AS + E @ KS
    checks = {"u": (blocks.u, u), "xdot": (blocks.xdot, xdot), "K S": (blocks.K @ S, KS),
              "A S": (blocks.A @ S, AS), "Wdot": (blocks.Wdot, Wdot), "Mdot": (blocks.Mdot, Mdot),
              "Acal": (blocks.Acal, Acal)}
    W = metric(x)
    Ep = system.E_perp(x)
    fields = [system.f] + [lambda y, i=i: system.B(y)[:, :, i] for i in range(system.m)]
    fields += [lambda y, j=j: system.B_w(y)[:, :, j] for j in range(system.p)] if robust else []
    names = ["C1"] + [f"C2_{i}" for i in range(system.m)] + [f"C3_{j}" for j in range(system.p)]
    blocks_c = [blocks.C1] + list(blocks.C2.unbind(1)) + list(blocks.C3.unbind(1))
    for name, field, got in zip(names, fields, blocks_c):
        v = field(x)
        Jv = torch.stack([_fd(field, x, S[:, :, j]) for j in range(system.q)], 2)
        Sv = _fd(lambda y: system.P_S(y).transpose(1, 2), x, v) @ S + PST @ Jv
        inner = -_fd(metric, x, v) + Sv @ W + W @ Sv.transpose(1, 2)
        if name == "C1":
            inner = inner + 2 * LAM * W
        checks[name] = (got, Ep.transpose(1, 2) @ inner @ Ep)
    if not robust:
        checks["C3"] = (blocks.C3, torch.zeros_like(blocks.C3))
    for name, (got, ref) in checks.items():
        assert _close(got, ref, FD_TOL), name


def test_full_jacobians_match_ambient_differences(quad) -> None:
    """A and K are full (B, n, n), (B, m, n) Jacobians: compare along every coordinate axis."""
    system, metric, controller, (x, xs, us, w) = quad
    blocks = assemble(system, metric, controller, x, xs, us, w, LAM, ALPHA, MU)
    eye = torch.eye(system.n)
    diff = lambda fn: torch.stack(  # noqa: E731
        [(fn(x + FD_H * e) - fn(x - FD_H * e)) / (2 * FD_H) for e in eye], 2)
    assert _close(blocks.K, diff(lambda y: controller(y, xs, us)), FD_TOL)
    assert _close(blocks.A, diff(lambda y: system.xdot(y, blocks.u, w)), FD_TOL)


@pytest.mark.parametrize("robust", [True, False])
@pytest.mark.parametrize("generic", [False, True])
def test_tangent_only_jacobian_changes_nothing_but_A_and_K(quad, robust: bool,
                                                          generic: bool) -> None:
    """full_jacobian=False differentiates along S only: A, K become A S P_S^T, K S P_S^T, the
    rest is equal; for the analytic networks and for plain callables (generic derivatives)."""
    system, net_metric, net_controller, pts = quad
    metric, controller = net_metric, net_controller
    if generic:  # plain callables: no forward_and_jvp hook
        metric, controller = (lambda y: net_metric(y)), (lambda *a: net_controller(*a))
    full = assemble(system, metric, controller, *pts, LAM, ALPHA, MU, robust=robust)
    tangent = assemble(system, metric, controller, *pts, LAM, ALPHA, MU, robust=robust,
                       full_jacobian=False)
    x = pts[0]
    SP = system.S(x) @ system.P_S(x).transpose(1, 2)
    for name in ("A", "K"):
        assert _close(getattr(tangent, name), getattr(full, name) @ SP, TOL_IDENTITY), name
        # the normal part really was dropped
        assert not _close(getattr(tangent, name), getattr(full, name), 1e-6), name
    for name in BLOCK_NAMES:
        if name not in ("A", "K"):
            assert _close(getattr(tangent, name), getattr(full, name), TOL_IDENTITY), name


def test_dual_contraction_splits_into_C1_C2_C3(quad) -> None:
    system, metric, controller, (x, xs, us, w) = quad
    b = assemble(system, metric, controller, x, xs, us, w, LAM, ALPHA, MU)
    Ep = system.E_perp(x)
    lhs = Ep.transpose(1, 2) @ b.dual_ccm @ Ep
    rhs = (b.C1 + torch.einsum("bi,bijk->bjk", b.u, b.C2)
           + torch.einsum("bi,bijk->bjk", w, b.C3))
    assert _close(lhs, rhs, TOL_IDENTITY)


def _negatives(X: torch.Tensor) -> torch.Tensor:
    return (torch.linalg.eigvalsh(X) < 0).sum(-1)


def test_primal_and_dual_forms_are_congruent() -> None:
    system = Quadrotor()
    metric, controller = _quad_nets(system, seed=4)
    x, xs, us, w = _quad_points(64, seed=5)
    b = assemble(system, metric, controller, x, xs, us, w, LAM, ALPHA, MU)
    W, eye = b.W, torch.eye(system.p).expand(64, -1, -1)
    T = torch.cat([torch.cat([W, torch.zeros(64, 9, 6)], 2),
                   torch.cat([torch.zeros(64, 6, 9), eye], 2)], 1)
    assert _close(b.dual_ccm, W @ b.Ccm @ W, TOL_IDENTITY)
    assert _close(b.dual_R1, T @ b.R1 @ T, TOL_IDENTITY)
    # Sylvester: congruent forms have the same inertia. Skip points with an eigenvalue too near 0
    # to count reliably (relative 1e-9, far above the 1e-14 rounding of eigvalsh).
    for primal, dual in ((b.Ccm, b.dual_ccm), (b.R1, b.dual_R1)):
        ok = torch.ones(64, dtype=torch.bool)
        for X in (primal, dual):
            ev = torch.linalg.eigvalsh(X)
            ok &= ev.abs().amin(-1) > 1e-9 * ev.abs().amax(-1)
        assert ok.sum() >= 48
        assert torch.equal(_negatives(primal)[ok], _negatives(dual)[ok])
        counts = _negatives(primal)[ok]
        assert counts.min() < counts.max() or 0 < counts.min() < primal.shape[-1]


def test_tangent_scale_conventions_transform_exactly() -> None:
    """unit vs paper with W_unit = D W_paper D, D = diag(I6, sqrt2 I3) (docs/design.md).

    Intrinsic coordinates map by v_unit = D v_paper, so M, Mdot, Ccm, R1, R2 transform by
    congruence with D^-1, the dual forms with D, Acal by similarity, Ccal by D^-1 on the right,
    E_w by D; u, K, A, xdot are state-space quantities and C1, C2, C3 are invariant because
    the rotation rows of E_perp vanish (D E_perp = E_perp).
    """
    unit, paper = Quadrotor(), Quadrotor(QuadrotorParams(tangent_scale="paper"))
    metric_p, controller = _quad_nets(paper, seed=6)
    Dg = torch.diag(torch.tensor([1.0] * 6 + [math.sqrt(2.0)] * 3))
    Di = torch.linalg.inv(Dg)
    metric_u = lambda y: Dg @ metric_p(y) @ Dg  # noqa: E731
    pts = _quad_points(16, seed=7)
    bu = assemble(unit, metric_u, controller, *pts, LAM, ALPHA, MU)
    bp = assemble(paper, metric_p, controller, *pts, LAM, ALPHA, MU)
    I6 = torch.eye(6)
    Dp, Dpi = torch.block_diag(Dg, I6), torch.block_diag(Di, I6)
    expected = {
        "W": Dg @ bp.W @ Dg, "M": Di @ bp.M @ Di, "Wdot": Dg @ bp.Wdot @ Dg,
        "Mdot": Di @ bp.Mdot @ Di, "A": bp.A, "K": bp.K, "u": bp.u, "xdot": bp.xdot,
        "Acal": Dg @ bp.Acal @ Di, "Ccal": bp.Ccal @ Di, "Ccm": Di @ bp.Ccm @ Di,
        "R1": Dpi @ bp.R1 @ Dpi, "R2": Dpi @ bp.R2 @ Dpi, "dual_ccm": Dg @ bp.dual_ccm @ Dg,
        "dual_R1": Dp @ bp.dual_R1 @ Dp, "C1": bp.C1, "C2": bp.C2, "C3": bp.C3,
        "E_w": Dg @ bp.E_w,
    }
    assert set(expected) == set(BLOCK_NAMES)
    for name in BLOCK_NAMES:
        assert _close(getattr(bu, name), expected[name], TOL_IDENTITY), name


# --------------------------------------------------------------------------------------------
# Gradients, dtypes, chunks, reuse and errors
# --------------------------------------------------------------------------------------------
def _functional(blocks: RCCMBlocks, seed: int = 11) -> torch.Tensor:
    """A fixed random linear functional of every block (so every entry matters)."""
    g = torch.Generator().manual_seed(seed)
    total = 0.0
    for name in BLOCK_NAMES:
        t = getattr(blocks, name)
        weights = torch.randn(t.shape, generator=g, dtype=torch.float64).to(t.dtype)
        total = total + (t * weights).sum()
    return total


@pytest.mark.parametrize("full_jacobian", [True, False])
def test_gradients_reach_parameters_and_match_finite_difference(full_jacobian: bool) -> None:
    system = Quadrotor()
    metric, controller = _quad_nets(system, seed=8, metric_inputs=tuple(range(3, 15)))
    pts = _quad_points(6, seed=9)
    alpha = torch.tensor(ALPHA, requires_grad=True)

    def loss() -> torch.Tensor:
        return _functional(assemble(system, metric, controller, *pts, LAM, alpha, MU,
                                    full_jacobian=full_jacobian))

    loss().backward()
    params = [*metric.parameters(), *controller.parameters(), alpha]
    assert all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in params)
    # One entry of each network's first layer: the loss sees it through W, dW, K and u.
    for layer in (metric.theta.layers[0].weight, controller.k2.layers[0].weight):
        grad = float(layer.grad[1, 2])
        with torch.no_grad():
            old = float(layer[1, 2])
            layer[1, 2] = old + 1e-6
            up = float(loss())
            layer[1, 2] = old - 1e-6
            down = float(loss())
            layer[1, 2] = old
        # Central difference, h = 1e-6 on a loss of size O(1e2): error ~1e-12 * |f'''| + 1e-8.
        assert abs((up - down) / 2e-6 - grad) <= 1e-6 * max(1.0, abs(grad))


@pytest.mark.parametrize("full_jacobian", [True, False])
@pytest.mark.parametrize("metric_inputs", ["all", "paper"])
def test_analytic_network_derivatives_equal_the_generic_path(full_jacobian: bool,
                                                             metric_inputs: str) -> None:
    """DualMetric/Controller.forward_and_jvp against jvp (metric) and vjp (controller) of
    plain callables: every block and every parameter gradient, float64."""
    system = Quadrotor()
    inputs = tuple(range(3, 15)) if metric_inputs == "paper" else tuple(range(15))
    metric, controller = _quad_nets(system, seed=14, metric_inputs=inputs)
    pts = _quad_points(6, seed=15)
    grads = []
    for generic in (False, True):
        m_fn = (lambda y: metric(y)) if generic else metric
        c_fn = (lambda *a: controller(*a)) if generic else controller
        metric.zero_grad(), controller.zero_grad()
        blocks = assemble(system, m_fn, c_fn, *pts, LAM, ALPHA, MU, full_jacobian=full_jacobian)
        _functional(blocks).backward()
        grads.append([p.grad.clone() for p in (*metric.parameters(), *controller.parameters())])
        if not generic:
            analytic = blocks
    for name in BLOCK_NAMES:
        assert _close(getattr(analytic, name), getattr(blocks, name), TOL_IDENTITY), name
    for g_analytic, g_generic in zip(*grads):
        # gradients of an O(1e2) functional: the same identities, rounded differently
        assert _close(g_analytic, g_generic, 1e-10)


def test_float32_matches_float64_including_gradients() -> None:
    system = Quadrotor()
    m64, c64 = _quad_nets(system, seed=10)
    m32, c32 = _quad_nets(system, seed=10)
    m32.float(), c32.float()
    pts64 = _quad_points(6, seed=12)
    pts32 = tuple(t.float() for t in pts64)
    b64 = assemble(system, m64, c64, *pts64, LAM, ALPHA, MU)
    b32 = assemble(system, m32, c32, *pts32, LAM, ALPHA, MU)
    for name in BLOCK_NAMES:
        t32 = getattr(b32, name)
        assert t32.dtype == torch.float32, name
        # float32 rounding 6e-8, amplified by cond(W) ~ 1e2 and a few layers: 1e-4 relative.
        assert _close(t32.double(), getattr(b64, name).detach(), 1e-4), name
    _functional(b64).backward()
    _functional(b32).backward()
    params64 = [*m64.parameters(), *c64.parameters()]
    for p64, p32 in zip(params64, [*m32.parameters(), *c32.parameters()]):
        assert float((p32.grad.double() - p64.grad).norm()) <= 1e-3 * float(p64.grad.norm()) + 1e-6


def test_no_grad_float64_equals_grad_mode_and_chunks_are_consistent(quad) -> None:
    system, metric, controller, pts = quad
    ref = assemble(system, metric, controller, *pts, LAM, ALPHA, MU)
    with torch.no_grad():
        quiet = assemble(system, metric, controller, *pts, LAM, ALPHA, MU)
        chunks = list(assemble_chunks(system, metric, controller, *pts, LAM, ALPHA, MU,
                                      chunk_size=2))
    assert [sl for sl, _ in chunks] == [slice(0, 2), slice(2, 4), slice(4, 5)]
    for name in BLOCK_NAMES:
        assert not getattr(quiet, name).requires_grad
        assert _close(getattr(quiet, name), getattr(ref, name).detach(), TOL_IDENTITY), name
        joined = torch.cat([getattr(b, name) for _, b in chunks])
        assert _close(joined, getattr(ref, name).detach(), TOL_IDENTITY), name


def test_reused_terms_and_per_point_scalars(quad) -> None:
    system, metric, controller, pts = quad
    terms = system_terms(system, pts[0])
    ref = assemble(system, metric, controller, *pts, LAM, ALPHA, MU)
    again = assemble(system, metric, controller, *pts, LAM, ALPHA, MU, terms=terms)
    lam = torch.tensor([LAM, 0.1, 0.2, 0.3, 0.4])
    per_point = assemble(system, metric, controller, *pts, lam, ALPHA, MU)
    for name in BLOCK_NAMES:
        assert torch.equal(getattr(again, name), getattr(ref, name)), name
    single = assemble(system, metric, controller, *(t[1:2] for t in pts), 0.1, ALPHA, MU)
    assert _close(per_point.R1[1:2], single.R1, TOL_IDENTITY)
    assert _close(per_point.C1[1:2], single.C1, TOL_IDENTITY)
    with pytest.raises(InputError, match="terms were computed for other points"):
        assemble(system, metric, controller, *pts, LAM, ALPHA, MU, robust=False, terms=terms)


def test_bad_inputs_raise_input_error(quad) -> None:
    system, metric, controller, (x, xs, us, w) = quad
    cases = [
        ((x[:, :14], xs, us, w), {}, r"x must have shape \(B, 15\)"),
        ((x, xs[:3], us, w), {}, r"x_star must have shape \(5, 15\)"),
        ((x, xs, us, w[:, :5]), {}, r"w must have shape \(5, 6\)"),
        ((x, xs, us.float(), w), {}, "u_star has dtype"),
        ((x, xs, us, w), {"alpha": -1.0}, "alpha must be positive"),
        ((x, xs, us, w), {"lam": torch.ones(3)}, "lam must be a scalar or have shape"),
        ((x, xs, us, w), {"mu": float("nan")}, "mu must be finite"),
    ]
    for args, over, msg in cases:
        kw = {"lam": LAM, "alpha": ALPHA, "mu": MU, **over}
        with pytest.raises(InputError, match=msg):
            assemble(system, metric, controller, *args, **kw)
    with pytest.raises(InputError, match="metric must return"):
        assemble(system, lambda y: metric(y)[:, :8, :8], controller, x, xs, us, w, LAM, ALPHA, MU)
    with pytest.raises(InputError, match="controller must return"):
        assemble(system, metric, lambda a, b, c: c[:, :3], x, xs, us, w, LAM, ALPHA, MU)
    with pytest.raises(InputError, match="chunk_size"):
        next(assemble_chunks(system, metric, controller, x, xs, us, w, LAM, ALPHA, MU,
                             chunk_size=0))


@pytest.mark.parametrize("metric_inputs", ["all", "paper"])
def test_c1_block_equals_assembled_c1_and_finite_differences(quad, metric_inputs: str) -> None:
    """`c1_block` (no controller, u*, w) is the assembled C1 (same arithmetic, TOL_IDENTITY
    relative), and both equal the definition by central differences (FD_TOL)."""
    system, metric, controller, (x, xs, us, w) = quad
    if metric_inputs == "paper":
        metric = _quad_nets(system, seed=13, metric_inputs=tuple(range(3, 15)))[0]
    for robust in (True, False):
        blocks = assemble(system, metric, controller, x, xs, us, w, LAM, ALPHA, MU, robust=robust)
        got = c1_block(system, metric, x, LAM)
        assert _close(got, blocks.C1, TOL_IDENTITY)
    S, PST, W, Ep = system.S(x), system.P_S(x).transpose(1, 2), metric(x), system.E_perp(x)
    f = system.f(x)
    Jf = torch.stack([_fd(system.f, x, S[:, :, j]) for j in range(system.q)], 2)
    Sf = _fd(lambda y: system.P_S(y).transpose(1, 2), x, f) @ S + PST @ Jf
    inner = -_fd(metric, x, f) + Sf @ W + W @ Sf.transpose(1, 2) + 2 * LAM * W
    assert _close(got, Ep.transpose(1, 2) @ inner @ Ep, FD_TOL)


def test_c1_block_gradients_reach_the_metric_and_bad_states_are_rejected(quad) -> None:
    system, metric, _, (x, *_) = quad
    c1_block(system, metric, x, LAM).sum().backward()
    grads = [p.grad for p in metric.parameters()]
    assert all(g is not None for g in grads) and any(float(g.abs().max()) > 0 for g in grads)
    with pytest.raises(InputError, match="shape"):
        c1_block(system, metric, x[:, :14], LAM)


def test_c1_velocity_block_is_the_metric_decay_along_gravity(quad) -> None:
    """For a metric that does not read p, C1's rows for the velocities normal to the thrust are
    `E_v^T (g dW/dv_z + 2 lam W) E_v`: the drift moves only v_z (by -g) there, and `S_f` has no
    velocity rows. So C1 < 0 forces that block of W to shrink along v_z at least at the rate
    `2 lam / g` (docs/findings.md: what C1 costs). Reference: dW/dv_z by central differences
    (FD_TOL)."""
    system, *_ = quad
    metric = _quad_nets(system, seed=17, metric_inputs=tuple(range(3, 15)))[0]
    x = _quad_points(5, seed=9)[0]
    Ep = system.E_perp(x)
    Ev = Ep[:, :, 3:5]  # the two columns normal to the thrust direction R e3
    assert float(Ev[:, :3].abs().max()) == 0.0 and float(Ev[:, 6:].abs().max()) == 0.0
    e_vz = torch.zeros_like(x)
    e_vz[:, 5] = 1.0
    W = metric(x)
    dW_dvz = (metric(x + FD_H * e_vz) - metric(x - FD_H * e_vz)) / (2 * FD_H)
    g = system.params.gravity
    ref = Ev.transpose(1, 2) @ (g * dW_dvz + 2 * LAM * W) @ Ev
    got = c1_block(system, metric, x, LAM)[:, 3:5, 3:5]
    assert _close(got, ref, FD_TOL)

"""Tests of the geodesic solver: Chebyshev tools, symbolic SO(3), the CasADi metric export, the
intrinsic-velocity convention, closed-form energies of constant metrics, a learned metric
(optimality, convergence in D, symmetry, independent torch re-evaluation) and bad input."""

from __future__ import annotations

from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from certify.tube.chebyshev import (
    cgl_nodes, clenshaw_curtis_weights, differentiation_matrix, interpolation_matrix,
)
from certify.tube.casadi_lie import so3_exp_sx, so3_jr_sx, so3_log_sx
from certify.tube import geodesic as geo
from certify.tube.geodesic import metric_to_casadi, state_and_velocity
from certify.tube.geodesic_types import GeodesicOptions, GeodesicStatus
from rccm_verify.errors import InputError
from rccm_verify.networks import DualMetric, MLPSpec
from rccm_verify.systems.manifold import euclidean_manifold
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, QuadrotorParams

# float64 tolerances. Closed forms: IPOPT starts at the exact optimum (or converges to tol 1e-8
# on the gradient, so the energy error is O(tol^2)); 1e-8 leaves room for summation rounding of
# ~100 terms of size ~10. Round-off level: a few ulps of the quantities involved.
TOL_CLOSED = 1e-8
TOL_ROUND = 1e-12
S_ROT = {"unit": np.sqrt(2.0), "paper": 1.0}


def quad_manifold(tangent_scale: str = "unit"):
    """The quadrotor's R^6 x SO(3) with the rotation rows of the given tangent basis."""
    return Quadrotor(QuadrotorParams(tangent_scale=tangent_scale)).manifold()


def geodesic_energy(source, *args, tangent_scale=None, **kwargs):
    """`geo.geodesic_energy` on the quadrotor's manifold (tangent basis default "unit") for a
    bare metric; a checkpoint brings its own (a given `tangent_scale` then has to agree)."""
    if tangent_scale is not None or not hasattr(source, "system"):
        kwargs.setdefault("manifold", quad_manifold(tangent_scale or "unit"))
    return geo.geodesic_energy(source, *args, **kwargs)


def GeodesicSolver(source, **kwargs):  # noqa: N802 - stands in for the class
    """`geo.GeodesicSolver` on the quadrotor's "unit" manifold."""
    kwargs.setdefault("manifold", quad_manifold())
    return geo.GeodesicSolver(source, **kwargs)


def random_state(rng: np.random.Generator, angle: float = 1.0, scale: float = 1.0) -> np.ndarray:
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    return np.r_[scale * rng.normal(size=6), R.reshape(-1)]


def closed_form_identity(a: np.ndarray, b: np.ndarray, s_rot: float) -> float:
    """Minimum energy for M = I: straight line in R^6 and the one-parameter subgroup in SO(3)."""
    phi = Rotation.from_matrix(a[6:].reshape(3, 3).T @ b[6:].reshape(3, 3)).as_rotvec()
    return float(np.sum((b[:6] - a[:6]) ** 2) + s_rot**2 * np.sum(phi**2))


def small_metric(seed: int = 0, hidden: tuple[int, ...] = (16, 16), gain: float = 1.0) -> DualMetric:
    torch.manual_seed(seed)
    metric = DualMetric(MLPSpec(tuple(range(3, 15)), hidden, 9, 9), q=9, m_up=10.0).double()
    with torch.no_grad():
        for layer in metric.theta.layers:
            layer.weight.mul_(gain)
    return metric


# ---------------------------------------------------------------- Chebyshev tools
@pytest.mark.parametrize("n", [1, 2, 7, 8, 16, 33])
def test_clenshaw_curtis_exact_for_monomials(n):
    w, s = clenshaw_curtis_weights(n), cgl_nodes(n)
    assert (w > 0).all()
    for k in range(n + 1):  # exact up to degree n: int_0^1 s^k ds = 1 / (k + 1)
        assert abs(w @ s**k - 1.0 / (k + 1)) < 1e-14


def test_differentiation_and_interpolation_exact_for_polynomials():
    rng = np.random.default_rng(1)
    D = 9
    coeffs = rng.normal(size=D + 1)
    p, dp = np.polynomial.Polynomial(coeffs), np.polynomial.Polynomial(coeffs).deriv()
    s = cgl_nodes(D)
    assert np.abs(differentiation_matrix(D) @ p(s) - dp(s)).max() < 1e-11
    x = np.r_[rng.uniform(0, 1, 20), s[3]]
    L = interpolation_matrix(D, x)
    assert np.abs(L @ p(s) - p(x)).max() < 1e-12
    assert np.array_equal(L[-1], np.eye(D + 1)[3])  # a node gives its unit row exactly


# ---------------------------------------------------------------- symbolic SO(3)
def _num(fn, arg) -> np.ndarray:
    sym = ca.SX.sym("a", *np.shape(arg)) if np.ndim(arg) == 2 else ca.SX.sym("a", 3)
    return np.asarray(ca.Function("f", [sym], [fn(sym)])(arg))


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-3, 0.09, 0.11, 1.0, 2.5, np.pi - 1e-6])
def test_exp_log_against_scipy(angle):
    rng = np.random.default_rng(2)
    for _ in range(5):
        axis = rng.normal(size=3)
        phi = axis / np.linalg.norm(axis) * angle
        R = _num(so3_exp_sx, phi)
        assert np.isfinite(R).all()
        assert np.abs(R - Rotation.from_rotvec(phi).as_matrix()).max() < TOL_ROUND
        back = _num(so3_log_sx, Rotation.from_rotvec(phi).as_matrix()).reshape(3)
        # near pi the log loses ~sqrt(eps)-level accuracy in the axis only through R's rounding
        tol = 1e-9 if angle > 3 else TOL_ROUND
        assert np.abs(back - phi).max() < tol


def test_log_at_exactly_pi_is_a_valid_logarithm():
    for axis in np.eye(3).tolist() + [[1.0, 1.0, 0.0]]:
        n = np.asarray(axis) / np.linalg.norm(axis)
        R = Rotation.from_rotvec(np.pi * n).as_matrix()
        phi = _num(so3_log_sx, R).reshape(3)
        assert np.isfinite(phi).all()
        assert abs(np.linalg.norm(phi) - np.pi) < 1e-12
        assert np.abs(Rotation.from_rotvec(phi).as_matrix() - R).max() < TOL_ROUND


@pytest.mark.parametrize("angle", [0.0, 1e-8, 0.05, 1.3])
def test_right_jacobian_against_finite_difference(angle):
    """`Exp(phi)^T Exp(phi + h e_i) = Exp(h Jr e_i + O(h^2))`: central differences of the log."""
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    phi = axis / np.linalg.norm(axis) * angle
    Jr = _num(so3_jr_sx, phi)
    R = Rotation.from_rotvec(phi).as_matrix()
    h = 1e-6
    fd = np.stack([
        (Rotation.from_matrix(R.T @ Rotation.from_rotvec(phi + h * e).as_matrix()).as_rotvec()
         - Rotation.from_matrix(R.T @ Rotation.from_rotvec(phi - h * e).as_matrix()).as_rotvec())
        / (2 * h) for e in np.eye(3)
    ], axis=1)
    assert np.abs(Jr - fd).max() < 1e-8  # central difference error O(h^2) + rounding eps/h


def test_exp_and_jr_gradients_finite_at_zero():
    phi = ca.SX.sym("phi", 3)
    J = ca.Function("J", [phi], [ca.jacobian(ca.vertcat(ca.vec(so3_exp_sx(phi)),
                                                         ca.vec(so3_jr_sx(phi))), phi)])
    out = np.asarray(J(np.zeros(3)))
    assert np.isfinite(out).all()
    # d Exp / d phi_i at 0 is hat(e_i): check one entry of the first column block
    assert abs(out[5, 0] - 1.0) < TOL_ROUND  # Exp[2,1] (column-major index 5) grows with phi_x


# ---------------------------------------------------------------- metric export and convention
def test_metric_export_equals_torch():
    metric = small_metric(hidden=(32, 24), gain=2.0)
    W_fn = metric_to_casadi(metric, 15, 9)
    rng = np.random.default_rng(4)
    X = np.stack([random_state(rng, angle=a) for a in rng.uniform(0, 3, 20)])
    W_torch = metric(torch.from_numpy(X)).detach().numpy()
    W_ca = np.stack([np.asarray(W_fn(x)) for x in X])
    assert np.abs(W_ca - W_torch).max() < 1e-10


@pytest.mark.parametrize("tangent_scale", ["unit", "paper"])
def test_intrinsic_velocity_matches_finite_difference_of_path(tangent_scale):
    """d x(s)/ds (central difference of the path) equals S(x) v with the quadrotor's basis."""
    rng = np.random.default_rng(5)
    q, dq, r0 = ca.SX.sym("q", 9), ca.SX.sym("dq", 9), ca.SX.sym("r0", 9)
    x_sym, v_sym = state_and_velocity(q, dq, r0, quad_manifold(tangent_scale))
    fn = ca.Function("xv", [q, dq, r0], [x_sym, v_sym])
    coeffs = rng.normal(size=(9, 4))  # a cubic path q(s) with phi(0) = 0

    def path(s: float) -> tuple[np.ndarray, np.ndarray]:
        powers = np.array([s**k for k in range(1, 5)])
        dpowers = np.array([k * s ** (k - 1) for k in range(1, 5)])
        return coeffs @ powers, coeffs @ dpowers

    R0 = Rotation.from_rotvec(rng.normal(size=3)).as_matrix().reshape(-1)
    system = Quadrotor(QuadrotorParams(tangent_scale=tangent_scale))
    h = 1e-6
    for s in (0.1, 0.45, 0.8):
        qs, dqs = path(s)
        x, v = (np.asarray(o).reshape(-1) for o in fn(qs, dqs, R0))
        fd = (np.asarray(fn(path(s + h)[0], dqs, R0)[0]) - np.asarray(fn(path(s - h)[0], dqs, R0)[0]))
        fd = fd.reshape(-1) / (2 * h)
        Sv = (system.S(torch.from_numpy(x)[None])[0] @ torch.from_numpy(v)).numpy()
        assert np.abs(Sv - fd).max() < 1e-7  # O(h^2) truncation + eps/h rounding


# ---------------------------------------------------------------- constant metrics
@pytest.mark.parametrize("tangent_scale", ["unit", "paper"])
def test_identity_metric_matches_closed_form_and_straight_path(tangent_scale):
    rng = np.random.default_rng(6)
    a = np.stack([random_state(rng, angle=t) for t in (0.3, 1.5, 2.8)])
    b = np.stack([random_state(rng, angle=t) for t in (1.0, 0.2, 2.9)])
    results = geodesic_energy(np.eye(9), a, b, tangent_scale=tangent_scale)
    solver_nodes = cgl_nodes(results[0].fine_nodes - 1)
    for ai, bi, r in zip(a, b, results):
        closed = closed_form_identity(ai, bi, S_ROT[tangent_scale])
        for energy in (r.energy, r.energy_fine, r.energy_straight):
            assert abs(energy - closed) <= TOL_CLOSED * max(1.0, closed)
        assert r.status is GeodesicStatus.CONVERGED
        phi = Rotation.from_matrix(ai[6:].reshape(3, 3).T @ bi[6:].reshape(3, 3)).as_rotvec()
        straight_rot = np.stack([(ai[6:].reshape(3, 3) @ Rotation.from_rotvec(s * phi).as_matrix())
                                 .reshape(-1) for s in solver_nodes])
        assert np.abs(r.path[:, 6:] - straight_rot).max() < 1e-8
        assert np.abs(r.path[:, :6] - (ai[:6] + np.outer(solver_nodes, bi[:6] - ai[:6]))).max() < 1e-8
        assert np.abs(r.path[0] - ai).max() < TOL_ROUND and np.abs(r.path[-1] - bi).max() < TOL_ROUND


def test_block_metric_closed_forms_with_scaling_and_correction():
    """M = diag(A, a I3) is translation- and bi-invariant blockwise: E = dy^T A dy + a s^2 |phi|^2.
    With c M + N (N of the same block form) the same formula holds for the combined blocks; for a
    non-isotropic rotation block, a rotation about one of its eigenvectors is a geodesic."""
    rng = np.random.default_rng(7)
    B = rng.normal(size=(6, 6))
    A = B @ B.T + 0.5 * np.eye(6)
    a, b = random_state(rng, angle=0.7), random_state(rng, angle=1.1)
    dy = b[:6] - a[:6]
    phi = Rotation.from_matrix(a[6:].reshape(3, 3).T @ b[6:].reshape(3, 3)).as_rotvec()
    M = np.zeros((9, 9))
    M[:6, :6], M[6:, 6:] = A, 3.0 * np.eye(3)
    N = np.zeros((9, 9))
    N[:6, :6], N[6:, 6:] = np.eye(6) * 0.2, 0.7 * np.eye(3)
    r = geodesic_energy(M, a, b, scale_c=2.0, N_corr=N)[0]
    closed = dy @ (2 * A + 0.2 * np.eye(6)) @ dy + (2 * 3.0 + 0.7) * 2.0 * phi @ phi
    assert abs(r.energy_fine - closed) <= TOL_CLOSED * closed
    # principal-axis rotation under an anisotropic rotation block (Euler's equations: steady spin)
    Qr = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    M_rot = np.zeros((9, 9))
    M_rot[:6, :6], M_rot[6:, 6:] = np.eye(6), Qr @ np.diag([1.0, 2.0, 4.0]) @ Qr.T
    b2 = np.r_[b[:6], (a[6:].reshape(3, 3) @ Rotation.from_rotvec(0.6 * Qr[:, 1]).as_matrix()).reshape(-1)]
    r2 = geodesic_energy(M_rot, a, b2)[0]
    closed2 = dy @ dy + 2.0 * 2.0 * 0.6**2
    assert abs(r2.energy_fine - closed2) <= 1e-7 * closed2  # IPOPT converges here (not at start)


def test_general_constant_metric_between_bounds():
    """m_low d^2 <= E <= straight-path energy z^T M z <= m_up d^2, d^2 the M = I energy."""
    rng = np.random.default_rng(8)
    B = rng.normal(size=(9, 9))
    M = B @ B.T / 9 + 0.3 * np.eye(9)
    eig = np.linalg.eigvalsh(M)
    for _ in range(3):
        a, b = random_state(rng, angle=1.0), random_state(rng, angle=2.0)
        r = geodesic_energy(M, a, b)[0]
        phi = Rotation.from_matrix(a[6:].reshape(3, 3).T @ b[6:].reshape(3, 3)).as_rotvec()
        z = np.r_[b[:6] - a[:6], np.sqrt(2) * phi]
        assert abs(r.energy_straight - z @ M @ z) < 1e-10 * (z @ M @ z)
        assert eig[0] * (z @ z) - 1e-10 <= r.energy_fine <= r.energy_straight <= eig[-1] * (z @ z)
        assert r.energy_fine < r.energy_straight  # coupled anisotropic metric: straight not optimal


# ---------------------------------------------------------------- learned metric
@pytest.fixture(scope="module")
def learned():
    """A random DualMetric at PyTorch's default initialisation: the optimum lies ~5-10% below the
    straight path's energy for these pairs, so the geodesic is genuinely curved."""
    metric = small_metric(seed=11, hidden=(16, 16), gain=1.0)
    rng = np.random.default_rng(9)
    pairs = [(random_state(rng, angle=1.2, scale=0.7), random_state(rng, angle=0.8, scale=0.7))
             for _ in range(3)]
    return metric, pairs


def torch_energy(metric: DualMetric, path: np.ndarray, s_rot: float) -> float:
    """Independent energy of sampled path states on their CGL nodes: spectral differentiation of
    the states, omega = vee(R^T dR/ds), the torch metric and a torch linear solve."""
    n = path.shape[0] - 1
    dx = differentiation_matrix(n) @ path
    R, dR = path[:, 6:].reshape(-1, 3, 3), dx[:, 6:].reshape(-1, 3, 3)
    Om = np.transpose(R, (0, 2, 1)) @ dR
    omega = np.stack([Om[:, 2, 1], Om[:, 0, 2], Om[:, 1, 0]], axis=1)
    v = torch.from_numpy(np.concatenate([dx[:, :6], s_rot * omega], axis=1))
    W = metric(torch.from_numpy(path)).detach()
    integrand = (v * torch.linalg.solve(W, v.unsqueeze(-1)).squeeze(-1)).sum(1).numpy()
    return float(clenshaw_curtis_weights(n) @ integrand)


def test_learned_metric_optimum_below_straight_and_independently_reevaluated(learned):
    metric, pairs = learned
    a, b = (np.stack(p) for p in zip(*pairs))
    for r in geodesic_energy(metric, a, b):
        assert r.status in (GeodesicStatus.CONVERGED, GeodesicStatus.ACCEPTABLE)
        assert r.energy_fine <= r.energy_straight
        # The optimiser sees only the 2D+1-node quadrature and exploits its error a little;
        # measured ~4e-6 relative here, the fine re-evaluation is what certifies. 1e-4 is the
        # accuracy asked of the D-convergence test below.
        assert abs(r.energy - r.energy_fine) <= 1e-4 * r.energy_fine
        # spectral differentiation of R(s) on 65 nodes is accurate to ~1e-11 relative here
        assert abs(torch_energy(metric, r.path, np.sqrt(2)) - r.energy_fine) <= 1e-8 * r.energy_fine


def test_learned_metric_converges_in_degree(learned):
    metric, pairs = learned
    a, b = pairs[1]
    energies = [geodesic_energy(metric, a, b, degree=D, fine_nodes=129)[0].energy_fine
                for D in (6, 10, 14)]
    assert energies[2] <= energies[1] * (1 + 1e-10)  # more freedom, lower energy
    for e in energies[:2]:
        assert abs(e - energies[2]) <= 1e-4 * energies[2]


@pytest.mark.slow
def test_strongly_curved_metric_converges_spectrally():
    """A wilder metric (weights x1.5, optimum ~1/3 below straight): the D = 10 error is at most a
    tenth of the D = 6 error (measured ~1/200: spectral convergence)."""
    metric = small_metric(seed=11, hidden=(16, 16), gain=1.5)
    rng = np.random.default_rng(9)
    for _ in range(2):
        a, b = random_state(rng, angle=1.2, scale=0.7), random_state(rng, angle=0.8, scale=0.7)
        e6, e10, e14 = (geodesic_energy(metric, a, b, degree=D, fine_nodes=129)[0].energy_fine
                        for D in (6, 10, 14))
        assert e14 <= e10 <= e6
        assert e10 - e14 <= 0.1 * (e6 - e14)


def test_learned_metric_symmetric_and_zero_on_diagonal(learned):
    metric, pairs = learned
    a, b = pairs[1]
    solver = GeodesicSolver(metric)
    forward, backward = solver.solve(a, b), solver.solve(b, a)
    # the reversed path is not in the same polynomial family (R1 Exp(psi) vs R0 Exp(phi)), so
    # symmetry holds up to the discretisation error, measured ~1e-7 here; 1e-5 leaves margin
    assert abs(forward.energy_fine - backward.energy_fine) <= 1e-5 * forward.energy_fine
    same = solver.solve(a, a)
    # R^T R is I only up to rounding, so Log gives |phi| ~ 1e-16 and E ~ |M| eps^2 ~ 1e-30
    assert max(same.energy, same.energy_fine, same.energy_straight) < 1e-25
    assert same.status is GeodesicStatus.CONVERGED


def test_structured_hessian_equals_casadi_autodiff(learned):
    metric, pairs = learned
    solver = GeodesicSolver(metric, options=GeodesicOptions(degree=4))
    a, b = pairs[2]
    first, last = solver._endpoints(a, b)
    params = np.r_[first, last, a[6:]]
    z = ca.MX.sym("z", 27)
    p = ca.MX.sym("p", 27)
    H_ad = ca.Function("H", [z, p], [ca.hessian(solver._objective(z, p), z)[0]])
    zval = np.random.default_rng(10).normal(size=27) * 0.3
    ours = np.asarray(solver._hess_lag(zval, params, 1.0, np.zeros(0)))
    ref = np.asarray(H_ad(zval, params))
    assert np.abs(ours - np.triu(ref)).max() <= 1e-9 * max(1.0, np.abs(ref).max())


# ---------------------------------------------------------------- statuses, fallback, domain
def test_iteration_cap_keeps_a_valid_bound(learned):
    metric, pairs = learned
    r = geodesic_energy(metric, *pairs[0], max_iter=0)[0]
    assert r.status is GeodesicStatus.ITERATION_LIMIT
    assert r.energy_fine == pytest.approx(r.energy_straight, rel=1e-12)


def test_time_limit_keeps_a_valid_bound(learned):
    metric, pairs = learned
    r = geodesic_energy(metric, *pairs[0], time_limit=1e-9)[0]
    assert r.status is GeodesicStatus.TIME_LIMIT and r.solver_status == "Maximum_WallTime_Exceeded"
    assert r.energy_fine <= r.energy_straight * (1 + 1e-12)


def test_ipopt_exception_falls_back_to_straight_path(learned):
    metric, pairs = learned
    solver = GeodesicSolver(metric)

    def broken(**_kwargs):
        raise RuntimeError("Error in Function::call for 'geodesic'\nmore")

    solver._solver = broken
    r = solver.solve(*pairs[0])
    assert r.status is GeodesicStatus.FALLBACK_STRAIGHT
    assert r.energy_fine == r.energy_straight and "IPOPT failed" in r.message


def test_worse_returned_path_falls_back(learned, monkeypatch):
    metric, pairs = learned
    solver = GeodesicSolver(metric)
    garbage = np.full((9, solver.options.degree - 1), 5.0)
    monkeypatch.setattr(solver, "_run_ipopt", lambda guess, params: (guess + garbage, "Solve_Succeeded", 3))
    r = solver.solve(*pairs[0])
    assert r.status is GeodesicStatus.FALLBACK_STRAIGHT and r.energy_fine == r.energy_straight


def test_domain_predicate_is_reported():
    rng = np.random.default_rng(12)
    a, b = random_state(rng), random_state(rng)
    radius = max(np.linalg.norm(a[:3]), np.linalg.norm(b[:3]))
    inside = geodesic_energy(np.eye(9), a, b, in_domain=lambda X: np.linalg.norm(X[:, :3], axis=1) <= radius + 1e-9)
    outside = geodesic_energy(np.eye(9), a, b, in_domain=lambda X: X[:, 0] > 1e9)
    assert inside[0].in_domain is True and outside[0].in_domain is False
    assert geodesic_energy(np.eye(9), a, b)[0].in_domain is None


# ---------------------------------------------------------------- bad input
def test_bad_inputs_raise_input_error():
    rng = np.random.default_rng(13)
    a, b = random_state(rng), random_state(rng)
    not_rot = a.copy()
    not_rot[6:] = (2.0 * np.eye(3)).reshape(-1)
    reflection = a.copy()
    reflection[6:] = np.diag([1.0, 1.0, -1.0]).reshape(-1)
    nan = a.copy()
    nan[2] = np.nan
    cases = [
        ((np.eye(9), not_rot, b), {}, "not a rotation"),
        ((np.eye(9), reflection, b), {},
         r"det R = -1 \(a reflection\); project it onto SO\(3\)"),
        ((np.eye(9), nan, b), {}, "NaN"),
        ((np.eye(9), a[:14], b), {}, "shape"),
        ((np.eye(9), np.stack([a, a]), b), {}, "differ in shape"),
        ((np.eye(9), "abc", b), {}, "not numeric"),
        ((np.eye(9), a, b), {"degree": 1}, "degree"),
        ((np.eye(9), a, b), {"nodes": 5}, "nodes"),
        ((np.eye(9), a, b), {"tol": -1.0}, "tol"),
        ((np.eye(9), a, b), {"scale_c": float("nan")}, "scale_c"),
        ((np.eye(9), a, b), {"N_corr": np.triu(np.ones((9, 9)))}, "symmetric"),
        ((np.eye(9), a, b), {"N_corr": -np.eye(9)}, "semidefinite"),
        ((np.diag([1.0] * 8 + [-1.0]), a, b), {}, "positive definite"),
        ((np.eye(9), a, b), {"manifold": euclidean_manifold(9)}, r"shape \(9,\)"),
        ((np.eye(9), a, b), {"manifold": None}, "needs `manifold="),
        ((object(), a, b), {}, "DualMetric"),
    ]
    for args, kwargs, text in cases:
        with pytest.raises(InputError, match=text):
            geodesic_energy(*args, **kwargs)
    with pytest.raises(InputError, match="one pair"):
        GeodesicSolver(np.eye(9)).solve(np.stack([a, a]), np.stack([b, b]))


def test_checkpoint_tangent_scale_is_used_and_conflicts_rejected(learned):
    metric, pairs = learned
    ckpt = SimpleNamespace(metric=metric, system=Quadrotor(QuadrotorParams(tangent_scale="paper")))
    a, b = pairs[0]
    via_ckpt = geodesic_energy(ckpt, a, b)[0]
    direct = geodesic_energy(metric, a, b, tangent_scale="paper")[0]
    assert via_ckpt.energy_fine == pytest.approx(direct.energy_fine, rel=1e-12)
    with pytest.raises(InputError, match="conflicts"):
        geodesic_energy(ckpt, a, b, tangent_scale="unit")

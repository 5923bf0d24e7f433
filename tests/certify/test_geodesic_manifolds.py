"""The geodesic solver on other manifolds than the quadrotor's: a Euclidean space (closed form
for a constant metric), R^2 x SO(2) (closed form for a block metric, shortest way round), the
manifold description's own checks, and the tube hooks of the registered systems."""

from __future__ import annotations

import math

import numpy as np
import pytest

from certify.tube.geodesic import geodesic_energy
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.systems.base import make_system
from rccm_verify.systems.hooks import tube_not_applicable_reason
from rccm_verify.systems.manifold import EuclideanFactor, GroupFactor, Manifold, euclidean_manifold

# Constant metrics: IPOPT converges to tol 1e-8 on the gradient from the straight path, which is
# already the geodesic here, so the energy matches the closed form to summation rounding of
# ~100 quadrature terms; 1e-8 relative leaves ample room (as in test_geodesic.py).
TOL = 1e-8


def _spd(rng: np.random.Generator, k: int) -> np.ndarray:
    B = rng.normal(size=(k, k))
    return B @ B.T + 0.5 * np.eye(k)


def test_euclidean_constant_metric_is_the_quadratic_form():
    rng = np.random.default_rng(0)
    M = _spd(rng, 3)
    a, b = rng.normal(size=3), rng.normal(size=3)
    r = geodesic_energy(M, a, b, manifold=euclidean_manifold(3))[0]
    exact = float((b - a) @ M @ (b - a))
    assert abs(r.energy_fine - exact) <= TOL * max(1.0, exact)
    assert np.abs(r.path[0] - a).max() < 1e-12 and np.abs(r.path[-1] - b).max() < 1e-12


def _so2(theta: float) -> np.ndarray:
    return np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])


def _planar(scale: float) -> Manifold:
    """x = [p (2), vec(R) (4)], v = [pdot (2), scale * omega]: R^2 x SO(2), q = 3."""
    return Manifold(6, 3, (EuclideanFactor((0, 1), (0, 1)), GroupFactor("SO2", (2, 3, 4, 5), (2,),
                                                                         scale)))


@pytest.mark.parametrize("theta0, theta1", [(0.3, 1.2), (2.9, -2.9), (-1.0, 2.0)])
def test_so2_block_metric_takes_the_short_way_round(theta0, theta1):
    """M = diag(A, a): E = dp^T A dp + a s^2 d^2 with d the wrapped angle difference in
    (-pi, pi]: from 2.9 to -2.9 the path turns by 0.48 rad, not by 5.8."""
    rng = np.random.default_rng(1)
    A, a_rot, s = _spd(rng, 2), 0.7, 1.3
    M = np.zeros((3, 3))
    M[:2, :2], M[2, 2] = A, a_rot
    p0, p1 = rng.normal(size=2), rng.normal(size=2)
    x0 = np.r_[p0, _so2(theta0).reshape(-1)]
    x1 = np.r_[p1, _so2(theta1).reshape(-1)]
    r = geodesic_energy(M, x0, x1, manifold=_planar(s))[0]
    d = math.remainder(theta1 - theta0, 2 * math.pi)
    exact = float((p1 - p0) @ A @ (p1 - p0) + a_rot * s**2 * d**2)
    assert abs(r.energy_fine - exact) <= TOL * max(1.0, exact)
    assert np.abs(r.path[-1] - x1).max() < 1e-12
    R = r.path[:, 2:].reshape(-1, 2, 2)  # every path point is a rotation
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(2)).max() < 1e-12


def test_so2_non_rotation_is_refused():
    bad = np.r_[0.0, 0.0, 1.0, 0.0, 0.0, -1.0]  # a reflection
    good = np.r_[0.0, 0.0, _so2(0.1).reshape(-1)]
    with pytest.raises(InputError, match="not a rotation"):
        geodesic_energy(np.eye(3), bad, good, manifold=_planar(1.0))


@pytest.mark.parametrize("factors, text", [
    ((EuclideanFactor((0, 1), (0, 1)),), "partition range\\(3\\)"),
    ((EuclideanFactor((0, 1, 2), (0, 1, 1)),), "tangent entries"),
])
def test_manifold_checks_the_partition(factors, text):
    with pytest.raises(ConfigError, match=text):
        Manifold(3, 3, factors)


def test_group_factor_checks_its_sizes():
    with pytest.raises(ConfigError, match="SO3 factor"):
        GroupFactor("SO3", (0, 1, 2, 3), (0,))
    with pytest.raises(ConfigError, match="group must be"):
        GroupFactor("SE3", (0,), (0,))


def test_every_shipped_plant_names_its_manifold():
    """The quadrotor is R^6 x SO(3), the linear system R^n, the pvtol R^4 x SO(2) x R: all have
    the tube's hooks."""
    quad = make_system("quadrotor", {})
    assert quad.manifold().describe() == "R^6 x SO(3)"
    assert tube_not_applicable_reason(quad) is None
    lin = make_system("linear", {"A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]],
                                 "Bw": [[0.0], [1.0]], "C": [[1.0, 0.0]], "D": [[0.0]]})
    assert lin.manifold().describe() == "R^2" and tube_not_applicable_reason(lin) is None
    pvtol = make_system("pvtol", {})
    assert pvtol.manifold().describe() == "R^5 x SO(2)"
    assert tube_not_applicable_reason(pvtol) is None


def test_pvtol_manifold_velocity_is_its_tangent_basis():
    """d x(s)/ds of a path (central differences) equals S(x) v for the pvtol's manifold: the
    description and the plant's tangent basis agree."""
    import casadi as ca
    import torch

    from certify.tube.geodesic import anchor_size, state_and_velocity

    system = make_system("pvtol", {})
    mf = system.manifold()
    zeta, dzeta = ca.SX.sym("z", mf.q), ca.SX.sym("dz", mf.q)
    r0 = ca.SX.sym("r0", anchor_size(mf))
    x_sym, v_sym = state_and_velocity(zeta, dzeta, r0, mf)
    fn = ca.Function("xv", [zeta, dzeta, r0], [x_sym, v_sym])
    rng = np.random.default_rng(3)
    coeffs = rng.normal(size=(mf.q, 3))
    R0 = _so2(0.7).reshape(-1)

    def path(s: float) -> tuple[np.ndarray, np.ndarray]:
        return coeffs @ np.array([s, s**2, s**3]), coeffs @ np.array([1.0, 2 * s, 3 * s**2])

    h = 1e-6
    for s in (0.2, 0.6):
        z, dz = path(s)
        x, v = (np.asarray(o, dtype=np.float64).reshape(-1) for o in fn(z, dz, R0))
        fd = (np.asarray(fn(path(s + h)[0], dz, R0)[0]) - np.asarray(fn(path(s - h)[0], dz, R0)[0]))
        fd = fd.reshape(-1) / (2 * h)
        Sv = (system.S(torch.from_numpy(x)[None])[0] @ torch.from_numpy(v)).numpy()
        assert np.abs(Sv - fd).max() < 1e-7  # O(h^2) truncation + eps/h rounding

"""Chebyshev pseudospectral tools on s in [0, 1]: CGL nodes, differentiation, interpolation, and
Clenshaw-Curtis quadrature (numpy, float64; no CasADi here).

Convention: the Chebyshev-Gauss-Lobatto (CGL) nodes of degree D are
`s_j = (1 - cos(pi j / D)) / 2`, j = 0..D, increasing from s_0 = 0 to s_D = 1. A polynomial of
degree D is represented by its values at these nodes (nodal form). Formulas: barycentric Lagrange
interpolation (Berrut and Trefethen, SIAM Review 2004) and Clenshaw-Curtis weights
(Trefethen, "Spectral Methods in MATLAB", 2000, `clencurt`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cgl_nodes",
    "barycentric_weights",
    "differentiation_matrix",
    "interpolation_matrix",
    "clenshaw_curtis_weights",
]


def _check_degree(degree: int) -> None:
    if int(degree) != degree or degree < 1:
        raise ValueError(f"Chebyshev degree must be an integer >= 1, got {degree!r}")


def cgl_nodes(degree: int) -> np.ndarray:
    """CGL nodes on [0, 1], increasing, shape `(degree + 1,)`; first 0.0, last 1.0 exactly."""
    _check_degree(degree)
    s = 0.5 * (1.0 - np.cos(np.pi * np.arange(degree + 1) / degree))
    s[0], s[-1] = 0.0, 1.0
    return s


def barycentric_weights(degree: int) -> np.ndarray:
    """Barycentric weights of the CGL nodes, `(degree + 1,)`: (-1)^j, halved at both ends.

    They are proportional to `1 / prod_{k != j} (s_j - s_k)`; a common factor cancels in every
    barycentric formula, and the affine map [-1, 1] -> [0, 1] changes only that factor.
    """
    _check_degree(degree)
    w = (-1.0) ** np.arange(degree + 1)
    w[0] *= 0.5
    w[-1] *= 0.5
    return w


def differentiation_matrix(degree: int) -> np.ndarray:
    """`Dm (degree+1, degree+1)` with `Dm @ f(s_nodes) = f'(s_nodes)` for polynomials of that degree.

    Off-diagonal `(w_j / w_i) / (s_i - s_j)`; diagonal by the negative-sum trick (rows annihilate
    constants exactly), which is more accurate than the closed-form diagonal.
    """
    s = cgl_nodes(degree)
    w = barycentric_weights(degree)
    diff = s[:, None] - s[None, :]
    np.fill_diagonal(diff, 1.0)
    dm = (w[None, :] / w[:, None]) / diff
    np.fill_diagonal(dm, 0.0)
    np.fill_diagonal(dm, -dm.sum(axis=1))
    return dm


def interpolation_matrix(degree: int, points: np.ndarray) -> np.ndarray:
    """`L (K, degree+1)` with `L @ f(s_nodes) = p(points)`, p the degree-D interpolant.

    `points (K,)` anywhere in [0, 1] (extrapolation works but is ill-conditioned). A point equal
    to a node gives the corresponding unit row exactly.
    """
    s = cgl_nodes(degree)
    w = barycentric_weights(degree)
    x = np.asarray(points, dtype=np.float64).reshape(-1)
    diff = x[:, None] - s[None, :]
    exact = diff == 0.0
    hit = exact.any(axis=1)
    diff[exact] = 1.0
    terms = w[None, :] / diff
    out = terms / terms.sum(axis=1, keepdims=True)
    out[hit] = exact[hit].astype(np.float64)
    return out


def clenshaw_curtis_weights(n_intervals: int) -> np.ndarray:
    """Clenshaw-Curtis weights on the CGL nodes `cgl_nodes(n_intervals)` for the integral over [0, 1].

    Shape `(n_intervals + 1,)`, all positive, summing to 1; exact for polynomials of degree
    <= n_intervals.
    """
    _check_degree(n_intervals)
    n = int(n_intervals)
    theta = np.pi * np.arange(n + 1) / n
    w = np.zeros(n + 1)
    inner = theta[1:-1]
    v = np.ones(n - 1)
    if n % 2 == 0:
        w[0] = w[n] = 1.0 / (n * n - 1)
        for k in range(1, n // 2):
            v -= 2.0 * np.cos(2 * k * inner) / (4 * k * k - 1)
        v -= np.cos(n * inner) / (n * n - 1)
    else:
        w[0] = w[n] = 1.0 / (n * n)
        for k in range(1, (n - 1) // 2 + 1):
            v -= 2.0 * np.cos(2 * k * inner) / (4 * k * k - 1)
    w[1:-1] = 2.0 * v / n
    # Weights above are for [-1, 1]; node order is symmetric, so only the length 2 -> 1 changes.
    return 0.5 * w

"""Minimum-energy paths on a product of Euclidean spaces and rotation groups under a learned or
constant RCCM metric (CasADi + IPOPT).

With `certify.tube.casadi_lie` (the groups' Exp and Log), the only modules of the project that
import CasADi. Conventions (docs/design.md): the plant's
manifold description (`rccm_verify.systems.manifold`) says which entries of the embedded state
`x (n,)` and of the intrinsic coordinates (q) each factor owns. The path is held in coordinates
`zeta (q,)`: a Euclidean factor's entries are its coordinates `y(s)`; a group factor's are
`phi(s)` with `R(s) = R0 Exp(phi(s))`, `phi(0) = 0`, `phi(1) = Log(R0^T R1)`. Every coordinate is
a Chebyshev polynomial of degree D, held by its values at the CGL nodes
(`certify.tube.chebyshev`); the interior node values are IPOPT's variables.
- intrinsic velocity: `v = y'` on a Euclidean factor; `v = s Jr(phi) phi'` on a group factor
  (`dR/ds = R hat(omega)`, `omega = Jr(phi) phi'`, `s` the factor's `velocity_scale`: the
  quadrotor's "unit" basis has `s = sqrt(2)`, its "paper" basis `s = 1`; on SO(2) `Jr = 1`).
- energy `E = int_0^1 v^T M'(x(s)) v ds` by Clenshaw-Curtis, `M' = c W^-1 + N` (`N` optional,
  constant PSD), or a constant `M' = c M + N`.
Soundness: the problem has no constraints, so every iterate is a path between the endpoints and
its energy bounds the minimum from above; the returned path is re-evaluated on a finer quadrature.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import casadi as ca
import numpy as np

from certify.tube.chebyshev import clenshaw_curtis_weights, cgl_nodes, differentiation_matrix
from certify.tube.chebyshev import interpolation_matrix
from certify.tube.geodesic_types import GeodesicOptions, GeodesicResult, GeodesicStatus
from certify.tube.geodesic_types import MetricSpec, resolve_metric, validate_pairs
from certify.tube.casadi_lie import group_exp, group_log, group_velocity, row_major_matrix
from rccm_verify.errors import InputError
from rccm_verify.systems.manifold import EuclideanFactor, Manifold

__all__ = [
    "GeodesicSolver",
    "geodesic_energy",
    "anchor_size",
    "metric_to_casadi",
    "state_and_velocity",
]

_IPOPT_STATUS = {
    "Solve_Succeeded": GeodesicStatus.CONVERGED,
    "Solved_To_Acceptable_Level": GeodesicStatus.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": GeodesicStatus.ITERATION_LIMIT,
    "Maximum_WallTime_Exceeded": GeodesicStatus.TIME_LIMIT,
    "Maximum_CpuTime_Exceeded": GeodesicStatus.TIME_LIMIT,
}


def _anchor_slices(manifold: Manifold) -> list[slice]:
    """Where each group factor's `vec(R0)` sits in the concatenated anchor `r0`."""
    out, start = [], 0
    for factor in manifold.groups:
        out.append(slice(start, start + len(factor.state)))
        start += len(factor.state)
    return out


def anchor_size(manifold: Manifold) -> int:
    """Length of the anchor `r0`: the group factors' `vec(R0)` entries, concatenated."""
    return sum(len(f.state) for f in manifold.groups)


def metric_to_casadi(metric: Any, n: int, q: int) -> ca.Function:
    """SX Function `W: x (n, 1) -> (q, q)` equal to `metric(x)` of a torch `DualMetric`.

    Layout (networks contract): `Theta = MLP(x[in_indices])` reshaped row-major to (q, q), tanh
    between the `nn.Linear` layers of `metric.theta.layers` and none after the last,
    `W = Theta^T Theta + I / m_up`. Weights are copied in float64.
    """
    spec = MetricSpec.from_metric(metric, q)
    x = ca.SX.sym("x", n)
    h = ca.vertcat(*[x[i] for i in spec.in_indices])
    for k, (weight, bias) in enumerate(spec.layers):
        h = ca.DM(weight) @ h + (ca.DM(bias) if bias is not None else 0)
        if k < len(spec.layers) - 1:
            h = ca.tanh(h)
    theta = ca.reshape(h, spec.q, spec.q).T  # CasADi reshapes column-major; ours is row-major
    W = theta.T @ theta + ca.DM.eye(spec.q) / spec.m_up
    return ca.Function("W", [x], [W])


def state_and_velocity(zeta: Any, dzeta: Any, r0: Any, manifold: Manifold
                       ) -> tuple[Any, Any]:
    """Path point `x (n,)` and intrinsic velocity `v (q,)` from `zeta (q,)`, `dzeta = dzeta/ds`
    and the anchor `r0` (each group factor's `vec(R0)`, row-major, concatenated)."""
    xs: list[Any] = [None] * manifold.n
    vs: list[Any] = [None] * manifold.q
    groups = iter(_anchor_slices(manifold))
    for factor in manifold.factors:
        t = list(factor.tangent)
        if isinstance(factor, EuclideanFactor):
            for i, j in zip(factor.state, t):
                xs[i], vs[j] = zeta[j], dzeta[j]
            continue
        k = factor.matrix_size
        phi = ca.vertcat(*[zeta[j] for j in t])
        dphi = ca.vertcat(*[dzeta[j] for j in t])
        R = row_major_matrix(r0[next(groups)], k) @ group_exp(factor, phi)
        vec = ca.reshape(R.T, k * k, 1)
        vel = group_velocity(factor, phi, dphi)
        for a, i in enumerate(factor.state):
            xs[i] = vec[a]
        for a, j in enumerate(t):
            vs[j] = vel[a]
    return ca.vertcat(*xs), ca.vertcat(*vs)


def _integrand(metric: Any, manifold: Manifold, scale_c: float, N_corr: np.ndarray | None
               ) -> ca.Function:
    """SX Function `(zeta (q,), dzeta (q,), r0) -> v^T M' v` at one node."""
    q = manifold.q
    zeta, dzeta = ca.SX.sym("zeta", q), ca.SX.sym("dzeta", q)
    r0 = ca.SX.sym("r0", anchor_size(manifold))
    x, v = state_and_velocity(zeta, dzeta, r0, manifold)
    if isinstance(metric, np.ndarray):
        value = scale_c * ca.dot(v, ca.DM(metric) @ v)
    else:
        value = scale_c * ca.dot(v, ca.solve(metric_to_casadi(metric, manifold.n, q)(x), v))
    if N_corr is not None:
        value = value + ca.dot(v, ca.DM(N_corr) @ v)
    return ca.Function("integrand", [zeta, dzeta, r0], [value])


def _endpoint_log(manifold: Manifold) -> ca.Function:
    """SX Function `(r0, r1) -> phi1 (q,)`: `Log(R0^T R1)` at the group entries, 0 elsewhere."""
    g = anchor_size(manifold)
    r0, r1 = ca.SX.sym("r0", g), ca.SX.sym("r1", g)
    out: list[Any] = [ca.SX(0)] * manifold.q
    for factor, sl in zip(manifold.groups, _anchor_slices(manifold)):
        k = factor.matrix_size
        phi = group_log(factor, row_major_matrix(r0[sl], k).T @ row_major_matrix(r1[sl], k))
        for a, j in enumerate(factor.tangent):
            out[j] = phi[a]
    return ca.Function("log_rel", [r0, r1], [ca.vertcat(*out)])


class GeodesicSolver:
    """One IPOPT problem, built once for a metric and options, solved for many endpoint pairs."""

    def __init__(self, metric_or_ckpt: Any, *, scale_c: float = 1.0, N_corr: Any = None,
                 manifold: Manifold | None = None, options: GeodesicOptions | None = None
                 ) -> None:
        start = time.perf_counter()
        self.options = options if options is not None else GeodesicOptions()
        self.metric, self.manifold, self.scale_c, self.N_corr = resolve_metric(
            metric_or_ckpt, scale_c, N_corr, manifold
        )
        opt, mf = self.options, self.manifold
        self._integrand = _integrand(self.metric, mf, self.scale_c, self.N_corr)
        self._dm = differentiation_matrix(opt.degree)
        self._nodes = cgl_nodes(opt.degree)
        self._quad = self._quadrature(opt.nodes)
        self._fine = self._quadrature(opt.fine_nodes)
        self._solver = self._build_nlp()
        zeta, r0 = ca.SX.sym("zeta", mf.q), ca.SX.sym("r0", anchor_size(mf))
        x, _ = state_and_velocity(zeta, ca.SX.zeros(mf.q), r0, mf)
        self._state_fine = ca.Function("state", [zeta, r0], [x]).map(opt.fine_nodes)
        self._log_rel = _endpoint_log(mf)
        self._group_entries = [i for f in mf.groups for i in f.state]
        self.build_seconds = time.perf_counter() - start

    def _quadrature(self, points: int) -> tuple[np.ndarray, ...]:
        """`(s, weights, L, L @ Dm, mapped integrand)` for a CGL quadrature of `points` nodes."""
        s = cgl_nodes(points - 1)
        L = interpolation_matrix(self.options.degree, s)
        return s, clenshaw_curtis_weights(points - 1), L, L @ self._dm, self._integrand.map(points)

    def _build_nlp(self) -> ca.Function:
        """IPOPT on the interior node values, with an exact structured Hessian (see `_hessian`)."""
        D, q = self.options.degree, self.manifold.q
        _, w, L, LD, fmap = self._quad
        Z = ca.MX.sym("z", q, D - 1)
        P = ca.MX.sym("p", 2 * q + anchor_size(self.manifold))  # zeta0, zeta1, r0
        full = ca.horzcat(P[0:q], Z, P[q:2 * q])
        values, derivs = full @ ca.DM(L.T), full @ ca.DM(LD.T)
        anchor = P[2 * q:]
        z = ca.vec(Z)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        hessian = lam_f * self._hessian(values, derivs, anchor)
        hess_lag = ca.Function("nlp_hess_l", [z, P, lam_f, lam_g], [ca.triu(hessian)])
        nlp = {"x": z, "p": P, "f": fmap(values, derivs, anchor) @ ca.DM(w)}
        self._objective = ca.Function("energy", [z, P], [nlp["f"]])
        self._hess_lag = hess_lag
        ipopt = {"print_level": 0, "sb": "yes", "tol": self.options.tol,
                 "max_iter": self.options.max_iter}
        if self.options.time_limit is not None:
            ipopt["max_wall_time"] = self.options.time_limit
        opts = {"ipopt": ipopt, "print_time": False, "hess_lag": hess_lag}
        return ca.nlpsol("geodesic", "ipopt", nlp, opts)

    def _hessian(self, values: Any, derivs: Any, r0: Any) -> Any:
        """Exact Hessian of the quadrature energy in the interior node values `vec(Z)`.

        The node arguments `u_k = (zeta_k, dzeta_k) = A_k vec(Z) + const` are linear in `Z`, with
        `A_k = [kron(L[k, 1:-1], I_q); kron(LD[k, 1:-1], I_q)]`, so `Hess = sum_k w_k A_k^T H_k A_k`
        with `H_k (2q, 2q)` the integrand's Hessian at node k. Much cheaper than CasADi's default
        (a forward sweep per variable through every node), and equal to it (tested).
        """
        _, w, L, LD, _ = self._quad
        n_q = self.manifold.q
        zeta, dzeta = ca.SX.sym("zeta", n_q), ca.SX.sym("dzeta", n_q)
        p0 = ca.SX.sym("r0", anchor_size(self.manifold))
        H, _ = ca.hessian(self._integrand(zeta, dzeta, p0), ca.vertcat(zeta, dzeta))
        blocks = ca.Function("node_hessian", [zeta, dzeta, p0], [H]).map(len(w))(values, derivs,
                                                                                 r0)
        eye = np.eye(n_q)
        total = 0
        for k in range(len(w)):
            A = ca.DM(np.vstack([np.kron(L[k, 1:-1], eye), np.kron(LD[k, 1:-1], eye)]))
            total = total + w[k] * (A.T @ blocks[:, 2 * n_q * k:2 * n_q * (k + 1)] @ A)
        return total

    def _endpoints(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`(zeta0, zeta1) (q,)`: Euclidean coordinates of `a` and `b`, and on every group factor
        `0` and `Log(R0^T R1)`."""
        first = np.zeros(self.manifold.q)
        last = np.asarray(self._log_rel(a[self._group_entries], b[self._group_entries]),
                          dtype=np.float64).reshape(-1)
        for factor in self.manifold.euclidean:
            first[list(factor.tangent)] = a[list(factor.state)]
            last[list(factor.tangent)] = b[list(factor.state)]
        return first, last

    def _energy(self, full: np.ndarray, r0: np.ndarray, quad: tuple) -> float:
        _, w, L, LD, fmap = quad
        return float(np.asarray(fmap(full @ L.T, full @ LD.T, r0)).reshape(-1) @ w)

    def _run_ipopt(self, guess: np.ndarray, params: np.ndarray
                   ) -> tuple[np.ndarray | None, str, int]:
        """Interior node values `(q, D-1)` (None on failure), IPOPT's status and iterations."""
        try:
            sol = self._solver(x0=guess.reshape(-1, order="F"), p=params)
        except RuntimeError as exc:  # CasADi raises on evaluation errors inside IPOPT
            return None, f"exception: {str(exc).splitlines()[0]}", 0
        stats = self._solver.stats()
        z = np.asarray(sol["x"]).reshape(self.manifold.q, -1, order="F")
        return z, str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0))

    def _choose(self, z: np.ndarray | None, solver_status: str, straight: np.ndarray,
                e_straight: float, r0: np.ndarray
                ) -> tuple[np.ndarray, GeodesicStatus, str, float, float]:
        """Nodal path `(q, D+1)`, status, message and (coarse, fine) energies to report.

        IPOPT's path is kept unless IPOPT failed or its fine energy is not below the straight
        path's; then the straight path (a valid upper bound) is returned instead.
        """
        status = _IPOPT_STATUS.get(solver_status, GeodesicStatus.FALLBACK_STRAIGHT)
        if z is not None and status is not GeodesicStatus.FALLBACK_STRAIGHT:
            full = np.concatenate([straight[:, :1], z, straight[:, -1:]], axis=1)
            e_fine = self._energy(full, r0, self._fine)
            if np.isfinite(e_fine) and e_fine <= e_straight:
                return full, status, "", self._energy(full, r0, self._quad), e_fine
            message = f"returned path ({solver_status}) is no better than the straight path"
        else:
            message = f"IPOPT failed ({solver_status}); using the straight path"
        return (straight, GeodesicStatus.FALLBACK_STRAIGHT, message,
                self._energy(straight, r0, self._quad), e_straight)

    def solve(self, x0: Any, x0star: Any,
              in_domain: Callable[[np.ndarray], np.ndarray] | None = None) -> GeodesicResult:
        """Minimum-energy path from one state `x0 (n,)` to `x0star (n,)`.

        `in_domain(path (K, n)) -> (K,) bool` is evaluated at the fine nodes of the path.
        """
        a, b = validate_pairs(x0, x0star, self.manifold)
        if a.shape[0] != 1:
            raise InputError(f"solve takes one pair, got {a.shape[0]}; use geodesic_energy")
        a, b = a[0], b[0]
        start = time.perf_counter()
        first, last = self._endpoints(a, b)
        anchor = a[self._group_entries]
        straight = first[:, None] + np.outer(last - first, self._nodes)
        params = np.r_[first, last, anchor]
        z, solver_status, iterations = self._run_ipopt(straight[:, 1:-1], params)
        e_straight = self._energy(straight, anchor, self._fine)
        full, status, message, e_coarse, e_fine = self._choose(z, solver_status, straight,
                                                               e_straight, anchor)
        s_fine, _, L_fine, _, _ = self._fine
        path = np.asarray(self._state_fine(full @ L_fine.T, anchor)).T
        stays = None if in_domain is None else bool(np.all(np.asarray(in_domain(path))))
        opt = self.options
        return GeodesicResult(
            energy=e_coarse, energy_fine=e_fine,
            energy_straight=e_straight, status=status,
            solver_status=solver_status, iterations=iterations,
            seconds=time.perf_counter() - start, build_seconds=self.build_seconds, s=s_fine,
            path=path, in_domain=stays, degree=opt.degree, nodes=opt.nodes,
            fine_nodes=opt.fine_nodes, message=message,
        )


def geodesic_energy(metric_or_ckpt: Any, x0: Any, x0star: Any, *, scale_c: float = 1.0,
                    N_corr: Any = None, manifold: Manifold | None = None, degree: int = 8,
                    nodes: int | None = None, fine_nodes: int | None = None, tol: float = 1e-8,
                    max_iter: int = 200, time_limit: float | None = None,
                    in_domain: Callable[[np.ndarray], np.ndarray] | None = None,
                    ) -> list[GeodesicResult]:
    """Geodesic energies for pairs `x0 (B, n)` -> `x0star (B, n)` (or single `(n,)` states).

    `metric_or_ckpt`: a checkpoint (`.metric`, and `.system` with its `manifold()` hook), or,
    with `manifold`, a `DualMetric` or a constant metric `M (q, q)` (SPD). The energy uses
    `M' = scale_c M + N_corr`.
    `in_domain(path (K, n)) -> (K,) bool` marks whether the returned path stays in the domain.
    Returns one `GeodesicResult` per pair; IPOPT failures are reported, never raised.
    """
    options = GeodesicOptions(degree=degree, nodes=nodes, fine_nodes=fine_nodes, tol=tol,
                              max_iter=max_iter, time_limit=time_limit)
    solver = GeodesicSolver(metric_or_ckpt, scale_c=scale_c, N_corr=N_corr,
                            manifold=manifold, options=options)
    a, b = validate_pairs(x0, x0star, solver.manifold)
    return [solver.solve(a[i], b[i], in_domain) for i in range(a.shape[0])]

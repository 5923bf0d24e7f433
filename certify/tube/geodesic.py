"""Minimum-energy paths on R^6 x SO(3) under a learned or constant RCCM metric (CasADi + IPOPT).

The only module of the project that imports CasADi. Conventions (docs/design.md):
- state `x = [p, v, vec(R)]` (15,), vec row-major; intrinsic coordinates (q = 9).
- path `y(s) in R^6`, `R(s) = R0 Exp(phi(s))`, `phi(0) = 0`, `phi(1) = Log(R0^T R1)`; every
  coordinate of `y` and `phi` a Chebyshev polynomial of degree D, held by its values at the CGL
  nodes (`certify.tube.chebyshev`); the interior node values are IPOPT's variables.
- intrinsic velocity `v = [y'; s_rot Jr(phi) phi']`: `dR/ds = R hat(omega)` with
  `omega = Jr(phi) phi'`, i.e. `d vec(R)/ds = S_r,paper omega`; the unit basis is
  `S_r,paper / sqrt(2)`, so `v_rot = sqrt(2) omega` ("unit") or `omega` ("paper").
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
from rccm_verify.errors import InputError

__all__ = [
    "GeodesicSolver",
    "geodesic_energy",
    "metric_to_casadi",
    "so3_exp_sx",
    "so3_log_sx",
    "so3_jr_sx",
    "state_and_velocity",
]

# Squared-angle threshold for the Taylor branches; with terms to t^6 the truncation error there
# is below 1e-16 relative, and the closed forms above it lose at most ~eps/1e-2 to cancellation.
_SMALL = 1e-2
_NEAR_PI_COS = -0.9  # Log uses the symmetric-part (eigenvector) formula below this cos(angle)
_IPOPT_STATUS = {
    "Solve_Succeeded": GeodesicStatus.CONVERGED,
    "Solved_To_Acceptable_Level": GeodesicStatus.ACCEPTABLE,
    "Maximum_Iterations_Exceeded": GeodesicStatus.ITERATION_LIMIT,
    "Maximum_WallTime_Exceeded": GeodesicStatus.TIME_LIMIT,
    "Maximum_CpuTime_Exceeded": GeodesicStatus.TIME_LIMIT,
}


def _hat(w: Any) -> Any:
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]), ca.horzcat(w[2], 0, -w[0]), ca.horzcat(-w[1], w[0], 0)
    )


def _coefficients(phi: Any) -> tuple[Any, Any, Any]:
    """`sin t / t`, `(1 - cos t) / t^2`, `(t - sin t) / t^3` of `t = |phi|`, NaN-free at 0.

    `if_else` evaluates both branches, so the closed form sees the dummy angle 1 when small.
    """
    t2 = ca.dot(phi, phi)
    small = t2 < _SMALL
    t2s = ca.if_else(small, 1.0, t2)
    t = ca.sqrt(t2s)
    a = ca.if_else(small, 1 - t2 / 6 + t2**2 / 120 - t2**3 / 5040, ca.sin(t) / t)
    b = ca.if_else(small, 0.5 - t2 / 24 + t2**2 / 720 - t2**3 / 40320, (1 - ca.cos(t)) / t2s)
    c = ca.if_else(
        small, 1 / 6 - t2 / 120 + t2**2 / 5040 - t2**3 / 362880, (t - ca.sin(t)) / (t2s * t)
    )
    return a, b, c


def so3_exp_sx(phi: Any) -> Any:
    """Rodrigues `Exp(phi) = I + a K + b K^2`, `K = hat(phi)`; `phi` SX/MX (3, 1) -> (3, 3)."""
    a, b, _ = _coefficients(phi)
    K = _hat(phi)
    return ca.DM.eye(3) + a * K + b * (K @ K)


def so3_jr_sx(phi: Any) -> Any:
    """Right Jacobian `Jr(phi) = I - b K + c K^2`: `Exp(phi + d) = Exp(phi) Exp(Jr d + O(d^2))`."""
    _, b, c = _coefficients(phi)
    K = _hat(phi)
    return ca.DM.eye(3) - b * K + c * (K @ K)


def so3_log_sx(R: Any) -> Any:
    """`Log(R)` (3, 1) with |phi| <= pi for SX/MX `R (3, 3)`; stable at 0 and near pi.

    Generic: `phi = t / sin t * a`, `a = vee(R - R^T) / 2 = sin t n`; small angle:
    `asin(s)/s` series in `s^2 = |a|^2`; near pi: `n n^T = (sym(R) - cos t I) / (1 - cos t)`, the
    column with the largest diagonal normalised, signed to agree with `a`.
    """
    cos_t = ca.fmin(ca.fmax((ca.trace(R) - 1) / 2, -1.0), 1.0)
    a = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    s2 = ca.dot(a, a)
    small = ca.logic_and(s2 < _SMALL**2, cos_t > 0)
    sin_t = ca.sqrt(ca.if_else(small, 1.0, s2))
    t = ca.atan2(sin_t, cos_t)
    generic = ca.if_else(small, 1 + s2 / 6 + 3 * s2**2 / 40 + 5 * s2**3 / 112, t / sin_t) * a
    near_pi = cos_t < _NEAR_PI_COS
    nn = (0.5 * (R + R.T) - cos_t * ca.DM.eye(3)) / ca.if_else(near_pi, 1 - cos_t, 1.0)
    d = ca.diag(nn)
    k0 = ca.logic_and(d[0] >= d[1], d[0] >= d[2])
    k1 = ca.logic_and(ca.logic_not(k0), d[1] >= d[2])
    col = ca.if_else(k0, nn[:, 0], ca.if_else(k1, nn[:, 1], nn[:, 2]))
    dk = ca.if_else(k0, d[0], ca.if_else(k1, d[1], d[2]))
    n = col / ca.sqrt(ca.fmax(dk, 1e-300))
    n = ca.if_else(ca.dot(n, a) < 0, -n, n)
    t_pi = ca.atan2(ca.sqrt(s2), cos_t)
    return ca.if_else(near_pi, t_pi * n, generic)


def metric_to_casadi(metric: Any) -> ca.Function:
    """SX Function `W: x (15, 1) -> (q, q)` equal to `metric(x)` of a torch `DualMetric`.

    Layout (networks contract): `Theta = MLP(x[in_indices])` reshaped row-major to (q, q), tanh
    between the `nn.Linear` layers of `metric.theta.layers` and none after the last,
    `W = Theta^T Theta + I / m_up`. Weights are copied in float64.
    """
    spec = MetricSpec.from_metric(metric)
    x = ca.SX.sym("x", 15)
    h = ca.vertcat(*[x[i] for i in spec.in_indices])
    for k, (weight, bias) in enumerate(spec.layers):
        h = ca.DM(weight) @ h + (ca.DM(bias) if bias is not None else 0)
        if k < len(spec.layers) - 1:
            h = ca.tanh(h)
    theta = ca.reshape(h, spec.q, spec.q).T  # CasADi reshapes column-major; ours is row-major
    W = theta.T @ theta + ca.DM.eye(spec.q) / spec.m_up
    return ca.Function("W", [x], [W])


def state_and_velocity(q: Any, dq: Any, r0: Any, s_rot: float) -> tuple[Any, Any]:
    """Path point `x (15,)` and intrinsic velocity `v (9,)` from `q = (y, phi)`, `dq = dq/ds`.

    `R = R0 Exp(phi)` (`r0 = vec(R0)`, row-major), `v = [y'; s_rot Jr(phi) phi']`.
    """
    R = ca.reshape(r0, 3, 3).T @ so3_exp_sx(q[6:])
    x = ca.vertcat(q[:6], ca.reshape(R.T, 9, 1))
    return x, ca.vertcat(dq[:6], s_rot * (so3_jr_sx(q[6:]) @ dq[6:]))


def _integrand(metric: Any, s_rot: float, scale_c: float, N_corr: np.ndarray | None
               ) -> ca.Function:
    """SX Function `(q (9,), dq (9,), r0 (9,)) -> v^T M' v` at one node; `r0 = vec(R0)` row-major."""
    q, dq, r0 = ca.SX.sym("q", 9), ca.SX.sym("dq", 9), ca.SX.sym("r0", 9)
    x, v = state_and_velocity(q, dq, r0, s_rot)
    if isinstance(metric, np.ndarray):
        value = scale_c * ca.dot(v, ca.DM(metric) @ v)
    else:
        value = scale_c * ca.dot(v, ca.solve(metric_to_casadi(metric)(x), v))
    if N_corr is not None:
        value = value + ca.dot(v, ca.DM(N_corr) @ v)
    return ca.Function("integrand", [q, dq, r0], [value])


class GeodesicSolver:
    """One IPOPT problem, built once for a metric and options, solved for many endpoint pairs."""

    def __init__(self, metric_or_ckpt: Any, *, scale_c: float = 1.0, N_corr: Any = None,
                 tangent_scale: str | None = None, options: GeodesicOptions | None = None) -> None:
        start = time.perf_counter()
        self.options = options if options is not None else GeodesicOptions()
        self.metric, self.s_rot, self.scale_c, self.N_corr = resolve_metric(
            metric_or_ckpt, scale_c, N_corr, tangent_scale
        )
        opt = self.options
        self._integrand = _integrand(self.metric, self.s_rot, self.scale_c, self.N_corr)
        self._dm = differentiation_matrix(opt.degree)
        self._nodes = cgl_nodes(opt.degree)
        self._quad = self._quadrature(opt.nodes)
        self._fine = self._quadrature(opt.fine_nodes)
        self._solver = self._build_nlp()
        phi = ca.SX.sym("phi", 3)
        r0 = ca.SX.sym("r0", 9)
        rot = ca.reshape(r0, 3, 3).T @ so3_exp_sx(phi)
        self._vec_rot = ca.Function("vec_rot", [phi, r0], [ca.reshape(rot.T, 9, 1)])
        self._vec_rot_fine = self._vec_rot.map(opt.fine_nodes)
        r1 = ca.SX.sym("r1", 9)
        rel = ca.reshape(r0, 3, 3) @ ca.reshape(r1, 3, 3).T  # R0^T R1 from row-major vecs
        self._log_rel = ca.Function("log_rel", [r0, r1], [so3_log_sx(rel)])
        self.build_seconds = time.perf_counter() - start

    def _quadrature(self, points: int) -> tuple[np.ndarray, ...]:
        """`(s, weights, L, L @ Dm, mapped integrand)` for a CGL quadrature of `points` nodes."""
        s = cgl_nodes(points - 1)
        L = interpolation_matrix(self.options.degree, s)
        return s, clenshaw_curtis_weights(points - 1), L, L @ self._dm, self._integrand.map(points)

    def _build_nlp(self) -> ca.Function:
        """IPOPT on the interior node values, with an exact structured Hessian (see `_hessian`)."""
        D = self.options.degree
        _, w, L, LD, fmap = self._quad
        Z = ca.MX.sym("z", 9, D - 1)
        P = ca.MX.sym("p", 24)  # y0 (6), y1 (6), phi1 (3), vec(R0) (9)
        full = ca.horzcat(ca.vertcat(P[0:6], ca.MX.zeros(3)), Z, P[6:15])
        values, derivs = full @ ca.DM(L.T), full @ ca.DM(LD.T)
        z = ca.vec(Z)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", 0)
        hessian = lam_f * self._hessian(values, derivs, P[15:24])
        hess_lag = ca.Function("nlp_hess_l", [z, P, lam_f, lam_g], [ca.triu(hessian)])
        nlp = {"x": z, "p": P, "f": fmap(values, derivs, P[15:24]) @ ca.DM(w)}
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

        The node arguments `u_k = (q_k, dq_k) = A_k vec(Z) + const` are linear in `Z`, with
        `A_k = [kron(L[k, 1:-1], I9); kron(LD[k, 1:-1], I9)]`, so `Hess = sum_k w_k A_k^T H_k A_k`
        with `H_k (18, 18)` the integrand's Hessian at node k. Much cheaper than CasADi's default
        (a forward sweep per variable through every node), and equal to it (tested).
        """
        _, w, L, LD, _ = self._quad
        q, dq, p0 = ca.SX.sym("q", 9), ca.SX.sym("dq", 9), ca.SX.sym("r0", 9)
        H, _ = ca.hessian(self._integrand(q, dq, p0), ca.vertcat(q, dq))
        blocks = ca.Function("node_hessian", [q, dq, p0], [H]).map(len(w))(values, derivs, r0)
        eye = np.eye(9)
        total = 0
        for k in range(len(w)):
            A = ca.DM(np.vstack([np.kron(L[k, 1:-1], eye), np.kron(LD[k, 1:-1], eye)]))
            total = total + w[k] * (A.T @ blocks[:, 18 * k:18 * (k + 1)] @ A)
        return total

    def _energy(self, full: np.ndarray, r0: np.ndarray, quad: tuple) -> float:
        _, w, L, LD, fmap = quad
        return float(np.asarray(fmap(full @ L.T, full @ LD.T, r0)).reshape(-1) @ w)

    def _run_ipopt(self, guess: np.ndarray, params: np.ndarray
                   ) -> tuple[np.ndarray | None, str, int]:
        """Interior node values `(9, D-1)` (None on failure), IPOPT's status and iterations."""
        try:
            sol = self._solver(x0=guess.reshape(-1, order="F"), p=params)
        except RuntimeError as exc:  # CasADi raises on evaluation errors inside IPOPT
            return None, f"exception: {str(exc).splitlines()[0]}", 0
        stats = self._solver.stats()
        z = np.asarray(sol["x"]).reshape(9, -1, order="F")
        return z, str(stats.get("return_status", "unknown")), int(stats.get("iter_count", 0))

    def _choose(self, z: np.ndarray | None, solver_status: str, straight: np.ndarray,
                e_straight: float, r0: np.ndarray
                ) -> tuple[np.ndarray, GeodesicStatus, str, float, float]:
        """Nodal path `(9, D+1)`, status, message and (coarse, fine) energies to report.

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
        """Minimum-energy path from one state `x0 (15,)` to `x0star (15,)`.

        `in_domain(path (K, 15)) -> (K,) bool` is evaluated at the fine nodes of the path.
        """
        a, b = validate_pairs(x0, x0star)
        if a.shape[0] != 1:
            raise InputError(f"solve takes one pair, got {a.shape[0]}; use geodesic_energy")
        a, b = a[0], b[0]
        start = time.perf_counter()
        phi1 = np.asarray(self._log_rel(a[6:], b[6:])).reshape(3)
        first, last = np.r_[a[:6], np.zeros(3)], np.r_[b[:6], phi1]
        straight = first[:, None] + np.outer(last - first, self._nodes)
        params = np.r_[a[:6], b[:6], phi1, a[6:]]
        z, solver_status, iterations = self._run_ipopt(straight[:, 1:-1], params)
        e_straight = self._energy(straight, a[6:], self._fine)
        full, status, message, e_coarse, e_fine = self._choose(z, solver_status, straight,
                                                               e_straight, a[6:])
        s_fine, _, L_fine, _, _ = self._fine
        samples = full @ L_fine.T
        rot = np.asarray(self._vec_rot_fine(samples[6:], a[6:])).T
        path = np.concatenate([samples[:6].T, rot], axis=1)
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
                    N_corr: Any = None, tangent_scale: str | None = None, degree: int = 8,
                    nodes: int | None = None, fine_nodes: int | None = None, tol: float = 1e-8,
                    max_iter: int = 200, time_limit: float | None = None,
                    in_domain: Callable[[np.ndarray], np.ndarray] | None = None,
                    ) -> list[GeodesicResult]:
    """Geodesic energies for pairs `x0 (B, 15)` -> `x0star (B, 15)` (or single `(15,)` states).

    `metric_or_ckpt`: a checkpoint (`.metric`, `.system.params.tangent_scale`), a `DualMetric`,
    or a constant metric `M (9, 9)` (SPD). The energy uses `M' = scale_c M + N_corr`.
    `in_domain(path (K, 15)) -> (K,) bool` marks whether the returned path stays in the domain.
    Returns one `GeodesicResult` per pair; IPOPT failures are reported, never raised.
    """
    options = GeodesicOptions(degree=degree, nodes=nodes, fine_nodes=fine_nodes, tol=tol,
                              max_iter=max_iter, time_limit=time_limit)
    a, b = validate_pairs(x0, x0star)
    solver = GeodesicSolver(metric_or_ckpt, scale_c=scale_c, N_corr=N_corr,
                            tangent_scale=tangent_scale, options=options)
    return [solver.solve(a[i], b[i], in_domain) for i in range(a.shape[0])]

"""Rotation groups in CasADi expressions: SO(3) Exp, Log and right Jacobian, SO(2) Exp and Log,
and the per-factor dispatch the geodesic solver uses (`rccm_verify.systems.manifold`).

Matrices are stored row-major in the state (`vec(R)`); CasADi reshapes column-major, so
`row_major_matrix` transposes. Every function takes and returns SX/MX expressions.
"""

from __future__ import annotations

from typing import Any

import casadi as ca

from rccm_verify.systems.manifold import GroupFactor

__all__ = ["so3_exp_sx", "so3_jr_sx", "so3_log_sx", "so2_exp_sx", "so2_log_sx",
           "row_major_matrix", "group_exp", "group_log", "group_velocity"]

# Squared-angle threshold for the Taylor branches; with terms to t^6 the truncation error there
# is below 1e-16 relative, and the closed forms above it lose at most ~eps/1e-2 to cancellation.
_SMALL = 1e-2
_NEAR_PI_COS = -0.9  # Log uses the symmetric-part (eigenvector) formula below this cos(angle)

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


def so2_exp_sx(phi: Any) -> Any:
    """`Exp(phi) = [[cos, -sin], [sin, cos]]` for an SX/MX scalar `phi` -> (2, 2)."""
    c, s = ca.cos(phi), ca.sin(phi)
    return ca.vertcat(ca.horzcat(c, -s), ca.horzcat(s, c))


def so2_log_sx(R: Any) -> Any:
    """`Log(R)` in (-pi, pi] for SX/MX `R (2, 2)`: `atan2(R[1, 0], R[0, 0])`."""
    return ca.atan2(R[1, 0], R[0, 0])


def row_major_matrix(vec: Any, k: int) -> Any:
    """The `k x k` matrix of a row-major `vec (k*k, 1)` (CasADi reshapes column-major)."""
    return ca.reshape(vec, k, k).T


def group_exp(factor: GroupFactor, phi: Any) -> Any:
    """`Exp(phi)` of the factor's group (SO(3): `phi (3, 1)`; SO(2): a scalar)."""
    return so3_exp_sx(phi) if factor.group == "SO3" else so2_exp_sx(phi)


def group_log(factor: GroupFactor, R: Any) -> Any:
    """`Log(R)` of the factor's group (SO(3): `(3, 1)`; SO(2): a scalar)."""
    return so3_log_sx(R) if factor.group == "SO3" else so2_log_sx(R)


def group_velocity(factor: GroupFactor, phi: Any, dphi: Any) -> Any:
    """The factor's intrinsic velocity rows `s Jr(phi) phi'` (`Jr = 1` on SO(2))."""
    jr = so3_jr_sx(phi) @ dphi if factor.group == "SO3" else dphi
    return factor.velocity_scale * jr

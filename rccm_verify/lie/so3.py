"""The rotation group SO(3) in batched torch: hat/vee, exp/log, right Jacobians, projection,
Euler angles and the geometric attitude error.

Conventions (docs/design.md): every function takes an arbitrary leading batch shape, vectors are
`(*B, 3)` and matrices `(*B, 3, 3)`; `vee(S) = (S[2,1], S[0,2], S[1,0])` and `hat(v) w = v x w`;
Euler angles are `rpy = (roll, pitch, yaw)` with `R = Rz(yaw) Ry(pitch) Rx(roll)`.
Formulas follow Sola, Deray, Atchuthan, "A micro Lie theory for state estimation in robotics"
(arXiv:1812.01537), eqs. (143)-(146) for Jr and Jr^-1. Branches that would divide by zero are
evaluated on safe dummy inputs and selected with `torch.where`, so values and gradients stay
finite at angle 0 and angle pi in float32 and float64.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = [
    "RotationError",
    "hat",
    "vee",
    "exp",
    "log",
    "right_jacobian",
    "right_jacobian_inv",
    "project_to_rotation",
    "is_rotation",
    "check_rotation",
    "rotation_defect",
    "from_euler",
    "to_euler",
    "attitude_error",
]

# Below this squared angle (or squared sine) the Taylor series are used. With the terms kept
# below, the truncation error at the threshold is < 1e-17 relative, and the closed forms above
# it lose at most ~eps/1e-2 to cancellation (about 1e-14 in float64).
_SMALL = 1e-2
# log switches to the eigenvector formula when cos(angle) < this (angle > ~154 degrees), where
# theta/sin(theta) would amplify rounding in the antisymmetric part.
_NEAR_PI_COS = -0.9


class RotationError(InputError, ValueError):
    """A matrix that should be a rotation is not (a `ValueError` and a `UserError`)."""


def _poly(x: Tensor, coeffs: tuple[float, ...]) -> Tensor:
    """Horner evaluation of sum_k coeffs[k] x^k."""
    out = torch.full_like(x, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        out = out * x + c
    return out


def _sinc_sq(t2: Tensor) -> Tensor:
    """sin(t)/t as a function of t^2 (shape preserved), finite with finite gradient at 0."""
    small = t2 < _SMALL
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    series = _poly(t2, (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800))
    return torch.where(small, series, torch.sin(t) / t)


def hat(v: Tensor) -> Tensor:
    """Skew matrix of `v (*B, 3)` -> `(*B, 3, 3)` with `hat(v) w = v x w`."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    rows = (torch.stack((o, -z, y), -1), torch.stack((z, o, -x), -1), torch.stack((-y, x, o), -1))
    return torch.stack(rows, -2)


def vee(S: Tensor) -> Tensor:
    """Inverse of `hat`: `(*B, 3, 3) -> (*B, 3)`, `(S[2,1], S[0,2], S[1,0])` (no symmetrization)."""
    return torch.stack((S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]), -1)


def _eye_like(M: Tensor) -> Tensor:
    return torch.eye(3, dtype=M.dtype, device=M.device).expand(M.shape[:-2] + (3, 3))


def exp(phi: Tensor) -> Tensor:
    """Rodrigues: `phi (*B, 3) -> R (*B, 3, 3)`, `R = I + a hat + b hat^2`.

    `a = sin t / t`, `b = (1 - cos t)/t^2 = sinc(t/2)^2 / 2` (cancellation-free form).
    """
    t2 = (phi * phi).sum(-1)
    a = _sinc_sq(t2)[..., None, None]
    b = 0.5 * _sinc_sq(0.25 * t2).square()[..., None, None]
    K = hat(phi)
    return _eye_like(K) + a * K + b * (K @ K)


def log(R: Tensor) -> Tensor:
    """Rotation vector `phi (*B, 3)` with `|phi| <= pi` and `exp(phi) = R` for `R (*B, 3, 3)`.

    Three branches: series of asin(s)/s near 0, `atan2(s, c)/s` in general, and near pi the axis
    from the rank-one part `(sym(R) - c I)/(1 - c) = n n^T`, signed by the antisymmetric part.
    """
    s_vec = 0.5 * vee(R - R.transpose(-1, -2))  # sin(t) n
    c = 0.5 * (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0)  # cos(t)
    s2 = (s_vec * s_vec).sum(-1)
    small = (s2 < _SMALL) & (c > 0)
    near_pi = c < _NEAR_PI_COS
    generic = ~(small | near_pi)
    # near 0: theta/sin(theta) = asin(s)/s, a series in s^2 with coefficients
    # (2k)! / (4^k k!^2 (2k+1)).
    asin_coeffs = (1.0, 1 / 6, 3 / 40, 5 / 112, 35 / 1152, 63 / 2816, 231 / 13312, 143 / 10240)
    f_small = _poly(torch.where(small, s2, torch.zeros_like(s2)), asin_coeffs)
    # generic: theta / sin(theta) with both taken from (s, c); safe inputs elsewhere.
    s_safe = torch.sqrt(torch.where(generic, s2, torch.ones_like(s2)))
    c_safe = torch.where(generic, c, torch.zeros_like(c))
    f_gen = torch.atan2(s_safe, c_safe) / s_safe
    factor = torch.where(small, f_small, f_gen)
    phi_regular = factor[..., None] * s_vec
    return torch.where(near_pi[..., None], _log_near_pi(R, near_pi), phi_regular)


def _log_near_pi(R: Tensor, mask: Tensor) -> Tensor:
    """Axis-angle from the symmetric part, valid where cos(angle) < 0; dummy input elsewhere."""
    dummy = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=R.dtype, device=R.device))
    Rs = torch.where(mask[..., None, None], R, dummy.expand_as(R))
    c = 0.5 * (Rs.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0)
    sym = 0.5 * (Rs + Rs.transpose(-1, -2))
    nn = (sym - c[..., None, None] * _eye_like(Rs)) / (1.0 - c)[..., None, None]
    k = nn.diagonal(dim1=-2, dim2=-1).argmax(-1)  # largest diagonal entry is >= 1/3
    col = torch.take_along_dim(nn, k[..., None, None], dim=-1)[..., 0]  # (*B, 3)
    diag_k = torch.take_along_dim(col, k[..., None], dim=-1)
    n = col / torch.sqrt(diag_k)
    s_vec = 0.5 * vee(Rs - Rs.transpose(-1, -2))
    dot = (n * s_vec).sum(-1)
    sign = torch.where(dot >= 0, torch.ones_like(dot), -torch.ones_like(dot))
    n = sign[..., None] * n
    theta = torch.atan2(sign * dot, c)
    return theta[..., None] * n


def right_jacobian(phi: Tensor) -> Tensor:
    """`Jr(phi) (*B, 3, 3) = I - (1 - cos t)/t^2 hat + (t - sin t)/t^3 hat^2`.

    Defined by `exp(phi + d) = exp(phi) exp(Jr(phi) d + O(d^2))`.
    """
    t2 = (phi * phi).sum(-1)
    a = 0.5 * _sinc_sq(0.25 * t2).square()
    small = t2 < _SMALL
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    b_series = _poly(t2, (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800))
    b = torch.where(small, b_series, (t - torch.sin(t)) / t**3)
    K = hat(phi)
    return _eye_like(K) - a[..., None, None] * K + b[..., None, None] * (K @ K)


def right_jacobian_inv(phi: Tensor) -> Tensor:
    """`Jr(phi)^-1 (*B, 3, 3) = I + hat/2 + (1/t^2 - cot(t/2)/(2t)) hat^2` for `|phi| < 2 pi`."""
    t2 = (phi * phi).sum(-1)
    small = t2 < _SMALL
    t = torch.sqrt(torch.where(small, torch.ones_like(t2), t2))
    half = 0.5 * t
    c_direct = 1.0 / t2.where(~small, torch.ones_like(t2)) - torch.cos(half) / (
        2.0 * t * torch.sin(half)
    )
    c_series = _poly(t2, (1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160))
    coef = torch.where(small, c_series, c_direct)
    K = hat(phi)
    return _eye_like(K) + 0.5 * K + coef[..., None, None] * (K @ K)


def project_to_rotation(M: Tensor) -> Tensor:
    """Nearest rotation in Frobenius norm to `M (*B, 3, 3)`: `U diag(1, 1, det(U V^T)) V^T`.

    Gradients through the SVD are undefined where singular values coincide (e.g. at a rotation);
    use this for re-projection, not inside a loss.
    """
    U, _, Vh = torch.linalg.svd(M)
    d = torch.linalg.det(U @ Vh)
    ones = torch.ones_like(d)
    D = torch.diag_embed(torch.stack((ones, ones, torch.sign(d)), -1))
    return U @ D @ Vh


def is_rotation(R: Tensor, tol: float = 1e-6) -> Tensor:
    """Bool `(*B,)`: finite, `max|R^T R - I| <= tol` and `|det R - 1| <= tol`."""
    if R.shape[-2:] != (3, 3):
        raise RotationError(f"expected a (..., 3, 3) tensor, got shape {tuple(R.shape)}")
    finite = torch.isfinite(R).all(-1).all(-1)
    Rf = torch.where(finite[..., None, None], R, _eye_like(R))
    ortho = (Rf.transpose(-1, -2) @ Rf - _eye_like(Rf)).abs().amax((-2, -1)) <= tol
    det_ok = (torch.linalg.det(Rf) - 1.0).abs() <= tol
    return finite & ortho & det_ok


def check_rotation(R: Tensor, tol: float = 1e-6, name: str = "R") -> None:
    """Raise `RotationError` (a `ValueError`) naming the batch indices where `R` is no rotation."""
    ok = is_rotation(R, tol)
    if not bool(ok.all()):
        bad = torch.nonzero(~ok.reshape(ok.shape if ok.dim() else (1,))).tolist()
        shown = ", ".join(str(tuple(i) if len(i) > 1 else i[0]) for i in bad[:10])
        more = f" and {len(bad) - 10} more" if len(bad) > 10 else ""
        raise RotationError(
            f"{name} is not a rotation (tol={tol:g}) at batch index {shown}{more}"
        )


def rotation_defect(R: Tensor, tol: float = 1e-6) -> str:
    """Why the one matrix `R (3, 3)` is not a rotation and how to fix that, as one phrase
    (`""` when `is_rotation(R, tol)`): a reflection (det R < 0), `|R^T R - I|` or `det R` off."""
    if R.shape != (3, 3):
        raise RotationError(f"expected a (3, 3) matrix, got shape {tuple(R.shape)}")
    if bool(is_rotation(R, tol)):
        return ""
    if not bool(torch.isfinite(R).all()):
        return "it has NaN or inf entries"
    Rd = R.double()
    ortho = float((Rd.T @ Rd - torch.eye(3, dtype=Rd.dtype)).abs().max())
    det = float(torch.linalg.det(Rd))
    parts = []
    if det < 0:
        parts.append(f"det R = {det:.3g} (a reflection)")
    elif abs(det - 1.0) > tol:
        parts.append(f"det R = {det:.6g}")
    if ortho > tol:
        parts.append(f"|R^T R - I| = {ortho:.3g} > {tol:g}")
    return (", ".join(parts) + "; project it onto SO(3) first, e.g. with "
            "rccm_verify.lie.so3.project_to_rotation (the SVD M = U S V^T gives "
            "U diag(1, 1, det(U V^T)) V^T)")


def from_euler(rpy: Tensor) -> Tensor:
    """`rpy (*B, 3) = (roll, pitch, yaw)` -> `R = Rz(yaw) Ry(pitch) Rx(roll)` `(*B, 3, 3)`."""
    cr, cp, cy = torch.cos(rpy).unbind(-1)
    sr, sp, sy = torch.sin(rpy).unbind(-1)
    rows = (
        torch.stack((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr), -1),
        torch.stack((sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr), -1),
        torch.stack((-sp, cp * sr, cp * cr), -1),
    )
    return torch.stack(rows, -2)


def to_euler(R: Tensor) -> Tensor:
    """Inverse of `from_euler`: `(*B, 3, 3) -> rpy (*B, 3)` with pitch in [-pi/2, pi/2].

    At gimbal lock (|pitch| = pi/2) roll is set to 0 and yaw absorbs the rotation.
    """
    cp2 = R[..., 0, 0].square() + R[..., 1, 0].square()
    lock = cp2 < 1e-20 if R.dtype == torch.float64 else cp2 < 1e-10
    cp = torch.sqrt(torch.where(lock, torch.ones_like(cp2), cp2))
    pitch = torch.where(
        lock, -torch.sign(R[..., 2, 0]) * (0.5 * math.pi), torch.atan2(-R[..., 2, 0], cp)
    )
    one, zero = torch.ones_like(cp2), torch.zeros_like(cp2)
    roll = torch.where(
        lock, zero, torch.atan2(R[..., 2, 1].where(~lock, zero), R[..., 2, 2].where(~lock, one))
    )
    yaw_reg = torch.atan2(R[..., 1, 0].where(~lock, zero), R[..., 0, 0].where(~lock, one))
    yaw_lock = torch.atan2(-R[..., 0, 1].where(lock, zero), R[..., 1, 1].where(lock, one))
    return torch.stack((roll, pitch, torch.where(lock, yaw_lock, yaw_reg)), -1)


def attitude_error(R: Tensor, R_star: Tensor) -> Tensor:
    """Geometric attitude error `e_R = 0.5 vee(R*^T R - R^T R*)` `(*B, 3)` (zero iff R = R*)."""
    E = R_star.transpose(-1, -2) @ R
    return 0.5 * vee(E - E.transpose(-1, -2))

"""The rotation group SO(2) in batched torch: hat/vee, exp/log, geodesic distance, checks.

Conventions (docs/design.md): every function takes an arbitrary leading batch shape; angles are
`(*B,)`, matrices `(*B, 2, 2)`. `hat(a) = [[0, -a], [a, 0]]` (so `hat(a) v` turns `v` by a
right angle and scales it by `a`), `vee` is its inverse (`S[1, 0]`), `exp(a) = [[cos a, -sin a],
[sin a, cos a]]` and `log(R)` is the angle in `(-pi, pi]`. `log` reads the angle from both the
antisymmetric and the symmetric part, `atan2(R10 - R01, R00 + R11)`, which is the angle of the
nearest rotation for any matrix (not only exact rotations) and has finite gradients away from
`R00 + R11 = R10 - R01 = 0`. SO(2) is abelian, so `log(R1^T R2) = wrap(a2 - a1)` and the
geodesic distance is `|log(R1^T R2)|` (Sola, Deray, Atchuthan, arXiv:1812.01537, sec. IV-A).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = ["RotationError", "hat", "vee", "exp", "log", "distance", "is_rotation",
           "check_rotation", "project_to_rotation"]


class RotationError(InputError, ValueError):
    """A matrix that should be a 2x2 rotation is not (a `ValueError` and a `UserError`)."""


def _check_square(R: Tensor) -> None:
    if R.shape[-2:] != (2, 2):
        raise RotationError(f"expected a (..., 2, 2) tensor, got shape {tuple(R.shape)}")


def hat(a: Tensor) -> Tensor:
    """`a (*B,)` -> `[[0, -a], [a, 0]] (*B, 2, 2)`."""
    o = torch.zeros_like(a)
    return torch.stack((torch.stack((o, -a), -1), torch.stack((a, o), -1)), -2)


def vee(S: Tensor) -> Tensor:
    """Inverse of `hat`: `(*B, 2, 2) -> (*B,)`, the entry `S[1, 0]` (no antisymmetrization)."""
    return S[..., 1, 0]


def exp(a: Tensor) -> Tensor:
    """`a (*B,)` -> `R (*B, 2, 2) = [[cos a, -sin a], [sin a, cos a]]`."""
    c, s = torch.cos(a), torch.sin(a)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def log(R: Tensor) -> Tensor:
    """Angle `(*B,)` in `(-pi, pi]` with `exp(log(R)) = R` for a rotation `R (*B, 2, 2)`.

    `atan2(R10 - R01, R00 + R11)`; the value `-pi` (a negative zero sine) is mapped to `pi`.
    """
    _check_square(R)
    a = torch.atan2(R[..., 1, 0] - R[..., 0, 1], R[..., 0, 0] + R[..., 1, 1])
    return torch.where(a <= -math.pi, a + 2.0 * math.pi, a)


def distance(R1: Tensor, R2: Tensor) -> Tensor:
    """Geodesic distance `|log(R1^T R2)| (*B,)` in `[0, pi]`, symmetric in its arguments."""
    return log(R1.transpose(-1, -2) @ R2).abs()


def project_to_rotation(M: Tensor) -> Tensor:
    """Nearest rotation in the Frobenius norm to `M (*B, 2, 2)`: `exp(log(M))`."""
    return exp(log(M))


def is_rotation(R: Tensor, tol: float = 1e-6) -> Tensor:
    """Bool `(*B,)`: finite, `max|R^T R - I| <= tol` and `|det R - 1| <= tol`."""
    _check_square(R)
    finite = torch.isfinite(R).all(-1).all(-1)
    eye = torch.eye(2, dtype=R.dtype, device=R.device).expand(R.shape)
    Rf = torch.where(finite[..., None, None], R, eye)
    ortho = (Rf.transpose(-1, -2) @ Rf - eye).abs().amax((-2, -1)) <= tol
    det = Rf[..., 0, 0] * Rf[..., 1, 1] - Rf[..., 0, 1] * Rf[..., 1, 0]
    return finite & ortho & ((det - 1.0).abs() <= tol)


def check_rotation(R: Tensor, tol: float = 1e-6, name: str = "R") -> None:
    """Raise `RotationError` naming the (flat) batch indices where `R` is no rotation."""
    ok = is_rotation(R, tol).reshape(-1)
    if not bool(ok.all()):
        bad = torch.nonzero(~ok).flatten().tolist()
        shown = ", ".join(str(i) for i in bad[:10])
        more = f" and {len(bad) - 10} more" if len(bad) > 10 else ""
        raise RotationError(f"{name} is not a rotation (tol={tol:g}) at batch index {shown}{more}")

"""The quadrotor's closed-form `FieldTerms`: its fields `f, b_0..b_3[, b_w0..b_w5]`, their
constant Jacobians `dv/dx` and the `S_v` terms, which `rccm_verify.conditions.terms` would
otherwise compute by forward-mode differentiation (both routes are tested against each other).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from rccm_verify.lie.so3 import hat
from rccm_verify.systems.base import FieldTerms

__all__ = ["quadrotor_field_terms"]

POS = slice(0, 3)
VEL = slice(3, 6)
ROT = slice(6, 15)


def quadrotor_field_terms(system: Any, x: Tensor, robust: bool = True,
                          full_jacobian: bool = True) -> FieldTerms:
    """`FieldTerms` of the quadrotor `system` at `x (B, 15)`.

    `dv/dx` is constant (the fields are affine in `v` and `vec(R)`); on tangent vectors it
    is `dv/dx S`, with `S = diag(I6, c S_r)`.
    """
    R = x[..., ROT].unflatten(-1, (3, 3))
    Sr_t = system.S_r(x).transpose(-1, -2)  # (B, 3, 9): rows vec(R hat e_k)
    B, F = x.shape[0], 1 + system.m + (system.p if robust else 0)
    g = x.new_tensor((0.0, 0.0, -system.params.gravity)).expand(B, 1, 3)
    pos = torch.cat((x[:, None, VEL], x.new_zeros(B, F - 1, 3)), 1)
    vel = [g, R[:, None, :, 2], x.new_zeros(B, 3, 3)]
    rot = [x.new_zeros(B, 2, 9), Sr_t]
    if robust:
        vel += [torch.eye(3, dtype=x.dtype, device=x.device).expand(B, 3, 3), x.new_zeros(B, 3, 3)]
        rot += [x.new_zeros(B, 3, 9), Sr_t]
    fields = torch.cat((pos, torch.cat(vel, 1), torch.cat(rot, 1)), -1)
    J = _field_jacobian(F, x.dtype, x.device)  # (F, 15, 15)
    if full_jacobian:
        field_jac = J.expand(B, F, 15, 15)
    else:  # dv/dx S with S = diag(I6, c S_r): the rotation columns go through c S_r
        rot_cols = torch.einsum("fik,bjk->bfij", J[:, :, ROT], system.basis_scale * Sr_t)
        field_jac = torch.cat((J[:, :, :6].expand(B, F, 15, 6), rot_cols), -1)
    # S_b0 = P_S^T d(R e3)/dx S: rows v, columns omega_k: c R hat(e_k) e3 = -c R hat(e3) e_k.
    e3 = x.new_tensor((0.0, 0.0, 1.0))
    S_b0 = torch.nn.functional.pad(-system.basis_scale * (R @ hat(e3)), (6, 0, 3, 3))
    const = _constant_S_fields(F, x.dtype, x.device)  # (F, 9, 9), zero for b_0
    S_fields = torch.cat((const[:1].expand(B, 1, 9, 9), S_b0.unsqueeze(1),
                          const[2:].expand(B, F - 2, 9, 9)), 1)
    return FieldTerms(fields, field_jac, S_fields)


def _rotation_field_jacobian(k: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """`d vec(R hat e_k) / d vec(R)` `(9, 9)` (row-major vec): `kron(I3, hat(e_k)^T)`."""
    e_k = torch.eye(3, dtype=dtype, device=device)[k]
    return torch.kron(torch.eye(3, dtype=dtype, device=device), hat(e_k).T.contiguous())


def _field_jacobian(F: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Constant `dv_k/dx (F, 15, 15)` of the fields `f, b_0..b_3[, b_w0..b_w5]`."""
    J = torch.zeros(F, 15, 15, dtype=dtype, device=device)
    J[0, POS, VEL] = torch.eye(3, dtype=dtype, device=device)  # f = [v; g; 0]
    J[1, (3, 4, 5), (8, 11, 14)] = 1.0  # b_0 = [0; R e3; 0]: R[i, 2] = x[6 + 3 i + 2]
    for k in range(3):  # b_{1+k} (and b_w{3+k}), field rows 2 + k (and 8 + k) = [0; 0; vec(R hat e_k)]
        for i in (2 + k, 8 + k)[: 1 if F == 5 else 2]:
            J[i, ROT, ROT] = _rotation_field_jacobian(k, dtype, device)
    return J


def _constant_S_fields(F: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """`S_v (F, 9, 9)` of every field but `b_0` (left zero): `S_f` has I3 in the (p, v) block;
    `vec(R hat e_k)` gives `P_S^T c vec(R hat(e_j x e_k))` in column j, i.e. `-hat(e_k)`."""
    out = torch.zeros(F, 9, 9, dtype=dtype, device=device)
    out[0, 0:3, 3:6] = torch.eye(3, dtype=dtype, device=device)
    eye = torch.eye(3, dtype=dtype, device=device)
    for k in range(3):
        for i in (2 + k, 8 + k)[: 1 if F == 5 else 2]:
            out[i, 6:9, 6:9] = -hat(eye[k])
    return out

"""System-only terms of the RCCM conditions: the fields, their Jacobians and `S_v`, at states.

Everything here is independent of the networks, so `rccm_verify.conditions.lmi.assemble` can take it once
per set of points and reuse it. Conventions as in `rccm_verify.conditions.lmi`: batch first, `x (B, n)`,
intrinsic tangent coordinates through `S(x) (B, n, q)`; the fields are `v_0 = f`, `v_i = b_i`
(columns of `B`) and, for the robust conditions, `v_{m+j} = b_wj` (columns of `B_w`). Closed
forms come from `system.field_terms` where the system has them (the quadrotor), else from
forward mode (`torch.func.jvp` batched with `vmap` over the directions).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.func import jvp, vmap

from rccm_verify.errors import InputError
from rccm_verify.systems.base import FieldTerms

__all__ = ["SystemTerms", "system_terms", "check_state_batch"]


@dataclass(frozen=True)
class SystemTerms:
    """System quantities at points `x (B, n)`; no dependence on the networks.

    `fields (B, F, n)`: `f, b_1..b_m[, b_w1..b_wp]` (`F = 1 + m [+ p]`, the `b_w` only when
    `robust`); `xi (B, F, q) = P_S^T fields` (their intrinsic coordinates, `fields = S xi`);
    `field_jac`: `dv_k/dx (B, F, n, n)` if `full_jacobian`, else `dv_k/dx S (B, F, n, q)`;
    `S_fields (B, F, q, q)`: `S_vk`; `perp_S_fields (B, F, q-m, q)`: `E_perp^T S_vk`;
    `S (B, n, q)`, `P_ST (B, q, n)` (`P_S^T`), `E (B, q, m)`, `E_w (B, q, p)` (zero when not
    `robust`), `E_perp (B, q, q - m)`.
    """

    x: Tensor
    robust: bool
    full_jacobian: bool
    fields: Tensor
    xi: Tensor
    field_jac: Tensor
    S_fields: Tensor
    perp_S_fields: Tensor
    S: Tensor
    P_ST: Tensor
    E: Tensor
    E_w: Tensor
    E_perp: Tensor


def check_state_batch(system, x: Tensor, name: str) -> None:
    """Raise `InputError` (naming `name`) unless `x` is a floating `(B, n)` tensor, `B >= 1`."""
    if not isinstance(x, Tensor) or x.ndim != 2 or x.shape[1] != system.n or x.shape[0] == 0:
        got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
        raise InputError(f"{name} must have shape (B, {system.n}) with B >= 1, got {got}")
    if not x.is_floating_point():
        raise InputError(f"{name} must be a floating-point tensor, got {x.dtype}")


def _stack_fields(system, x: Tensor, robust: bool) -> Tensor:
    """`(B, F, n)`: rows `f, b_1..b_m` and, if `robust`, `b_w1..b_wp`."""
    parts = [system.f(x).unsqueeze(1), system.B(x).transpose(1, 2)]
    if robust:
        parts.append(system.B_w(x).transpose(1, 2))
    return torch.cat(parts, dim=1)


def _jvp_field_terms(system, x: Tensor, robust: bool, full_jacobian: bool) -> FieldTerms:
    """Generic `FieldTerms` by forward mode: one `jvp` of the fields and of `S` per direction.

    Directions: the `n` coordinate axes when `full_jacobian`, else the `q` columns of `S`.
    `S_v = (d_v P_S^T + P_S^T dv/dx) S` is evaluated as `P_S^T (dv/dx S - d_v S)`, equal because
    `P_S^T S = I_q` identically gives `(d_v P_S^T) S = -P_S^T d_v S`; this avoids
    differentiating through the solve in `P_S`.
    """
    B, n, q = x.shape[0], system.n, system.q
    S, P_ST = system.S(x), system.P_S(x).transpose(1, 2)
    fields = _stack_fields(system, x, robust)
    F = fields.shape[1]
    if full_jacobian:
        dirs, coords = torch.eye(n, dtype=x.dtype, device=x.device).expand(B, n, n), fields
    else:  # fields = S xi: d_v S = sum_j xi_j d_{S e_j} S
        dirs, coords = S.transpose(1, 2), fields @ P_ST.transpose(1, 2)
    # Direction-major (vmap's layout): jac_v[j, b, k] = d v_k, jac_S[j, b] = d S along dirs[b, j].
    both = lambda y: (_stack_fields(system, y, robust), system.S(y))  # noqa: E731
    jac_v, jac_S = vmap(lambda v: jvp(both, (x,), (v,))[1], in_dims=1)(dirs)
    r = dirs.shape[1]
    P_dS = torch.einsum("bai,jbic->bjac", P_ST, jac_S)  # P_S^T d_dir_j S  (B, r, q, q)
    P_dS = (coords @ P_dS.reshape(B, r, q * q)).reshape(B, F, q, q)  # P_S^T d_vk S
    P_J = torch.einsum("bai,jbki->bkaj", P_ST, jac_v)  # P_S^T dv_k/dx [dirs]  (B, F, q, r)
    field_jac = jac_v.permute(1, 2, 3, 0).contiguous()  # (B, F, n, n) or (B, F, n, q)
    if full_jacobian:
        P_J = torch.einsum("bkai,bic->bkac", P_J, S)
    return FieldTerms(fields, field_jac, P_J - P_dS)


def system_terms(system, x: Tensor, robust: bool = True,
                 full_jacobian: bool = True) -> SystemTerms:
    """The network-independent terms at `x (B, n)`; pass to `assemble(terms=...)` to reuse.

    The fields' Jacobians and `S_v` come from `system.field_terms` when the system has closed
    forms (the quadrotor), else from forward mode (`_jvp_field_terms`): along the `n` coordinate
    axes when `full_jacobian` (`field_jac` is then the full `(B, F, n, n)`), else along the `q`
    columns of `S` only (cheaper; `field_jac` is then `dv_k/dx S (B, F, n, q)`, the Jacobian on
    tangent vectors, which is all the RCCM conditions use).
    """
    check_state_batch(system, x, "x")
    hook = getattr(system, "field_terms", None)
    ft = hook(x, robust, full_jacobian) if hook is not None else None
    if ft is None:
        ft = _jvp_field_terms(system, x, robust, full_jacobian)
    S, P_ST, E_perp = system.S(x), system.P_S(x).transpose(1, 2), system.E_perp(x)
    E_w = system.E_w(x)
    if not robust:
        E_w = torch.zeros_like(E_w)
    return SystemTerms(
        x=x, robust=robust, full_jacobian=full_jacobian, fields=ft.fields,
        xi=ft.fields @ P_ST.transpose(1, 2), field_jac=ft.field_jac, S_fields=ft.S_fields,
        perp_S_fields=torch.einsum("bia,bkic->bkac", E_perp, ft.S_fields), S=S, P_ST=P_ST,
        E=system.E(x), E_w=E_w, E_perp=E_perp,
    )

"""Batched assembly of the RCCM conditions (the matrices whose signs certify a neural RCCM).

Conventions (docs/design.md): batch first, states `x (B, n)`, intrinsic tangent coordinates of
dimension `q` through the basis `S(x) (B, n, q)`; `W(x) (B, q, q)` is the dual metric and
`M = W^-1`. For a vector field `v`, `d_v X` is the directional derivative of `X(x)` along `v`.

The fields `v_0 = f`, `v_i = b_i` (columns of `B`), `v_{m+j} = b_wj` (columns of `B_w`) enter
everything linearly with coefficients `c = (1, u, w)`, so every derivative is taken once per
field and combined: `xdot = sum_k c_k v_k`, `A = sum_k c_k dv_k/dx`, `d_xdot X = sum_k c_k d_vk X`,
`Acal = sum_k c_k S_vk + E K S` with `S_v = (d_v P_S^T + P_S^T dv/dx) S`. The system-only part
(`SystemTerms`, independent of the networks) can be computed once per set of points and reused.

Derivatives: closed forms where the parts provide them (`system.field_terms`, the networks'
`forward_and_jvp`: the quadrotor and `rccm_verify.networks`), else generic: system Jacobians
and `d_v W` by `torch.func.jvp` batched with `vmap` over the directions, `K = du/dx` by
`torch.func.vjp` batched with `vmap` over the `m` rows. Both routes give the same blocks (tests
compare them). The callables must treat batch rows independently (no batch norm).
Every result is differentiable (training backpropagates through all blocks) and the same code
runs in float64 under `torch.no_grad()` for certification.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Iterator

import torch
from torch import Tensor
from torch.func import jvp, vjp, vmap

from rccm_verify.errors import InputError
from rccm_verify.conditions.terms import SystemTerms, check_state_batch, system_terms

__all__ = [
    "RCCMBlocks", "SystemTerms", "system_terms", "assemble", "assemble_chunks", "c1_block"]

Metric = Callable[[Tensor], Tensor]
ControllerFn = Callable[[Tensor, Tensor, Tensor], Tensor]
Scalar = float | Tensor


@dataclass(frozen=True)
class RCCMBlocks:
    """All RCCM quantities at `B` points (see docs/design.md and the RCCM paper for the formulas).

    `W, M, Wdot, Mdot, Acal, Ccm, dual_ccm (B, q, q)`; `A (B, n, n)`; `K (B, m, n)`; `u (B, m)`;
    `xdot (B, n)`; `Ccal (B, l, q)`; `R1, R2, dual_R1 (B, q + p, q + p)`; `C1 (B, q-m, q-m)`;
    `C2 (B, m, q-m, q-m)`; `C3 (B, p, q-m, q-m)`; `E_w (B, q, p)`. With `robust=False`,
    `E_w = 0` and `C3 = 0` (shapes unchanged); only `Ccm`, `C1`, `C2` then carry the conditions.
    """

    W: Tensor
    M: Tensor
    Wdot: Tensor
    Mdot: Tensor
    A: Tensor
    K: Tensor
    u: Tensor
    xdot: Tensor
    Acal: Tensor
    Ccal: Tensor
    Ccm: Tensor
    R1: Tensor
    R2: Tensor
    dual_ccm: Tensor
    dual_R1: Tensor
    C1: Tensor
    C2: Tensor
    C3: Tensor
    E_w: Tensor


def _sym(X: Tensor) -> Tensor:
    return 0.5 * (X + X.transpose(-1, -2))


def _combine(c: Tensor, X: Tensor) -> Tensor:
    """`sum_k c[:, k] X[:, k]` for `c (B, F)`, `X (B, F, *shape)` (one batched matmul)."""
    B, F = c.shape
    return (c.unsqueeze(1) @ X.reshape(B, F, -1)).reshape(B, *X.shape[2:])


def _directional(fn: Callable[[Tensor], Any], x: Tensor, dirs: Tensor) -> Any:
    """`d fn(x)[dirs[:, k]]` for every direction `k`: `dirs (B, F, n)` -> `(B, F, *out)`.

    `fn` may return a tuple of tensors; the result is then a tuple.
    """
    # out_dims=0 then movedim: vmap's expansion of an unbatched (constant-function) tangent
    # to a non-zero out_dim fails in torch 2.13.
    out = vmap(lambda v: jvp(fn, (x,), (v,))[1], in_dims=1)(dirs)
    if isinstance(out, tuple):
        return tuple(t.movedim(0, 1) for t in out)
    return out.movedim(0, 1)


def _controller_and_gain(controller: ControllerFn, x: Tensor, x_star: Tensor, u_star: Tensor,
                         terms: SystemTerms, m: int) -> tuple[Tensor, Tensor, Tensor]:
    """`u (B, m)`, `K (B, m, n)` and `K S (B, m, q)`.

    A controller with `forward_and_jvp(x, x*, u*, dirs) -> (u, du (B, m, r))` (the analytic
    `networks.Controller`) is differentiated along the coordinate axes (`full_jacobian`) or the
    columns of `S` only; any other callable by one reverse pass per row of `K`, batched by vmap.
    Without `full_jacobian`, `K` is `K S P_S^T` (exact on tangent vectors, like `A`).
    """
    B, n = x.shape
    hook = getattr(controller, "forward_and_jvp", None)
    if hook is not None:
        dirs = (torch.eye(n, dtype=x.dtype, device=x.device).expand(B, n, n)
                if terms.full_jacobian else terms.S.transpose(1, 2))
        u, dU = hook(x, x_star, u_star, dirs)
    else:
        u, pullback = vjp(lambda y: controller(y, x_star, u_star), x)
    if u.shape != (B, m):
        raise InputError(f"controller must return (B, m) = {(B, m)}, got {tuple(u.shape)}")
    if hook is None:
        rows = torch.eye(m, dtype=u.dtype, device=u.device).unsqueeze(1).expand(m, *u.shape)
        (dU,) = vmap(pullback)(rows)
        dU = dU.movedim(0, 1)  # (B, m, n)
        if not terms.full_jacobian:
            dU = dU @ terms.S
    if terms.full_jacobian:
        return u, dU, dU @ terms.S
    return u, dU @ terms.P_ST, dU


def _input_indices(metric: Metric, n: int) -> list[int] | None:
    """State entries the metric reads, if it declares them (`metric.spec.in_indices`, unpaired,
    as `networks.DualMetric`, whose forward reads only `x[:, in_indices]`); else None."""
    spec = getattr(metric, "spec", None)
    idx = getattr(spec, "in_indices", None)
    if getattr(spec, "paired", True) or not isinstance(idx, tuple):
        return None
    if getattr(spec, "inputs", "state") != "state":  # chart inputs: not state entries
        return None
    if not all(isinstance(i, int) and 0 <= i < n for i in idx):
        return None
    return list(idx)


def _metric_directions(metric: Metric, terms: SystemTerms) -> tuple[Tensor, Tensor | None]:
    """Directions `dirs (B, r, n)` and `coef (B, F, r)` with `d_vk W = sum_j coef_kj d_dirs_j W`.

    Each direction costs one network pass, so the cheapest exact set is used: the `F` fields
    (`coef = None`, identity), or the columns `S e_j` combined by `xi` (every field is tangent,
    `v = S xi`), dropping columns that vanish on all the metric's declared inputs (their
    derivative is exactly zero; for the quadrotor's W(v, R) the three position columns).
    """
    S, F, q = terms.S, terms.fields.shape[1], terms.S.shape[2]
    idx = _input_indices(metric, S.shape[1])
    cols = torch.ones(q, dtype=torch.bool, device=S.device)
    if idx is not None:
        cols = S[:, idx, :].abs().amax(dim=(0, 1)) > 0
    if F <= int(cols.sum()):
        return terms.fields, None
    return S[:, :, cols].transpose(1, 2), terms.xi[:, :, cols]


def _metric_and_derivatives(metric: Metric, x: Tensor, dirs: Tensor,
                            q: int) -> tuple[Tensor, Tensor]:
    """`W (B, q, q)` (symmetric part) and `d_dirs_j W (r, B, q, q)` along `dirs (B, r, n)`,
    by the metric's `forward_and_jvp(x, dirs)` if it has one, else `jvp` batched by vmap.

    The derivatives stay direction-major (vmap's layout, no copy) and unsymmetrised: every
    use is linear, so the symmetric part is taken after the (smaller) reductions.
    """
    hook = getattr(metric, "forward_and_jvp", None)
    if hook is not None:  # analytic (networks.DualMetric): (B, r, q, q)
        W, dW = hook(x, dirs)
        dW = dW.movedim(1, 0)
    else:
        W, dW = vmap(lambda v: jvp(metric, (x,), (v,)), in_dims=1, out_dims=(None, 0))(dirs)
    if W.shape != (x.shape[0], q, q):
        raise InputError(
            f"metric must return (B, q, q) = {(x.shape[0], q, q)}, got {tuple(W.shape)}")
    return _sym(W), dW


def _as_scalar(value: Scalar, name: str, like: Tensor) -> Tensor:
    """A scalar or per-point `(B,)` value as a `(B or 1, 1, 1)` tensor (grad is kept)."""
    t = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if t.ndim > 1 or (t.ndim == 1 and t.shape[0] not in (1, like.shape[0])):
        raise InputError(f"{name} must be a scalar or have shape (B,), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise InputError(f"{name} must be finite")
    return t.reshape(-1, 1, 1)


def _check_inputs(system, x: Tensor, x_star: Tensor, u_star: Tensor, w: Tensor) -> None:
    check_state_batch(system, x, "x")
    B = x.shape[0]
    for name, t, cols in (("x_star", x_star, system.n), ("u_star", u_star, system.m),
                          ("w", w, system.p)):
        if not isinstance(t, Tensor) or t.shape != (B, cols):
            got = tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__
            raise InputError(f"{name} must have shape ({B}, {cols}), got {got}")
        if t.dtype != x.dtype:
            raise InputError(f"{name} has dtype {t.dtype}, x has {x.dtype}")


def _block(a: Tensor, b: Tensor, c: Tensor, d: Tensor) -> Tensor:
    """`[[a, b], [c, d]]` for batched blocks."""
    return torch.cat([torch.cat([a, b], dim=-1), torch.cat([c, d], dim=-1)], dim=-2)


def assemble(system, metric: Metric, controller: ControllerFn, x: Tensor, x_star: Tensor,
             u_star: Tensor, w: Tensor, lam: Scalar, alpha: Scalar, mu: Scalar,
             robust: bool = True, terms: SystemTerms | None = None,
             full_jacobian: bool = True) -> RCCMBlocks:
    """All RCCM blocks at `x, x_star (B, n)`, `u_star (B, m)`, `w (B, p)`.

    `metric(x) -> W (B, q, q)` (symmetric positive definite; its symmetric part is used),
    `controller(x, x_star, u_star) -> u (B, m)`. `lam, alpha, mu`: scalars or `(B,)` tensors
    (gradients flow through them). `robust=False` treats `B_w` as zero (plain CCM).
    `full_jacobian=False` skips the normal directions: `A`, `K` are then `A S P_S^T`,
    `K S P_S^T` (exact on tangent vectors) and every other block is unchanged; training should
    use it. `terms`: a
    `system_terms(system, x, robust, full_jacobian)` result for these same `x`, to reuse it.
    """
    _check_inputs(system, x, x_star, u_star, w)
    if terms is None:
        terms = system_terms(system, x, robust, full_jacobian)
    elif (terms.robust != robust or terms.full_jacobian != full_jacobian
          or terms.x.shape != x.shape or not torch.equal(terms.x, x)):
        raise InputError("terms were computed for other points or other robust/full_jacobian flags")
    lam_, alpha_, mu_ = (_as_scalar(v, k, x)
                         for v, k in ((lam, "lam"), (alpha, "alpha"), (mu, "mu")))
    if bool((alpha_ <= 0).any()):
        raise InputError("alpha must be positive")
    B, q, m, p = x.shape[0], system.q, system.m, system.p

    u, K, KS = _controller_and_gain(controller, x, x_star, u_star, terms, m)
    dirs, coef = _metric_directions(metric, terms)
    W, dW_dirs = _metric_and_derivatives(metric, x, dirs, q)
    ones = torch.ones(B, 1, dtype=x.dtype, device=x.device)
    c = torch.cat([ones, u, w] if robust else [ones, u], dim=1)  # (B, F): xdot = sum c_k v_k

    xdot = _combine(c, terms.fields)
    A = _combine(c, terms.field_jac)
    if not terms.full_jacobian:
        A = A @ terms.P_ST  # A S P_S^T: A on tangent vectors, zero on the normal complement
    Acal = _combine(c, terms.S_fields) + terms.E @ KS
    c_dirs = c if coef is None else (c.unsqueeze(1) @ coef).squeeze(1)  # xdot on the dirs
    Wdot = _sym(torch.einsum("bj,jbpq->bpq", c_dirs, dW_dirs))
    M = _sym(torch.linalg.inv(W))
    Mdot = _sym(-M @ Wdot @ M)
    Ccal = system.C(x, u) @ terms.S + system.D(x, u) @ KS

    eye_p = torch.eye(p, dtype=x.dtype, device=x.device).expand(B, p, p)
    MAcal = M @ Acal
    Ccm = Mdot + MAcal + MAcal.transpose(-1, -2) + 2 * lam_ * M
    ME_w = M @ terms.E_w
    R1 = _block(Ccm, ME_w, ME_w.transpose(-1, -2), -mu_ * eye_p)
    top = _sym(2 * lam_ * M - Ccal.transpose(-1, -2) @ Ccal / alpha_)
    zeros = torch.zeros(B, q, p, dtype=x.dtype, device=x.device)
    R2 = _block(top, zeros, zeros.transpose(-1, -2), (alpha_ - mu_) * eye_p)

    AcalW = Acal @ W
    dual_ccm = -Wdot + AcalW + AcalW.transpose(-1, -2) + 2 * lam_ * W
    dual_R1 = _block(dual_ccm, terms.E_w, terms.E_w.transpose(-1, -2), -mu_ * eye_p)

    # E_perp^T (-d_v W + S_v W + W S_v^T) E_perp for every field, on (q-m)-sized blocks.
    Ep = terms.E_perp
    WEp = W @ Ep
    # einsum folds the field/direction index into one batched product per point (far fewer,
    # larger matrix products than broadcasting `@` over (B, F) small matrices).
    H = torch.einsum("bkai,bic->bkac", terms.perp_S_fields, WEp)  # (B, F, q-m, q-m)
    dW_perp = torch.einsum("bia,jbik,bkc->bjac", Ep, dW_dirs, Ep)  # (B, r, q-m, q-m)
    if coef is not None:
        dW_perp = torch.einsum("bkj,bjpq->bkpq", coef, dW_perp)
    half = H - 0.5 * dW_perp
    C_all = half + half.transpose(-1, -2)  # = H + H^T - sym(d_v W) on E_perp
    C1 = C_all[:, 0] + 2 * lam_ * (Ep.transpose(1, 2) @ WEp)
    C2 = C_all[:, 1:1 + m]
    C3 = C_all[:, 1 + m:] if robust else torch.zeros(B, p, *C1.shape[1:], dtype=x.dtype,
                                                     device=x.device)
    return RCCMBlocks(
        W=W, M=M, Wdot=Wdot, Mdot=Mdot, A=A, K=K, u=u, xdot=xdot, Acal=Acal, Ccal=Ccal,
        Ccm=Ccm, R1=R1, R2=R2, dual_ccm=dual_ccm, dual_R1=dual_R1, C1=C1, C2=C2, C3=C3,
        E_w=terms.E_w,
    )


def c1_block(system, metric: Metric, x: Tensor, lam: Scalar,
             terms: SystemTerms | None = None) -> Tensor:
    """`C1 (B, q-m, q-m) = E_perp^T (-d_f W + S_f W + W S_f^T + 2 lam W) E_perp` at `x (B, n)`
    alone: the block of `assemble(...).C1` (which it equals), without the controller, `u*` or
    `w` (C1 reads the metric and the drift only), e.g. at states outside the sampled domain.
    `terms`: a `system_terms(system, x, robust=False, full_jacobian=False)` result to reuse."""
    check_state_batch(system, x, "x")
    if terms is None:
        terms = system_terms(system, x, robust=False, full_jacobian=False)
    lam_ = _as_scalar(lam, "lam", x)
    dirs, coef = _metric_directions(metric, terms)
    W, dW_dirs = _metric_and_derivatives(metric, x, dirs, system.q)
    Ep = terms.E_perp
    WEp = W @ Ep
    H = terms.perp_S_fields[:, 0] @ WEp  # field 0 is the drift f
    dW_perp = torch.einsum("bia,jbik,bkc->bjac", Ep, dW_dirs, Ep)  # (B, r, q-m, q-m)
    dW_f = dW_perp[:, 0] if coef is None else torch.einsum("bj,bjpq->bpq", coef[:, 0], dW_perp)
    return H + H.transpose(-1, -2) - _sym(dW_f) + 2 * lam_ * (Ep.transpose(1, 2) @ WEp)


def assemble_chunks(system, metric: Metric, controller: ControllerFn, x: Tensor,
                    x_star: Tensor, u_star: Tensor, w: Tensor, lam: Scalar, alpha: Scalar,
                    mu: Scalar, robust: bool = True, chunk_size: int = 2048,
                    full_jacobian: bool = True) -> Iterator[tuple[slice, RCCMBlocks]]:
    """`assemble` on consecutive row chunks: yields `(rows, blocks)` with `rows` a slice of B.

    Peak memory grows with the chunk (measured: about 130 kB per point in float64 for the
    quadrotor with the paper's networks, so ~270 MB at the default 2048), so certification of
    1e5 points runs chunk by chunk; per-point `(B,)` scalars are sliced too.
    """
    if not isinstance(chunk_size, int) or chunk_size < 1:
        raise InputError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    _check_inputs(system, x, x_star, u_star, w)
    B = x.shape[0]

    def rows_of(v: Scalar, sl: slice) -> Scalar:
        return v[sl] if isinstance(v, Tensor) and v.ndim == 1 and v.shape[0] == B > 1 else v

    for start in range(0, B, chunk_size):
        sl = slice(start, min(start + chunk_size, B))
        yield sl, assemble(system, metric, controller, x[sl], x_star[sl], u_star[sl], w[sl],
                           rows_of(lam, sl), rows_of(alpha, sl), rows_of(mu, sl), robust,
                           full_jacobian=full_jacobian)

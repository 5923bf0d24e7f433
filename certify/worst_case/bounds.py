"""Per cell: a sound upper bound of each condition's violation, and the plain evaluator's check.

`Gain(lam, c, mu, alpha)` is the rate and the gain on the metric `c M` (docs/certificate.md).
For each condition the value is `> 0` exactly when it is violated, and the bound is on the dual
block (`certify.worst_case.enclosure`: congruent to the primal, so of the same sign):
- `ccm`: `lambda_max(dual_ccm)`;
- `r1`: `lambda_max(dual_r1)`;
- `r2`: `-lambda_min(r2_schur)`, whose strict sign certifies the state block
  `2 lam c M - Ccal^T Ccal / alpha > 0`; R2's other block `(alpha - mu) I >= 0` is decided by
  comparing the floats (when `mu > alpha` the bound is at least `mu - alpha > 0` everywhere).
`cell_bounds` takes, over the cell, the largest of the bounds at each vertex of the `(u*, w)` box:
every block is affine in `(u*, w)` at a fixed state and `lambda_max` is convex, so its maximum
over the box is at a vertex, and each vertex's bound holds over the cell. The bound of one
enclosure is `certify.gridding.conditions.lambda_max_upper` (vertex bound or Weyl at the
midpoint, with eigensolver and rounding errors), the gridding's own test; the vertex form
enumerates `2^k` sign vertices of `k` cell symbols, so an enclosure over many chart coordinates
(`CellBlocks.vertex_symbols`, e.g. the pvtol plant's 12) asks for the Weyl form alone.

`plain_values` evaluates the primal conditions at given states and every `(u*, w)` vertex with
the plain float64 evaluator (`certify.sampling.evaluate.evaluate_points` and
`certify.gain.closed_form.check_gain`, as the falsifier judges them: `ccm` violated when
`lambda_max(Ccm) > 0`, `r1`/`r2` beyond `check_gain`'s tolerance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from certify.gain.closed_form import check_gain
from certify.gain.problem import GainProblem
from certify.gridding import interval as iv
from certify.gridding.conditions import lambda_max_upper
from certify.sampling.evaluate import evaluate_points
from certify.worst_case.enclosure import CellBlocks
from certify.worst_case.model import CellModel
from certify.worst_case.plants import enclose
from rccm_verify.errors import InputError
from rccm_verify.systems.domain import Samples

__all__ = ["CONDITIONS", "Gain", "cell_bounds", "balance", "plain_values", "PlainValues"]

CONDITIONS = ("ccm", "r1", "r2")
_DT = torch.float64


@dataclass(frozen=True)
class Gain:
    """Rate `lam > 0` and gain `(c > 0, mu, alpha > 0)` on the metric `c M`, finite floats."""

    lam: float
    c: float
    mu: float
    alpha: float

    def __post_init__(self) -> None:
        for name in ("lam", "c", "mu", "alpha"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise InputError(f"{name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.lam <= 0.0 or self.c <= 0.0 or self.alpha <= 0.0:
            raise InputError(f"need lam, c, alpha > 0; got lam={self.lam}, c={self.c}, "
                             f"alpha={self.alpha}")


def _negated(x: iv.Interval) -> iv.Interval:
    return iv.Interval(-x.mid, x.rad, None if x.gen is None else -x.gen)


def balance(enc: iv.Interval) -> tuple[iv.Interval, Tensor]:
    """An enclosure of `T^T Y T` for the members `Y` of `enc (B, k, k)`, with `T = V |L|^-1/2`
    from the eigenpairs `(L, V)` of the symmetrised midpoint, so that the midpoint becomes
    about `diag(sign L)` and the enclosure's excess no longer scales with the largest
    eigenvalue. `T` is a float matrix; where `T^T T` is not provably positive definite
    (strictly diagonally dominant with a positive diagonal, on its rigorous enclosure) `T = I`.
    Congruence by a nonsingular `T` keeps the inertia (Sylvester), so the sign of
    `lambda_max` is the same for `Y` and `T^T Y T`."""
    mid = torch.nan_to_num(0.5 * (enc.mid + enc.mid.transpose(-1, -2)), 0.0, 0.0, 0.0)
    lam, V = torch.linalg.eigh(mid)
    scale = lam.abs().clamp_min(1e-8 * lam.abs().amax(dim=-1, keepdim=True) + 1e-300)
    T = V * scale.rsqrt()[..., None, :]
    gram = iv.matmul(iv.Interval.point(T.transpose(-1, -2).contiguous()), T)
    eye = torch.eye(T.shape[-1], dtype=_DT).expand_as(T)
    off = iv.max_deviation(gram, torch.zeros_like(T)) * (1.0 - eye)  # |off-diagonal| (exact)
    diag = torch.diagonal(gram.lower(), dim1=-2, dim2=-1)
    rest = iv.round_up(off.sum(dim=-1), T.shape[-1] + 1)
    ok = (diag > rest).all(dim=-1) & torch.isfinite(T).all(dim=-1).all(dim=-1)
    T = torch.where(ok[..., None, None], T, eye)
    return iv.matmul(iv.matmul(T.transpose(-1, -2).contiguous(), enc), T), T


def _upper(enc: iv.Interval, symbols: int) -> Tensor:
    """A float `> 0` wherever some member of `enc` has a positive eigenvalue, `< 0` only where
    none has one (the gridding's `lambda_max_upper` on the balanced enclosure; its vertex form
    enumerates the first `symbols` symbols, the others count in its remainder)."""
    return lambda_max_upper(balance(enc)[0], symbols)


def _vertex_symbols(blk: CellBlocks) -> int:
    """The symbols the vertex form enumerates: all the cell's (`2^k` eigensolves per block) or
    as few as the enclosure asks (0: the Weyl form alone, for many chart coordinates)."""
    return blk.symbols if blk.vertex_symbols is None else blk.vertex_symbols


def cell_bounds(model: CellModel, lo: Tensor, hi: Tensor, gain: Gain) -> Tensor:
    """`(B, 3)` floats `>=` each condition's violation value (module docstring) over the cells
    `[lo, hi] (B, d)` and the whole `(u*, w)` box; `-inf` for `r1`, `r2` of a plain CCM."""
    blk = enclose(model, lo, hi, gain)
    k = _vertex_symbols(blk)
    ccm = torch.stack([_upper(e, k) for e in blk.dual_ccm]).amax(dim=0)
    if not model.robust:
        gone = torch.full_like(ccm, -math.inf)
        return torch.stack([ccm, gone, gone], dim=1)
    r1 = torch.stack([_upper(e, k) for e in blk.dual_r1]).amax(dim=0)
    r2 = _upper(_negated(blk.r2_schur), k)
    if gain.mu > gain.alpha:  # the block (alpha - mu) I fails everywhere (a float comparison)
        r2 = torch.clamp_min(r2, gain.mu - gain.alpha)  # a positive float: the sign is exact
    return torch.stack([ccm, r1, r2], dim=1)


@dataclass(frozen=True)
class PlainValues:
    """At `N` states and `V` vertices: `value`, `tol (N, V, 3)` (violated where `value > tol`),
    `inside (N, V)` (the domain holds the point) and the points `x, x_star (N, V, n)`,
    `u_star (N, V, m)`, `w (N, V, p)`."""

    value: Tensor
    tol: Tensor
    inside: Tensor
    x: Tensor
    x_star: Tensor
    u_star: Tensor
    w: Tensor


def plain_values(ckpt: Any, domain: Any, model: CellModel, theta: Tensor,
                 gain: Gain) -> PlainValues:
    """The plain evaluator at chart points `theta (N, d)` and every `(u*, w)` vertex."""
    n, m = model.n, model.m
    verts = model.input_vertices()
    N, V = theta.shape[0], verts.shape[0]
    rows = theta.to(_DT).repeat_interleave(V, dim=0)
    x, x_star = model.to_states(rows)  # as the chart maps it (`CellModel.to_states`)
    inputs = verts.repeat(N, 1)
    u_star, w = inputs[:, :m].contiguous(), inputs[:, m:].contiguous()
    pd = evaluate_points(ckpt, Samples(x, x_star, u_star, w), gain.lam, progress=False)
    ccm = torch.linalg.eigvalsh(pd.Ccm)[:, -1]
    zero = torch.zeros_like(ccm)
    if model.robust:
        chk = check_gain(GainProblem(pd.Ccm, pd.M, pd.E_w, pd.Ccal, gain.lam),
                         gain.c, gain.mu, gain.alpha)
        value = torch.stack([ccm, chk.max_eig_r1, -chk.min_eig_r2], dim=1)
        tol = torch.stack([zero, chk.tol_r1, chk.tol_r2], dim=1)
    else:
        value = torch.stack([ccm, torch.full_like(ccm, -math.inf),
                             torch.full_like(ccm, -math.inf)], dim=1)
        tol = torch.zeros_like(value)
    inside = domain.contains(x, x_star, u_star, w)
    shape = (N, V)
    return PlainValues(value=value.reshape(*shape, 3), tol=tol.reshape(*shape, 3),
                       inside=inside.reshape(shape), x=x.reshape(*shape, n),
                       x_star=x_star.reshape(*shape, n), u_star=u_star.reshape(*shape, m),
                       w=w.reshape(*shape, -1))

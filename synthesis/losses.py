"""Training losses for neural RCCMs (robust) and CCMs (plain), built from assembled LMI blocks.

`L_PD(A)` penalises the failure of `A - margin I` to be positive semidefinite, per sample:
- `lpd_exact`: the sum of `ReLU(margin - lambda_i(A))` over the eigenvalues of the symmetric part
  (`torch.linalg.eigvalsh`, whose backward uses eigenvectors only and stays finite at repeated
  eigenvalues). It is zero exactly when `A >= margin I`. Rows that a Gershgorin bound already
  proves to satisfy it skip the eigendecomposition (same value and gradient, less work).
- `lpd_random`: the paper's estimator, the mean over K random unit vectors `v` of
  `ReLU(margin - v^T A v)`. It is blind to violations that live in a thin cone of directions.

Matrices are batched `(B, d, d)`, per-sample losses `(B,)`; `rccm_loss` / `ccm_loss` return batch
means, each term separately, in a `LossTerms`. Block names follow `rccm_verify.conditions.lmi.RCCMBlocks`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor

__all__ = [
    "LossTerms",
    "Estimator",
    "lpd_exact",
    "gershgorin_lower",
    "lpd_random",
    "random_unit_vectors",
    "frobenius_sum",
    "lpd",
    "rccm_loss",
    "ccm_loss",
]

Estimator = Literal["exact", "random"]


def _sym(A: Tensor) -> Tensor:
    return 0.5 * (A + A.transpose(-1, -2))


def gershgorin_lower(A: Tensor) -> Tensor:
    """Gershgorin lower bound on `lambda_min` of symmetric `A (B, d, d)`: `min_i (A_ii -
    sum_{j != i} |A_ij|)`, `(B,)`."""
    diag = A.diagonal(dim1=-2, dim2=-1)
    radius = A.abs().sum(dim=-1) - diag.abs()
    return (diag - radius).amin(dim=-1)


def lpd_exact(A: Tensor, margin: float = 0.0) -> Tensor:
    """Exact `L_PD`: `sum_i ReLU(margin - lambda_i(sym(A)))`, `A (B, d, d)` -> `(B,)`.

    Rows whose Gershgorin bound already gives `lambda_min >= margin` are exactly 0 (value and
    gradient) and skip the eigendecomposition; only the others go through `eigvalsh`.
    """
    S = _sym(A)
    todo = gershgorin_lower(S.detach()) < margin
    out = S.diagonal(dim1=-2, dim2=-1).sum(dim=-1) * 0.0  # zeros that keep the graph
    if bool(todo.all()):
        return torch.relu(margin - torch.linalg.eigvalsh(S)).sum(dim=-1)
    if bool(todo.any()):
        rows = todo.nonzero().squeeze(-1)
        vals = torch.relu(margin - torch.linalg.eigvalsh(S[rows])).sum(dim=-1)
        out = out.index_put((rows,), vals)
    return out


def random_unit_vectors(
    num: int, dim: int, *, generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32, device: torch.device | str | None = None,
) -> Tensor:
    """`num` directions uniform on the unit sphere of R^dim, shape `(num, dim)`."""
    v = torch.randn(num, dim, generator=generator, dtype=dtype, device=device)
    return v / v.norm(dim=-1, keepdim=True)


def lpd_random(
    A: Tensor, margin: float = 0.0, *, num_dirs: int = 1024,
    generator: torch.Generator | None = None, directions: Tensor | None = None,
) -> Tensor:
    """Paper's `L_PD`: mean over unit `v` of `ReLU(margin - v^T A v)`, `A (B, d, d)` -> `(B,)`.

    `directions (K, d)` may be given; otherwise `num_dirs` are drawn from `generator`. The same
    directions are used for every sample of the batch, as in the paper.
    """
    if directions is None:
        directions = random_unit_vectors(
            num_dirs, A.shape[-1], generator=generator, dtype=A.dtype, device=A.device
        )
    quad = torch.einsum("bij,ki,kj->bk", A, directions, directions)
    return torch.relu(margin - quad).mean(dim=-1)


def frobenius_sum(C: Tensor | None) -> Tensor | None:
    """`sum_i ||C_i||_F` for stacked blocks `C (B, k, d, d)` -> `(B,)`; `None` passes through."""
    if C is None:
        return None
    return C.flatten(start_dim=2).norm(dim=-1).sum(dim=-1)


def lpd(
    A: Tensor, margin: float, estimator: Estimator, *, num_dirs: int = 1024,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Dispatch to `lpd_exact` or `lpd_random`; `(B, d, d)` -> `(B,)`."""
    if estimator == "exact":
        return lpd_exact(A, margin)
    if estimator == "random":
        return lpd_random(A, margin, num_dirs=num_dirs, generator=generator)
    raise ValueError(f"unknown L_PD estimator {estimator!r} (expected 'exact' or 'random')")


@dataclass(frozen=True)
class LossTerms:
    """Batch-mean loss terms (scalar tensors, differentiable) and their sum `total`."""

    total: Tensor
    terms: dict[str, Tensor]

    def as_floats(self) -> dict[str, float]:
        """Every term and the total as Python floats, for logging."""
        out = {name: float(value.detach()) for name, value in self.terms.items()}
        out["total"] = float(self.total.detach())
        return out


def _lpd_r2(R2: Tensor, q: int, margin: float, estimator: Estimator, **kw: Any) -> Tensor:
    """`L_PD(R2)`; for the exact estimator, R2's block-diagonal structure
    `blockdiag(top (q, q), (alpha - mu) I_p)` is used: the spectrum is the union of the blocks'
    spectra, so the value is identical and the eigendecompositions are smaller."""
    off = R2[:, :q, q:]
    if estimator != "exact" or q >= R2.shape[-1] or bool(off.detach().any()):
        return lpd(R2, margin, estimator, **kw)
    return lpd_exact(R2[:, :q, :q], margin) + lpd_exact(R2[:, q:, q:], margin)


def _metric_upper(W: Tensor, m_low: float, margin: float, estimator: Estimator, **kw: Any) -> Tensor:
    """`L_PD((1/m_low) I - W)`: the metric bound `M = W^-1 >= m_low I`."""
    eye = torch.eye(W.shape[-1], dtype=W.dtype, device=W.device)
    return lpd(eye / m_low - W, margin, estimator, **kw)


def _weighted(weight: float, value: Tensor | None) -> Tensor | None:
    """`weight * value`, `None` passing through."""
    return None if value is None else weight * value


def _c1_term(C1: Tensor, weight: float, margin: float, estimator: Estimator,
             **kw: Any) -> Tensor | None:
    """`weight L_PD(-C1)` per sample, or None when `weight` is 0 (the term is left out)."""
    if weight == 0:
        return None
    return weight * lpd(-C1, margin, estimator, **kw)


def _c1_box_term(c1_box: Tensor | None, weight: float, margin: float, estimator: Estimator,
                 **kw: Any) -> Tensor | None:
    """`weight L_PD(-C1)` per box state, or None (no box states, or weight 0)."""
    if c1_box is None or weight == 0:
        return None
    return weight * lpd(-c1_box, margin, estimator, **kw)


def _collect(per_sample: dict[str, Tensor | None]) -> LossTerms:
    terms = {k: v.mean() for k, v in per_sample.items() if v is not None}
    total = torch.stack(list(terms.values())).sum()
    return LossTerms(total=total, terms=terms)


def rccm_loss(
    blocks: Any, alpha: Tensor, *, m_low: float, alpha_low: float, margin: float,
    estimator: Estimator = "exact", num_dirs: int = 1024,
    generator: torch.Generator | None = None, ccm_weight: float = 0.0,
    equality_weight: float = 1.0, c1_box: Tensor | None = None, c1_box_weight: float = 0.0,
    alpha_weight: float = 1.0, c1_weight: float = 1.0,
) -> LossTerms:
    """RCCM loss, terms `R1, R2, C1, C2, C3, W_upper, alpha` (and `Ccm` if `ccm_weight > 0`,
    `C1_box` if `c1_box` is given).

    `L = L_PD(-R1) + L_PD(R2) + k L_PD(-C1) + e (sum_i ||C2_i||_F + sum_j ||C3_j||_F)
         + L_PD((1/m_low) I - W) + a ReLU(alpha - alpha_low)`, `e = equality_weight`,
    `a = alpha_weight`, `k = c1_weight` (0: the term is left out),
    every `L_PD` with the strictness `margin`. `blocks` has `R1, R2, C1, C2, C3, W` as in
    `RCCMBlocks`; `alpha` is a scalar tensor. The equalities C2, C3 only guide training (the
    certificate does not use them). `ccm_weight > 0` adds `ccm_weight L_PD(-Ccm)`:
    `R1 <= -margin I` already implies `Ccm <= -margin I`, but while `mu` is too small for R1 the
    separate term keeps pushing the condition the certificate needs first.
    `c1_box (B', q-m, q-m)`: C1 at other states (the gridding box, `rccm_verify.conditions.lmi.c1_block`),
    adding `c1_box_weight` times their mean `L_PD(-C1)`.
    """
    kw = {"num_dirs": num_dirs, "generator": generator}
    per_sample = {
        "R1": lpd(-blocks.R1, margin, estimator, **kw),
        "R2": _lpd_r2(blocks.R2, blocks.W.shape[-1], margin, estimator, **kw),
        "C1": _c1_term(blocks.C1, c1_weight, margin, estimator, **kw),
        "C2": _weighted(equality_weight, frobenius_sum(blocks.C2)),
        "C3": _weighted(equality_weight, frobenius_sum(getattr(blocks, "C3", None))),
        "W_upper": _metric_upper(blocks.W, m_low, margin, estimator, **kw),
    }
    if ccm_weight > 0:
        per_sample["Ccm"] = ccm_weight * lpd(-blocks.Ccm, margin, estimator, **kw)
    per_sample["C1_box"] = _c1_box_term(c1_box, c1_box_weight, margin, estimator, **kw)
    terms = _collect(per_sample)
    alpha_term = alpha_weight * torch.relu(alpha - alpha_low).reshape(())
    return LossTerms(total=terms.total + alpha_term, terms={**terms.terms, "alpha": alpha_term})


def ccm_loss(
    blocks: Any, *, m_low: float, margin: float, estimator: Estimator = "exact",
    num_dirs: int = 1024, generator: torch.Generator | None = None,
    equality_weight: float = 1.0, c1_box: Tensor | None = None, c1_box_weight: float = 0.0,
    c1_weight: float = 1.0,
) -> LossTerms:
    """CCM loss (blocks assembled with `robust=False`), terms `Ccm, C1, C2, W_upper` (and
    `C1_box` as in `rccm_loss`).

    `L = L_PD(-Ccm) + c1_weight L_PD(-C1) + equality_weight sum_i ||C2_i||_F
         + L_PD((1/m_low) I - W)` (`c1_weight` 0: no C1 term).
    """
    kw = {"num_dirs": num_dirs, "generator": generator}
    return _collect({
        "Ccm": lpd(-blocks.Ccm, margin, estimator, **kw),
        "C1": _c1_term(blocks.C1, c1_weight, margin, estimator, **kw),
        "C2": _weighted(equality_weight, frobenius_sum(blocks.C2)),
        "W_upper": _metric_upper(blocks.W, m_low, margin, estimator, **kw),
        "C1_box": _c1_box_term(c1_box, c1_box_weight, margin, estimator, **kw),
    })

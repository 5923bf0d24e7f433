"""One gain problem: the per-point blocks at a rate, validated once.

`GainProblem` holds `Ccm (N, q, q)` (the contraction block at the rate `lam`), `M (N, q, q)`
(the metric), `E_w (N, q, p)`, `Ccal (N, l, q)` and optionally `Acal (N, q, q)` (needed by the
corrected family `c M + N`), all float64. `__post_init__` checks ranks, shapes, dtypes and
finiteness, symmetrizes `Ccm` and `M` and checks `lam > 0`; positive definiteness of `M` is
checked where a computation needs its Cholesky factor (`certify.gain.closed_form.closed_form_gain`,
`certify.gain.lambda_search`), with the same message. The closed form, lambda search, SDPs, segment
search and `check_gain` take a `GainProblem`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from rccm_verify.errors import InputError

__all__ = ["GainProblem", "as_f64", "positive_rate", "sym"]


def as_f64(name: str, x: Any, ndim: int) -> torch.Tensor:
    """Convert to a float64 tensor, refusing lower float precisions, wrong ranks and non-finites."""
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x))
    if t.is_floating_point() and t.dtype != torch.float64:
        raise InputError(f"{name} must be float64, got {t.dtype}")
    t = t.detach().to(torch.float64)
    if t.ndim != ndim:
        raise InputError(f"{name} must have {ndim} dimensions, got shape {tuple(t.shape)}")
    bad = ~torch.isfinite(t).flatten(1).all(dim=1) if t.numel() else torch.zeros(0, dtype=bool)
    if bool(bad.any()):
        rows = torch.nonzero(bad).flatten()[:10].tolist()
        raise InputError(f"{name} has non-finite values at rows {rows}")
    return t


def positive_rate(lam: Any) -> float:
    """`lam` as a float; InputError unless it is positive and finite."""
    lam = float(lam)
    if not math.isfinite(lam) or lam <= 0.0:
        raise InputError(f"lambda must be a positive finite number, got {lam}")
    return lam


def sym(A: torch.Tensor) -> torch.Tensor:
    """Symmetric part `(A + A^T) / 2` over the last two axes (exact on a symmetric A)."""
    return 0.5 * (A + A.transpose(-1, -2))


@dataclass(frozen=True)
class GainProblem:
    """Per-point blocks at the rate `lam`: `Ccm, M (N, q, q)`, `E_w (N, q, p)`, `Ccal (N, l, q)`,
    optional `Acal (N, q, q)`; float64, finite, `Ccm` and `M` symmetrized."""

    Ccm: torch.Tensor
    M: torch.Tensor
    E_w: torch.Tensor
    Ccal: torch.Tensor
    lam: float
    Acal: torch.Tensor | None = None

    def __post_init__(self) -> None:
        Ccm, M = as_f64("Ccm", self.Ccm, 3), as_f64("M", self.M, 3)
        E_w, Ccal = as_f64("E_w", self.E_w, 3), as_f64("Ccal", self.Ccal, 3)
        n, q = Ccm.shape[0], Ccm.shape[1]
        if n == 0:
            raise InputError("no points given (N = 0)")
        if Ccm.shape != (n, q, q) or M.shape != (n, q, q):
            raise InputError(
                f"Ccm and M must be (N, q, q), got {tuple(Ccm.shape)}, {tuple(M.shape)}")
        if E_w.shape[:2] != (n, q) or Ccal.shape[0] != n or Ccal.shape[2] != q:
            raise InputError(
                f"E_w must be (N, q, p) and Ccal (N, l, q) with N={n}, q={q}; "
                f"got {tuple(E_w.shape)}, {tuple(Ccal.shape)}"
            )
        Acal = self.Acal
        if Acal is not None:
            Acal = as_f64("Acal", Acal, 3)
            if Acal.shape != M.shape:
                raise InputError(f"Acal must be (N, q, q) = {tuple(M.shape)}, "
                                 f"got {tuple(Acal.shape)}")
        for name, value in (("Ccm", sym(Ccm)), ("M", sym(M)), ("E_w", E_w), ("Ccal", Ccal),
                            ("lam", positive_rate(self.lam)), ("Acal", Acal)):
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        """Number of points N."""
        return int(self.Ccm.shape[0])

    def at_rate(self, lam_new: float) -> GainProblem:
        """The same points at the rate `lam_new`: `Ccm + 2 (lam_new - lam) M` (exact shift)."""
        Ccm = self.Ccm + 2.0 * (float(lam_new) - self.lam) * self.M
        return GainProblem(Ccm, self.M, self.E_w, self.Ccal, lam_new, self.Acal)

    def subset(self, index: Any) -> GainProblem:
        """The points `index` (a slice, an index tensor or a boolean mask `(N,)`)."""
        pick = (lambda t: None if t is None else t[index])
        return GainProblem(pick(self.Ccm), pick(self.M), pick(self.E_w), pick(self.Ccal),
                           self.lam, pick(self.Acal))

    def cat(self, other: GainProblem) -> GainProblem:
        """This problem's points followed by `other`'s (same rate; both with Acal or neither)."""
        if other.lam != self.lam or (other.Acal is None) != (self.Acal is None):
            raise InputError("can only join gain problems at the same rate, both with Acal "
                             "or both without")
        join = (lambda a, b: None if a is None else torch.cat([a, b]))
        return GainProblem(join(self.Ccm, other.Ccm), join(self.M, other.M),
                           join(self.E_w, other.E_w), join(self.Ccal, other.Ccal), self.lam,
                           join(self.Acal, other.Acal))

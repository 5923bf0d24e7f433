"""Exact-eigenvalue checks of the (R)CCM conditions on a batch: fractions of points that hold.

Conditions (no margin: these are the conditions themselves, not the training targets):
`Ccm < 0`, `R1 <= 0`, `R2 >= 0`, `C1 < 0`, `W <= (1/m_low) I` (`M >= m_low I`) and
`W >= (1/m_up) I` (`M <= m_up I`). `W = Theta^T Theta + (1/m_up) I` meets the lower bound by
construction, so it is checked with a rounding allowance relative to `||W||_2` (`_LOWER_REL_TOL`).
Blocks follow `rccm_verify.conditions.lmi.RCCMBlocks`, matrices `(B, d, d)`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

__all__ = ["condition_holds", "condition_fractions"]

# eigvalsh is backward stable: eigenvalue errors ~ d * eps * ||W||_2 (d = 9: ~1e-6 ||W|| in
# float32, ~2e-15 ||W|| in float64); 10x that keeps a W that meets its lower bound by construction
# from being counted as a miss; a genuine shortfall larger than that is still caught.
_LOWER_REL_TOL = {torch.float32: 1e-5, torch.float64: 1e-13}


def _eig(A: Tensor) -> Tensor:
    return torch.linalg.eigvalsh(0.5 * (A + A.transpose(-1, -2)))


def condition_holds(blocks: Any, *, m_low: float, m_up: float, robust: bool) -> dict[str, Tensor]:
    """Per-point booleans `(B,)` for each condition, plus `all` (every listed one at once).

    Robust: `R1, R2, C1, W_upper, W_lower` (and `Ccm`, reported but not part of `all`);
    plain CCM: `Ccm, C1, W_upper, W_lower`.
    """
    with torch.no_grad():
        W_eig = _eig(blocks.W)
        tol = _LOWER_REL_TOL.get(W_eig.dtype, 1e-5)
        out = {
            "Ccm": _eig(blocks.Ccm).amax(-1) < 0,
            "C1": _eig(blocks.C1).amax(-1) < 0,
            "W_upper": W_eig.amax(-1) <= 1.0 / m_low,
            "W_lower": W_eig.amin(-1) >= 1.0 / m_up - tol * W_eig.abs().amax(-1),
        }
        if robust:
            out["R1"] = _eig(blocks.R1).amax(-1) <= 0
            out["R2"] = _eig(blocks.R2).amin(-1) >= 0
            keys = ("R1", "R2", "C1", "W_upper", "W_lower")
        else:
            keys = ("Ccm", "C1", "W_upper", "W_lower")
        out["all"] = torch.stack([out[k] for k in keys]).all(dim=0)
    return out


def condition_fractions(blocks: Any, *, m_low: float, m_up: float, robust: bool) -> dict[str, float]:
    """Fraction of the batch where each condition of `condition_holds` holds, as floats."""
    holds = condition_holds(blocks, m_low=m_low, m_up=m_up, robust=robust)
    return {k: float(v.double().mean()) for k, v in holds.items()}

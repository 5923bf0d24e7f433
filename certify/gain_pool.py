"""The pool of points on which the gain is computed (built by `certify.gain_stage.build_pool`).

Its own module so that the gain stage and the corrected metric (`certify.corrected_metric`)
both read it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from certify.evaluate import VertexWorst

__all__ = ["Pool"]


@dataclass
class Pool:
    """Points on which the gain is computed: `n_random` random points, then one worst vertex
    per vertex state. `Ccm, M, Acal (P, q, q)`, `E_w (P, q, p)`, `Ccal (P, l, q)` at `lam`."""

    lam: float
    n_random: int
    Ccm: Tensor
    M: Tensor
    Acal: Tensor
    E_w: Tensor
    Ccal: Tensor
    vertex: VertexWorst | None

    @property
    def n(self) -> int:
        """Number of pool points P (random points, then worst vertices)."""
        return int(self.Ccm.shape[0])

"""The pool of points on which the gain is computed (built by `certify.gain.stage.build_pool`).

Its own module so that the gain stage and the corrected metric (`certify.gain.corrected_metric`)
both read it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

from certify.sampling.evaluate import VertexWorst
from certify.gain.problem import GainProblem

__all__ = ["Pool"]


@dataclass(frozen=True)
class Pool:
    """Points on which the gain is computed: `n_random` random points, then one worst vertex
    per vertex state, as one `GainProblem` (with `Acal`) at the pool's rate; `vertex` holds
    the worst-vertex search of the vertex states (None without vertex data)."""

    problem: GainProblem
    n_random: int
    vertex: VertexWorst | None

    @property
    def lam(self) -> float:
        """The rate of the pool's blocks."""
        return self.problem.lam

    @property
    def n(self) -> int:
        """Number of pool points P (random points, then worst vertices)."""
        return self.problem.n

    @property
    def random_points(self) -> GainProblem:
        """The first `n_random` points (the random sample, without vertices)."""
        return self.problem.subset(slice(0, self.n_random))

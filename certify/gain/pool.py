"""The pool of points on which the gain is computed (built by `certify.gain.stage.build_pool`).

Its own module so that the gain stage and the corrected metric (`certify.gain.corrected_metric`)
both read it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from certify.sampling.evaluate import VertexWorst
from certify.gain.problem import GainProblem

__all__ = ["Pool"]


@dataclass(frozen=True)
class Pool:
    """Points on which the gain is computed: `n_random` random points, then one worst vertex
    per vertex state, as one `GainProblem` (with `Acal`) at the pool's rate; `vertex` holds
    the worst-vertex search of the vertex states (None without vertex data). The last
    `n_search` vertex states are not samples but states the search for counterexamples found
    (`certify.falsification.refine`); the sampled vertex states come first."""

    problem: GainProblem
    n_random: int
    vertex: VertexWorst | None
    n_search: int = 0

    @property
    def n_vertex_samples(self) -> int:
        """Number of sampled vertex states (the vertex states less the search's)."""
        return 0 if self.vertex is None else int(self.vertex.max_eig.numel()) - self.n_search

    def vertex_part(self, search: bool) -> VertexWorst | None:
        """The worst-vertex results of the sampled vertex states (`search=False`) or of the
        search's states (`search=True`); None when that part is empty."""
        vw = self.vertex
        if vw is None:
            return None
        k = self.n_vertex_samples
        rows = slice(k, None) if search else slice(0, k)
        if (self.n_search if search else k) == 0:
            return None
        return VertexWorst(**{f.name: (getattr(vw, f.name) if f.name == "signs"
                                       else getattr(vw, f.name)[rows])
                              for f in fields(vw)})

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

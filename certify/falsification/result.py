"""Typed results of the falsifier (`certify.falsification.search.falsify`).

Values follow `rccm_verify.conditions.worst_case`: `ccm` is `lambda_max(Ccm)`, `r1`
`lambda_max(R1)`, `r2` `-lambda_min(R2)`, at the rate and gain the search was given; positive
means violated. Every value here is the plain float64 evaluator's (`certify.sampling.evaluate`,
then the definitions of `certify.gain.closed_form.check_gain`), not the ascent's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["FoundPoint", "ConditionResult", "FalsificationResult"]


@dataclass(frozen=True)
class FoundPoint:
    """One point: `value` of the condition there, `x, x_star (n)`, `u_star (m)`, `w (p)` and
    the chart coordinates `theta (d)`, float64 lists; `at_lower`/`at_upper` name the chart
    coordinates on the box's lower/upper edge (within 1e-9 of its width); `in_domain` is
    `domain.contains`; `tolerance` the eigenvalue tolerance a counterexample must exceed."""

    value: float
    x: list[float]
    x_star: list[float]
    u_star: list[float]
    w: list[float]
    theta: list[float]
    at_lower: tuple[str, ...]
    at_upper: tuple[str, ...]
    in_domain: bool
    tolerance: float


@dataclass(frozen=True)
class ConditionResult:
    """One condition (`"ccm"`, `"r1"`, `"r2"`): `worst` the point of the largest confirmed value
    over all final ascent points, `counterexamples` the distinct confirmed violations (value >
    tolerance, in the domain; largest first); `n_starts`, `steps`, `evaluations` (rows x steps)
    the work done; `first_violation_step` the first ascent step whose best kernel value was
    positive (None: never); `max_affine_gap` the largest difference between the direct and the
    vertex-reconstructed kernel value, relative to `1 + |value|` (rounding, about 1e-15, when
    the blocks are affine in `(u*, w)`)."""

    condition: str
    worst: FoundPoint
    counterexamples: tuple[FoundPoint, ...]
    n_starts: int
    steps: int
    evaluations: int
    first_violation_step: int | None
    max_affine_gap: float

    @property
    def violated(self) -> bool:
        """Whether a confirmed counterexample was found."""
        return bool(self.counterexamples)


@dataclass(frozen=True)
class FalsificationResult:
    """The falsifier's findings at the rate `lam` and gain `(c, mu, alpha)` for each searched
    condition, with the budget (`n_random`, `n_corners`, `steps`, `step_size`) and `seed`."""

    lam: float
    c: float
    mu: float
    alpha: float
    seed: int
    n_random: int
    n_corners: int
    steps: int
    step_size: float
    conditions: tuple[ConditionResult, ...]

    @property
    def violated(self) -> bool:
        """Whether any condition has a confirmed counterexample."""
        return any(r.violated for r in self.conditions)

    def condition(self, name: str) -> ConditionResult:
        """The result of condition `name` (KeyError when it was not searched)."""
        for r in self.conditions:
            if r.condition == name:
                return r
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (tuples become lists)."""
        return asdict(self)

"""Result of the worst-case search over cells (`certify.worst_case.search.worst_case`).

Volumes are fractions of the chart box `(x_star, err)` (zero-width coordinates count as 1).
Per condition (`ccm`, `r1`, `r2`) a leaf cell is certified (its bound is negative), holds a
counterexample (the plain evaluator found a violation at a point of it in the domain; its
children inherit the status) or is undecided. Overall, a cell is certified when every condition
is, a counterexample cell when any condition is. Every number depends on the settings only,
except `seconds` and, when `stopped_by == "time"`, how far the search got.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["ConditionVolume", "CounterexamplePoint", "WorstCaseResult"]


@dataclass(frozen=True)
class CounterexamplePoint:
    """A point where the plain evaluator finds `condition` violated: `value > tolerance`."""

    condition: str
    value: float
    tolerance: float
    x: tuple[float, ...]
    x_star: tuple[float, ...]
    u_star: tuple[float, ...]
    w: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"condition": self.condition, "value": self.value, "tolerance": self.tolerance,
                "x": list(self.x), "x_star": list(self.x_star), "u_star": list(self.u_star),
                "w": list(self.w)}


@dataclass(frozen=True)
class ConditionVolume:
    """One condition's share of the box: certified, counterexample and undecided volume
    fractions, the number of counterexample points found, and the largest bound left on an
    undecided cell (None: no undecided cell, or not finite; the bound is of the balanced dual
    block, `certify.worst_case.bounds`, so only its sign is the condition's), and the point of
    the largest violation found (None: none)."""

    name: str
    certified: float
    counterexample: float
    undecided: float
    counterexamples: int
    worst_undecided_bound: float | None
    worst_counterexample: CounterexamplePoint | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        worst = self.worst_counterexample
        return {"certified": self.certified, "counterexample": self.counterexample,
                "undecided": self.undecided, "counterexamples": self.counterexamples,
                "worst_undecided_bound": self.worst_undecided_bound,
                "worst_counterexample": None if worst is None else worst.to_dict()}


@dataclass(frozen=True)
class WorstCaseResult:
    """The search's outcome at `(lam, scale_c, mu, alpha)`.

    `volume_certified`, `volume_counterexample`, `undecided_volume`: overall fractions (float64
    sums: an undecided volume below ~1e-16 leaves `volume_certified` printed as 1.0, so
    `certified_everywhere` says whether every leaf certified every condition);
    `conditions`: per condition; `counterexamples`: points found (all conditions);
    `worst_counterexamples`: up to `WORST_KEPT` of them, largest value first;
    `stopped_by`: "complete" (every cell decided), "cells" (the budget `max_cells` ran out),
    "stalled" (`stall_cells` evaluations certified no cell for any condition) or "time" (the
    wall-time cap stopped it early); `cells`: counts (`evaluated`, `leaves`,
    `certified`, `counterexample`, `undecided`, `budget`, `rounds`); `unread`: chart coordinates
    no block reads (never split); `names`: the chart's coordinate names; `backend`: the
    executor that evaluated the cells (every backend gives the same cells); `resumed_cells`:
    the cells read back from a frontier file (0: the run started from the whole box).
    """

    lam: float
    scale_c: float
    mu: float
    alpha: float
    volume_certified: float
    volume_counterexample: float
    undecided_volume: float
    conditions: tuple[ConditionVolume, ...]
    counterexamples: int
    worst_counterexamples: tuple[CounterexamplePoint, ...]
    stopped_by: str
    cells: dict[str, int]
    unread: tuple[str, ...]
    names: tuple[str, ...]
    seed: int
    certified_everywhere: bool
    seconds: float = field(default=0.0, compare=False)
    backend: str = field(default="serial", compare=False)
    resumed_cells: int = field(default=0, compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (`seconds`, `backend` and `resumed_cells` say how it ran, not what)."""
        return {
            "lambda": self.lam, "scale_c": self.scale_c, "mu": self.mu, "alpha": self.alpha,
            "volume_certified": {"overall": self.volume_certified,
                                 **{c.name: c.certified for c in self.conditions}},
            "volume_counterexample": self.volume_counterexample,
            "undecided_volume": self.undecided_volume,
            "certified_everywhere": self.certified_everywhere,
            "conditions": {c.name: c.to_dict() for c in self.conditions},
            "counterexamples": self.counterexamples,
            "worst_counterexamples": [p.to_dict() for p in self.worst_counterexamples],
            "stopped_by": self.stopped_by, "cells": dict(self.cells),
            "unread": list(self.unread), "names": list(self.names), "seed": self.seed,
            "seconds": self.seconds, "backend": self.backend,
            "resumed_cells": self.resumed_cells,
        }

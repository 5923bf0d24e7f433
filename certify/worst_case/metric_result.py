"""The result of the metric's worst case over cells (`certify.worst_case.metric_cells`).

`MetricWorstCase` says how much of the chart box's volume is proven to satisfy
`lambda_max(W) <= 1/m_low`, how much holds a counterexample (a point where the plain float64
evaluator finds `lambda_max(W) > 1/m_low`) and how much is undecided; `MetricCounterexample`
is one such point. Volumes are fractions of the chart box (a coordinate of zero width counts 1).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["MetricCounterexample", "MetricWorstCase"]


@dataclass(frozen=True)
class MetricCounterexample:
    """A chart point `theta (d,)` of the chart box, its state `x (n,)`, the plain evaluator's
    `lambda_max` of `W(x)` there and `value = lambda_max - 1/m_low > 0`."""

    theta: tuple[float, ...]
    x: tuple[float, ...]
    lambda_max: float
    value: float


@dataclass(frozen=True)
class MetricWorstCase:
    """What `metric_worst_case` proved and found.

    - `volume_certified`, `volume_counterexample`, `undecided_volume`: fractions of the chart
      box (they sum to 1) whose cells are proven (`lambda_max(W) <= 1/m_low` on all of the
      cell), hold a counterexample, or neither;
    - `counterexamples`: how many cells hold one; `worst_counterexample`: the largest value;
    - `certified_bound`: the largest proven upper bound of `lambda_max(W)` over the certified
      cells (`<= 1/m_low`; when every cell is certified it bounds `W` on the whole domain);
      `undecided_bound`: the largest bound over the undecided cells (None: there are none);
    - `probed_max`: the largest `lambda_max(W)` the plain evaluator found at the cells' centres
      and probes (a value attained in the domain: a lower bound of the true maximum);
    - `certified_everywhere`: every cell certified (the claim holds on the whole domain);
    - `stopped_by`: "complete" (every cell decided), "cells" (the budget is spent), "time";
    - `cells`: counts (evaluated, leaves, certified, counterexample, undecided, budget,
      rounds); `names` the state coordinates `t` the cells are boxes of
      (`certify.worst_case.metric_space`), `unread` the chart coordinates `W` does not read;
    - `seed`, `seconds`, `backend` (the executor's name).
    """

    m_low: float
    volume_certified: float
    volume_counterexample: float
    undecided_volume: float
    counterexamples: int
    worst_counterexample: MetricCounterexample | None
    certified_bound: float | None
    undecided_bound: float | None
    probed_max: float | None
    certified_everywhere: bool
    stopped_by: str
    cells: dict[str, int]
    names: tuple[str, ...]
    unread: tuple[str, ...]
    seed: int
    seconds: float
    backend: str

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON-ready): tuples as lists, the counterexample as a table or None."""
        data = asdict(self)
        data["names"], data["unread"] = list(self.names), list(self.unread)
        cex = data["worst_counterexample"]
        if cex is not None:
            cex["theta"], cex["x"] = list(cex["theta"]), list(cex["x"])
        return data

"""Typed outcome of a gridding run: leaf-cell statuses, why the run stopped, `GridResult`."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

from torch import Tensor

from certify.gridding.box import XI_NAMES, StateBox

__all__ = ["CellStatus", "StopReason", "GridResult"]


class CellStatus(enum.IntEnum):
    """Status of a leaf cell, stored as small integers in `GridResult.status`."""

    CERTIFIED = 0
    UNCERTIFIED = 1
    COUNTEREXAMPLE = 2
    OUTSIDE_DOMAIN = 3

    @property
    def hint(self) -> str:
        """One line: what the status says about the cell."""
        return {
            CellStatus.CERTIFIED: "the condition holds at every point of the cell (rigorous bound)",
            CellStatus.UNCERTIFIED: "bound too loose within the budget; neither proved nor refuted",
            CellStatus.COUNTEREXAMPLE: "the cell holds a point where the condition fails",
            CellStatus.OUTSIDE_DOMAIN: "not certified (violated or undecided), but proved to "
                                       "hold no state of the domain, where the condition is "
                                       "not needed",
        }[self]


class StopReason(enum.Enum):
    """Why a gridding run ended (`value` as older certificates wrote it; `stopped_by` the short
    name: "complete", "cells", "time", "interrupted")."""

    COMPLETE = "complete"
    TIME_BUDGET = "time_budget"
    MAX_CELLS = "max_cells"
    INTERRUPTED = "interrupted"

    @property
    def hint(self) -> str:
        """One line: why the run stopped."""
        return {
            StopReason.COMPLETE: "every cell was certified, holds a counterexample, or holds no "
                                 "state of the domain",
            StopReason.TIME_BUDGET: "the time budget ran out; undecided cells remain",
            StopReason.MAX_CELLS: "the cell budget ran out; undecided cells remain",
            StopReason.INTERRUPTED: "stopped by Ctrl-C; partial result",
        }[self]

    @property
    def stopped_by(self) -> str:
        """"complete" (every cell decided), "cells" (the cell budget, which defines the run,
        ran out), "time" (the wall-time cap stopped it early) or "interrupted" (Ctrl-C)."""
        return {StopReason.COMPLETE: "complete", StopReason.MAX_CELLS: "cells",
                StopReason.TIME_BUDGET: "time", StopReason.INTERRUPTED: "interrupted"}[self]


@dataclass(frozen=True)
class GridResult:
    """Outcome of a gridding run. Per-leaf arrays (`N` leaves, partition of the box):
    `centres, half_widths (N, 6)` in `xi`, `status (N,)` (`CellStatus` values), `centre_values,
    bounds (N,)` (NaN for cells never evaluated). Counterexamples: `counterexample_xi (K, 6)`,
    `counterexample_states (K, 15)` (`p = 0`), `counterexample_values (K,)` (lambda_max there),
    `counterexample_in_domain (K,) bool` when gridding a domain's box: True where a reference
    state was found that puts the point inside the domain (the box is a superset, so False means
    "no witness found", not "outside").
    `lipschitz_*` are `bound / ||h||_w` over evaluated cells; `lipschitz_global` the fallback's;
    `interval_tighter_fraction`: share of cells where the local enclosure beat it. `stopped` says
    why the run ended (`stopped_by` its short name); `max_cells` the cell budget it ran under:
    with the same settings, every run that the wall-time cap does not stop evaluates the same
    cells and gives the same numbers. `undecided_volume_fraction`: share of the box in
    `UNCERTIFIED` leaves (evaluated without a decision, or never reached).
    `cells_per_second` counts cell evaluations over the wall time. `unread`:
    the coordinates the condition does not depend on; they were not split, and every cell spans
    their whole range. `n_outside`, `outside_volume_fraction`: leaves proved free of the domain's
    states and not certified (`certify.gridding.outside`; only when gridding a domain),
    `outside_violated` how many violations were found at points proved free of them (in those
    cells, or in cells then split further; not counterexamples),
    `outside_slack` the test's `theta + rho_A` in rad (None: no test ran)."""

    condition: str
    threshold: float
    box: StateBox
    certified_volume_fraction: float
    counterexample_volume_fraction: float
    n_certified: int
    n_uncertified: int
    n_counterexample: int
    n_evaluated: int
    bound_min: float
    bound_max: float
    lipschitz_min: float
    lipschitz_max: float
    lipschitz_global: float
    interval_tighter_fraction: float
    max_centre_value: float
    max_certified_upper: float
    centres: Tensor
    half_widths: Tensor
    status: Tensor
    centre_values: Tensor
    bounds: Tensor
    counterexample_xi: Tensor
    counterexample_states: Tensor
    counterexample_values: Tensor
    counterexample_in_domain: Tensor | None
    elapsed_s: float
    cells_per_second: float
    stopped: StopReason
    unread: tuple[str, ...] = ()  # xi coordinates the condition does not depend on (not gridded)
    n_outside: int = 0
    outside_volume_fraction: float = 0.0
    outside_violated: int = 0
    outside_slack: float | None = None
    max_cells: int = 0
    undecided_volume_fraction: float = 0.0

    @property
    def stopped_by(self) -> str:
        """Why the run ended, short: "complete", "cells", "time" or "interrupted"."""
        return self.stopped.stopped_by

    def summary(self) -> dict[str, Any]:
        """JSON-ready numbers (no per-cell arrays; non-finite numbers become None);
        `counterexamples` is the count."""
        keys = ("condition", "threshold", "certified_volume_fraction",
                "counterexample_volume_fraction", "n_certified", "n_uncertified",
                "n_counterexample", "n_evaluated", "bound_min", "bound_max", "lipschitz_min",
                "lipschitz_max", "lipschitz_global", "interval_tighter_fraction",
                "max_centre_value", "max_certified_upper", "elapsed_s", "cells_per_second",
                "stopped", "n_outside", "outside_volume_fraction", "outside_violated",
                "outside_slack", "max_cells", "undecided_volume_fraction")
        def finite(v: Any) -> Any:
            return None if isinstance(v, float) and not math.isfinite(v) else v

        out = {k: finite(getattr(self, k)) for k in keys}
        out["stopped"] = self.stopped.value
        out["stopped_by"] = self.stopped_by
        out["box"] = {"names": list(XI_NAMES), "low": list(self.box.low),
                      "high": list(self.box.high), "unread": list(self.unread)}
        out["counterexamples"] = int(self.counterexample_values.numel())
        inside = self.counterexample_in_domain
        out["counterexamples_in_domain"] = None if inside is None else int(inside.sum())
        out["worst_counterexample"] = (
            self.counterexample_xi[self.counterexample_values.argmax()].tolist()
            if self.counterexample_values.numel() else None)
        return out

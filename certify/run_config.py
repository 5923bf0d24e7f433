"""Settings of `certify run` as one frozen dataclass (defaults written once, here).

Precedence: command-line flags > `--config FILE.toml` > these defaults; unknown keys raise
`ConfigError`. The comment beside each field documents its TOML key. `field_problem` checks one
field alone, so the command line can name the flag that set a bad value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from rccm_verify.errors import ConfigError

__all__ = ["CertifyConfig", "field_problem"]


@dataclass(frozen=True)
class CertifyConfig:
    """Resolved settings of one certification run."""

    points: int = 100_000  # fresh i.i.d. samples of (x, x*, u*, w) from the domain
    seed: int = 20261212  # sampling seed; differs from every training seed we use
    lambda_mode: str = "auto"  # "auto": golden-section search for the smallest alpha*; "fixed"
    lambda_value: float = 0.0  # rate for lambda_mode = "fixed" (0: the checkpoint's lambda)
    lambda_design_points: int = 20_000  # separate sample (seed + 2) on which lambda is chosen
    lambda_design_vertex_states: int = 1000  # of those, states whose box vertices count too
    lambda_design_margin: float = 0.2  # search lambda below (1 - margin) x the design lam_sup
    vertices: bool = True  # vertex-exact check of the (u*, w) box at a subset of states
    vertex_states: int = 5000  # how many of the sampled states get the vertex check
    chunk: int = 2048  # points assembled at once (memory ~ 20 kB per point)
    confidence: float = 1.0 - 1e-6  # confidence of the scenario statement
    max_scenario_eps: float = 1e-3  # largest scenario eps a CERTIFIED_ON_SAMPLES verdict allows
    sdp: bool = True  # cross-check the closed form by the cutting-plane SDP (cvxpy + Clarabel)
    sdp_max_active: int = 300  # largest active set of the cutting-plane SDP
    metric_correction: bool = True  # also try the richer family M' = c M + N by SDP
    grid: bool = True  # C1 and the metric upper bound over the whole state box by gridding
    # A gridding run is defined by its cell budget (the same cells and numbers on any machine);
    # the wall-time caps only stop a run early (then recorded as stopped_by "time").
    grid_cells: int = 830_000  # C1 gridding cell budget (~900 s on 2 cores for the shipped metric)
    metric_grid_cells: int = 250_000  # metric-bound gridding cell budget (~90 s on 2 cores)
    grid_time_s: float = 3600.0  # wall-time cap of the C1 gridding (seconds)
    metric_grid_time_s: float = 600.0  # wall-time cap of the metric-bound gridding (seconds)
    falsify: bool = True  # search the domain for counterexamples by projected ascent
    falsify_random: int = 32  # uniform random starts of the falsifier (seed + 3)
    falsify_corners: int = 32  # random corners of the chart box as further starts
    falsify_worst: int = 10  # the worst sampled states (largest lambda_max(Ccm)) as starts
    falsify_steps: int = 30  # ascent steps per start (one step: every start, every vertex)
    falsify_rounds: int = 4  # re-searches after adding R1/R2 counterexamples to the gain's pool
    falsify_unit_starts: int = 64  # starts per work unit handed to the executor (a setting)
    # The metric's upper bound lambda_max(W) <= 1/m_low over cells, for plants with cell
    # enclosures (linear, pvtol; the quadrotor's is gridded): about a second for the shipped ones.
    metric_worst_case: bool = True
    metric_worst_case_cells: int = 20_000  # its cell budget (units of work)
    worst_case: bool = True  # branch and bound over the domain (plants with cell enclosures)
    worst_case_cells: int = 200_000  # its cell budget (units of work; ~35 s for the linear plant)
    worst_case_margin: float = 0.01  # it proves (mu, alpha) x (1 + margin): tight ones never end
    worst_case_time_s: float = 1800.0  # wall-time cap of the branch and bound (seconds)
    worst_case_batch: int = 1000  # cells per work unit handed to the executor
    worst_case_round: int = 2048  # leaves halved per round: a round's units run in parallel
    # Stop as "stalled" after this many cells when none is certified for any condition (0: never):
    # where the enclosures prove nothing on 10 % of the budget, the rest is spent in vain.
    worst_case_stall_cells: int = 20_000
    tube: bool = True  # geodesic energies and the tube for the benchmark and random starts
    tube_random: int = 10  # random initial errors from the domain's error box
    simulate: bool = False  # run the case study registered for the plant (certify.plugins)
    progress: bool = True  # tqdm progress bars

    def __post_init__(self) -> None:
        for f in fields(self):
            problem = field_problem(f.name, getattr(self, f.name))
            if problem is not None:
                raise ConfigError(f"{f.name}: {problem}")
        if self.lambda_mode == "auto" and self.lambda_design_points < 1:
            raise ConfigError("lambda_design_points: lambda_mode = 'auto' needs at least 1")


_POSITIVE_INT = ("points", "chunk", "sdp_max_active", "grid_cells", "metric_grid_cells",
                 "worst_case_cells", "worst_case_batch", "worst_case_round",
                 "metric_worst_case_cells",
                 "falsify_unit_starts")
_NON_NEGATIVE_INT = ("vertex_states", "tube_random", "seed", "lambda_design_points",
                     "worst_case_stall_cells",
                     "lambda_design_vertex_states", "falsify_random", "falsify_corners",
                     "falsify_worst", "falsify_steps", "falsify_rounds")
_SECONDS = ("grid_time_s", "metric_grid_time_s", "worst_case_time_s")
_OPEN_UNIT = ("confidence", "max_scenario_eps")


def _shown(value: Any) -> str:
    """`-1` for -1.0, `0.001` for 1e-3, repr for anything that is not a number."""
    if isinstance(value, float):
        return format(value, "g")
    return repr(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def field_problem(name: str, value: Any) -> str | None:
    """What is wrong with `value` for the `CertifyConfig` field `name` alone (None: nothing).

    The text does not name the field, so a caller can prefix the flag or key the user typed.
    """
    if name in _POSITIVE_INT or name in _NON_NEGATIVE_INT:
        least = 1 if name in _POSITIVE_INT else 0
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            kind = "a positive" if least else "a non-negative"
            return f"expected {kind} integer, got {_shown(value)}"
    elif name in _SECONDS:
        if not (_is_number(value) and math.isfinite(value) and value > 0):
            return f"expected a positive number of seconds, got {_shown(value)}"
    elif name in _OPEN_UNIT:
        if not (_is_number(value) and 0.0 < value < 1.0):
            return f"expected a number in (0, 1), got {_shown(value)}"
    elif name == "lambda_mode":
        if value not in ("auto", "fixed"):
            return f"expected 'auto' or 'fixed', got {value!r}"
    elif name == "lambda_value":
        if not (_is_number(value) and math.isfinite(value) and value >= 0):
            return f"expected a number >= 0, got {_shown(value)}"
    elif name == "worst_case_margin":
        if not (_is_number(value) and 0.0 <= value <= 1.0):
            return f"expected a number in [0, 1], got {_shown(value)}"
    elif name == "lambda_design_margin":
        if not (_is_number(value) and 0.0 <= value < 1.0):
            return f"expected a number in [0, 1), got {_shown(value)}"
    return None

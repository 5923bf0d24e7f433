"""Settings of `certify run` as one frozen dataclass (defaults written once, here).

Precedence: command-line flags > `--config FILE.toml` > these defaults; unknown keys raise
`ConfigError`. `certify/configs/default.toml` documents every key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rccm_verify.errors import ConfigError

__all__ = ["CertifyConfig"]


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
    sdp: bool = True  # cross-check the closed form by the cutting-plane SDP (cvxpy + Clarabel)
    sdp_max_active: int = 300  # largest active set of the cutting-plane SDP
    metric_correction: bool = True  # also try the richer family M' = c M + N by SDP
    grid: bool = True  # C1 and the metric upper bound over the whole state box by gridding
    grid_time_s: float = 900.0  # C1 gridding budget (s): the shipped 32-wide metric needs ~1e6 cells
    metric_grid_time_s: float = 90.0  # time budget of the metric-bound gridding (seconds)
    tube: bool = True  # geodesic energies and the tube for the benchmark and random starts
    tube_random: int = 10  # random initial errors from the domain's error box
    simulate: bool = False  # run the four-case closed-loop study and add it to the report
    progress: bool = True  # tqdm progress bars

    def __post_init__(self) -> None:
        positive_int = {"points": self.points, "chunk": self.chunk,
                        "sdp_max_active": self.sdp_max_active}
        for name, value in positive_int.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name}: expected a positive integer, got {value!r}")
        for name in ("vertex_states", "tube_random", "seed", "lambda_design_points",
                     "lambda_design_vertex_states"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"{name}: expected a non-negative integer, got {value!r}")
        if self.lambda_mode not in ("auto", "fixed"):
            raise ConfigError(f"lambda_mode: expected 'auto' or 'fixed', got {self.lambda_mode!r}")
        if self.lambda_mode == "auto" and self.lambda_design_points < 1:
            raise ConfigError("lambda_design_points: lambda_mode = 'auto' needs at least 1")
        if not (math.isfinite(self.lambda_value) and self.lambda_value >= 0):
            raise ConfigError(f"lambda_value: expected a number >= 0, got {self.lambda_value!r}")
        if not (0.0 <= self.lambda_design_margin < 1.0):
            raise ConfigError("lambda_design_margin: expected a number in [0, 1), got "
                              f"{self.lambda_design_margin!r}")
        if not (0.0 < self.confidence < 1.0):
            raise ConfigError(f"confidence: expected a number in (0, 1), got {self.confidence!r}")
        for name in ("grid_time_s", "metric_grid_time_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: expected a positive number of seconds, got {value!r}")

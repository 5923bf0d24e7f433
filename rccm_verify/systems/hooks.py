"""Optional per-plant hooks that stages of `certify run` read (a system without one: the stage
is "not applicable" for it, never a failure).

- `equilibrium(domain) -> (x (n,), u_star (m,)) | None`: an equilibrium `f(x) + B(x) u* = 0`
  with zero tracking error and `w = 0` inside `domain` (None: the domain holds none), read by
  the gain floor (`certify.gain.floor`).
- `gridding_chart`: a class attribute, True when certify's gridding of C1 and of the metric
  bound has a chart of the system's state box (`certify.gridding.box`; today the quadrotor's
  `(v, roll, pitch, yaw)` box).
- `manifold() -> Manifold`: the product of Euclidean and rotation-group factors the state
  embeds (`rccm_verify.systems.manifold`), read by the geodesic solver of the tube stage.
- `benchmark(domain) -> Benchmark | None`: the plant's benchmark start `(x0, x0*)`, the default
  pair of the tube stage (None: the domain holds none).
- `chart_names`, `chart_to_state(values (B, k)) -> x (B, n)` and `state_to_chart(x) -> (B, k)`:
  the plant's chart, the coordinates in which its published models write states (read by
  `certify points --chart` and by networks that read chart coordinates, `rccm_verify.networks`).
- `domain.chart().structure -> ChartStructure | None`: the declarative form of the domain's
  chart map (`rccm_verify.systems.chart_structure`), from which certify encloses the states of
  whole cells of chart coordinates (`certify.gridding.chart_enclosure`); a hook of the domain
  type, read by `chart_structure_of`.

The functions here are the only readers of the hooks, so that every stage asks in one way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.systems.chart_structure import ChartStructure
from rccm_verify.systems.manifold import Manifold

__all__ = ["HasEquilibrium", "HasManifold", "HasBenchmark", "Benchmark", "equilibrium",
           "has_equilibrium_hook", "has_gridding_chart", "manifold_of", "benchmark_of",
           "tube_not_applicable_reason", "chart_structure_of", "NO_CHART_REASON",
           "NO_EQUILIBRIUM_REASON", "NO_STATE_CHART_REASON", "state_to_chart_map", "chart_to_state"]

NO_CHART_REASON = "the system has no gridding chart (certify.gridding.box charts the quadrotor only)"
NO_EQUILIBRIUM_REASON = "the system provides no equilibrium hook"
NO_MANIFOLD_REASON = "the system provides no manifold description (hook `manifold()`)"
NO_BENCHMARK_REASON = "the system provides no benchmark start (hook `benchmark(domain)`)"
NO_STATE_CHART_REASON = "the system provides no chart (hooks `chart_names`, `chart_to_state`)"


@dataclass(frozen=True)
class Benchmark:
    """A benchmark start: the state `x0 (n,)` and the reference `x0_star (n,)` at t = 0
    (float64), with a short name for reports."""

    name: str
    x0: np.ndarray
    x0_star: np.ndarray

    def __post_init__(self) -> None:
        x0 = np.asarray(self.x0, dtype=np.float64).reshape(-1)
        x0s = np.asarray(self.x0_star, dtype=np.float64).reshape(-1)
        if x0.shape != x0s.shape or not (np.isfinite(x0).all() and np.isfinite(x0s).all()):
            raise InputError(f"benchmark {self.name!r}: x0 and x0_star must be finite vectors "
                             f"of one length, got {x0.shape} and {x0s.shape}")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "x0_star", x0s)


@runtime_checkable
class HasManifold(Protocol):
    """A system that describes the manifold its state embeds."""

    def manifold(self) -> Manifold:
        """The product manifold (`rccm_verify.systems.manifold.Manifold`)."""


@runtime_checkable
class HasBenchmark(Protocol):
    """A system that names a benchmark start for a domain."""

    def benchmark(self, domain: Any) -> Benchmark | None:
        """The benchmark `(x0, x0*)` inside `domain`, or None if it holds none."""


@runtime_checkable
class HasEquilibrium(Protocol):
    """A system that names an equilibrium of a domain (`x (n,)`, `u_star (m,)`, float64)."""

    def equilibrium(self, domain: Any) -> tuple[Tensor, Tensor] | None:
        """`(x, u_star)` with zero error and `w = 0` in `domain`, or None if it holds none."""


def has_equilibrium_hook(system: Any) -> bool:
    """True when `system` implements `equilibrium(domain)`."""
    return isinstance(system, HasEquilibrium)


def equilibrium(system: Any, domain: Any) -> tuple[Tensor, Tensor] | None:
    """`system.equilibrium(domain)`, or None when the system has no such hook."""
    return system.equilibrium(domain) if has_equilibrium_hook(system) else None


def has_gridding_chart(system: Any) -> bool:
    """True when `system.gridding_chart` is True (absent: False)."""
    return getattr(system, "gridding_chart", False) is True


def manifold_of(system: Any) -> Manifold | None:
    """`system.manifold()`, or None when the system has no such hook."""
    return system.manifold() if isinstance(system, HasManifold) else None


def benchmark_of(system: Any, domain: Any) -> Benchmark | None:
    """`system.benchmark(domain)`, or None when the system has no such hook."""
    return system.benchmark(domain) if isinstance(system, HasBenchmark) else None


def tube_not_applicable_reason(system: Any) -> str | None:
    """Why the tube stage does not apply to `system` (a missing hook), or None when it does."""
    if not isinstance(system, HasManifold):
        return NO_MANIFOLD_REASON
    if not isinstance(system, HasBenchmark):
        return NO_BENCHMARK_REASON
    return None


def state_to_chart_map(system: Any) -> Callable[[Tensor], Tensor] | None:
    """`system.state_to_chart` (states `(B, n)` -> chart coordinates `(B, k)`), or None."""
    fn = getattr(system, "state_to_chart", None)
    return fn if callable(fn) else None


def chart_to_state(system: Any, values: Tensor) -> Tensor:
    """States `(B, n)` at the plant's chart coordinates `values (B, k)`; `InputError` (one line)
    without the hook or for another width."""
    fn, names = getattr(system, "chart_to_state", None), getattr(system, "chart_names", None)
    if not callable(fn) or not isinstance(names, tuple):
        raise InputError(f"{getattr(system, 'name', 'system')}: {NO_STATE_CHART_REASON}")
    if values.ndim != 2 or values.shape[1] != len(names):
        raise InputError(f"chart coordinates must have shape (N, {len(names)}) "
                         f"({', '.join(names)}), got {tuple(values.shape)}")
    return fn(values)


def chart_structure_of(domain: Any) -> ChartStructure | None:
    """`domain.chart().structure`, or None when the domain has no `chart()` or its chart no
    structure."""
    make_chart = getattr(domain, "chart", None)
    if not callable(make_chart):
        return None
    structure = getattr(make_chart(), "structure", None)
    return structure if isinstance(structure, ChartStructure) else None

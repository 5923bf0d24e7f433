"""Optional per-plant hooks that stages of `certify run` read (a system without one: the stage
is "not applicable" for it, never a failure).

- `equilibrium(domain) -> (x (n,), u_star (m,)) | None`: an equilibrium `f(x) + B(x) u* = 0`
  with zero tracking error and `w = 0` inside `domain` (None: the domain holds none), read by
  the gain floor (`certify.gain.floor`).
- `gridding_chart`: a class attribute, True when certify's gridding of C1 and of the metric
  bound has a chart of the system's state box (`certify.gridding.box`; today the quadrotor's
  `(v, roll, pitch, yaw)` box).

The functions here are the only readers of the hooks, so that every stage asks in one way.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from torch import Tensor

__all__ = ["HasEquilibrium", "equilibrium", "has_equilibrium_hook", "has_gridding_chart",
           "NO_CHART_REASON", "NO_EQUILIBRIUM_REASON"]

NO_CHART_REASON = "the system has no gridding chart (certify.gridding.box charts the quadrotor only)"
NO_EQUILIBRIUM_REASON = "the system provides no equilibrium hook"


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

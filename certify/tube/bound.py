"""The certified tracking tube: offset beta, the bound as a function of time, its asymptote.

For an RCCM with gain alpha and rate lambda (the metric `c M` that certified them),
`||z(t) - z*(t)||^2 <= alpha^2 wbar^2 + beta e^(-2 lambda t)`,
`beta = 2 alpha lambda E(x(0), x*(0))`, E the Riemannian energy of any path between the initial
states (the minimum is tightest; an upper bound on it keeps the bound sound). `wbar` bounds
`sup_t ||w(t)||_2`, the L-infinity norm of the disturbance signal with the Euclidean norm at
each time; the certificate's wbar is the largest `||w||_2` over the domain's w box
(`disturbance_bound`). As `t -> inf` the bound tends to the radius `alpha * wbar`. Plain numpy,
no solver here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import numpy as np
import torch

from rccm_verify.errors import InputError

__all__ = ["TubeBound", "beta_offset", "bound_curve", "tube_bound", "domain_predicate",
           "disturbance_bound"]


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        kind = ">= 0" if allow_zero else "> 0"
        raise InputError(f"{name} must be a finite number {kind}, got {value!r}")
    return float(value)


def beta_offset(alpha: float, lam: float, energy: float) -> float:
    """`beta = 2 alpha lambda E`."""
    alpha, lam = _positive("alpha", alpha), _positive("lambda", lam)
    return 2.0 * alpha * lam * _positive("energy", energy, allow_zero=True)


def bound_curve(t: Any, alpha: float, lam: float, beta: float, wbar: float) -> np.ndarray:
    """`sqrt(alpha^2 wbar^2 + beta e^(-2 lambda t))` at times `t (T,)` (>= 0), shape `(T,)`."""
    alpha, lam = _positive("alpha", alpha), _positive("lambda", lam)
    beta, wbar = _positive("beta", beta, True), _positive("wbar", wbar, True)
    times = np.asarray(t, dtype=np.float64).reshape(-1)
    if not np.isfinite(times).all() or (times < 0).any():
        raise InputError("times must be finite and >= 0")
    return np.sqrt(alpha**2 * wbar**2 + beta * np.exp(-2.0 * lam * times))


@dataclasses.dataclass(frozen=True)
class TubeBound:
    """Tube data for one initial condition: `t (T,)`, `bound (T,)`, `radius_inf = alpha wbar`."""

    alpha: float
    lam: float
    energy: float
    beta: float
    wbar: float
    radius_inf: float
    t: np.ndarray
    bound: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; `lam` is stored as "lambda", `t` and `bound` as lists."""
        return {
            "alpha": self.alpha, "lambda": self.lam, "energy": self.energy, "beta": self.beta,
            "wbar": self.wbar, "radius_inf": self.radius_inf, "t": self.t.tolist(),
            "bound": self.bound.tolist(),
        }


def tube_bound(alpha: float, lam: float, energy: float, wbar: float, t_final: float | None = None,
               points: int = 201) -> TubeBound:
    """Tube for energy `E` on `points` equally spaced times in `[0, t_final]`.

    `t_final` defaults to `5 / lambda` (the transient has decayed by `e^-10`).
    """
    beta = beta_offset(alpha, lam, energy)
    t_final = 5.0 / lam if t_final is None else _positive("t_final", t_final)
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise InputError(f"points must be an integer >= 2, got {points!r}")
    t = np.linspace(0.0, t_final, points)
    wbar = _positive("wbar", wbar, allow_zero=True)
    return TubeBound(float(alpha), float(lam), float(energy), beta, wbar, float(alpha) * wbar, t,
                     bound_curve(t, alpha, lam, beta, wbar))


def disturbance_bound(domain: Any) -> float:
    """`wbar`: the largest Euclidean norm of `w` over the domain's disturbance box (a vertex)."""
    low, high = np.asarray(domain.w.low, float), np.asarray(domain.w.high, float)
    return float(np.linalg.norm(np.maximum(np.abs(low), np.abs(high))))


def domain_predicate(domain: Any, x_star: Any) -> Callable[[np.ndarray], np.ndarray]:
    """`path (K, n) -> (K,) bool`: each path state, tracked against the fixed reference
    `x_star (n,)`, lies in the domain (reference input and disturbance at the centres of the
    domain's `(u*, w)` boxes, so only the state and error boxes decide)."""
    ref = torch.as_tensor(np.asarray(x_star, dtype=np.float64).reshape(1, -1))
    n = ref.shape[1]
    u_box, w_box = domain.input_boxes()
    u_mid = torch.tensor([(lo + hi) / 2 for lo, hi in zip(u_box.low, u_box.high)],
                         dtype=torch.float64)
    w_mid = torch.tensor([(lo + hi) / 2 for lo, hi in zip(w_box.low, w_box.high)],
                         dtype=torch.float64)

    def contains(path: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(path, dtype=np.float64))
        k = x.shape[0]
        inside = domain.contains(x, ref.expand(k, n), u_mid.expand(k, u_mid.numel()),
                                 w_mid.expand(k, w_mid.numel()))
        return inside.numpy()

    return contains

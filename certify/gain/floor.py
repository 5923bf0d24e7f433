"""A floor under every certificate's gain: the RCCM conditions at one equilibrium of the domain.

At a point with `x = x*` the controller gives `u = u*` (`k(x, x) = 0`). If moreover `w = 0` and
`f(x*) + B(x*) u* = 0` (an equilibrium: for the quadrotor, hover), then `xdot = 0` and `Wdot = 0`,
so R1 and R2 there involve only `W = W(x*)` and the gain on tangent vectors `K S = du/dx S` at
`(x*, x*)`. In the dual form (`lmi.assemble`: `dual_R1`, and `R2` after the congruence with `W`
and a Schur complement), with `Y = K S W`:
  [[S0 W + W S0^T + E Y + Y^T E^T + 2 lam W, E_w], [E_w^T, -mu I]] <= 0,
  [[2 lam W, (CS W + D Y)^T], [CS W + D Y, alpha I]] >= 0,   alpha >= mu,
where `S0 = S_f + sum_i u*_i S_{b_i}` (`lmi.SystemTerms.S_fields`), `CS = C S`. Every certificate
that holds on a domain containing this point meets these with its own `W(x*)`, `K`, `mu`,
`alpha` (also after scaling the metric, `c M`, or correcting it, `c M + N` with constant `N`:
its derivative vanishes there too). So the SDP's minimum `alpha_floor(lam)` (`certify.gain.sdp_floor`)
is below the gain of every such certificate at rate `lam`, and its minimum over `lam` is below
every such certificate's gain, whatever its rate. The floor depends on the system, the output
weights and the point only, not on any network.

Convention: reported floors are the solver's optimum times `1 - FLOOR_RTOL` (Clarabel's relative
duality gap is ~1e-8; the margin keeps the floor a floor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from rccm_verify.systems.quadrotor.domain import QuadrotorDomain
from rccm_verify.errors import InputError
from rccm_verify.conditions.lmi import system_terms
from rccm_verify.systems.hooks import NO_EQUILIBRIUM_REASON, equilibrium, has_equilibrium_hook
from rccm_verify.systems.quadrotor.dynamics import Quadrotor

__all__ = ["FLOOR_RTOL", "EquilibriumData", "GainFloor", "equilibrium_data", "hover_point",
           "gain_floor", "floor_curve", "default_rates", "floor_summary"]

FLOOR_RTOL = 1e-6
_EQUILIBRIUM_TOL = 1e-9  # |f + B u*| at an equilibrium, float64 (the quadrotor's is exactly 0)


@dataclass(frozen=True)
class EquilibriumData:
    """The frozen data at an equilibrium `(x (n,), u_star (m,))`, float64 numpy:
    `S0 (q, q)`, `E (q, m)`, `E_w (q, p)`, `CS (l, q)`, `D (l, m)`."""

    x: np.ndarray
    u_star: np.ndarray
    S0: np.ndarray
    E: np.ndarray
    E_w: np.ndarray
    CS: np.ndarray
    D: np.ndarray


@dataclass(frozen=True)
class GainFloor:
    """`alpha_floor` (already rounded down by `FLOOR_RTOL`; NaN if the solve failed), the
    optimum's `mu`, the solver status and the solution's eigenvalue residual, at rate `lam`."""

    lam: float
    alpha: float
    mu: float
    status: str
    residual: float


def equilibrium_data(system: Any, x: torch.Tensor, u_star: torch.Tensor) -> EquilibriumData:
    """Frozen data at `x (n,)`, `u_star (m,)`; `InputError` unless `f(x) + B(x) u* = 0`."""
    x = torch.as_tensor(x, dtype=torch.float64).reshape(1, -1)
    u = torch.as_tensor(u_star, dtype=torch.float64).reshape(1, -1)
    xdot = system.xdot(x, u, torch.zeros(1, system.p, dtype=torch.float64))
    if not bool(torch.isfinite(xdot).all()) or float(xdot.abs().max()) > _EQUILIBRIUM_TOL:
        raise InputError("the gain floor needs an equilibrium: f(x) + B(x) u* is not zero there")
    t = system_terms(system, x, robust=True, full_jacobian=True)
    c = torch.cat([torch.ones(1, 1, dtype=torch.float64), u,
                   torch.zeros(1, system.p, dtype=torch.float64)], dim=1)
    S0 = torch.einsum("bk,bkij->bij", c, t.S_fields)[0]
    CS = (system.C(x, u) @ t.S)[0]
    as_np = lambda a: a.detach().cpu().numpy().astype(np.float64)  # noqa: E731
    return EquilibriumData(as_np(x[0]), as_np(u[0]), as_np(S0), as_np(t.E[0]), as_np(t.E_w[0]),
                           as_np(CS), as_np(system.D(x, u)[0]))


def hover_point(system: Quadrotor, domain: QuadrotorDomain | None = None
                ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The quadrotor's equilibrium hook (`Quadrotor.equilibrium`): hover `x* = (p*, 0, Rz(yaw))`,
    `u* = (g, 0, 0, 0)` with zero error and `w = 0` in `domain`; `None` if the domain does not
    contain such a point. Without a domain: `p* = 0`, yaw 0."""
    return system.equilibrium(domain)


def gain_floor(data: EquilibriumData, lam: float) -> GainFloor:
    """The floor at one rate `lam > 0`."""
    from certify.gain.sdp_floor import solve_floor  # cvxpy only when a floor is asked for

    sol = solve_floor(data.S0, data.E, data.E_w, data.CS, data.D, float(lam))
    alpha = sol.alpha * (1.0 - FLOOR_RTOL) if sol.status == "optimal" else math.nan
    return GainFloor(float(lam), alpha, sol.mu, sol.status, sol.residual)


def default_rates() -> list[float]:
    """Rates for the floor curve: 25 points geometric in [0.02, 5] (above ~6 the SDP gets
    ill-conditioned for Clarabel; the quadrotor's floor rises again well before)."""
    return [float(v) for v in np.geomspace(0.02, 5.0, 25)]


def floor_curve(data: EquilibriumData, rates: Sequence[float]) -> list[GainFloor]:
    """`gain_floor` at each rate, in the given order."""
    return [gain_floor(data, lam) for lam in rates]


def floor_summary(system: Any, domain: Any, lam: float | None,
                  alpha_certified: float | None) -> dict[str, Any]:
    """The `gain_floor` section of certificate.json (docs/certificate.md): applicable for a
    system with an equilibrium hook (`rccm_verify.systems.hooks`) on a domain containing its
    equilibrium. `consistent` is False if a certified gain lies below the floor at its rate
    (that would be a defect of the certifier)."""
    if not has_equilibrium_hook(system):
        return {"applicable": False, "reason": NO_EQUILIBRIUM_REASON}
    point = None if domain is None else equilibrium(system, domain)
    if point is None:
        what = getattr(system, "equilibrium_description",
                       "the system's equilibrium with zero error and w = 0")
        return {"applicable": False, "reason": f"the domain does not contain {what}"}
    data = equilibrium_data(system, *point)
    curve = floor_curve(data, default_rates())
    ok = [c for c in curve if c.status == "optimal"]
    best = min(ok, key=lambda c: c.alpha) if ok else None
    at = gain_floor(data, lam) if lam is not None and lam > 0 else None
    if at is not None and at.status != "optimal":
        at = None
    consistent = None
    if at is not None and alpha_certified is not None:
        consistent = bool(alpha_certified >= at.alpha)
    return {
        "applicable": True,
        "point": {"x_star": data.x.tolist(), "u_star": data.u_star.tolist(),
                  "w": [0.0] * int(system.p)},
        "lambda": lam,
        "alpha_floor": None if at is None else at.alpha,
        "min_alpha_floor": None if best is None else best.alpha,
        "argmin_lambda": None if best is None else best.lam,
        "curve": [[c.lam, c.alpha if c.status == "optimal" else None] for c in curve],
        "consistent": consistent,
        "rtol": FLOOR_RTOL,
    }

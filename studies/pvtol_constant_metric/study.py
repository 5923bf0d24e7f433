"""A constant metric with a linear tangent gain on the planar quadrotor's domain.

For a constant dual metric `W (6, 6)` and a constant gain `K = Y W^-1` in the intrinsic
coordinates `(dp, dv, dphi, dphi_dot)`, `Wdot = 0` and the RCCM blocks read the state only
through the plant's data `S_f + w S_bw`, `E`, `E_w`, `C S` (`rccm_verify.conditions.terms`), so
the conditions are the floor SDP with one `(W, Y)` at every state
(`certify.gain.sdp_floor.solve_common_floor`). Nothing depends on the position `p`; at fixed
`phi` the data are affine in `(v_x, v_z, phi_dot, w)` (the fields' Jacobians are polynomial of
degree one in them), so `lambda_max` of each LMI, convex along each coordinate, peaks at a vertex
of their box. `phi` enters through `sin` and `cos` and is gridded. The pvtol's input fields are
constant (`S_b = 0`, checked), so the applied input does not enter.

Hence: infeasibility on a grid is infeasibility on the box and on every larger box (sound,
shown by a dual certificate, `infeasibility_certificate`); a feasible grid solution is checked
at the grid only, and at a denser `phi` grid to show what the grid leaves out. Boxes are the
domain's `state` box scaled about hover (`x* = (p*, 0, 0, 0)` in chart coordinates) by `r`;
`w` keeps the domain's box. The metric's condition number is bounded by `max_condition`
(`solve_common_floor`); the certificate holds for every `W >= 0`. A scale is "feasible" (an SDP
solution whose eigenvalue residual is at most `RESIDUAL_TOL`), "infeasible" (a certificate
holds) or "undecided" (neither: Clarabel failed both ways, as it does near the threshold).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import torch

from certify.gain.sdp_floor import (FloorSolution, InfeasibilityCertificate, floor_violation,
                                    infeasibility_certificate, solve_common_floor)
from rccm_verify.conditions.terms import system_terms
from rccm_verify.errors import InputError
from rccm_verify.systems.pvtol.domain import (PVTOLDomain, chart_coordinates,
                                          states_from_chart)
from rccm_verify.systems.pvtol.dynamics import PVTOL
from rccm_verify.systems.quadrotor.domain import Box

__all__ = ["StudyConfig", "FloorData", "ScaleResult", "Threshold", "scaled_box", "grid_chart",
           "floor_data", "solve_scale", "bisect_threshold", "RESIDUAL_TOL", "ROUNDOFF_TOL"]

_F64 = torch.float64
_VERTEX_COLS = (2, 3, 5)  # v_x, v_z, phi_dot: the data are affine in these at fixed phi
RESIDUAL_TOL = 1e-7  # relative eigenvalue residual of an accepted solution (Clarabel's ~1e-8, x10)
ROUNDOFF_TOL = 1e-12  # P_min, EP of a certificate: exact by construction up to float64 round-off


@dataclass(frozen=True)
class StudyConfig:
    """Rate `lam > 0`, scales `r` in `[0, 1]` (sorted), `phi_points >= 2` of the design grid,
    `check_factor >= 1` (the check grid has that many times the points), the bisection's
    tolerance on `r` and the metric's `max_condition`; `InputError` on a bad value."""

    lam: float = 0.25
    scales: tuple[float, ...] = (0.01, 0.2, 0.5, 0.75, 1.0)
    phi_points: int = 13
    check_factor: int = 4
    bisection_tol: float = 0.01
    max_condition: float = 1e4

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lam) and self.lam > 0):
            raise InputError(f"lam must be positive and finite, got {self.lam!r}")
        if not self.scales or not all(math.isfinite(r) and 0 <= r <= 1 for r in self.scales):
            raise InputError(f"scales must be a non-empty list in [0, 1], got {self.scales!r}")
        object.__setattr__(self, "scales", tuple(sorted(float(r) for r in self.scales)))
        for name, low in (("phi_points", 2), ("check_factor", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
        if not (math.isfinite(self.bisection_tol) and 0 < self.bisection_tol < 1):
            raise InputError(f"bisection_tol must be in (0, 1), got {self.bisection_tol!r}")
        if not (math.isfinite(self.max_condition) and self.max_condition >= 1):
            raise InputError(f"max_condition must be finite and >= 1, got {self.max_condition!r}")


@dataclass(frozen=True)
class FloorData:
    """Stacks for `solve_common_floor` at `k` rows (a state and a `w` vertex each):
    `S0 (k, 6, 6)`, `E (k, 6, 2)`, `E_w (k, 6, 1)`, `CS (k, l, 6)`, `D (k, l, 2)`, float64,
    and the rows' chart coordinates `chart (k, 6)` and disturbance `w (k, 1)`."""

    S0: np.ndarray
    E: np.ndarray
    E_w: np.ndarray
    CS: np.ndarray
    D: np.ndarray
    chart: np.ndarray
    w: np.ndarray

    def stacks(self) -> tuple[np.ndarray, ...]:
        """`(S0, E, E_w, CS, D)`."""
        return self.S0, self.E, self.E_w, self.CS, self.D


@dataclass(frozen=True)
class ScaleResult:
    """At scale `r`: `outcome` ("feasible", "infeasible", "undecided"), the solve at the
    design grid (`rows` LMI pairs), `W`'s eigenvalue range; for a feasible one the largest
    violation at the check grid (`check_violation`, absolute, over `check_rows`) and where
    (`check_worst_chart`); else the dual certificate (its status, margin and defects) and
    `alpha_excluded_below`: with `C S = I`, `D = 0`, every constant metric meeting R1 and R2 on
    the grid has `alpha^2 >= mu tr(W) / (2 lam q) >= margin / (2 lam q G_min)` (infinite when
    `G_min = 0`); None where `C S != I`."""

    scale: float
    outcome: str
    solution: FloorSolution
    rows: int
    W_eig: tuple[float, float] | None = None
    check_rows: int = 0
    check_violation: float | None = None
    check_worst_chart: tuple[float, ...] | None = None
    certificate: InfeasibilityCertificate | None = None
    alpha_excluded_below: float | None = None


@dataclass(frozen=True)
class Threshold:
    """The bisection's end: feasible on its design grid at `feasible_scale`; `proved_scale` the
    smallest scale with a holding certificate (every box of that scale or more is infeasible;
    None if none); `undecided` the smallest and largest undecided scales between them (None if
    none). Each gap (feasible to undecided, undecided to proved, or feasible to proved) is at
    most `tol` wide; `solves` the scales solved by the bisection."""

    feasible_scale: float
    undecided: tuple[float, float] | None
    proved_scale: float | None
    tol: float
    solves: int


def scaled_box(domain: PVTOLDomain, system: PVTOL, r: float) -> Box:
    """The domain's `state` box scaled by `r` in `[0, 1]` about hover (chart coordinates)."""
    if domain.state is None:
        raise InputError("the domain has no state box to scale")
    point = system.equilibrium(domain)
    if point is None:
        raise InputError("the domain does not contain hover")
    centre = chart_coordinates(point[0].reshape(1, -1))[0].tolist()
    low = tuple(c + r * (lo - c) for c, lo in zip(centre, domain.state.low))
    high = tuple(c + r * (hi - c) for c, hi in zip(centre, domain.state.high))
    return Box(low, high)


def grid_chart(box: Box, phi_points: int) -> np.ndarray:
    """Chart coordinates `(phi_points * 8, 6)`: `phi_points` angles evenly over the box's `phi`
    range times the 8 vertices of its `(v_x, v_z, phi_dot)` box, `p` at the box's centre."""
    low, high = np.asarray(box.low), np.asarray(box.high)
    rows = []
    for phi in np.linspace(low[4], high[4], phi_points):
        for corner in itertools.product(*((low[i], high[i]) for i in _VERTEX_COLS)):
            row = 0.5 * (low + high)
            row[4], row[list(_VERTEX_COLS)] = phi, corner
            rows.append(row)
    return np.asarray(rows)


def floor_data(system: PVTOL, chart: np.ndarray, w_box: Box) -> FloorData:
    """The stacks at chart rows `(k, 6)` times the vertices of `w_box` (state-major rows);
    `InputError` if the input fields' terms are not zero (the applied inputs would enter)."""
    x = states_from_chart(torch.as_tensor(chart, dtype=_F64))
    t = system_terms(system, x, robust=True, full_jacobian=True)
    m = system.m
    if float(t.S_fields[:, 1:1 + m].abs().max()) > 0.0:
        raise InputError("the plant's input fields have S_b != 0; the applied inputs would enter")
    u = torch.zeros(x.shape[0], m, dtype=_F64)  # C and D of the pvtol read no input
    CS, D = system.C(x, u) @ t.S, system.D(x, u)
    ws = np.asarray(list(itertools.product(*zip(w_box.low, w_box.high))))  # (V, p)
    S_w = t.S_fields[:, 1 + m:]  # (k, p, q, q)
    S0 = t.S_fields[:, 0, None] + torch.einsum("vj,kjab->kvab", torch.as_tensor(ws, dtype=_F64),
                                               S_w)
    rep = lambda a: np.repeat(a.detach().numpy(), len(ws), axis=0)  # noqa: E731
    return FloorData(S0.reshape(-1, *S0.shape[2:]).numpy(), rep(t.E), rep(t.E_w), rep(CS),
                     rep(D), np.repeat(chart, len(ws), axis=0), np.tile(ws, (len(chart), 1)))


def _excluded_below(data: FloorData, cert: InfeasibilityCertificate, lam: float) -> float | None:
    """The gain below which the certificate excludes every constant metric (`ScaleResult`)."""
    q = data.S0.shape[1]
    if not (np.abs(data.CS - np.eye(q)).max() <= ROUNDOFF_TOL and not data.D.any()):
        return None
    g = cert.defects["G_min"]
    return math.inf if g == 0.0 else math.sqrt(cert.margin / (2 * lam * q * g))


def _check(system: PVTOL, box: Box, w_box: Box, config: StudyConfig,
           sol: FloorSolution) -> tuple[int, float, tuple[float, ...]]:
    """Rows, largest violation and its chart point on the check grid."""
    dense = floor_data(system, grid_chart(box, config.phi_points * config.check_factor), w_box)
    v = floor_violation(*dense.stacks(), config.lam, sol.W, sol.Y, sol.mu, sol.alpha)
    return int(v.shape[0]), float(v.max()), tuple(map(float, dense.chart[int(v.argmax())]))


def solve_scale(system: PVTOL, domain: PVTOLDomain, r: float, config: StudyConfig,
                check: bool = True) -> ScaleResult:
    """Solve at scale `r` on the design grid; check a feasible solution on the check grid (if
    `check`), or seek a dual certificate for a scale without an accepted solution."""
    box = scaled_box(domain, system, r)
    data = floor_data(system, grid_chart(box, config.phi_points), domain.w)
    sol = solve_common_floor(*data.stacks(), config.lam, max_condition=config.max_condition)
    rows = data.S0.shape[0]
    if sol.W is not None and sol.residual <= RESIDUAL_TOL:
        eig = np.linalg.eigvalsh(sol.W)
        checked = _check(system, box, domain.w, config, sol) if check else (0, None, None)
        return ScaleResult(r, "feasible", sol, rows, (float(eig[0]), float(eig[-1])), *checked)
    cert = infeasibility_certificate(data.S0, data.E, data.E_w, config.lam)
    holds = (cert.P is not None and cert.margin > 0 and cert.defects["P_min"] <= ROUNDOFF_TOL
             and cert.defects["EP"] <= ROUNDOFF_TOL)
    if not holds:
        return ScaleResult(r, "undecided", sol, rows, certificate=cert)
    return ScaleResult(r, "infeasible", sol, rows, certificate=cert,
                       alpha_excluded_below=_excluded_below(data, cert, config.lam))


def _gap(lo: float, undecided: list[float], proved: float | None) -> tuple[float, float]:
    """The widest open gap of the bracket (see `Threshold`)."""
    gaps = [(lo, min(undecided))] if undecided else []
    if proved is not None:
        gaps.append((max(undecided), proved) if undecided else (lo, proved))
    return max(gaps, key=lambda g: g[1] - g[0], default=(lo, lo))


def bisect_threshold(system: PVTOL, domain: PVTOLDomain, config: StudyConfig,
                     results: list[ScaleResult]) -> Threshold | None:
    """Bisect on `r` above the largest feasible scale below every other one (0 if none) until
    the gaps to the smallest undecided and the smallest proved scale are at most
    `config.bisection_tol`; None if every scale is feasible."""
    if all(res.outcome == "feasible" for res in results):
        return None
    first = min(res.scale for res in results if res.outcome != "feasible")
    lo = max((res.scale for res in results if res.outcome == "feasible" and res.scale < first),
             default=0.0)
    proved = min((res.scale for res in results if res.outcome == "infeasible"), default=None)
    undecided = [res.scale for res in results if res.outcome == "undecided"
                 and (proved is None or res.scale < proved)]
    solves = 0
    while True:
        a, b = _gap(lo, undecided, proved)
        if b - a <= config.bisection_tol:
            break
        mid = 0.5 * (a + b)
        outcome = solve_scale(system, domain, mid, config, check=False).outcome
        solves += 1
        if outcome == "feasible":
            lo = mid
            undecided = [u for u in undecided if u > mid]
        elif outcome == "infeasible":
            proved = mid
            undecided = [u for u in undecided if u < mid]
        else:
            undecided.append(mid)
    band = (min(undecided), max(undecided)) if undecided else None
    return Threshold(lo, band, proved, config.bisection_tol, solves)

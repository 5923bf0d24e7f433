"""The planar quadrotor's tracking study: closed-loop runs against the certified tube.

Cases (the names in the certificate's `simulation.cases` and `sim_<case>_*` arrays): `rccm` (the
neural RCCM's controller) and, when a CCM checkpoint is given, `ccm`. Both start from the plant's
benchmark start in the domain (`PVTOL.benchmark`: the hover at the centre of the reference box,
the error at the upper corner of the error box), track the `Manoeuvre` from that hover
(`studies.pvtol_tracking.reference`), are sampled at `dt` with a zero-order hold and feel the
disturbance `SinusoidalDisturbance` over the domain's w box. The deviation is `||z - z*||` of
the RCCM checkpoint's output (its angle entry wrapped to `(-pi, pi]`), domain flags are those of
the domain at `(x, x*, u*, w)` (the reference has `w* = 0`).

The tube: radius `alpha wbar` (`wbar` = `certify.tube.bound.disturbance_bound`, which bounds the
injected signal since it stays in the w box) and, with the geodesic-energy offset `beta` of the
same start pair (`result.tube["default"]`), the bound `sqrt(alpha^2 wbar^2 + beta e^(-2 lambda t))`
(`certify.tube.bound.bound_curve`). It holds for a certified gain while the run stays in the
domain; `under_bound` says whether the simulated deviation stayed under it. Times "after 3 s"
include `t = 3`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from certify.tube.bound import bound_curve, disturbance_bound
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint
from rccm_verify.io.provenance import git_commit, package_versions
from rccm_verify.systems.pvtol.domain import chart_coordinates, default_domain, states_from_chart
from studies.pvtol_tracking.reference import Manoeuvre, ReferenceSamples
from studies.pvtol_tracking.simulation import (PlanarField, PlanarRun, SinusoidalDisturbance,
                                               simulate)

__all__ = ["CaseSummary", "TrackingStudy", "tube_curve", "deviations", "summarize",
           "run_tracking_study"]

_START_TOL = 1e-12  # the manoeuvre's x*(0) is the benchmark's x0* to rounding (closed form)


@dataclass(frozen=True)
class CaseSummary:
    """Per-case numbers (deviations in output units, times in seconds); the bound's fields are
    None without a bound."""

    max_dev: float
    final_dev: float
    max_dev_after_3s: float | None
    max_dev_after_7s: float | None
    time_in_tube_s: float
    time_outside_domain_s: float
    under_bound: bool | None
    max_dev_minus_bound: float | None

    def to_dict(self) -> dict[str, Any]:
        """The fields by name, as in the certificate's `simulation.cases`."""
        return asdict(self)


@dataclass(frozen=True)
class TrackingStudy:
    """Deviations `devs[case] (T,)` and domain flags `in_domain[case] (T,)` at `t (T,)`, their
    summaries, the tube's numbers and the runs themselves."""

    t: np.ndarray
    runs: dict[str, PlanarRun]
    devs: dict[str, np.ndarray]
    in_domain: dict[str, np.ndarray]
    summaries: dict[str, CaseSummary]
    alpha: float
    alpha_source: str
    lam: float
    wbar: float
    beta: float | None
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def radius(self) -> float:
        """Asymptotic tube radius `alpha wbar`."""
        return self.alpha * self.wbar

    @property
    def bound(self) -> np.ndarray | None:
        """`(T,)` bound with the energy offset, or None without `beta`."""
        return tube_curve(self.t, self.alpha, self.lam, self.beta, self.wbar)

    def summary_dict(self) -> dict[str, Any]:
        """The summary: the gain and its source, the tube's numbers, each case, provenance."""
        return {"alpha_star": self.alpha, "alpha_source": self.alpha_source,
                "lambda": self.lam, "wbar": self.wbar, "beta": self.beta,
                "radius": self.radius,
                "cases": {name: s.to_dict() for name, s in self.summaries.items()},
                "provenance": self.provenance}


def tube_curve(t: np.ndarray, alpha: float, lam: float, beta: float | None, wbar: float
               ) -> np.ndarray | None:
    """`sqrt(alpha^2 wbar^2 + beta e^(-2 lam t)) (T,)`, or None when `beta` is None."""
    return None if beta is None else bound_curve(t, alpha, lam, beta, wbar)


def deviations(system: Any, run: PlanarRun) -> np.ndarray:
    """`||z - z*|| (B, T)` with `z = system.g(x, u)`; for the 6-entry output the angle entry
    (index 4, `log R`) of the difference is wrapped to `(-pi, pi]`."""
    batch, steps = run.x.shape[:2]
    x = torch.from_numpy(run.x.reshape(batch * steps, 9))
    u = torch.from_numpy(run.u.reshape(batch * steps, 2))
    xs = torch.from_numpy(run.x_star).repeat(batch, 1)
    us = torch.from_numpy(run.u_star).repeat(batch, 1)
    with torch.no_grad():
        dz = (system.g(x, u) - system.g(xs, us)).numpy()
    if dz.shape[1] == 6:
        dz[:, 4] = np.remainder(dz[:, 4] + math.pi, 2.0 * math.pi) - math.pi
    return np.linalg.norm(dz, axis=1).reshape(batch, steps)


def _in_domain(domain: Any, run: PlanarRun) -> np.ndarray:
    """`(B, T) bool`: `(x, x*, u*, w)` in the domain."""
    batch, steps = run.x.shape[:2]
    with torch.no_grad():
        flags = domain.contains(torch.from_numpy(run.x.reshape(batch * steps, 9)),
                                torch.from_numpy(run.x_star).repeat(batch, 1),
                                torch.from_numpy(run.u_star).repeat(batch, 1),
                                torch.from_numpy(run.w.reshape(batch * steps, 1)))
    return flags.numpy().reshape(batch, steps)


def summarize(t: np.ndarray, dev: np.ndarray, inside: np.ndarray, dt: float, radius: float,
              bound: np.ndarray | None) -> CaseSummary:
    """Summary of one case's `dev (T,)` and flags `inside (T,)` at `t (T,)`."""
    tol = 1e-9 * dt  # sample times are k dt in floating point

    def max_after(t0: float) -> float | None:
        sel = dev[t >= t0 - tol]
        return float(sel.max()) if sel.size else None

    excess = None if bound is None else float((dev - bound).max())
    return CaseSummary(
        max_dev=float(dev.max()), final_dev=float(dev[-1]),
        max_dev_after_3s=max_after(3.0), max_dev_after_7s=max_after(7.0),
        time_in_tube_s=float(dt * np.count_nonzero(dev <= radius)),
        time_outside_domain_s=float(dt * np.count_nonzero(~inside)),
        under_bound=None if excess is None else bool(excess <= 0.0),
        max_dev_minus_bound=excess)


def _controller(ckpt: Checkpoint):
    """`(x, x*, u*) -> u` of the checkpoint's network, in the network's dtype."""
    module = ckpt.controller
    dtype = next(module.parameters()).dtype

    def control(x: torch.Tensor, xs: torch.Tensor, us: torch.Tensor) -> torch.Tensor:
        return module(x.to(dtype), xs.to(dtype), us.to(dtype))

    return control


def _positive(name: str, value: Any, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not (ok and (value >= 0 if allow_zero else value > 0)):
        raise InputError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} "
                         f"number, got {value!r}")
    return float(value)


def _load(ckpt: Checkpoint | str) -> Checkpoint:
    return ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt, torch.float64)


def _start(system: Any, domain: Any, manoeuvre: Manoeuvre | None, t: torch.Tensor
           ) -> tuple[Manoeuvre, ReferenceSamples, torch.Tensor, str]:
    """`(manoeuvre, its samples at t, x0 (9,), how the start was chosen)`: the benchmark pair
    when the manoeuvre starts at the benchmark's reference ("benchmark"), else the benchmark's
    chart error added to the manoeuvre's `x*(0)`."""
    bench = system.benchmark(domain)
    if bench is None:
        raise InputError("the domain names no benchmark start (system.benchmark)")
    man = manoeuvre if manoeuvre is not None else Manoeuvre(
        start=(float(bench.x0_star[0]), float(bench.x0_star[1])))
    ref = man(t, system.params)
    x0, x0_star = torch.from_numpy(bench.x0), torch.from_numpy(bench.x0_star)
    if float((ref.x_star[0] - x0_star).abs().max()) <= _START_TOL:
        return man, ref, x0, "benchmark"
    err = system.eps(x0[None], x0_star[None])
    x0 = states_from_chart(chart_coordinates(ref.x_star[:1]) + err)[0]
    return man, ref, x0, "benchmark error from the manoeuvre's start"


def _checked_steps(t_final: float, dt: float) -> int:
    steps = round(t_final / dt) if math.isfinite(t_final) and math.isfinite(dt) and dt > 0 else 0
    if steps < 1 or abs(steps * dt - t_final) > 1e-9 * t_final:
        raise InputError(f"t_final = {t_final!r} must be a whole positive number of steps "
                         f"dt = {dt!r}")
    return steps


def run_tracking_study(ckpt: Checkpoint | str, ccm_ckpt: Checkpoint | str | None = None, *,
                       domain: Any = None, alpha: float | None = None,
                       alpha_source: str | None = None, lam: float | None = None,
                       beta: float | None = None, t_final: float = 10.0, dt: float = 0.01,
                       manoeuvre: Manoeuvre | None = None,
                       disturbance: SinusoidalDisturbance | None = None) -> TrackingStudy:
    """Run the cases and summarise them (module docstring). `domain` defaults to the RCCM
    checkpoint's (the peer's without one); `alpha`, `lam` to the checkpoint's; `beta` (the
    tube's offset at the benchmark start) to None (no time-varying bound). The manoeuvre starts
    at the benchmark's reference position; when the benchmark's reference is no hover the
    benchmark error is added to the manoeuvre's start and `beta` (of the other pair) is dropped."""
    rccm = _load(ckpt)
    system = rccm.system
    if getattr(system, "name", None) != "pvtol":
        raise InputError(f"the pvtol tracking study needs a pvtol checkpoint, got "
                         f"{getattr(system, 'name', system)!r}")
    cases = {"rccm": rccm} if ccm_ckpt is None else {"rccm": rccm, "ccm": _load(ccm_ckpt)}
    domain = domain if domain is not None else rccm.domain or default_domain(system.params)
    if alpha is None:
        alpha, alpha_source = rccm.alpha, "checkpoint"
    alpha = _positive("alpha", alpha)
    lam = _positive("lambda", rccm.lam if lam is None else lam)
    beta = None if beta is None else _positive("beta", beta, allow_zero=True)
    t = torch.arange(_checked_steps(t_final, dt), dtype=torch.float64) * dt
    manoeuvre, ref, x0, start = _start(system, domain, manoeuvre, t)
    if start != "benchmark":
        beta = None
    w_fn = disturbance if disturbance is not None else SinusoidalDisturbance.of_box(domain.w)
    field_ = PlanarField.of(system.params)
    runs, seconds = {}, {}
    for name, ck in cases.items():
        began = time.perf_counter()
        runs[name] = simulate(field_, _controller(ck), ref.x_star, ref.u_star, x0.numpy(), dt,
                              w_fn)
        seconds[name] = time.perf_counter() - began
    ref_inside = domain.contains(ref.x_star, ref.x_star, ref.u_star,
                                 torch.zeros(t.numel(), 1, dtype=torch.float64))
    provenance = {
        "checkpoint_sha256": rccm.sha256,
        "ccm_checkpoint_sha256": cases["ccm"].sha256 if "ccm" in cases else None,
        "x0": x0.tolist(), "x0_star": ref.x_star[0].tolist(), "start": start,
        "reference": repr(manoeuvre), "reference_in_domain": bool(ref_inside.all()),
        "disturbance": repr(w_fn),
        "settings": {"t_final": t_final, "dt": dt, "integrator": "RK4 on R^5 x SO(2), "
                     "zero-order hold of the control"},
        "rotation_drift": max(run.rotation_drift for run in runs.values()),
        "seconds": seconds, "versions": package_versions(), "git_commit": git_commit(),
    }
    return _study(system, domain, runs, dt, alpha, alpha_source or "given", lam, beta,
                  provenance)


def _study(system: Any, domain: Any, runs: dict[str, PlanarRun], dt: float, alpha: float,
           alpha_source: str, lam: float, beta: float | None, provenance: dict[str, Any]
           ) -> TrackingStudy:
    """The runs' deviations, domain flags and summaries against the tube."""
    t = runs["rccm"].t
    wbar = disturbance_bound(domain)
    bound = tube_curve(t, alpha, lam, beta, wbar)
    devs = {name: deviations(system, run)[0] for name, run in runs.items()}
    flags = {name: _in_domain(domain, run)[0] for name, run in runs.items()}
    summaries = {name: summarize(t, devs[name], flags[name], dt, alpha * wbar, bound)
                 for name in runs}
    return TrackingStudy(t=t, runs=runs, devs=devs, in_domain=flags, summaries=summaries,
                         alpha=alpha, alpha_source=alpha_source, lam=lam, wbar=wbar, beta=beta,
                         provenance=provenance)

"""The constant-metric study end to end (`run_study`) and its JSON form (`study_json`).

`run_study` solves every scale of a `StudyConfig`, bisects for the infeasibility threshold and
computes the hover floor at the same rate (`certify.gain.floor`) for comparison; `study_json`
only formats (NaN and infinity as null, with the settings and package versions).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

from certify.gain.floor import GainFloor, equilibrium_data, gain_floor
from rccm_verify.io.provenance import git_commit, package_versions
from rccm_verify.systems.pvtol.domain import PVTOLDomain
from rccm_verify.systems.pvtol.dynamics import PVTOL
from studies.pvtol_constant_metric.study import (RESIDUAL_TOL, ROUNDOFF_TOL, ScaleResult,
                                                 StudyConfig, Threshold, bisect_threshold,
                                                 solve_scale)

__all__ = ["StudyResult", "run_study", "study_json"]


@dataclass(frozen=True)
class StudyResult:
    """The config, the plant and domain, the hover floor at `config.lam`, one `ScaleResult` per
    scale, the bisection's `Threshold` (None if every scale is feasible) and the wall time."""

    config: StudyConfig
    system: PVTOL
    domain: PVTOLDomain
    floor: GainFloor
    scales: tuple[ScaleResult, ...]
    threshold: Threshold | None
    seconds: float


def run_study(config: StudyConfig, system: PVTOL | None = None,
              domain: PVTOLDomain | None = None) -> StudyResult:
    """Run the study (default plant `PVTOL()` and domain `PVTOLDomain.default()`)."""
    start = time.perf_counter()
    system = system if system is not None else PVTOL()
    domain = domain if domain is not None else PVTOLDomain.default()
    floor = gain_floor(equilibrium_data(system, *system.equilibrium(domain)), config.lam)
    results = [solve_scale(system, domain, r, config) for r in config.scales]
    threshold = bisect_threshold(system, domain, config, results)
    return StudyResult(config, system, domain, floor, tuple(results), threshold,
                       time.perf_counter() - start)


def _num(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _bound(value: float | None) -> float | str | None:
    """A gain bound: None when not computed, "inf" when the certificate has no defect."""
    return "inf" if value is not None and math.isinf(value) else _num(value)


def _scale_json(res: ScaleResult, floor: float) -> dict[str, Any]:
    sol, cert = res.solution, res.certificate
    out: dict[str, Any] = {
        "scale": res.scale, "outcome": res.outcome, "status": sol.status, "rows": res.rows,
        "alpha": _num(sol.alpha) if res.outcome == "feasible" else None,
        "mu": _num(sol.mu) if res.outcome == "feasible" else None,
        "alpha_over_floor": (_num(sol.alpha / floor) if res.outcome == "feasible" else None),
        "residual": _num(sol.residual) if res.outcome == "feasible" else None,
        "W_eig": None if res.W_eig is None else list(res.W_eig),
    }
    if res.outcome == "feasible":
        out["check"] = None if res.check_violation is None else {
            "rows": res.check_rows, "worst_violation": res.check_violation,
            "worst_relative_to_mu": res.check_violation / sol.mu,
            "worst_chart": list(res.check_worst_chart)}
    else:
        out["certificate"] = None if cert is None else {
            "status": cert.status, "margin": _num(cert.margin), "defects": cert.defects,
            "alpha_excluded_below": _bound(res.alpha_excluded_below)}
    return out


def study_json(result: StudyResult) -> dict[str, Any]:
    """The JSON document of a `StudyResult`."""
    cfg = result.config
    floor = result.floor.alpha
    return {
        "study": "pvtol_constant_metric",
        "settings": {**asdict(cfg), "scales": list(cfg.scales),
                     "check_phi_points": cfg.phi_points * cfg.check_factor,
                     "residual_tol": RESIDUAL_TOL, "roundoff_tol": ROUNDOFF_TOL,
                     "system": result.system.params_dict(), "domain": result.domain.to_dict(),
                     "output": result.system.output_description},
        "hover_floor": {"lambda": result.floor.lam, "alpha": _num(floor),
                        "status": result.floor.status},
        "scales": [_scale_json(res, floor) for res in result.scales],
        "threshold": None if result.threshold is None else asdict(result.threshold),
        "seconds": result.seconds,
        "versions": package_versions(),
        "git_commit": git_commit(),
    }

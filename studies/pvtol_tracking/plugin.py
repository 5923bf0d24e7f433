"""The study's plug-in (entry point `pvtol` of `rccm_verify.case_studies` in pyproject.toml, read
by `certify.plugins`): the tracking study `certify run --simulate` adds for pvtol checkpoints."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["CaseStudyPlugin", "CASE_STUDY"]


def _tube_beta(result: Any, x0: list[float], x0_star: list[float]) -> float | None:
    """The certificate's energy offset `beta` when its tube starts at the simulated pair
    (`result.tube["default"]`), else None."""
    default = None if result.tube is None else result.tube.get("default")
    if not default or "beta" not in default:
        return None
    same = (np.allclose(default.get("x0", []), x0, rtol=0, atol=1e-12)
            and np.allclose(default.get("x0star", []), x0_star, rtol=0, atol=1e-12))
    return float(default["beta"]) if same else None


def _gain(result: Any) -> tuple[float, float, str]:
    """`(alpha, lambda, source)`: those the certificate's tube was drawn with when it has one,
    else the certified values (`result.certified_values()` where the result offers it, else
    the closed form's `alpha*` at the gain's rate)."""
    tube = result.tube or {}
    if "alpha" in tube and "lambda" in tube:
        return float(tube["alpha"]), float(tube["lambda"]), "certificate (its tube's gain)"
    values = getattr(result, "certified_values", None)
    if callable(values):
        alpha, _, _, lam = values()
        return float(alpha), float(lam), "certificate"
    return (float(result.gain.closed.alpha_star), float(result.gain.lam),
            "certificate (closed form)")


@dataclass(frozen=True)
class CaseStudyPlugin:
    """The planar quadrotor's tracking study (RCCM, and CCM when given) as `certify run
    --simulate` runs it."""

    name: str = "planar quadrotor tracking (RCCM, CCM)"

    def run(self, result: Any, ccm_path: str | None) -> tuple[dict[str, Any],
                                                                dict[str, np.ndarray]]:
        """`(summary, arrays)` for the certificate: the summary and, per case, the deviation
        `sim_<case>_dev (T,)` and domain flags `sim_<case>_in_domain (T,)`, with `sim_t`,
        `sim_radius` and, when the tube gives an offset for the benchmark start, `sim_bound`.
        The gain is the one the certificate's tube uses (`_gain`)."""
        from rccm_verify.systems.hooks import benchmark_of
        from studies.pvtol_tracking.case_study import run_tracking_study

        bench = benchmark_of(result.ckpt.system, result.domain)
        beta = None if bench is None else _tube_beta(result, bench.x0.tolist(),
                                                     bench.x0_star.tolist())
        alpha, lam, source = _gain(result)
        study = run_tracking_study(result.ckpt, ccm_path, domain=result.domain, alpha=alpha,
                                   alpha_source=source, lam=lam, beta=beta)
        arrays: dict[str, np.ndarray] = {"sim_t": study.t,
                                         "sim_radius": np.float64(study.radius)}
        if study.bound is not None:
            arrays["sim_bound"] = study.bound
        for name in study.runs:
            arrays[f"sim_{name}_dev"] = study.devs[name]
            arrays[f"sim_{name}_in_domain"] = study.in_domain[name]
        return study.summary_dict(), arrays


CASE_STUDY = CaseStudyPlugin()

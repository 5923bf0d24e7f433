"""Certification of trained RCCM checkpoints: sampling, SDPs, gridding, geodesics, reports.

Public names are listed in `__all__` and imported lazily (on first attribute access), so that
`python -m certify` does not pay for cvxpy or CasADi unless a command needs them.
"""

from __future__ import annotations

import importlib
from typing import Any

_PUBLIC = {
    "certify.pipeline": ("CertifyResult", "certify_checkpoint"),
    "certify.evidence": ("decide_verdict", "stage_evidence"),
    "certify.run_config": ("CertifyConfig",),
    "certify.report.certificate": ("build_certificate", "write_certificate"),
    "certify.status": ("Verdict", "CheckKind"),
    "certify.gain.problem": ("GainProblem",),
    "certify.gain.closed_form": ("GainResult", "GainCheck", "GainStatus", "mu0", "alpha0",
                     "closed_form_gain", "check_gain", "corrected_blocks", "fixed_metric_gain"),
    "certify.gain.sdp": ("SdpStatus", "SdpResult", "scaling_sdp", "rich_sdp"),
    "certify.gain.lambda_search": ("LambdaSearchResult", "lambda_search", "max_feasible_lambda"),
    "certify.gain.scenario": ("SCENARIO_ASSUMPTIONS",),
    "certify.gridding.run": ("StateBox", "box_from_domain", "GridResult", "grid_c1",
                         "grid_metric_upper"),
    "certify.gridding.metric_bound": ("metric_saturation_bound",),
    "certify.tube.geodesic": ("geodesic_energy", "GeodesicSolver", "metric_to_casadi"),
    "certify.tube.geodesic_types": ("GeodesicResult", "GeodesicStatus", "GeodesicOptions"),
    "certify.tube.bound": ("TubeBound", "tube_bound", "beta_offset", "bound_curve",
                     "disturbance_bound"),
    "certify.plugins": ("case_study_for", "importer_for", "importer_formats"),
    "certify.report.render": ("render_report", "ReportPaths"),
    "certify.sampling.points": ("evaluate_user_points",),
}
_WHERE = {name: module for module, names in _PUBLIC.items() for name in names}
_ALIASES = {"scenario_eps": ("certify.gain.scenario", "eps")}

__all__ = sorted([*_WHERE, *_ALIASES])


def __getattr__(name: str) -> Any:
    if name in _ALIASES:
        module, attr = _ALIASES[name]
        return getattr(importlib.import_module(module), attr)
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'certify' has no attribute {name!r}")

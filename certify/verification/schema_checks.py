"""The shape of a schema-2 `certificate.json`: required keys and their JSON types.

`schema_problems(cert)` lists what is missing or of the wrong type (one line each, the first
few only); the checks of `certify.verification.consistency` run only on a dict that passes it, so they may
index every key named here without guarding.
"""

from __future__ import annotations

import math
import re
from typing import Any

from certify.report.schema import certificate_domain, sample_widths
from rccm_verify.errors import UserError

__all__ = ["SCHEMA_VERSION", "VERDICTS", "CLAIMS_GAIN", "CLAIMS_CCM", "schema_problems"]

SCHEMA_VERSION = 2
VERDICTS = ("CERTIFIED", "CERTIFIED_ON_SAMPLES", "INCOMPLETE", "VIOLATED")
SCOPES = ("contraction and L-infinity gain", "contraction only, no gain")
CLAIMS_GAIN = ("Ccm", "metric_bounds", "R1", "R2", "gain_floor")
CLAIMS_CCM = ("Ccm", "metric_bounds")
STATUSES = ("held", "violated", "not_checked")
_HEX64 = re.compile(r"[0-9a-f]{64}")
_MAX_SHOWN = 3

# Type names: "int", "num" (finite int or float), "num?" (or null), "str", "bool", "list",
# "dict", "dict?", "hex" (64 lowercase hex digits), "strs" (list of strings).
_TOP = {
    "verdict": "str", "scope": "str", "claims": "list", "not_claimed": "list",
    "violations": "list", "incomplete": "strs", "warnings": "strs", "failures": "strs",
    "certified_gain": "dict?", "checkpoint_sha256": "hex", "data_sha256": "hex",
    "content_sha256": "hex", "checkpoint": "dict", "gain": "dict", "points": "dict",
    "vertices": "dict?", "scenario": "dict", "worst_points": "list", "domain": "dict",
    "settings": "dict", "seed": "int",
}
_SECTIONS = {
    "checkpoint": {"robust": "bool"},
    "gain": {"applicable": "bool", "lambda": "num", "alpha_star": "num?", "mu_star": "num?",
             "scale_c": "num?", "alpha_sdp": "num?", "U0": "num?", "A0": "num?",
             "floor": "dict?", "lambda_search": "dict", "status": "str"},
    "points": {"n": "int", "seed": "int", "ccm_fraction_ok": "num", "worst_ccm_eig": "num",
               "worst_ccm_index": "int", "r1_fraction_ok": "num?", "r2_fraction_ok": "num?",
               "r1_worst_eig": "num?", "r2_worst_eig": "num?", "metric_bounds": "dict"},
    "scenario": {"N": "int", "d": "int", "confidence": "num", "n_hypotheses": "int",
                 "eps": "num?"},
    "certified_gain": {"alpha": "num", "mu": "num", "c": "num", "lambda": "num",
                       "metric": "str", "wbar": "num", "radius": "num"},
}
_METRIC_BOUNDS = {"fraction_ok": "num", "min_eig_W": "num", "max_eig_W": "num", "lower": "num",
                  "upper": "num"}
_CLAIM = {"name": "str", "statement": "str", "status": "str", "checks": "strs"}
_VIOLATION = {"claim": "str", "stage": "str", "detail": "str"}
_WORST = {"value": "num", "index": "int", "x": "list", "x_star": "list", "u_star": "list",
          "w": "list"}


def _is(value: Any, kind: str) -> bool:
    if kind.endswith("?") and value is None:
        return True
    kind = kind.rstrip("?")
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "num":
        return isinstance(value, (int, float)) and not isinstance(value, bool) \
            and math.isfinite(value)
    if kind == "hex":
        return isinstance(value, str) and _HEX64.fullmatch(value) is not None
    if kind == "strs":
        return isinstance(value, list) and all(isinstance(v, str) for v in value)
    return isinstance(value, {"str": str, "bool": bool, "list": list, "dict": dict}[kind])


def _fields(data: dict[str, Any], spec: dict[str, str], where: str) -> list[str]:
    out = []
    for key, kind in spec.items():
        if key not in data:
            out.append(f"{where}{key} is missing")
        elif not _is(data[key], kind):
            out.append(f"{where}{key} is not of type {kind} (got {data[key]!r:.60})")
    return out


def _entries(items: list[Any], spec: dict[str, str], where: str) -> list[str]:
    out = []
    for k, item in enumerate(items):
        out += _fields(item, spec, f"{where}[{k}].") if isinstance(item, dict) else \
            [f"{where}[{k}] is not an object"]
    return out


def _values(cert: dict[str, Any]) -> list[str]:
    out = []
    if cert["verdict"] not in VERDICTS:
        out.append(f"verdict {cert['verdict']!r} is not one of {', '.join(VERDICTS)}")
    if cert["scope"] not in SCOPES:
        out.append(f"scope {cert['scope']!r} is not one of {SCOPES}")
    out += [f"claims: status {c['status']!r} of {c['name']} is not one of {STATUSES}"
            for c in cert["claims"] if c["status"] not in STATUSES]
    if cert["points"]["n"] < 1:
        out.append("points.n must be at least 1")
    try:
        widths = sample_widths(certificate_domain(cert))
    except UserError as exc:
        return out + [f"domain: {exc}"]
    for k, row in enumerate(cert["worst_points"]):
        for key, width in widths.items():
            if len(row[key]) != width or not all(_is(v, "num") for v in row[key]):
                out.append(f"worst_points[{k}].{key} is not {width} finite numbers")
    return out


def schema_problems(cert: Any) -> list[str]:
    """Missing keys and wrong types of a schema-2 certificate dict (at most a few lines)."""
    if not isinstance(cert, dict):
        return ["the certificate is not a JSON object"]
    version = cert.get("schema_version")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        return [f"schema_version is {version!r}, this reader needs {SCHEMA_VERSION}"]
    out = _fields(cert, _TOP, "")
    for name, spec in _SECTIONS.items():
        if isinstance(cert.get(name), dict):
            out += _fields(cert[name], spec, f"{name}.")
    if not out:
        out += _fields(cert["points"]["metric_bounds"], _METRIC_BOUNDS, "points.metric_bounds.")
        out += _entries(cert["claims"], _CLAIM, "claims")
        out += _entries(cert["violations"], _VIOLATION, "violations")
        out += _entries(cert["worst_points"], _WORST, "worst_points")
    if not out:
        out += _values(cert)
    return out[:_MAX_SHOWN]

"""How the consistency checks compare a certificate's recorded numbers: `REL_TOL` for a float
recomputed by the writer's formula, closeness, finiteness, and the stages of the violations
recorded against a claim. Pure functions of plain values and the `certificate.json` dict.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["REL_TOL", "close", "finite_number", "violation_stages"]

REL_TOL = 1e-12  # a float recomputed here by the writer's formula: a few float64 roundings


def close(a: float, b: float, rtol: float = REL_TOL) -> bool:
    """`|a - b| <= rtol max(|a|, |b|)`."""
    return abs(a - b) <= rtol * max(abs(a), abs(b))


def finite_number(v: Any) -> bool:
    """True for a finite `int` or `float` (a `bool` is no number)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def violation_stages(cert: dict[str, Any], claim: str) -> set[str]:
    """Stages of the violations recorded against `claim`."""
    return {v["stage"] for v in cert["violations"] if v["claim"] == claim}

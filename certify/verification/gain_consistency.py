"""Consistency checks of a certificate's `gain` section, one part each: the closed form, the
agreement of closed form and SDP, the gain floor, and `certified_gain` against the gain and the
domain's disturbance box. Pure functions of the `certificate.json` dict `cert` and its `gain`
table `g`; each returns a list of problems (one line each, empty when consistent).
`certify.verification.consistency.gain_problems` runs them all.
"""

from __future__ import annotations

import math
from typing import Any

from certify.gain.stage import METHODS_RTOL
from certify.report.schema import certificate_domain
from certify.tube.bound import disturbance_bound
from certify.verification.recorded_numbers import REL_TOL, close, finite_number, violation_stages

__all__ = ["closed_form_problems", "methods_problems", "floor_problems",
           "certified_gain_problems"]


def closed_form_problems(g: dict[str, Any]) -> list[str]:
    """`mu* <= alpha*`; for an optimal closed form `alpha* = sqrt(U0 A0)`, `c* = sqrt(A0 / U0)`."""
    out = []
    a, mu, c = g.get("alpha_star"), g.get("mu_star"), g.get("scale_c")
    if finite_number(a) and finite_number(mu) and mu > a * (1 + REL_TOL):
        out.append(f"mu* = {mu!r} exceeds alpha* = {a!r} (R2 needs alpha >= mu)")
    u0, a0 = g.get("U0"), g.get("A0")
    if g.get("status") == "optimal" and all(finite_number(v) for v in (a, c, u0, a0)):
        if not close(a, math.sqrt(u0 * a0)):
            out.append(f"alpha* = {a!r} is not sqrt(U0 A0) = {math.sqrt(u0 * a0)!r}")
        if not close(c, math.sqrt(a0 / u0)):
            out.append(f"c* = {c!r} is not sqrt(A0 / U0) = {math.sqrt(a0 / u0)!r}")
    return out


def methods_problems(cert: dict[str, Any], g: dict[str, Any]) -> list[str]:
    """The recorded relative difference of `alpha*` and `alpha_sdp`, `methods_agree` against
    `METHODS_RTOL`, and a disagreement only in a VIOLATED certificate."""
    a, s, agree = g.get("alpha_star"), g.get("alpha_sdp"), g.get("methods_agree")
    if not (finite_number(a) and finite_number(s)):
        return [] if agree is not True else ["methods_agree is true without both gains"]
    rel = abs(a - s) / max(abs(a), abs(s), 1e-300)
    out = []
    recorded = g.get("closed_form_vs_sdp_rel_diff")
    if not finite_number(recorded) or abs(recorded - rel) > 1e-9 * rel + 1e-300:
        out.append(f"closed_form_vs_sdp_rel_diff {recorded!r} is not |alpha* - alpha_sdp| / "
                   f"max = {rel!r}")
    if agree is not (rel <= METHODS_RTOL):
        out.append(f"methods_agree is {agree} but alpha* and alpha_sdp differ by {rel:.3g} "
                   f"relative (threshold {METHODS_RTOL:g})")
    if agree is True and abs(a - s) / abs(a) > METHODS_RTOL:
        out.append(f"alpha* = {a!r} and alpha_sdp = {s!r} differ beyond {METHODS_RTOL:g}")
    if agree is False and cert["verdict"] != "VIOLATED":
        out.append("closed form and SDP disagree, yet the verdict is not VIOLATED")
    return out


def floor_problems(cert: dict[str, Any], g: dict[str, Any]) -> list[str]:
    """An applicable gain floor: its rate is the gain's, `consistent` agrees with `alpha*`
    against `alpha_floor` (to the floor's `rtol`), and an inconsistent floor is a violation."""
    fl, a = g.get("floor"), g.get("alpha_star")
    if not isinstance(fl, dict) or fl.get("applicable") is not True:
        return []
    af, consistent = fl.get("alpha_floor"), fl.get("consistent")
    out = []
    if fl.get("lambda") != g.get("lambda"):
        out.append(f"the gain floor is at lambda {fl.get('lambda')!r}, the gain at "
                   f"{g.get('lambda')!r}")
    if finite_number(a) and finite_number(af):
        rtol = fl.get("rtol") if finite_number(fl.get("rtol")) else 0.0
        if consistent is True and a < af * (1 - rtol):
            out.append(f"alpha* = {a!r} is below the gain floor {af!r} at hover, yet the floor "
                       "is marked consistent")
        if consistent is False and a >= af:
            out.append(f"the floor is marked inconsistent but alpha* = {a!r} >= {af!r}")
    if consistent is False and "floor" not in violation_stages(cert, "gain_floor"):
        out.append("the floor is marked inconsistent but no gain_floor violation is recorded")
    return out


def certified_gain_problems(cert: dict[str, Any], g: dict[str, Any]) -> list[str]:
    """`certified_gain` copies the gain's numbers, names the metric `c M`, and its `wbar` and
    `radius = alpha wbar` are recomputed from the domain (to `REL_TOL`)."""
    cg = cert["certified_gain"]
    if cg is None:
        return []
    out = []
    wc = cert.get("worst_case")
    source, name = g, "gain"
    if cert["verdict"] == "CERTIFIED" and isinstance(wc, dict) and wc.get("ran"):
        source, name = wc, "worst_case"  # the branch and bound's gain (closed form x margin)
    for key, src in (("alpha", "alpha_star" if source is g else "alpha"),
                     ("mu", "mu_star" if source is g else "mu"), ("c", "scale_c"),
                     ("lambda", "lambda")):
        if cg[key] != source.get(src):
            out.append(f"certified_gain.{key} = {cg[key]!r} is not {name}.{src} = "
                       f"{source.get(src)!r}")
    if cg["metric"] != "c M":
        out.append(f"certified_gain.metric is {cg['metric']!r}, not 'c M'")
    wbar = disturbance_bound(certificate_domain(cert))
    if not close(cg["wbar"], wbar):
        out.append(f"certified_gain.wbar = {cg['wbar']!r} is not max ||w||_2 over the domain's w "
                   f"box = {wbar!r}")
    if not close(cg["radius"], cg["alpha"] * cg["wbar"]):
        out.append(f"certified_gain.radius = {cg['radius']!r} is not alpha * wbar")
    return out

"""Consistency checks of a certificate: pure functions of the `certificate.json` dict (schema 2,
docs/certificate.md) and, for `data_problems`, the arrays of `certificate_data.npz`.

Each function returns a list of problems (one line each; empty when consistent). They recompute
what follows from the recorded numbers alone (the verdict ladder, the closed form, the scenario
bound, the disturbance bound, fractions against counts); they never load a network. Floats that
the writer copies from one number are compared exactly; floats recomputed here by the same
formula get `REL_TOL` (a few roundings of float64, `certify.verification.recorded_numbers`);
`certify.gain.scenario.eps` gets `EPS_RTOL`. The parts of `gain_problems` live in
`certify.verification.gain_consistency`.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from certify.verification.gain_consistency import (
    certified_gain_problems,
    closed_form_problems,
    floor_problems,
    methods_problems,
)
from certify.verification.recorded_numbers import REL_TOL, close, finite_number, violation_stages
from certify.verification.schema_checks import CLAIMS_CCM, CLAIMS_GAIN, schema_problems
from certify.pipeline import METRIC_BOUND_RTOL
from certify.run_config import CertifyConfig
from certify.gain.scenario import eps as scenario_eps
from certify.verdict import strength_shortfalls
from certify.verification.falsifier_check import falsifier_problems
from certify.verification.search_states_check import search_states_problems
from certify.verification.cells_check import (
    metric_proved, metric_worst_case_problems, worst_case_problems)
from rccm_verify.errors import ConfigError

__all__ = ["EPS_RTOL", "schema_problems", "verdict_problems", "claim_problems",
           "gain_problems", "fraction_problems", "scenario_problems", "strength_problems",
           "consistency_problems", "data_problems"]

EPS_RTOL = 1e-9  # scenario eps: a bisection to 1e-14 relative, recomputed from (N, d, ...)
_CORE = ("Ccm", "metric_bounds", "R1", "R2")  # claims that must hold for a certified verdict
CERTIFIED_VERDICTS = ("CERTIFIED", "CERTIFIED_ON_SAMPLES")


def verdict_problems(cert: dict[str, Any]) -> list[str]:
    """The ladder: VIOLATED iff violations, else INCOMPLETE iff shortfalls, else certified."""
    out = []
    viol, inc, verdict = cert["violations"], cert["incomplete"], cert["verdict"]
    wc = cert.get("worst_case")
    proved = (isinstance(wc, dict) and wc.get("ran") is True
              and bool(wc.get("certified_everywhere")) and metric_proved(cert))
    expected = ("VIOLATED" if viol else "INCOMPLETE" if inc else
                "CERTIFIED" if proved else "CERTIFIED_ON_SAMPLES")
    if verdict != expected:
        out.append(f"verdict {verdict} but {len(viol)} violations and {len(inc)} incomplete "
                   f"checks are recorded: the ladder gives {expected}")
    if cert["failures"] != [v["detail"] for v in viol]:
        out.append("failures are not the details of the recorded violations")
    robust = cert["checkpoint"]["robust"]
    gain = cert["certified_gain"]
    if gain is not None and (verdict == "VIOLATED" or not robust):
        out.append(f"certified_gain is given but the verdict is {verdict}"
                   + ("" if robust else " for a plain CCM"))
    if gain is None and robust and verdict != "VIOLATED":
        out.append(f"certified_gain is null but the verdict is {verdict}")
    return out


def claim_problems(cert: dict[str, Any]) -> list[str]:
    """Scope and claim names against the checkpoint; claim statuses against the violations."""
    robust = cert["checkpoint"]["robust"]
    scope_ok = cert["scope"] == ("contraction and L-infinity gain" if robust
                                 else "contraction only, no gain")
    out = [] if scope_ok else [f"scope {cert['scope']!r} does not match robust={robust}"]
    names = [c["name"] for c in cert["claims"]]
    want = CLAIMS_GAIN if robust else CLAIMS_CCM
    if sorted(names) != sorted(want):
        out.append(f"claims {names} are not the claims {list(want)} of this scope")
    refuted = {v["claim"] for v in cert["violations"]}
    for name in sorted(refuted - set(names)):
        out.append(f"a violation names the claim {name!r}, which the certificate does not make")
    for c in cert["claims"]:
        if (c["status"] == "violated") != (c["name"] in refuted):
            out.append(f"claim {c['name']} has status {c['status']} but "
                       f"{'a' if c['name'] in refuted else 'no'} violation names it")
        if cert["verdict"] in CERTIFIED_VERDICTS and c["name"] in _CORE \
                and c["status"] != "held":
            out.append(f"claim {c['name']} is {c['status']} in a {cert['verdict']} "
                       "certificate")
    return out


def gain_problems(cert: dict[str, Any]) -> list[str]:
    """Closed form, SDP agreement, gain floor, lambda search and `certified_gain`."""
    g = cert["gain"]
    out = []
    if g.get("applicable") is not cert["checkpoint"]["robust"]:
        out.append("gain.applicable does not match checkpoint.robust")
    search = g.get("lambda_search")
    if isinstance(search, dict) and search.get("feasible") is False:
        if any(g.get(k) is not None for k in ("alpha_star", "mu_star", "scale_c")):
            out.append("no rate certifies (lambda_search.feasible false) yet a gain is recorded")
        if cert["verdict"] != "VIOLATED":
            out.append("no rate certifies (lambda_search.feasible false) yet the verdict is "
                       f"{cert['verdict']}")
    return (out + closed_form_problems(g) + methods_problems(cert, g) + floor_problems(cert, g)
            + certified_gain_problems(cert, g))


def _fraction(name: str, frac: Any, n: int) -> list[str]:
    if not finite_number(frac) or not 0.0 <= frac <= 1.0 or abs(frac * n - round(frac * n)) > 1e-6:
        return [f"{name} = {frac!r} is not a count out of {n}"]
    return []


def fraction_problems(cert: dict[str, Any]) -> list[str]:
    """Pass fractions against worst eigenvalues, counts and recorded violations."""
    p, verdict = cert["points"], cert["verdict"]
    n, out = p["n"], []
    frac, worst = p["ccm_fraction_ok"], p["worst_ccm_eig"]
    out += _fraction("points.ccm_fraction_ok", frac, n)
    if (frac == 1.0) != (worst < 0):
        out.append(f"points.ccm_fraction_ok = {frac!r} contradicts worst_ccm_eig = {worst!r}")
    if (worst >= 0) != ("points" in violation_stages(cert, "Ccm")):
        out.append(f"worst_ccm_eig = {worst!r} but a Ccm violation at the points is "
                   f"{'not ' if worst >= 0 else ''}recorded")
    mb = p["metric_bounds"]
    out += _fraction("points.metric_bounds.fraction_ok", mb["fraction_ok"], n)
    inside = (mb["min_eig_W"] >= mb["lower"] * (1 - METRIC_BOUND_RTOL)
              and mb["max_eig_W"] <= mb["upper"] * (1 + METRIC_BOUND_RTOL))
    if (mb["fraction_ok"] == 1.0) != inside:
        out.append(f"metric_bounds.fraction_ok = {mb['fraction_ok']!r} contradicts the extreme "
                   f"eigenvalues of W [{mb['min_eig_W']!r}, {mb['max_eig_W']!r}]")
    if (mb["fraction_ok"] < 1.0) != ("points" in violation_stages(cert, "metric_bounds")):
        out.append("metric_bounds.fraction_ok and the recorded metric_bounds violations disagree")
    for key in ("r1_fraction_ok", "r2_fraction_ok"):
        v = p.get(key)
        if v is not None:
            out += _fraction(f"points.{key}", v, n)
        claim = key[:2].upper()
        if v is not None and v < 1.0 and claim not in {x["claim"] for x in cert["violations"]}:
            out.append(f"points.{key} = {v!r} but no {claim} violation is recorded")
        if verdict != "VIOLATED" and cert["checkpoint"]["robust"] and v != 1.0:
            out.append(f"points.{key} = {v!r} in a {verdict} certificate (must be 1)")
    vx = cert.get("vertices")
    if isinstance(vx, dict):
        vf, vw = vx.get("ccm_fraction_ok"), vx.get("worst_ccm_eig")
        if finite_number(vf) and finite_number(vw) and (vf == 1.0) != (vw < 0):
            out.append(f"vertices.ccm_fraction_ok = {vf!r} contradicts worst_ccm_eig = {vw!r}")
        if finite_number(vw) and (vw >= 0) != ("vertices" in violation_stages(cert, "Ccm")):
            out.append("vertices.worst_ccm_eig and the recorded Ccm vertex violations disagree")
    if verdict != "VIOLATED" and (frac != 1.0 or mb["fraction_ok"] != 1.0):
        out.append(f"a {verdict} certificate with pass fractions below 1")
    return out


def scenario_problems(cert: dict[str, Any]) -> list[str]:
    """`scenario.eps` recomputed from (N, d, confidence, n_hypotheses); N, seed against points."""
    sc, p, st = cert["scenario"], cert["points"], cert["settings"]
    out = []
    if not (sc["N"] == p["n"] == st.get("points")):
        out.append(f"scenario.N = {sc['N']!r}, points.n = {p['n']!r} and settings.points = "
                   f"{st.get('points')!r} differ")
    if not (p["seed"] == cert["seed"] == st.get("seed")):
        out.append(f"points.seed = {p['seed']!r}, seed = {cert['seed']!r} and settings.seed = "
                   f"{st.get('seed')!r} differ")
    if sc["confidence"] != st.get("confidence"):
        out.append("scenario.confidence differs from settings.confidence")
    try:
        e = scenario_eps(sc["N"], sc["d"], sc["confidence"], sc["n_hypotheses"])
    except Exception as exc:  # InputError from bad (N, d, confidence): report, do not raise
        return out + [f"scenario bound cannot be recomputed: {exc}"]
    if not finite_number(sc["eps"]) or not close(sc["eps"], e, EPS_RTOL):
        out.append(f"scenario.eps = {sc['eps']!r} but (N, d, confidence, n_hypotheses) give {e!r}")
    return out


def strength_problems(cert: dict[str, Any]) -> list[str]:
    """A CERTIFIED_ON_SAMPLES certificate must have run every check at default strength: its
    recorded settings are judged by the verdict's own rule (`certify.verdict.strength_shortfalls`)."""
    if cert["verdict"] not in CERTIFIED_VERDICTS:
        return []
    try:
        config = CertifyConfig(**cert["settings"])
    except (ConfigError, TypeError) as exc:
        return [f"settings are not the settings of a run: {exc}"]
    mg = cert.get("metric_grid")
    by_weights = isinstance(mg, dict) and str(mg.get("method", "")).startswith("global bound")
    out = []
    if by_weights and not (finite_number(mg.get("global_bound"))
                           and finite_number(mg.get("threshold"))
                           and mg["global_bound"] <= mg["threshold"]):
        out.append("metric_grid says the weights prove the metric bound, but its global_bound "
                   "does not lie below its threshold")
    not_applicable = isinstance(mg, dict) and mg.get("applicable") is False  # plant: no chart
    if not (by_weights or not_applicable) and config.grid and mg is None:
        out.append("settings.grid is on but the certificate has no metric_grid")
    eps = cert["scenario"]["eps"]
    fz = cert.get("falsifier")
    weak = strength_shortfalls(config, bool(cert["checkpoint"]["robust"]),
                               eps if finite_number(eps) else math.inf,
                               metric_grid_needed=not (by_weights or not_applicable),
                               metric_grid_stopped_by=mg.get("stopped_by")
                               if isinstance(mg, dict) else None,
                               falsifier_applicable=not (isinstance(fz, dict)
                                                         and fz.get("applicable") is False))
    return out + [f"{cert['verdict']} with settings below default strength: {w}" for w in weak]


_CHECKS: tuple[Callable[[dict[str, Any]], list[str]], ...] = (
    verdict_problems, claim_problems, gain_problems, fraction_problems, scenario_problems,
    strength_problems, falsifier_problems, search_states_problems, worst_case_problems,
    metric_worst_case_problems)


def consistency_problems(cert: Any) -> list[str]:
    """Every problem of `cert`: the schema first (nothing else runs on a malformed dict)."""
    out = schema_problems(cert)
    if out:
        return out
    for check in _CHECKS:
        out += check(cert)
    return out


def _same(a: float | None, b: float) -> bool:
    return a is not None and (a == b or close(a, b))


def data_problems(cert: dict[str, Any], arrays: dict[str, np.ndarray]) -> list[str]:
    """The per-point arrays against the summary numbers and the worst points of the JSON."""
    p, n = cert["points"], cert["points"]["n"]
    need = ["ccm_max_eig", "c1_max_eig", "w_min_eig", "w_max_eig", "mu0", "alpha0"]
    if p.get("r1_fraction_ok") is not None:
        need += ["r1_max_eig", "r2_min_eig"]
    bad = [k for k in need if k not in arrays or np.shape(arrays[k]) != (n,)]
    if bad:
        return [f"certificate_data.npz: {bad[0]} missing or not of shape ({n},)"]
    a = {k: np.asarray(arrays[k], dtype=np.float64) for k in need}
    ccm, out = a["ccm_max_eig"], []
    pairs = [("points.worst_ccm_eig", p["worst_ccm_eig"], float(ccm.max())),
             ("points.ccm_fraction_ok", p["ccm_fraction_ok"], float(np.mean(ccm < 0))),
             ("points.metric_bounds.min_eig_W", p["metric_bounds"]["min_eig_W"],
              float(a["w_min_eig"].min())),
             ("points.metric_bounds.max_eig_W", p["metric_bounds"]["max_eig_W"],
              float(a["w_max_eig"].max()))]
    if "r1_max_eig" in a:
        pairs += [("points.r1_worst_eig", p.get("r1_worst_eig"), float(a["r1_max_eig"].max())),
                  ("points.r2_worst_eig", p.get("r2_worst_eig"), float(a["r2_min_eig"].min()))]
    out += [f"{name} = {rec!r} but certificate_data.npz gives {val!r}"
            for name, rec, val in pairs if not _same(rec, val)]
    if p["worst_ccm_index"] != int(np.argmax(ccm)):
        out.append("points.worst_ccm_index is not the argmax of ccm_max_eig")
    g = cert["gain"]
    mu0 = a["mu0"][np.isfinite(a["mu0"])]
    if finite_number(g.get("U0")) and mu0.size and g["U0"] < mu0.max() * (1 - REL_TOL):
        out.append(f"gain.U0 = {g['U0']!r} is below the largest mu0 {mu0.max()!r} of the npz")
    # A0 is the largest alpha0 over the points where Ccm < 0 (the closed form's passing set, where
    # mu0 is finite), as U0 is that of mu0: points that fail Ccm take no part in the gain.
    alpha0 = a["alpha0"][np.isfinite(a["mu0"])]
    if finite_number(g.get("A0")) and alpha0.size and g["A0"] < alpha0.max() * (1 - REL_TOL):
        out.append(f"gain.A0 = {g['A0']!r} is below the largest alpha0 of the npz at the points "
                   "where Ccm < 0")
    wp = cert["worst_points"]
    top = np.sort(ccm)[::-1][: len(wp)]
    for k, row in enumerate(wp):
        i = row["index"]
        if not (isinstance(i, int) and 0 <= i < n) or row["value"] != ccm[i] or \
                row["value"] != top[k]:
            out.append(f"worst_points[{k}] (index {i!r}, value {row['value']!r}) is not the "
                       f"{k + 1}-th largest ccm_max_eig of the npz")
            break
    return out

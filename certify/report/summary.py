"""Short terminal summary of a certificate (formatting only; numbers come from the JSON)."""

from __future__ import annotations

from typing import Any

__all__ = ["format_summary", "percent"]


def _num(value: Any, spec: str = ".4g") -> str:
    return "n/a" if value is None else format(value, spec)


def percent(v: float) -> str:
    """A fraction as a percentage, 3 decimals; never rounds a failure away to 100 % or 0 %."""
    text = f"{100 * v:.3f} %"
    if text == "100.000 %" and v < 1:
        return "> 99.999 %"
    if text == "0.000 %" and v > 0:
        return "< 0.001 %"
    return text


def _pct(value: Any) -> str:
    return "n/a" if value is None else percent(value)


def _floor(floor: dict[str, Any] | None) -> str:
    """`alpha_floor at lambda*, min over rates (at lambda)`, or why there is none."""
    if not floor or not floor.get("applicable"):
        return "n/a" if not floor else f"n/a ({floor.get('reason', 'not applicable')})"
    return (f"{_num(floor.get('alpha_floor'))}, {_num(floor.get('min_alpha_floor'))} "
            f"(at lambda {_num(floor.get('argmin_lambda'))})")


def format_summary(cert: dict[str, Any]) -> str:
    """A table of the verdict and the headline numbers of `certificate.json`."""
    g, p, sc = cert["gain"], cert["points"], cert["scenario"]
    if g.get("applicable") is False:
        trained = "n/a (plain CCM: no disturbance input, no gain)"
    else:
        trained = (f"{_num(g['alpha_trained'])}, {_num(g['mu_trained'])} "
                   f"({'yes' if g['trained_values_certify'] else 'no'})")
    cg = cert.get("certified_gain")
    quote = "none" if not cg else (f"alpha = {_num(cg['alpha'], '.6g')} at lambda "
                                   f"{_num(cg['lambda'])} (metric {cg['metric']}, c = "
                                   f"{_num(cg['c'])}), radius alpha wbar = {_num(cg['radius'])}")
    rows = [
        ("verdict", f"{cert['verdict']} ({cert.get('scope', 'n/a')})"),
        ("gain at these settings (not certified)" if cg and cert["verdict"] == "INCOMPLETE"
         else "certified gain (quote this)" if cg else "certified gain", quote),
        ("lambda (certificate / trained)", f"{_num(g['lambda'])} / {_num(g['lambda_trained'])}"),
        ("alpha* closed form / SDP", f"{_num(g['alpha_star'], '.6g')} / "
                                     f"{_num(g['alpha_sdp'], '.6g')}"),
        ("mu*, metric scale c*", f"{_num(g['mu_star'])}, {_num(g['scale_c'])}"),
        ("trained alpha, mu (certify?)", trained),
        ("gain floor at equilibrium: lambda*, best", _floor(g.get("floor"))),
        ("points: Ccm < 0", f"{_pct(p['ccm_fraction_ok'])} of {p['n']}, worst eig "
                            f"{_num(p['worst_ccm_eig'], '.3e')}"),
        ("points: metric bounds", _pct(p["metric_bounds"]["fraction_ok"])),
        ("points: C1 < 0", _pct(p["c1"]["fraction_ok"])),
    ]
    if cert.get("vertices"):
        v = cert["vertices"]
        rows.append(("vertices: Ccm < 0", f"{_pct(v['ccm_fraction_ok'])} of {v['n_states']} "
                                          f"states x {v['n_vertices']}"))
    rows.append(("scenario eps", f"{_num(sc['eps'], '.3e')} at confidence {sc['confidence']}"))
    for key, label in (("c1_grid", "C1 gridding"), ("metric_grid", "metric gridding")):
        if _not_applicable(cert.get(key)):
            rows.append((label, f"not applicable: {cert[key].get('reason')}"))
        elif cert.get(key):
            gr = cert[key]
            outside = gr.get("outside_volume_fraction")
            rows.append((label, f"{_pct(gr['certified_volume_fraction'])} of the volume, "
                                f"{gr['counterexamples']} counterexamples"
                                + ("" if not outside else
                                   f", {_pct(outside)} proved outside the domain's states")))
    if _not_applicable(cert.get("tube")):
        rows.append(("tube", f"not applicable: {cert['tube'].get('reason')}"))
    elif cert.get("tube"):
        t = cert["tube"]
        rows.append(("tube: beta, radius alpha wbar", f"{_num(t['default']['beta'])}, "
                                                      f"{_num(t['asymptotic_radius'])}"))
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    lines += [f"violation of {v['claim']} ({v['stage']}): {v['detail']}"
              for v in cert.get("violations", [])]
    lines += [f"incomplete: {r}" for r in cert.get("incomplete", [])]
    lines += [f"warning: {w}" for w in cert.get("warnings", [])]
    return "\n".join(lines)


def _not_applicable(section: Any) -> bool:
    """True for a stage's `{"applicable": false, "reason"}` block."""
    return isinstance(section, dict) and section.get("applicable") is False

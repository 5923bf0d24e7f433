"""Print the comparison table of docs/findings.md from the shipped certificates (formatting only).

Usage: `python reports/compare.py` from the repository root. Reads
`reports/<name>/certificate.json` for each model below and prints one Markdown table.
"""

from __future__ import annotations

import json
from pathlib import Path

from certify.report.summary import percent

ROOT = Path(__file__).resolve().parent
MODELS = (
    ("reference_cdc2026_rccm", "published reference RCCM (imported)"),
    ("quadrotor_rccm_paper", "ours, paper hyperparameters and domain"),
    ("quadrotor_rccm", "ours, shipped (spiral domain)"),
    ("quadrotor_ccm", "ours, CCM baseline (spiral domain)"),
)


def _num(value, spec: str = ".4g") -> str:
    return "n/a" if value is None else format(value, spec)


def _pct(value) -> str:
    """As the reports print it: 3 decimals, never rounded to 100 % or 0 %."""
    return "n/a" if value is None else percent(value)


def _grid(grid: dict) -> str:
    if not grid:
        return "n/a"
    cex, inside = grid.get("counterexamples"), grid.get("counterexamples_in_domain")
    where = "" if inside is None else f", {inside} in domain"
    outside = grid.get("outside_volume_fraction")
    rest = "" if not outside else f"; {_pct(outside)} proved outside the domain's states"
    return f"{_pct(grid.get('certified_volume_fraction'))} ({cex} cex cells{where}{rest})"


def _falsifier(block: dict | None) -> str:
    """Worst value of each searched condition ('+' = violated) and the counterexample count."""
    if not block or block.get("applicable") is False:
        return "n/a"
    worst = ", ".join(f"{c['quantity']} {c['worst']['value']:+.3g}"
                      for c in block["conditions"].values())
    return f"{worst} ({block['counterexamples']} cex)"


def row(name: str, label: str) -> str | None:
    path = ROOT / name / "certificate.json"
    if not path.is_file():
        return None
    c = json.loads(path.read_text(encoding="utf-8"))
    g, p = c["gain"], c["points"]
    grid = c.get("c1_grid") or {}
    sim = (c.get("simulation") or {}).get("cases", {})
    rccm = sim.get("rccm", {})
    mc = g.get("metric_correction") or {}
    corrected = mc.get("alpha") if mc.get("verified") and mc.get("vertex_verified") else None
    gain = g.get("applicable", True)
    cells = [
        label, c["verdict"], _num(g.get("alpha_trained") if gain else None),
        _num(g.get("alpha_star")) + (" (passing points only)"
                                     if gain and g.get("subset") == "passing_subset" else ""),
        _num(corrected), _num((g.get("floor") or {}).get("alpha_floor")),
        _num(g.get("lambda")), _pct(p["ccm_fraction_ok"]), _num(p["worst_ccm_eig"], ".3e"),
        _pct((c.get("vertices") or {}).get("ccm_fraction_ok")),
        _falsifier(c.get("falsifier")),
        _grid(grid), _num(c["scenario"]["eps"], ".2e"),
        _num(rccm.get("max_dev_after_3s")),
    ]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    head = ("| model | verdict | alpha trained | alpha* (closed form, c M) "
            "| alpha (c M + N, verified) | floor at lambda* (hover) | lambda* | Ccm < 0 (points) "
            "| worst eig Ccm | Ccm < 0 (vertex states) | falsifier worst (counterexamples) "
            "| C1 gridded volume (counterexamples) "
            "| scenario eps "
            "| sim. max dev. t >= 3 s |")
    print(head)
    print("|" + " --- |" * (head.count("|") - 1))
    for name, label in MODELS:
        line = row(name, label)
        if line is not None:
            print(line)


if __name__ == "__main__":
    main()

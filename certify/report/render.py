"""Certificate reports: `DIR/certificate.json` + `certificate_data.npz` -> `DIR/certificate.md`,
`DIR/certificate.html` (self-contained: figures as base64 data URIs, inline CSS, no scripts) and
`DIR/figures/*.png`.

Renderers only format. Every number shown is read from the JSON (figures from the npz,
`certify.report.figures`); the Python here only arranges values into rows, and the formatting rules
(`fmt`, one place, precision per kind of number) are the only templates' filters. Everything is
rendered in memory first, then written file by file with `rccm_verify.io.atomic`: a failure while
rendering writes nothing, a crash while writing leaves only complete files.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import jinja2
import numpy as np

from certify.report.figures import ReportFigure, make_figures
from certify.report.schema import SCHEMA_VERSION
from certify.status import CheckKind, Verdict
from certify.report.summary import percent
from rccm_verify.io.atomic import write_with_atomic
from rccm_verify.errors import InputError

__all__ = ["ReportPaths", "render_report", "render_documents", "load_certificate", "build_context",
           "fmt", "SECTIONS"]

SECTIONS = (("verdict", "Verdict"), ("gain", "Gain"), ("scenario", "Scenario bound"),
            ("conditions", "Conditions"), ("figures", "Figures"),
            ("domain", "Certified domain"), ("worst", "Worst points"),
            ("reproducibility", "Reproducibility"))
_MISSING = "n/a"


@dataclass(frozen=True)
class ReportPaths:
    """What `render_report` wrote: the two documents, the PNGs, `{figure: note}` for the
    figures replaced by a note, and the verdict it rendered."""

    markdown: Path
    html: Path
    figures: tuple[Path, ...]
    notes: dict[str, str] = field(default_factory=dict)
    verdict: Verdict = Verdict.VIOLATED


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    return float(value) if math.isfinite(value) else None


_FORMATS = {
    "gain": lambda v: f"{v:.4g}",  # gains, rates, scales: 4 significant digits
    "eig": lambda v: f"{v:.2e}",  # eigenvalues: 3 significant digits, scientific
    "sci": lambda v: f"{v:.2e}",  # eps, residuals, relative differences: 3 s.f. scientific
    "pct": percent,  # fractions as percentages, 3 decimals (never rounded to 100 % or 0 %)
    "seconds": lambda v: f"{v:.2f} s",
    "count": lambda v: f"{int(v):,}" if v == int(v) else f"{v:.6g}",
    "num": lambda v: f"{v:.6g}",  # anything else: 6 significant digits
    "prob": lambda v: f"{v:.10g}",  # confidences such as 0.999999
}


def fmt(value: Any, kind: str = "num") -> str:
    """The one formatting rule per kind of number (see `_FORMATS`); `n/a` for null/NaN;
    booleans as yes/no, strings unchanged, lists element-wise in brackets."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, str):
        return value
    if isinstance(value, int) and kind == "num":
        return str(value)  # seeds, counts: every digit (6 significant digits would round them)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(fmt(v, kind) for v in value) + "]"
    number = _finite(value)
    return _MISSING if number is None else _FORMATS[kind](number)


def _md_cell(text: Any) -> str:
    """Text safe inside a Markdown table cell (pipes escaped, one line)."""
    return str(text).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def _md_code(text: Any) -> str:
    """An inline code span that survives backticks inside `text`."""
    text, fence = str(text), "`"
    while fence in text:
        fence += "`"
    return f"{fence} {text} {fence}" if text.startswith("`") or text.endswith("`") else \
        f"{fence}{text}{fence}"


def load_certificate(out_dir: Path) -> tuple[dict[str, Any], dict[str, np.ndarray] | None, str]:
    """`(data, arrays, reason)` from `out_dir`; `arrays` is None (and `reason` says why) when
    `certificate_data.npz` is absent or unreadable. Bad JSON raises `InputError`."""
    path = Path(out_dir) / "certificate.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path} not found (run `certify run` first)") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    if data.get("schema_version") != SCHEMA_VERSION:
        raise InputError(f"{path}: schema_version {data.get('schema_version')!r}, expected "
                         f"{SCHEMA_VERSION} (re-run `certify run` to write the current schema)")
    try:
        Verdict(data.get("verdict"))
    except ValueError:
        raise InputError(f"{path}: unknown verdict {data.get('verdict')!r}") from None
    npz = Path(out_dir) / "certificate_data.npz"
    if not npz.is_file():
        return data, None, f"{npz.name} not found"
    try:
        with np.load(npz, allow_pickle=False) as archive:
            return data, {k: archive[k] for k in archive.files}, ""
    except (OSError, ValueError) as exc:
        return data, None, f"{npz.name} unreadable: {exc}"


def _get(data: Any, *keys: str) -> Any:
    for key in keys:
        data = data.get(key) if isinstance(data, Mapping) else None
    return data


_NOT_APPLICABLE = "—"  # a column that does not apply to a row (null data shows `n/a`)


def _row(name: str, kind: CheckKind, checked: Iterable[tuple[Any, str]],
         fraction: Any = _NOT_APPLICABLE, worst: Iterable[tuple[str, Any, str]] = (),
         where: str = _NOT_APPLICABLE, note: str = "", join: str = " × ") -> dict:
    return {"name": name, "kind": kind, "checked": list(checked), "join": join,
            "fraction": fraction, "worst": list(worst), "where": where, "note": note}


_STOPPED_BY = {"complete": "complete: every cell decided",
               "cells": "stopped at its cell budget",
               "time": "stopped by its wall-time cap before its cell budget",
               "interrupted": "interrupted"}


def _grid_row(name: str, grid: Mapping[str, Any] | None) -> dict:
    if _get(grid, "applicable") is False:  # the plant has no gridding chart
        return _row(name, CheckKind.WORST_CASE_OVER_CELLS, [],
                    note=f"not applicable: {_get(grid, 'reason')}")
    cells = _get(grid, "cells") or {}
    outside = cells.get("outside")
    stopped = _STOPPED_BY.get(_get(grid, "stopped_by"), _get(grid, "stopped"))
    kinds = [("certified", "certified"), ("uncertified", "uncertified"),
             ("counterexample", "counterexample cells")]
    if outside is not None:
        kinds.append(("outside", "outside the domain's states"))
    excluded = "" if outside is None else (
        f"; {fmt(_get(grid, 'outside_volume_fraction'), 'pct')} of the volume is in cells not "
        f"certified but proved to hold no state of the domain; violations found at points "
        f"proved outside the domain's states (not counterexamples): "
        f"{fmt(_get(grid, 'outside_violated'), 'count')}"
        + ("; every cell that may hold a domain state is decided"
           if cells.get("uncertified") == 0 else ""))
    return _row(name, CheckKind.WORST_CASE_OVER_CELLS,
                [(cells.get(k), label) for k, label in kinds],
                _get(grid, "certified_volume_fraction"),
                [("counterexamples", _get(grid, "counterexamples"), "count")],
                note=f"satisfied = certified share of the box volume; cell bound from "
                     f"{fmt(_get(grid, 'bound', 'tightest'), 'sci')} to "
                     f"{fmt(_get(grid, 'bound', 'loosest'), 'sci')}" + excluded
                     + ("" if stopped is None else f"; refinement {stopped}")
                     + ("" if cells.get("budget") is None
                        else f" (cell budget {fmt(cells.get('budget'), 'count')})"),
                join=" + ")


def _metric_cells_rows(block: Mapping[str, Any] | None) -> list[dict]:
    """The metric bound's cells as a row; none when the stage is off or does not apply."""
    name = "λmax(W) ≤ 1/m_low over the domain (cells)"
    if not isinstance(block, Mapping) or block.get("applicable") is False:
        return []
    if not block.get("ran"):
        return [_row(name, CheckKind.WORST_CASE_OVER_CELLS, [],
                     note=f"did not run: {block.get('reason')}")]
    cells = block.get("cells") or {}
    return [_row(name, CheckKind.WORST_CASE_OVER_CELLS,
                 [(cells.get("certified"), "certified"), (cells.get("undecided"), "undecided"),
                  (cells.get("counterexample"), "counterexample cells")],
                 block.get("volume_certified"),
                 [("proved bound", block.get("certified_bound"), "eig"),
                  ("counterexamples", block.get("counterexamples"), "count")],
                 note=f"satisfied = proved share of the domain's volume; limit 1/m_low = "
                      f"{fmt(block.get('limit'), 'eig')}, largest λmax(W) found at a point "
                      f"{fmt(block.get('probed_max'), 'eig')}; cells over "
                      f"{', '.join(block.get('names') or [])}; "
                      f"{_STOPPED_BY.get(block.get('stopped_by'), block.get('stopped_by'))}")]


def _condition_rows(data: Mapping[str, Any]) -> list[dict]:
    """Every checked condition as a row, in the report's order; values stay numbers."""
    pts, n = data.get("points") or {}, _get(data, "points", "n")
    index = pts.get("worst_ccm_index")
    mb, ver, scn = pts.get("metric_bounds") or {}, data.get("vertices"), data.get("scenario")
    rows = [_row("Ccm < 0 (contraction block)", CheckKind.SAMPLED, [(n, "points")],
                 pts.get("ccm_fraction_ok"), [("λmax", pts.get("worst_ccm_eig"), "eig")],
                 _MISSING if index is None else f"point #{index}")]
    if ver is not None:
        rows.append(_row("Ccm < 0 over the u*, w box", CheckKind.VERTEX_EXACT,
                         [(ver.get("n_states"), "states"), (ver.get("n_vertices"), "vertices")],
                         ver.get("ccm_fraction_ok"), [("λmax", ver.get("worst_ccm_eig"), "eig")],
                         note=f"U0 over vertices {fmt(ver.get('U0'), 'gain')}"))
    rows += [
        _row("R1 ≤ 0 at (α*, μ*, c*)", CheckKind.SAMPLED, [(n, "points")],
             pts.get("r1_fraction_ok"), [("λmax", pts.get("r1_worst_eig"), "eig")],
             note="distribution: Figure 1"),
        _row("R2 ≥ 0 at (α*, μ*, c*)", CheckKind.SAMPLED, [(n, "points")],
             pts.get("r2_fraction_ok"), [("λmin", pts.get("r2_worst_eig"), "eig")],
             note="tight (0) at the optimum α* = μ*; distribution: Figure 1"),
        _row("metric bounds on eig(W)", CheckKind.SAMPLED, [(n, "points")], mb.get("fraction_ok"),
             [("min", mb.get("min_eig_W"), "eig"), ("max", mb.get("max_eig_W"), "eig")],
             note=f"required in [{fmt(mb.get('lower'), 'eig')}, {fmt(mb.get('upper'), 'eig')}]"),
        _row("C1 < 0 (sampled)", CheckKind.SAMPLED, [(n, "points")],
             _get(pts, "c1", "fraction_ok"), [("λmax", _get(pts, "c1", "worst_eig"), "eig")]),
        _grid_row("C1 < 0 over the state box", data.get("c1_grid")),
        _grid_row("λmax(W) ≤ 1/m_low over the state box", data.get("metric_grid")),
        *_metric_cells_rows(data.get("metric_worst_case")),
        _row("scenario bound on the gain", CheckKind.SCENARIO, [(_get(scn, "N"), "points")],
             worst=[("eps", _get(scn, "eps"), "sci"), ("confidence", _get(scn, "confidence"),
                                                        "prob")],
             note="violation probability ≤ eps over the domain"),
    ]
    for key, label in (("c2_residual", "C2"), ("c3_residual", "C3")):
        res = pts.get(key) or {}
        rows.append(_row(f"{label} residual (Frobenius)", CheckKind.SAMPLED, [(n, "points")],
                         worst=[("max", res.get("max"), "sci"), ("mean", res.get("mean"), "sci")],
                         note="equality a network only approximates; not in the verdict"))
    return rows


def _flatten(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Nested dicts as `[("a.b", leaf), ...]` in insertion order."""
    if not isinstance(value, Mapping):
        return [(prefix, value)]
    out: list[tuple[str, Any]] = []
    for key, item in value.items():
        out += _flatten(item, f"{prefix}.{key}" if prefix else str(key))
    return out


def _grid_boxes(data: Mapping[str, Any]) -> list[tuple[str, list[tuple[Any, Any, Any]]]]:
    out = []
    for key, title in (("c1_grid", "C1 gridding box"), ("metric_grid", "metric gridding box")):
        box = _get(data, key, "box") or {}
        names, low, high = box.get("names") or [], box.get("low") or [], box.get("high") or []
        unread = set(box.get("unread") or [])
        names = [f"{n} (not read by the condition: not split)" if n in unread else n
                 for n in names]
        if names:
            out.append((title, list(zip(names, low, high))))
    return out


def build_context(data: Mapping[str, Any], figures: list[ReportFigure]) -> dict[str, Any]:
    """Everything the templates read: the JSON itself plus rows arranged from it."""
    verdict = Verdict(data["verdict"])
    rows = _condition_rows(data)
    kinds = [k for k in CheckKind if any(r["kind"] is k for r in rows)]
    figs = [{"number": i + 1, "name": f.name, "title": f.title, "caption": f.caption,
             "note": f.note, "path": f"figures/{f.name}.png",
             "data_uri": None if f.png is None else
             "data:image/png;base64," + base64.b64encode(f.png).decode("ascii")}
            for i, f in enumerate(figures)]
    return {
        "data": data, "verdict": verdict, "hint": data.get("verdict_hint") or verdict.hint,
        "violated": verdict is Verdict.VIOLATED,
        "incomplete": verdict is Verdict.INCOMPLETE, "rows": rows, "kinds": kinds, "figures": figs,
        "sections": SECTIONS, "settings": _flatten(data.get("settings") or {}),
        "provenance": _flatten(_get(data, "checkpoint", "provenance") or {}),
        "grid_boxes": _grid_boxes(data), "domain_boxes": list((data.get("domain") or {}).items()),
        "sim_cases": list((_get(data, "simulation", "cases") or {}).items()),
    }


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("certify.report", "templates"),
        autoescape=jinja2.select_autoescape(enabled_extensions=("html", "html.j2")),
        undefined=jinja2.ChainableUndefined, trim_blocks=True, lstrip_blocks=True,
        keep_trailing_newline=True)
    env.filters.update(fmt=fmt, md_cell=_md_cell, md_code=_md_code)
    return env


def render_documents(data: Mapping[str, Any], figures: list[ReportFigure]) -> tuple[str, str]:
    """`(markdown, html)` text of the report, in memory (nothing is written)."""
    context, env = build_context(data, figures), _environment()
    return (env.get_template("certificate.md.j2").render(context),
            env.get_template("certificate.html.j2").render(context))


def _write(target: Path, payload: bytes) -> None:
    """Atomic write, world-readable like any document (temporary files are created 0600)."""
    def writer(tmp: Path) -> None:
        tmp.write_bytes(payload)
        tmp.chmod(0o644)

    write_with_atomic(target, writer)


def render_report(out_dir: Path) -> ReportPaths:
    """Render `out_dir/certificate.{md,html}` and `out_dir/figures/*.png` from
    `certificate.json` and `certificate_data.npz`; returns what was written."""
    out_dir = Path(out_dir)
    data, arrays, reason = load_certificate(out_dir)
    figures = make_figures(data, arrays, reason)
    markdown, html = render_documents(data, figures)
    written = []
    for fig in figures:  # everything is rendered: from here on only atomic writes
        if fig.png is not None:
            written.append(out_dir / "figures" / f"{fig.name}.png")
            _write(written[-1], fig.png)
    paths = ReportPaths(out_dir / "certificate.md", out_dir / "certificate.html", tuple(written),
                        {f.name: f.note for f in figures if f.png is None},
                        Verdict(data["verdict"]))
    _write(paths.markdown, markdown.encode("utf-8"))
    _write(paths.html, html.encode("utf-8"))
    for name in paths.notes:  # a stale PNG of an earlier run must not outlive its data
        (out_dir / "figures" / f"{name}.png").unlink(missing_ok=True)
    return paths

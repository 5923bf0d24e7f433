"""Certificate reports: structure and order of the sections, number formats, the verdict banner,
notes for missing figures, self-contained HTML, atomic writes, the `report` command, and the
figure helpers' numerics (projection raster, histogram bins) against independent computations."""

from __future__ import annotations

import argparse
import base64
import html as html_lib
import io
import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from matplotlib.scale import SymmetricalLogTransform
from PIL import Image

from certify.cli import report as cli_report
from certify.report import figures
from certify.report.figures import (FIGURE_SPECS, MissingData, ReportFigure, classify_against_bound,
                             coverage_image, histogram_bins, make_figures)
from certify.report.render import SECTIONS, fmt, render_documents, render_report
from rccm_verify.errors import InputError
from tests.certify.report_fixtures import make_certificate, write_certificate

CERTIFIED, VIOLATED = "CERTIFIED_ON_SAMPLES", "VIOLATED"
_DATA_URI = re.compile(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


def _render(root: Path, verdict: str, drop: tuple[str, ...] = ()) -> Path:
    data, arrays = make_certificate(verdict)
    write_certificate(root, data, {k: v for k, v in arrays.items() if k not in drop})
    render_report(root)
    return root


@pytest.fixture(scope="module")
def certified(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _render(tmp_path_factory.mktemp("certified"), CERTIFIED)


@pytest.fixture(scope="module")
def violated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _render(tmp_path_factory.mktemp("violated"), VIOLATED)


def _texts(root: Path) -> tuple[str, str]:
    return ((root / "certificate.md").read_text("utf-8"),
            (root / "certificate.html").read_text("utf-8"))


def _note_only_figures() -> list[ReportFigure]:
    return [ReportFigure(name, title, caption, None, "not drawn in this test")
            for name, title, caption, _ in FIGURE_SPECS]


# --- formatting rules -------------------------------------------------------------------------

def test_fmt_precision_per_kind_of_number() -> None:
    assert fmt(1.2345678, "gain") == "1.235"  # 4 significant digits
    assert fmt(12345.678, "gain") == "1.235e+04"
    assert fmt(-0.00123456, "eig") == "-1.23e-03"  # 3 s.f. scientific
    assert fmt(0.0461234, "sci") == "4.61e-02"
    assert fmt(0.9925, "pct") == "99.250 %"  # percentage, 3 decimals
    assert fmt(3.256, "seconds") == "3.26 s"
    assert fmt(1024, "count") == "1,024"
    assert fmt(1 - 1e-6, "prob") == "0.999999"
    assert fmt([1.23456, None], "gain") == "[1.235, n/a]"


def test_fmt_never_rounds_a_failure_away() -> None:
    assert fmt(1.0, "pct") == "100.000 %"
    assert fmt(1 - 1e-7, "pct") == "> 99.999 %"
    assert fmt(0.0, "pct") == "0.000 %"
    assert fmt(1e-7, "pct") == "< 0.001 %"


@pytest.mark.parametrize("value", [None, math.nan, math.inf, "", object()])
def test_fmt_missing_values_read_na_not_a_number(value: object) -> None:
    expected = "" if value == "" else "n/a"
    assert fmt(value, "gain") == expected
    assert fmt(True) == "yes" and fmt(False) == "no"


# --- structure --------------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["certified", "violated"])
def test_every_section_present_in_order(which: str, request: pytest.FixtureRequest) -> None:
    md, html = _texts(request.getfixturevalue(which))
    md_heads = re.findall(r"^## (\d+)\. (.+)$", md, flags=re.M)
    assert md_heads == [(str(i + 1), title) for i, (_, title) in enumerate(SECTIONS)]
    html_heads = re.findall(r'<section id="([a-z]+)">\s*<h2>(\d+)\. ([^<]+)</h2>', html)
    assert html_heads == [(a, str(i + 1), t) for i, (a, t) in enumerate(SECTIONS)]
    md_captions = re.findall(r"^\*\*Figure (\d+): ", md, flags=re.M)
    assert md_captions == [str(i + 1) for i in range(len(FIGURE_SPECS))]
    assert html.count("<figcaption>") == len(FIGURE_SPECS)
    for name in ("Ccm < 0 (contraction block)", "R1 ≤ 0", "R2 ≥ 0", "metric bounds on eig(W)",
                 "C1 < 0 (sampled)", "C1 < 0 over the state box", "scenario bound on the gain",
                 "C2 residual", "C3 residual"):
        assert name in md and name in html_lib.unescape(html), name


def test_certified_report_has_no_missing_values(certified: Path) -> None:
    """The full certificate fills every field: an `n/a` means a template reads a wrong key."""
    md, html = _texts(certified)
    assert "n/a" not in md and "n/a" not in html
    assert "Figure not available" not in md + html


def test_numbers_formatted_with_stated_precision() -> None:
    data, _ = make_certificate(CERTIFIED)
    data["gain"].update(alpha_star=1.2345678, mu_star=0.98765432, scale_c=2.0006789,
                        closed_form_vs_sdp_rel_diff=3.14159e-9)
    data["points"].update(ccm_fraction_ok=0.99875, worst_ccm_eig=-0.000123456,
                          worst_ccm_index=7)
    data["scenario"]["eps"] = 0.00123456
    data["timings"]["assemble"] = 12.3456
    data["c1_grid"]["certified_volume_fraction"] = 0.9999996
    md, html = render_documents(data, _note_only_figures())
    for text in (md, html_lib.unescape(html)):
        assert "1.235" in text and "0.9877" in text and "2.001" in text  # gains: 4 s.f.
        assert "3.14e-09 relative" in text
        assert "λmax -1.23e-04" in text and "point #7" in text  # eigenvalue: 3 s.f. sci
        assert "99.875 %" in text and "> 99.999 %" in text  # fractions: 3 decimals
        assert "eps = 1.23e-03" in text
        assert "12.35 s" in text
        assert "1.2345678" not in text and "0.000123456" not in text  # no raw floats leak


def test_corrected_metric_inside_the_segment_claims_no_scenario_bound() -> None:
    data, _ = make_certificate(CERTIFIED)
    md, _ = render_documents(data, _note_only_figures())
    assert "θ = 1" in md and "its own scenario bound (d = 48): eps = 2.30e-03" in md
    data["gain"]["metric_correction"].update(theta=0.4321, scenario_eps=None)
    md, html = render_documents(data, _note_only_figures())
    for text in (md, html_lib.unescape(html)):
        assert "θ = 0.4321" in text and "its own scenario bound" not in text
        assert "no scenario bound of its own (θ < 1" in text


def test_grid_row_reports_cells_outside_the_domain() -> None:
    data, _ = make_certificate(CERTIFIED)
    md, _ = render_documents(data, _note_only_figures())
    assert "outside the domain's states" not in md  # a box, not a domain: no such cells
    data["c1_grid"]["cells"]["outside"] = 1234
    data["c1_grid"].update(outside_volume_fraction=0.0421, outside_violated=56)
    md, html = render_documents(data, _note_only_figures())
    for text in (md, html_lib.unescape(html)):
        assert "1,234 outside the domain's states" in text
        assert ("4.210 % of the volume is in cells not certified but proved to hold no state "
                "of the domain; violations found at points proved outside the domain's states "
                "(not counterexamples): 56") in text
        assert "every cell that may hold a domain state is decided" not in text
    data["c1_grid"]["cells"]["uncertified"] = 0
    md, _ = render_documents(data, _note_only_figures())
    assert "(not counterexamples): 56; every cell that may hold a domain state is decided" in md


def test_user_text_is_escaped_in_both_documents() -> None:
    data, _ = make_certificate(CERTIFIED)
    data["checkpoint"]["name"] = "<script>alert(1)</script>"
    data["command"] = "certify run `a` | tee log"
    data["settings"]["note"] = "a | b"
    md, html = render_documents(data, _note_only_figures())
    assert "<script" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    assert "``certify run `a` | tee log``" in md  # a code span that survives the backticks
    assert "| note | a \\| b |" in md  # a pipe inside a table cell is escaped


def test_scenario_statement_in_words_and_numbers(certified: Path) -> None:
    md, html = _texts(certified)
    data = json.loads((certified / "certificate.json").read_text("utf-8"))
    s = data["scenario"]
    for text in (md, html):
        assert f"N = {s['N']} sampled points" in text and "confidence at least 0.999999" in text
        assert "union bound over 11 hypotheses" in text
        for assumption in s["assumptions"]:
            assert assumption in text


# --- verdict ----------------------------------------------------------------------------------

def test_violated_renders_red_banner_and_worst_points(violated: Path) -> None:
    md, html = _texts(violated)
    data = json.loads((violated / "certificate.json").read_text("utf-8"))
    assert '<div class="banner violated"' in html and "banner certified" not in html
    css = re.search(r"\.banner\.violated \{([^}]*)\}", html).group(1)
    assert "var(--bad)" in css and "--bad: #cf222e" in html  # red
    assert "> [!CAUTION]\n> **VIOLATED**: " + data["verdict_hint"] in md
    assert "passing subset only" in md and "passing subset only" in html
    rows = re.findall(r"^\| (\d+) \| ccm \| (\S+) \| #(\d+) \|", md, flags=re.M)
    assert len(rows) == 10 == len(data["worst_points"])
    for (rank, value, index), point in zip(rows, data["worst_points"]):
        assert value == f"{point['value']:.2e}" and int(index) == point["index"]
    assert rows[0][1] == "4.50e-02"  # the worst violation of the fixture
    assert html.count('<td class="num">#') == 10
    assert "it does not apply" in md and "it does not apply" in html


def _verdict_hint(root: Path) -> str:
    return json.loads((root / "certificate.json").read_text("utf-8"))["verdict_hint"]


def test_violated_lists_each_counterexample_with_its_claim_and_stage(violated: Path) -> None:
    md, html = _texts(violated)
    v = json.loads((violated / "certificate.json").read_text("utf-8"))["violations"][0]
    assert md.startswith("# Certificate: quad_rccm\n\n## 1. Verdict\n\n**VIOLATED: "
                         "contraction and L-infinity gain.**")
    assert (f"> **VIOLATED**: {_verdict_hint(violated)}\n>\n> Counterexamples (claim, stage "
            f"that found it):\n> - **{v['claim']}** ({v['stage']}): {v['detail']}\n") in md
    assert (f'<ul class="failures">\n<li><strong>{v["claim"]}</strong> ({v["stage"]}): '
            f'{html_lib.escape(v["detail"])}</li>') in html
    assert "**No certified gain.**" in md and "The gain to quote" not in md
    assert "| Ccm | synthetic statement of Ccm | **violated** | points, vertices |" in md


def test_certified_quotes_one_gain_with_its_output_and_wbar(certified: Path) -> None:
    md, html = _texts(certified)
    cert = json.loads((certified / "certificate.json").read_text("utf-8"))
    cg = cert["certified_gain"]
    assert f"**The gain to quote:** α = {cg['alpha']:.4g}" in md
    assert f"w̄ = max of ‖w‖₂ over the domain's w box = {cg['wbar']:.4g}" in md
    assert cert["output"]["description"] in md and "The gain to quote" in html
    assert "Best certified gain" not in md  # one gain per certificate


def test_incomplete_renders_a_warning_banner_with_the_shortfalls(tmp_path: Path) -> None:
    data, arrays = make_certificate("INCOMPLETE")
    write_certificate(tmp_path, data, arrays)
    render_report(tmp_path)
    md, html = _texts(tmp_path)
    assert "> [!WARNING]\n> **INCOMPLETE**" in md and "[!TIP]" not in md
    assert "> - --points 400 is below the default 100000" in md
    assert '<div class="banner incomplete"' in html
    assert "**Gain at these settings (INCOMPLETE: not certified until the checks above run at " \
        "default strength):** α" in md and "The gain to quote" not in md


def test_seed_is_printed_with_every_digit(certified: Path) -> None:
    md, _ = _texts(certified)
    assert "- **Seed:** 12345 (points: 12345)" in md
    assert fmt(20261212) == "20261212" and fmt(20261212.0) == "2.02612e+07"


def test_certified_renders_green_banner(certified: Path) -> None:
    md, html = _texts(certified)
    assert '<div class="banner certified"' in html and "banner violated" not in html
    css = re.search(r"\.banner\.certified \{([^}]*)\}", html).group(1)
    assert "var(--ok)" in css and "--ok: #1a7f37" in html  # green
    assert "> [!TIP]\n> **CERTIFIED_ON_SAMPLES**" in md and "[!CAUTION]" not in md


# --- figures and notes ------------------------------------------------------------------------

def test_html_is_self_contained_and_every_image_decodes(certified: Path) -> None:
    _, html = _texts(certified)
    assert "<script" not in html.lower() and "@media print" in html
    assert not re.search(r'(src|href)="(?!data:|#)', html)  # only data URIs and anchors
    assert "url(" not in html and "@import" not in html
    payloads = _DATA_URI.findall(html)
    assert len(payloads) == len(FIGURE_SPECS) == html.count("<img ")
    for payload, png in zip(payloads, sorted((certified / "figures").glob("*.png"))):
        image = Image.open(io.BytesIO(base64.b64decode(payload, validate=True)))
        image.load()
        assert image.format == "PNG" and image.width > 100 and image.height > 100


def test_markdown_links_figures_relatively(certified: Path) -> None:
    md, _ = _texts(certified)
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert links == [f"figures/{name}.png" for name, *_ in FIGURE_SPECS]
    for link in links:
        assert (certified / link).stat().st_size > 0


def test_missing_figure_data_degrades_to_a_note(tmp_path: Path) -> None:
    root = _render(tmp_path, CERTIFIED, drop=("mu0",))
    md, html = _texts(root)
    assert "> **Figure not available:** certificate_data.npz has no `mu0`" in md
    assert "<strong>Figure not available:</strong> certificate_data.npz has no `mu0`" in html
    assert "figures/gain_distribution.png" not in md
    assert not (root / "figures" / "gain_distribution.png").exists()
    assert len(_DATA_URI.findall(html)) == html.count("<img ") == len(FIGURE_SPECS) - 1


def test_violated_without_simulation_notes_the_simulation_figure(violated: Path) -> None:
    md, html = _texts(violated)
    assert "**Figure not available:** no simulation in this certificate" in md
    assert "No simulation in this certificate." in md and "No simulation" in html
    assert html.count("<img ") == len(FIGURE_SPECS) - 1


def test_missing_npz_gives_notes_and_removes_stale_pngs(tmp_path: Path, certified: Path) -> None:
    root = shutil.copytree(certified, tmp_path / "report")
    (root / "certificate_data.npz").unlink()
    paths = render_report(root)
    md, html = _texts(root)
    assert paths.figures == () and set(paths.notes) == {n for n, *_ in FIGURE_SPECS}
    assert md.count("certificate_data.npz not found") == len(FIGURE_SPECS)
    assert "<img " not in html and list((root / "figures").glob("*.png")) == []


def test_tube_numbers_are_in_the_domain_section(certified: Path) -> None:
    md, html = _texts(certified)
    tube = json.loads((certified / "certificate.json").read_text("utf-8"))["tube"]
    row = (f"| {tube['wbar']:.4g} | {tube['asymptotic_radius']:.4g} | "
           f"{tube['default']['beta']:.4g} | {tube['default']['energy']:.4g} |")
    assert row in md.split("## 6.")[1].split("## 7.")[0]
    assert "Random initial errors (1 geodesics), β: [0.45]" in md
    assert "<caption>Tracking tube" in html.split('id="domain"')[1]


def test_simulation_figure_uses_the_recorded_radius_and_greys_missing_flags() -> None:
    data, arrays = make_certificate(CERTIFIED)
    arrays["sim_radius"] = np.float64(1.25)
    del arrays["sim_rccm_in_domain"]
    fig = figures.simulation(data, arrays)
    radius = [line for line in fig.axes[0].get_lines() if line.get_label().startswith("tube")]
    assert radius[0].get_ydata()[0] == 1.25
    strip = np.asarray(fig.axes[1].images[0].get_array())
    inside = arrays["sim_ccm_in_domain"]
    assert (strip[0] == 2).all() and (strip[3] == (~inside).astype(int)).all()


def test_classify_against_bound_separates_rounding_from_failure() -> None:
    values = np.array([-1.0, -1e-3, 0.0, 5e-10, 2e-9, 0.3])
    assert classify_against_bound(values, 0.0, "max").tolist() == [0, 0, 1, 1, 2, 2]
    assert classify_against_bound(-values, 0.0, "min").tolist() == [0, 0, 1, 1, 2, 2]
    big = np.array([-1e3, 5e-7, 2e-6])  # the band scales with the magnitudes: 1e-9 * 1e3
    assert classify_against_bound(big, 0.0, "max").tolist() == [0, 1, 2]
    assert classify_against_bound(np.array([0.1 - 1e-12, 0.2]), 0.1, "min").tolist() == [1, 0]
    assert classify_against_bound(values, None, "max").tolist() == [0] * 6


def test_eigenvalue_histogram_marks_failing_points_red() -> None:
    data, arrays = make_certificate(VIOLATED)
    arrays["r1_max_eig"][:2] = [1e-16, 0.0]  # an active R1 at the optimum: rounding, amber
    fig = figures.eigenvalue_histograms(data, arrays)
    r1_holds, r1_rounding, r1_fails = fig.axes[1].containers[:3]
    assert sum(p.get_height() for p in r1_rounding) == 2
    assert sum(p.get_height() for p in r1_fails) == 0
    ccm_axis = fig.axes[0]
    holds, _, fails = ccm_axis.containers[:3]
    assert sum(p.get_height() for p in fails) == int((arrays["ccm_max_eig"] >= 0).sum()) == 3
    assert sum(p.get_height() for p in holds) == int((arrays["ccm_max_eig"] < 0).sum())
    assert all(p.get_facecolor()[:3] == pytest.approx((0xcf / 255, 0x22 / 255, 0x2e / 255))
               for p in fails)
    assert ccm_axis.get_xscale() == "symlog"  # the values span many decades and both signs


def test_gain_distribution_marks_the_worst_point() -> None:
    data, arrays = make_certificate(CERTIFIED)
    ax = figures.gain_distributions(data, arrays).axes[0]
    labels = ax.get_legend_handles_labels()[1]
    assert f"worst point #{data['gain']['argmax_mu0']}" in labels
    worst = [line for line in ax.get_lines() if line.get_label().startswith("worst")][0]
    assert worst.get_xdata()[0] == pytest.approx(data["gain"]["U0"], rel=1e-12)


def test_alpha_of_lambda_uses_log_axes_only_for_wide_ranges() -> None:
    data, arrays = make_certificate(CERTIFIED)
    ax = figures.alpha_of_lambda(data, arrays).axes[0]
    assert (ax.get_xscale(), ax.get_yscale()) == ("linear", "linear")  # 0.5..3, 1.7..2.9
    arrays["lambda_grid"] = np.geomspace(1e-5, 0.12, 11)
    arrays["alpha_of_lambda"] = np.geomspace(700.0, 14.0, 11)
    ax = figures.alpha_of_lambda(data, arrays).axes[0]
    assert (ax.get_xscale(), ax.get_yscale()) == ("log", "linear")  # alpha spans < 100x
    arrays["alpha_of_lambda"][-1] = 6600.0
    assert figures.alpha_of_lambda(data, arrays).axes[0].get_yscale() == "log"


def test_tube_figure_is_not_clipped_at_the_top() -> None:
    data, arrays = make_certificate(CERTIFIED)
    ax = figures.tube(data, arrays).axes[0]
    assert ax.get_ylim()[0] == 0 and ax.get_ylim()[1] > arrays["tube_bound"].max()


def test_malformed_arrays_become_notes_not_crashes(monkeypatch: pytest.MonkeyPatch) -> None:
    data, arrays = make_certificate(CERTIFIED)
    arrays["tube_bound"] = arrays["tube_bound"][:-1]
    arrays["alpha_of_lambda"] = np.zeros((2, 2))
    specs = [s for s in FIGURE_SPECS if s[0] in ("alpha_of_lambda", "tube", "simulation")]
    monkeypatch.setattr(figures, "FIGURE_SPECS", tuple(specs))  # only the affected figures
    drawn = make_figures(data, arrays)
    assert [f.name for f in drawn if f.png is not None] == ["simulation"]
    notes = {f.name: f.note for f in drawn if f.png is None}
    assert notes == {"tube": "tube_t (101,) and tube_bound (100,) differ",
                     "alpha_of_lambda": "`alpha_of_lambda` has shape (2, 2), expected 1 "
                                        "non-empty axes"}
    with pytest.raises(MissingData, match="sim_t"):
        figures.simulation(data, {k: v for k, v in arrays.items() if k != "sim_t"})


# --- figure numerics --------------------------------------------------------------------------

def _dyadic_partition(rng: np.random.Generator, dim: int, splits: int) -> np.ndarray:
    """Cells `(C, 2, dim)` of [0, 1]^dim by random halvings (edges on multiples of 1/16)."""
    cells = [np.stack([np.zeros(dim), np.ones(dim)])]
    for _ in range(splits):
        cell = cells.pop(int(rng.integers(len(cells))))
        widths = cell[1] - cell[0]
        axis = int(rng.choice(np.flatnonzero(widths > 1 / 16)))
        mid = (cell[0, axis] + cell[1, axis]) / 2
        low, high = cell.copy(), cell.copy()
        low[1, axis], high[0, axis] = mid, mid
        cells += [low, high]
    return np.array(cells)


def test_coverage_image_matches_a_brute_force_projection() -> None:
    """Certified share per pixel against a direct sum at each pixel centre (edges on pixel lines,
    so overlap and centre membership agree exactly; 1e-12 covers summation order)."""
    rng = np.random.default_rng(3)
    cells = _dyadic_partition(rng, dim=4, splits=60)
    status = rng.choice(4, size=len(cells), p=(0.6, 0.25, 0.05, 0.1))  # 3: outside the domain
    lo, hi = cells[:, 0], cells[:, 1]
    share, counter = coverage_image(lo[:, :2], hi[:, :2], np.prod(hi[:, 2:] - lo[:, 2:], 1),
                                    status, (0.0, 1.0, 0.0, 1.0), shape=(32, 32))
    centres = (np.arange(32) + 0.5) / 32
    for r, y in enumerate(centres):
        for c, x in enumerate(centres):
            above = (lo[:, 0] < x) & (x < hi[:, 0]) & (lo[:, 1] < y) & (y < hi[:, 1])
            volume = np.prod(hi[above, 2:] - lo[above, 2:], axis=1)
            assert volume.sum() == pytest.approx(1.0, abs=1e-12)  # a partition: full column
            needed = volume[status[above] != 3].sum()  # cells outside the domain are left out
            if needed == 0:
                assert np.isnan(share[r, c])
            else:
                assert share[r, c] == pytest.approx(volume[status[above] == 0].sum() / needed,
                                                    abs=1e-12)
            assert counter[r, c] == (status[above] == 2).any()


def test_coverage_image_hand_made_case() -> None:
    """[0,1]^3: the bottom quarter in z certified, the rest uncertified, a corner unreached."""
    lo = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.25]])
    hi = np.array([[0.5, 1.0, 0.25], [0.5, 1.0, 1.0]])
    status = np.array([0, 1])
    share_xy, _ = coverage_image(lo[:, :2], hi[:, :2], hi[:, 2] - lo[:, 2], status,
                                 (0.0, 1.0, 0.0, 1.0), shape=(8, 8))
    assert np.allclose(share_xy[:, :4], 0.25) and np.isnan(share_xy[:, 4:]).all()
    share_xz, counter = coverage_image(lo[:, [0, 2]], hi[:, [0, 2]], hi[:, 1] - lo[:, 1], status,
                                       (0.0, 1.0, 0.0, 1.0), shape=(8, 8))
    assert np.allclose(share_xz[:2, :4], 1.0) and np.allclose(share_xz[2:, :4], 0.0)
    assert not counter.any()


def test_coverage_image_cell_smaller_than_a_pixel_still_shows() -> None:
    share, counter = coverage_image(np.array([[0.501, 0.501]]), np.array([[0.502, 0.502]]),
                                    np.ones(1), np.array([2]), (0.0, 1.0, 0.0, 1.0), (10, 10))
    assert counter.sum() == 1 and counter[5, 5]


def _symlog_by_hand(x: np.ndarray, lt: float) -> np.ndarray:
    """matplotlib's symlog (base 10, linscale 1): linear `x / lt * c` inside, logarithmic
    outside, with `c = 1 / (1 - 1/10)` making the two pieces meet."""
    c = 1.0 / (1.0 - 0.1)
    inside = np.abs(x) <= lt
    return np.where(inside, x / lt * c, np.sign(x) * (c + np.log10(np.abs(x) / lt))) * lt


@pytest.mark.parametrize("scale", ["linear", "log", "symlog"])
def test_histogram_bins_are_even_on_their_scale(scale: str) -> None:
    rng = np.random.default_rng(0)
    values = -np.exp(rng.normal(-3, 2, 500)) if scale != "log" else np.exp(rng.normal(0, 2, 500))
    if scale == "symlog":
        values[:3] = [1e-4, 2e-2, 0.5]
    bins = histogram_bins(values, scale, 1e-3 if scale == "symlog" else None)
    assert bins[0] <= values.min() and bins[-1] >= values.max() and (np.diff(bins) > 0).all()
    mapped = {"linear": lambda b: b, "log": np.log,
              "symlog": lambda b: _symlog_by_hand(b, 1e-3)}[scale](bins)
    assert np.allclose(np.diff(mapped), np.diff(mapped)[0], rtol=1e-9)
    counts, _ = np.histogram(values, bins)
    assert counts.sum() == values.size  # no value falls outside (regression: symlog ends)
    assert np.allclose(SymmetricalLogTransform(10, 1e-3, 1.0).transform(np.array([0.5])),
                       _symlog_by_hand(np.array([0.5]), 1e-3))  # the hand formula is mpl's


# --- atomic writes ----------------------------------------------------------------------------

def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def test_failure_mid_render_writes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data, arrays = make_certificate(CERTIFIED)
    write_certificate(tmp_path, data, arrays)
    before = _snapshot(tmp_path)

    def explode(*_: object) -> None:
        raise RuntimeError("renderer crashed")

    specs = list(FIGURE_SPECS)
    specs[3] = (*specs[3][:3], explode)  # the fourth figure fails after three were drawn
    monkeypatch.setattr(figures, "FIGURE_SPECS", tuple(specs))
    with pytest.raises(RuntimeError, match="renderer crashed"):
        render_report(tmp_path)
    assert _snapshot(tmp_path) == before  # no figure, no document, no temporary file


def test_crash_while_writing_leaves_only_complete_files(
        tmp_path: Path, certified: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = shutil.copytree(certified, tmp_path / "report")
    old = _snapshot(root)
    data = json.loads((root / "certificate.json").read_text("utf-8"))
    data["command"] = "a different command"
    (root / "certificate.json").write_text(json.dumps(data), encoding="utf-8")
    real_replace = os.replace

    def interrupted(src: str, dst: str) -> None:
        if str(dst).endswith("certificate.html"):
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render_report(root)
    now = _snapshot(root)
    assert not [name for name in now if name.endswith(".tmp")]
    assert now["certificate.html"] == old["certificate.html"]  # untouched, never half-written
    assert "a different command" in now["certificate.md"].decode()  # complete new file


def test_report_files_are_world_readable(certified: Path) -> None:
    for path in [certified / "certificate.md", certified / "certificate.html",
                 *sorted((certified / "figures").glob("*.png"))]:
        assert path.stat().st_mode & 0o044 == 0o044, path


# --- the `report` command ---------------------------------------------------------------------

def _run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    cli_report.add_arguments(parser)
    return cli_report.main(parser.parse_args(argv))


def test_cli_rerenders_from_the_directory(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from tests.certify.certificate_fixtures import violated_certificate

    folder, _ = violated_certificate(tmp_path / "run")  # a real, sealed certificate
    assert _run_cli([str(folder)]) == 0
    assert (folder / "certificate.html").is_file() and (folder / "certificate.md").is_file()
    out = capsys.readouterr().out
    assert "certificate.html" in out and "VIOLATED" in out and "simulation" in out


def test_cli_refuses_an_unsealed_or_edited_certificate(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    data, arrays = make_certificate(VIOLATED)  # synthetic: no digests
    write_certificate(tmp_path, data, arrays)
    assert _run_cli([str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "refused" in err
    assert not (tmp_path / "certificate.html").exists()


@pytest.mark.parametrize("content, message", [
    (None, "not found"),
    ("{not json", "cannot read"),
    ('{"schema_version": 1, "verdict": "VIOLATED"}', "schema_version 1, expected 2"),
    ('{"schema_version": 2, "verdict": "PROVED"}', "unknown verdict 'PROVED'"),
    ("[1, 2]", "expected a JSON object"),
])
def test_cli_bad_input_is_a_one_line_input_error(tmp_path: Path, content: str | None,
                                                 message: str) -> None:
    if content is not None:
        (tmp_path / "certificate.json").write_text(content, encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(message)) as info:
        _run_cli([str(tmp_path)])
    assert "\n" not in str(info.value)
    assert not (tmp_path / "certificate.html").exists()


def test_cli_rejects_a_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not a directory"):
        _run_cli([str(tmp_path / "nowhere")])


def test_grid_coverage_leaves_out_unread_coordinates() -> None:
    """With v_x, v_y unread (every cell spans them) only the pairs of the four read coordinates
    are drawn: 6 panels instead of 15, labelled by read coordinates only."""
    from tests.certify.report_fixtures import _grid

    arrays = _grid(violated=False)
    names = [str(n) for n in arrays["grid_names"]]
    box = {"names": names, "low": [-1.0] * 6, "high": [1.0] * 6, "unread": names[:2]}
    fig = figures.grid_coverage({"c1_grid": {"box": box}}, arrays)
    drawn = [ax for ax in fig.axes if ax.get_xlabel()]
    assert len(drawn) == 6
    assert {ax.get_xlabel() for ax in drawn} | {ax.get_ylabel() for ax in drawn} == set(names[2:])
    full = figures.grid_coverage({"c1_grid": {"box": {**box, "unread": []}}}, arrays)
    assert len([ax for ax in full.axes if ax.get_xlabel()]) == 15

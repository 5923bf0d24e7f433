"""Figures of a certificate report, drawn from `certificate_data.npz` and `certificate.json`.

Each builder takes `(data, arrays)` (the JSON dict and the npz arrays, docs/certificate.md) and
returns a matplotlib `Figure` (object API, Agg canvas, no pyplot state), or raises `MissingData`
with a one-line reason; `make_figures` turns every builder's outcome into a `ReportFigure` with
PNG bytes or that reason, so a report shows a note where data is missing instead of a broken
image. Conventions: the sign a condition needs is drawn as a red line (0, or the metric bound);
failing points are red; eigenvalue histograms use log counts and a symlog value axis when the
values span more than two decades.
"""

from __future__ import annotations

import io
import itertools
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
from matplotlib.colors import LinearSegmentedColormap, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from certify.report.trajectory_figures import simulation, tube, tube_basis, tube_title
from certify.report.plot_helpers import (
    MissingData,
    apply_scale,
    coverage_image,
    floor_at_zero,
    histogram_bins,
    lookup,
    require_array,
    value_scale,
)

__all__ = ["ReportFigure", "MissingData", "make_figures", "FIGURE_SPECS", "coverage_image",
           "histogram_bins", "classify_against_bound", "ROUNDING_RTOL"]

_DPI = 100
# "At the bound": past it by float64 rounding only. The pipeline accepts 1e-11 relative to the sum
# of the blocks' norms (certify.gain.closed_form), which the largest plotted magnitude can undercut ~100-fold.
ROUNDING_RTOL = 1e-9
_OK, _BAD, _WARN = "#4878a8", "#cf222e", "#d4a72c"
_STATUS_COLOURS = ("#2da44e", _WARN, _BAD)  # certified, uncertified, counterexample


@dataclass(frozen=True)
class ReportFigure:
    """One figure: file stem `name`, `title`, `caption`; `png` bytes, or `note` why it is absent."""

    name: str
    title: str
    caption: str
    png: bytes | None
    note: str | None


def _eigen_panels(data: Mapping[str, Any]) -> list[tuple[str, str, float | None, str]]:
    """(npz key, title, required bound, "max" (value must stay below) | "min" (above))."""
    bounds = lookup(data, "points", "metric_bounds") or {}
    return [("ccm_max_eig", "λmax(Ccm), needs < 0", 0.0, "max"),
            ("r1_max_eig", "λmax(R1) at (α*, μ*, c*), needs ≤ 0", 0.0, "max"),
            ("r2_min_eig", "λmin(R2) at (α*, μ*, c*), needs ≥ 0", 0.0, "min"),
            ("c1_max_eig", "λmax(C1), needs < 0", 0.0, "max"),
            ("w_min_eig", "λmin(W), needs ≥ 1/m_up", bounds.get("lower"), "min"),
            ("w_max_eig", "λmax(W), needs ≤ 1/m_low", bounds.get("upper"), "max")]


def classify_against_bound(values: np.ndarray, bound: float | None, side: str,
                           rtol: float = ROUNDING_RTOL) -> np.ndarray:
    """`(N,) int` per value: 0 on the required side of `bound`, 1 past it by at most
    `rtol * max(|values|, |bound|, 1)` (float64 rounding at an active constraint, where the
    pipeline's tolerance-aware check passes; the 1 covers values that are all ~0, as for a
    block whose smallest eigenvalue is 0 at every point), 2 past it by more. `side`: "max"
    (must stay below) or "min" (above); no bound: all 0."""
    if bound is None:
        return np.zeros(values.shape, dtype=np.int64)
    excess = values - bound if side == "max" else bound - values
    atol = rtol * max(float(np.abs(values).max(initial=0.0)), abs(float(bound)), 1.0)
    return np.where(excess < 0, 0, np.where(excess <= atol, 1, 2))


def eigenvalue_histograms(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Figure:
    panels = [(p, arrays.get(p[0])) for p in _eigen_panels(data)]
    if all(v is None for _, v in panels):
        raise MissingData("certificate_data.npz has none of the per-point eigenvalue arrays")
    fig = Figure(figsize=(11, 6.2), dpi=_DPI, layout="constrained")
    for ax, ((key, title, bound, side), raw) in zip(fig.subplots(2, 3).ravel(), panels):
        ax.set_title(title, fontsize=10)
        values = None if raw is None else np.asarray(raw, dtype=float).ravel()
        values = None if values is None else values[np.isfinite(values)]
        if values is None or values.size == 0:
            ax.text(0.5, 0.5, f"`{key}` not recorded", ha="center", va="center",
                    transform=ax.transAxes)
            ax.set_axis_off()
            continue
        refs = () if bound is None else (float(bound),)
        scale, linthresh = value_scale(values, refs)
        bins = histogram_bins(np.concatenate([values, refs]), scale, linthresh)
        kind = classify_against_bound(values, bound, side)
        ax.hist([values[kind == k] for k in range(3)], bins=bins, stacked=True, log=True,
                color=[_OK, _WARN, _BAD], label=["holds", "at the bound (rounding)", "fails"])
        if bound is not None:
            ax.axvline(bound, color=_BAD, linestyle="--", linewidth=1.2)
        apply_scale(ax, scale, linthresh, bins)
        ax.set_ylabel("points (log)")
        ax.tick_params(labelsize=8)
    return fig


def _distribution_panel(ax: Any, values: np.ndarray, quantiles: Mapping[str, Any] | None,
                        label: str) -> None:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        ax.text(0.5, 0.5, f"no finite {label}", ha="center", va="center", transform=ax.transAxes)
        return
    scale, _ = value_scale(finite, ()) if (finite > 0).all() else ("linear", None)
    bins = histogram_bins(finite, scale, None)
    ax.hist(finite, bins=bins, color=_OK, log=True)
    apply_scale(ax, scale, None, bins)
    for (key, name), style in zip((("q50", "median"), ("q90", "90 %"), ("q99", "99 %"),
                                   ("q999", "99.9 %")), (":", "-.", "--", (0, (1, 4)))):
        q = None if quantiles is None else quantiles.get(key)
        if q is not None:
            ax.axvline(q, color="#444444", linestyle=style, linewidth=1.1, label=name)
    worst = int(np.nanargmax(values))
    ax.axvline(values[worst], color=_BAD, linewidth=1.6, label=f"worst point #{worst}")
    ax.plot([values[worst]], [1], marker="v", color=_BAD, markersize=9, clip_on=False)
    ax.set_xlabel(label)
    ax.set_ylabel("points (log)")
    ax.set_ylim(top=ax.get_ylim()[1] * 8)  # head room for the legend above the bars
    ax.legend(fontsize=8, loc="upper left", ncols=3)


def gain_distributions(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Figure:
    mu0, alpha0 = require_array(arrays, "mu0"), require_array(arrays, "alpha0")
    fig = Figure(figsize=(11, 3.8), dpi=_DPI, layout="constrained")
    ax_mu, ax_alpha = fig.subplots(1, 2)
    _distribution_panel(ax_mu, np.asarray(mu0, float), lookup(data, "points", "mu0_quantiles"),
                        "μ0(x)  (NaN where Ccm fails: omitted)")
    _distribution_panel(ax_alpha, np.asarray(alpha0, float),
                        lookup(data, "points", "alpha0_quantiles"), "α0(x)")
    ax_mu.set_title("μ0 over the points: U0 = max decides μ*", fontsize=10)
    ax_alpha.set_title("α0 over the points: A0 = max decides α*", fontsize=10)
    return fig


def alpha_of_lambda(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Figure:
    lam = np.asarray(require_array(arrays, "lambda_grid"), float)
    alpha = np.asarray(require_array(arrays, "alpha_of_lambda"), float)
    if lam.shape != alpha.shape:
        raise MissingData(f"lambda_grid {lam.shape} and alpha_of_lambda {alpha.shape} differ")
    ok = np.isfinite(alpha)
    fig = Figure(figsize=(8, 3.8), dpi=_DPI, layout="constrained")
    ax = fig.subplots()
    ax.plot(lam[ok], alpha[ok], "o-", color=_OK, label="α*(λ), closed form")
    if (~ok).any():
        ax.plot(lam[~ok], np.full((~ok).sum(), np.nanmin(alpha) if ok.any() else 0.0), "x",
                color=_BAD, markersize=9, label="Ccm < 0 fails at some point")
    lam_star, alpha_star = lookup(data, "gain", "lambda"), lookup(data, "gain", "alpha_star")
    if lam_star is not None and alpha_star is not None:
        ax.plot([lam_star], [alpha_star], "*", color="#1a1a1a", markersize=15, label="λ*, α*")
    lam_trained = lookup(data, "gain", "lambda_trained")
    if lam_trained is not None:
        ax.axvline(lam_trained, color="#888888", linestyle=":", label="trained λ")
    if value_scale(lam, ())[0] == "log":  # positive and spanning more than two decades
        ax.set_xscale("log")
    if ok.any() and value_scale(alpha[ok], ())[0] == "log":
        ax.set_yscale("log")
    ax.set_xlabel("λ")
    ax.set_ylabel("α*")
    ax.legend(fontsize=8)
    return fig


def grid_coverage(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Figure:
    centres, half = require_array(arrays, "grid_centres", 2), require_array(arrays, "grid_half", 2)
    status = np.asarray(require_array(arrays, "grid_status"), dtype=np.int64)
    if centres.shape != half.shape or centres.shape[0] != status.size:
        raise MissingData(f"grid arrays disagree: {centres.shape}, {half.shape}, {status.shape}")
    dim = centres.shape[1]
    names = [str(s) for s in arrays.get("grid_names", [f"ξ{i}" for i in range(dim)])]
    box = lookup(data, "c1_grid", "box") or {}
    low = np.asarray(box.get("low") or (centres - half).min(0), float)
    high = np.asarray(box.get("high") or (centres + half).max(0), float)
    unread = set(box.get("unread") or [])  # every cell spans these: nothing to resolve there
    read = [k for k in range(dim) if names[k] not in unread]
    pairs = list(itertools.combinations(read if len(read) >= 2 else range(dim), 2))
    ncols = 5 if len(pairs) > 6 else max(len(pairs), 1)
    nrows = -(-len(pairs) // ncols)
    fig = Figure(figsize=(2.5 * ncols + 1.0, 2.45 * nrows + 0.6), dpi=_DPI, layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    shares = LinearSegmentedColormap.from_list("share", [_WARN, _STATUS_COLOURS[0]]).with_extremes(
        bad="#ffffff")
    for ax, (i, j) in zip(axes, pairs):
        extent = (low[i], high[i], low[j], high[j])
        rest = [k for k in range(dim) if k not in (i, j)]
        weight = np.prod(2 * half[:, rest], axis=1)
        share, counter = coverage_image((centres - half)[:, [i, j]], (centres + half)[:, [i, j]],
                                        weight, status, extent)
        image = ax.imshow(share, cmap=shares, vmin=0, vmax=1, origin="lower", extent=extent,
                          aspect="auto", interpolation="nearest")
        ax.imshow(np.where(counter, 1.0, np.nan), cmap=ListedColormap([_BAD]), origin="lower",
                  extent=extent, aspect="auto", interpolation="nearest")
        ax.set_xlabel(names[i], fontsize=9, labelpad=1)
        ax.set_ylabel(names[j], fontsize=9, labelpad=1)
        ax.tick_params(labelsize=7)
    for ax in axes[len(pairs):]:
        ax.set_axis_off()
    fig.colorbar(image, ax=axes.tolist(), shrink=0.6, label="certified share of the volume above")
    fig.legend(handles=[Patch(color=_BAD, label="counterexample cell above")],
               loc="outside upper center", fontsize=9)
    return fig


FigureBuilder = Callable[[Mapping[str, Any], Mapping[str, np.ndarray]], Figure]
FIGURE_SPECS: tuple[tuple[str, str, str, FigureBuilder], ...] = (
    ("eigenvalues", "Worst eigenvalue per point and condition",
     "Histograms over the sampled points; the red dashed line is the bound each condition must "
     "respect; failing points are red, amber ones lie past the bound by float64 rounding only "
     "(1e-9 relative: active constraints at the optimum).", eigenvalue_histograms),
    ("gain_distribution", "Distribution of μ0 and α0",
     "The worst point (red) sets the gain; grey lines are the quantiles from certificate.json.",
     gain_distributions),
    ("alpha_of_lambda", "α*(λ)", "Tightened gain at each rate tried; the star is the rate used.",
     alpha_of_lambda),
    ("grid_coverage", "Gridding coverage of C1",
     "2-D projections over pairs of the grid coordinates that C1 reads (unread ones are not "
     "split: every cell spans them): colour is the certified share of the cell volume above "
     "each pixel (green all certified, amber none), leaving out cells proved to hold no state "
     "of the domain (white where only those lie); red marks pixels with a counterexample "
     "cell above them.", grid_coverage),
    ("tube", "Tracking tube",
     "sqrt(α*² w̄² + β e^(−2λt)) for the benchmark initial condition.", tube),
    ("simulation", "Simulated output deviations",
     "‖z − z*‖ of each case against the tube; the strip marks when a trajectory leaves the "
     "certified domain.", simulation),
)


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=_DPI, metadata={"Software": None})
    return buffer.getvalue()


def make_figures(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray] | None,
                 missing_reason: str = "certificate_data.npz not found") -> list[ReportFigure]:
    """Every figure of `FIGURE_SPECS`, in order, as PNG bytes or a note (`arrays` None: all
    notes, `missing_reason`). Errors other than `MissingData` propagate."""
    out = []
    for name, title, caption, builder in FIGURE_SPECS:
        if name == "tube":
            title, caption = tube_title(data), caption + " " + tube_basis(data)
        if arrays is None:
            out.append(ReportFigure(name, title, caption, None, missing_reason))
            continue
        try:
            png = _png(builder(data, arrays))
        except MissingData as exc:
            out.append(ReportFigure(name, title, caption, None, str(exc)))
        else:
            out.append(ReportFigure(name, title, caption, png, None))
    return out

"""Figures of the case study (matplotlib, Agg backend), each written as PNG and SVG atomically.

`trajectories` (3-D paths of every case and the reference), `deviation` (`||z - z*||` per case
against the tube radius `alpha* wbar` and, with beta, the time-varying bound), `ude_error` (the
UDE's force-estimate error per axis), `domain` (a strip per case: where the run is outside the
certified domain). Renderers only draw the result; nothing is computed here.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rccm_verify.io.atomic import atomic_path  # noqa: E402

__all__ = ["FIGURES", "write_figures"]

FIGURES = ("trajectories", "deviation", "ude_error", "domain")
_COLORS = {"rccm": "tab:blue", "rccm_ude": "tab:green", "geometric": "tab:orange", "ccm": "tab:red"}
_LABELS = {"rccm": "RCCM", "rccm_ude": "RCCM + UDE", "geometric": "geometric", "ccm": "CCM"}


def _save(fig: plt.Figure, out_dir: Path, name: str) -> list[Path]:
    paths = []
    for fmt in ("png", "svg"):
        target = out_dir / f"{name}.{fmt}"
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format=fmt, dpi=150, bbox_inches="tight")
        paths.append(target)
    plt.close(fig)
    return paths


def _trajectories(result) -> plt.Figure:
    fig = plt.figure(figsize=(7.0, 5.5))
    ax = fig.add_subplot(111, projection="3d")
    ref = next(iter(result.cases.values())).x_star[0].cpu().numpy()
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.0, label="reference")
    for name, run in result.cases.items():
        p = run.x[0].cpu().numpy()
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=_COLORS.get(name), lw=1.2,
                label=_LABELS.get(name, name))
    ax.scatter(*result.x0[0:3], color="k", s=12)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    return fig


def _deviation(result) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    for name, run in result.cases.items():
        ax.plot(result.t, run.z_err_norm[0].cpu().numpy(), color=_COLORS.get(name),
                lw=1.2, label=_LABELS.get(name, name))
    ax.axhline(result.radius, color="k", ls="--", lw=1.0,
               label=f"alpha* wbar = {result.radius:.3f} ({result.alpha_source})")
    if result.bound is not None:
        ax.plot(result.t, result.bound, color="k", ls=":", lw=1.0,
                label=f"bound, beta = {result.beta:.3g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||z - z*||")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _ude_error(result) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(7.5, 3.5))
    run = result.cases.get("rccm_ude")
    if run is None or run.f_err is None:
        ax.text(0.5, 0.5, "no UDE run", ha="center", va="center", transform=ax.transAxes)
    else:
        err = run.f_err[0].cpu().numpy()
        for axis, color in zip(range(3), ("tab:blue", "tab:orange", "tab:green")):
            ax.plot(result.t, err[:, axis], color=color, lw=1.2, label="xyz"[axis])
        ax.legend(fontsize=8)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("f_hat - f_d [N]")
    ax.grid(alpha=0.3)
    return fig


def _intervals(t: np.ndarray, mask: np.ndarray, dt: float) -> list[tuple[float, float]]:
    """Runs of consecutive True samples as `(start, width)`, each sample covering `dt`."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(float(t[a]), float((b - a) * dt)) for a, b in zip(starts, stops)]


def _domain(result) -> plt.Figure:
    names = list(result.cases)
    fig, ax = plt.subplots(figsize=(7.5, 0.5 + 0.45 * len(names)))
    dt = result.t[1] - result.t[0] if result.t.size > 1 else 1.0
    for row, name in enumerate(names):
        flags = result.cases[name].in_domain
        if flags is None:
            continue
        ax.broken_barh(_intervals(result.t, ~flags[0].cpu().numpy(), dt), (row - 0.35, 0.7),
                       color="tab:red", lw=0)
    ax.set_yticks(range(len(names)), [_LABELS.get(n, n) for n in names])
    ax.set_xlim(result.t[0], result.t[-1] + dt)
    ax.set_ylim(-0.6, len(names) - 0.4)
    ax.set_xlabel("t [s]  (red: outside the certified domain)")
    return fig


def write_figures(result, out_dir: str | Path) -> list[Path]:
    """Draw every figure of `FIGURES` for a `CaseStudyResult`; returns the written paths."""
    out = Path(out_dir)
    drawers = {"trajectories": _trajectories, "deviation": _deviation,
               "ude_error": _ude_error, "domain": _domain}
    paths: list[Path] = []
    for name in FIGURES:
        paths += _save(drawers[name](result), out, name)
    return paths

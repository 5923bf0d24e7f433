"""The report's figures of trajectories: the tracking tube of the benchmark start and the
simulated output deviations against it, with the wording that says whether the tube is
certified (only under a worst-case verdict) and what it rests on.
Builders take `(data, arrays)` and return a `Figure` or raise `MissingData`, as in
`certify.report.figures`."""

from __future__ import annotations

import itertools
from typing import Any, Mapping

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from certify.report.plot_helpers import MissingData, floor_at_zero, lookup, require_array

__all__ = ["tube", "simulation", "tube_title", "tube_basis"]

_DPI = 100
_OK, _BAD = "#4878a8", "#cf222e"


def tube(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Figure:
    """The bound on `||z - z*||` over time (`tube_t`, `tube_bound (T,)`) with its asymptotic
    radius."""
    t = np.asarray(require_array(arrays, "tube_t"), float)
    bound = np.asarray(require_array(arrays, "tube_bound"))
    if t.shape != bound.shape:
        raise MissingData(f"tube_t {t.shape} and tube_bound {bound.shape} differ")
    fig = Figure(figsize=(8, 3.6), dpi=_DPI, layout="constrained")
    ax = fig.subplots()
    ax.plot(t, bound, color=_OK, label="bound on ‖z − z*‖ (benchmark initial condition)")
    radius = lookup(data, "tube", "asymptotic_radius")
    if radius is not None:
        ax.axhline(radius, color=_BAD, linestyle="--", label="asymptotic radius α*·w̄")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("‖z − z*‖ bound")
    floor_at_zero(ax)
    ax.legend(fontsize=8)
    return fig


def _domain_flags(arrays: Mapping[str, np.ndarray], case: str, length: int) -> np.ndarray:
    """`(T,)` 0 inside the certified domain, 1 outside, 2 not recorded."""
    flags = arrays.get(f"sim_{case}_in_domain")
    if flags is None:
        return np.full(length, 2)
    if np.shape(flags) != (length,):
        raise MissingData(f"sim_{case}_in_domain has shape {np.shape(flags)}, expected ({length},)")
    return (~np.asarray(flags, bool)).astype(int)


def simulation(data: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Figure:
    """Each simulated case's `||z - z*||` (`sim_<case>_dev (T,)`) against the tube, with a strip
    marking when it leaves the domain."""
    cases = list((lookup(data, "simulation", "cases") or {}).keys())
    if not cases:
        raise MissingData("no simulation in this certificate (run `certify run --simulate`)")
    t = np.asarray(require_array(arrays, "sim_t"), float)
    devs = [np.asarray(require_array(arrays, f"sim_{c}_dev"), float) for c in cases]
    if any(d.shape != t.shape for d in devs):
        raise MissingData("simulated deviations do not match sim_t in length")
    flags = np.stack([_domain_flags(arrays, c, t.size) for c in cases])
    fig = Figure(figsize=(10, 5.4), dpi=_DPI, layout="constrained")
    ax, strip = fig.subplots(2, 1, sharex=True, height_ratios=(3.2, 1))
    colours = itertools.cycle(("#0969da", "#8250df", "#1a7f37", "#bc4c00", "#6e7781"))
    for case, dev, colour in zip(cases, devs, colours):  # no red: red is the tube
        ax.plot(t, dev, linewidth=1.2, label=case, color=colour)
    radius = arrays.get("sim_radius", lookup(data, "tube", "asymptotic_radius"))
    if radius is not None:
        ax.axhline(float(radius), color=_BAD, linestyle="--", label="tube radius α*·w̄")
    bound_t, bound = ("sim_t", "sim_bound") if "sim_bound" in arrays else ("tube_t", "tube_bound")
    if bound_t in arrays and np.shape(arrays[bound_t]) == np.shape(arrays.get(bound)):
        ax.plot(arrays[bound_t], arrays[bound], color=_BAD, linewidth=0.9, alpha=0.6,
                label="bound with β (benchmark start)")
    ax.set_ylabel("‖z − z*‖")
    floor_at_zero(ax)
    ax.legend(fontsize=8, ncols=2)
    strip.imshow(flags, aspect="auto", origin="upper", vmin=0, vmax=2,
                 cmap=ListedColormap(["#dafbe1", _BAD, "#d0d7de"]), interpolation="nearest",
                 extent=(t[0], t[-1], len(cases) - 0.5, -0.5))
    strip.set_yticks(range(len(cases)), cases, fontsize=8)
    strip.set_xlabel("t [s]   (red: outside the certified domain; grey: not recorded)")
    return fig


def tube_title(data: Mapping[str, Any]) -> str:
    """"Certified tube" only under a worst-case verdict (`CERTIFIED`); else "Tracking tube"."""
    return "Certified tube" if data.get("verdict") == "CERTIFIED" else "Tracking tube"


def tube_basis(data: Mapping[str, Any]) -> str:
    """What the tube rests on, for its caption."""
    if data.get("verdict") == "CERTIFIED":
        return "It holds for every trajectory that stays in the domain (worst case over cells)."
    return ("It rests on the conditions holding along the trajectory, which this certificate "
            "checks at samples, box vertices and by search, not over every state of the domain: "
            "it is not a worst-case guarantee.")

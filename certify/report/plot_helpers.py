"""Axis, bin and raster helpers shared by the certificate figures (`certify.report.figures`).

Data access raises `MissingData` with a one-line reason (the report shows it instead of the
figure). Value axes: `value_scale` picks linear, log or symlog (values spanning more than two
decades), `histogram_bins` spaces bin edges evenly on that scale and `apply_scale` sets the axis
with sparse symlog ticks. `coverage_image` rasterizes grid cells projected onto two coordinates
(2-D difference arrays, exact per-pixel sums of cell volumes).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from matplotlib.scale import SymmetricalLogTransform
from matplotlib.ticker import NullLocator

__all__ = ["MissingData", "require_array", "lookup", "value_scale", "symlog_ticks",
           "histogram_bins", "apply_scale", "floor_at_zero", "coverage_image"]


class MissingData(Exception):
    """The data a figure needs is absent or malformed; the message says what (one line)."""


def require_array(arrays: Mapping[str, np.ndarray], key: str, ndim: int = 1) -> np.ndarray:
    """`arrays[key]` as an array with `ndim` non-empty axes, else `MissingData`."""
    if key not in arrays:
        raise MissingData(f"certificate_data.npz has no `{key}`")
    value = np.asarray(arrays[key])
    if value.ndim != ndim or value.size == 0:
        raise MissingData(f"`{key}` has shape {value.shape}, expected {ndim} non-empty axes")
    return value


def lookup(data: Mapping[str, Any], *keys: str) -> Any:
    """`data[k1][k2]...`, or None where a level is missing or null."""
    for key in keys:
        if not isinstance(data, Mapping) or data.get(key) is None:
            return None
        data = data[key]
    return data


def value_scale(values: np.ndarray, refs: tuple[float, ...]) -> tuple[str, float | None]:
    """Value-axis scale: `("log", None)`, `("symlog", linthresh)` or `("linear", None)`."""
    v = np.concatenate([values, np.asarray(refs, dtype=float)])
    mags = np.abs(v[v != 0])
    if mags.size == 0 or mags.max() <= 100 * mags.min():
        return "linear", None
    if (v > 0).all():
        return "log", None
    small = float(np.quantile(np.abs(values[values != 0]), 0.02))
    return "symlog", float(10.0 ** np.floor(np.log10(small)))


def symlog_ticks(lo: float, hi: float, linthresh: float) -> list[float]:
    """0 and at most 4 decades per sign beyond `linthresh` (ticks at +-linthresh would crowd 0)."""
    first = int(np.floor(np.log10(linthresh))) + 1
    ticks = [0.0]
    for sign, end in ((1.0, hi), (-1.0, -lo)):
        if end > linthresh:
            ks = np.arange(first, int(np.ceil(np.log10(end))) + 1)
            step = -(-ks.size // 4)
            ticks += [sign * 10.0 ** k for k in ks[::-1][::step]]
    return sorted(ticks)


def histogram_bins(values: np.ndarray, scale: str, linthresh: float | None, n: int = 40):
    """`n + 1` increasing bin edges covering `values (N,)`, evenly spaced on the given scale."""
    lo, hi = float(values.min()), float(values.max())
    if lo == hi:
        lo, hi = lo - 0.5 * max(abs(lo), 1e-12), hi + 0.5 * max(abs(hi), 1e-12)
    if scale == "log":
        edges = np.geomspace(lo, hi, n + 1)
    elif scale == "symlog":
        forward = SymmetricalLogTransform(10, linthresh, 1.0)
        a, b = forward.transform_non_affine(np.array([lo, hi]))
        edges = forward.inverted().transform_non_affine(np.linspace(a, b, n + 1))
    else:
        edges = np.linspace(lo, hi, n + 1)
    edges[0], edges[-1] = lo, hi  # the round trip may move the ends and drop the extremes
    return edges


def apply_scale(ax: Any, scale: str, linthresh: float | None, bins: np.ndarray) -> None:
    """Set the x axis of `ax` to `scale` (from `value_scale`); symlog ticks per `symlog_ticks`."""
    if scale == "symlog":
        ax.set_xscale("symlog", linthresh=linthresh, linscale=1.0)
        limits = ax.get_xlim()  # set_xticks would widen the view to every tick
        ax.set_xticks(symlog_ticks(bins[0], bins[-1], linthresh))
        ax.set_xlim(limits)
        ax.xaxis.set_minor_locator(NullLocator())
    elif scale == "log":
        ax.set_xscale("log")


def floor_at_zero(ax: Any) -> None:
    """y from 0 to 8 % above the highest drawn point (`set_ylim(bottom=0)` alone clips it)."""
    tops = [np.nanmax(line.get_ydata()) for line in ax.get_lines() if np.size(line.get_ydata())]
    top = max([t for t in tops if np.isfinite(t)], default=1.0)
    ax.set_ylim(0.0, 1.08 * top if top > 0 else 1.0)


def _pixel_ranges(lo: np.ndarray, hi: np.ndarray, extent: tuple[float, float, float, float],
                  shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Half-open pixel index ranges `[start, stop)` (each `(C, 2)`, column then row) of the
    pixels that rectangles `[lo, hi]` overlap with positive area; at least one pixel each."""
    rows, cols = shape
    origin = np.array([extent[0], extent[2]])
    step = np.array([(extent[1] - extent[0]) / cols, (extent[3] - extent[2]) / rows])
    start = np.floor((lo - origin) / step + 1e-9).astype(np.int64)  # 1e-9: edges on pixel lines
    stop = np.maximum(np.ceil((hi - origin) / step - 1e-9).astype(np.int64), start + 1)
    limit = np.array([cols, rows])
    return np.clip(start, 0, limit), np.clip(stop, 0, limit)


def _paint(start: np.ndarray, stop: np.ndarray, weight: np.ndarray,
           shape: tuple[int, int]) -> np.ndarray:
    """`(H, W)` sum of `weight (C,)` over the rectangles of pixels (2-D difference array)."""
    diff = np.zeros((shape[0] + 1, shape[1] + 1))
    (c0, r0), (c1, r1) = start.T, stop.T
    for r, c, sign in ((r0, c0, 1.0), (r0, c1, -1.0), (r1, c0, -1.0), (r1, c1, 1.0)):
        np.add.at(diff, (r, c), sign * weight)
    return diff.cumsum(0).cumsum(1)[: shape[0], : shape[1]]


def coverage_image(lo: np.ndarray, hi: np.ndarray, weight: np.ndarray, status: np.ndarray,
                   extent: tuple[float, float, float, float],
                   shape: tuple[int, int] = (96, 96)) -> tuple[np.ndarray, np.ndarray]:
    """Projection of cells onto two coordinates. `lo, hi (C, 2)`: the cells' corners in them
    (x, y); `weight (C,)`: each cell's volume in the other coordinates; `status (C,)`
    `CellStatus` values (0 certified, 1 uncertified, 2 counterexample, 3 outside the domain's
    states). Cells outside the domain's states are left out: `certified (H, W)` is the
    certified share of the other cells' volume above each pixel (NaN where none lies), and
    `counterexample (H, W) bool`: a counterexample cell lies above it. Row 0 is `y0` of
    `extent = (x0, x1, y0, y1)`."""
    needed = status != 3
    lo, hi, weight, status = lo[needed], hi[needed], weight[needed], status[needed]
    start, stop = _pixel_ranges(lo, hi, extent, shape)
    total = _paint(start, stop, weight, shape)
    ok = status == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        certified = np.clip(_paint(start[ok], stop[ok], weight[ok], shape) / total, 0.0, 1.0)
    certified[~(total > 1e-12 * max(float(weight.max(initial=0.0)), 1e-300))] = np.nan
    bad = status == 2
    counter = _paint(start[bad], stop[bad], np.ones(int(bad.sum())), shape) > 0.5
    return certified, counter

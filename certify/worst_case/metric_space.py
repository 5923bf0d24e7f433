"""The box of the state coordinates the metric reads, and its maps to the chart box.

`W` depends on a chart point `theta (d,)` only through `t_k = clip(theta[ref_k] +
theta[err_k])`, `k < r` (`plants.metric_coordinates`), and over the chart box `t` ranges over
exactly the box `T = [clip(lo_ref + lo_err), clip(hi_ref + hi_err)] (r,)` (each sum rounded
outward, so that the float box holds the exact one). A bound over `T` therefore holds on the
whole chart box, and `certify.worst_case.metric_cells` searches `T`: `r` dimensions (2 for the
pvtol metric, which reads `v_x` and `phi`) instead of the `2 r` chart coordinates that form
them. `MetricSpace` maps a cell of `T` to the chart cell `theta[ref_k] in [a_k, b_k]`,
`theta[err_k] = 0` (the same `t`, which is all `W` sees, whether or not that cell lies in the
domain), a point of `T` to a chart point of the chart box with the same `t` (the plain
evaluator's points), and a cell of `T` to its volume: the fraction of the chart box whose `t`
lies in it, per coordinate from the distribution of the sum of two independent uniforms (in
closed form; the clip puts the mass beyond the clip's ends on the box's ends), times over the
coordinates (they are independent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from certify.worst_case.enclosure import MetricCoordinates
from certify.worst_case.model import CellModel
from certify.worst_case.plants import metric_coordinates

__all__ = ["MetricSpace"]

_DT = torch.float64
_TINY = 1e-300


@dataclass(frozen=True)
class MetricSpace:
    """`T = [lower, upper] (r,)` of the coordinates `coords`, the chart box's centre `(d,)`
    (where a chart point puts the coordinates `W` does not read) and the boxes of the chart
    coordinates that form `t`: `ref_lo, ref_hi, err_lo, err_hi (r,)`."""

    coords: MetricCoordinates
    lower: Tensor
    upper: Tensor
    centre: Tensor
    ref_lo: Tensor
    ref_hi: Tensor
    err_lo: Tensor
    err_hi: Tensor

    @staticmethod
    def of(model: CellModel) -> MetricSpace:
        """The space of `model`'s metric coordinates (module docstring)."""
        co = metric_coordinates(model)
        ref, err = list(co.ref), list(co.err)
        low, high = torch.tensor(co.low, dtype=_DT), torch.tensor(co.high, dtype=_DT)
        lo, hi = model.lower.to(_DT), model.upper.to(_DT)
        down = torch.nextafter(lo[ref] + lo[err], torch.full_like(low, -math.inf))
        up = torch.nextafter(hi[ref] + hi[err], torch.full_like(high, math.inf))
        return MetricSpace(co, torch.clamp(down, low, high), torch.clamp(up, low, high),
                           0.5 * (lo + hi), lo[ref], hi[ref], lo[err], hi[err])

    @property
    def names(self) -> tuple[str, ...]:
        """`(r,)` names of the coordinates."""
        return self.coords.names

    def chart_cells(self, lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
        """Chart cells `(B, d)` whose `t` ranges over the cells `[lo, hi] (B, r)` of `T`."""
        c_lo = self.centre.expand(lo.shape[0], -1).clone()
        c_hi = c_lo.clone()
        ref, err = list(self.coords.ref), list(self.coords.err)
        c_lo[:, ref], c_hi[:, ref] = lo, hi
        c_lo[:, err], c_hi[:, err] = 0.0, 0.0
        return c_lo, c_hi

    def chart_points(self, t: Tensor) -> Tensor:
        """Chart points `(N, d)` of the chart box with `clip(ref + err) = t` (to rounding) at
        points `t (N, r)` of `T`: `ref` nearest `t - mid(err)`, then `err = t - ref`."""
        mid = 0.5 * (self.err_lo + self.err_hi)
        ref = torch.minimum(torch.maximum(t - mid, self.ref_lo), self.ref_hi)
        err = torch.minimum(torch.maximum(t - ref, self.err_lo), self.err_hi)
        theta = self.centre.expand(t.shape[0], -1).clone()
        theta[:, list(self.coords.ref)], theta[:, list(self.coords.err)] = ref, err
        return theta

    def _below(self, t: Tensor) -> Tensor:
        """`(B, r)`: the fraction of each coordinate pair's box with `ref + err <= t`."""
        R, L = self.ref_hi - self.ref_lo, self.err_hi - self.err_lo
        u0, u1 = t - self.err_lo - self.ref_lo, t - self.err_lo - self.ref_hi

        def area(u: Tensor) -> Tensor:  # integral of clamp(v, 0, L) dv from 0 to u
            u = u.clamp_min(0.0)
            return torch.where(u <= L, 0.5 * u * u, L * (u - 0.5 * L))

        both = (area(u0) - area(u1)) / (R * L).clamp_min(_TINY)
        only_ref = torch.minimum(u0.clamp_min(0.0), R) / R.clamp_min(_TINY)
        only_err = torch.minimum(u0.clamp_min(0.0), L) / L.clamp_min(_TINY)
        point = (u0 >= 0).to(_DT)
        return torch.where((R > 0) & (L > 0), both,
                           torch.where(R > 0, only_ref, torch.where(L > 0, only_err, point)))

    def volume(self, lo: Tensor, hi: Tensor) -> Tensor:
        """`(B,)`: the fraction of the chart box whose `t` lies in the cells `[lo, hi] (B, r)`
        (a cell at an end of `T` takes the clip's mass there)."""
        top = torch.where(hi >= self.upper, torch.ones_like(hi), self._below(hi))
        bottom = torch.where(lo <= self.lower, torch.zeros_like(lo), self._below(lo))
        return (top - bottom).clamp_min(0.0).prod(dim=1)

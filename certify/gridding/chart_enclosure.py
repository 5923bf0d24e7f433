"""Rigorous enclosures of the states of whole cells of chart coordinates, for any plant.

`enclose_states(structure, lower, upper)` takes `K` cells `[lower, upper] (K, d)` of the
coordinates of a chart whose map a `rccm_verify.systems.chart_structure.ChartStructure`
declares, and returns boxes `x_lo <= x <= x_hi`, `xs_lo <= x* <= xs_hi` `(K, n)` holding the
exact (real) states of every point of each cell. Every bound accounts for float64 rounding:
- Euclidean parts: `x* = theta[ref]` is read off exactly; the sum `theta[ref] + theta[err]` is
  rounded outward by its exact error (TwoSum, Knuth TAOCP vol. 2, 4.2.2; Ogita, Rump, Oishi,
  SIAM J. Sci. Comput. 26, 2005), so an exact sum costs no width; clipping is monotone.
- SO(3) parts: `R*` and `R* R_err` in the interval arithmetic of `certify.gridding.interval`
  (its `rotation_from_euler` and `matmul`), once in first-order form over the part's own cell
  symbols (first-order dependencies between the two rotations cancel) and once as plain
  intervals; each entry keeps the tighter of the two (both are enclosures).
- SO(2) parts: `cos` and `sin` of the (outward-rounded, clipped) angle interval, by
  `certify.gridding.interval`'s range enclosures (the exact range, padded by torch's error).
The enclosures are of the exact map; torch's float evaluation of the chart map lies within its
own rounding of it (a few ulps), which the padding of every interval operation covers.
"""

from __future__ import annotations

import torch
from torch import Tensor

from certify.gridding import interval as iv
from rccm_verify.errors import InputError
from rccm_verify.systems.chart_structure import ChartPart, ChartStructure, EuclideanPart

__all__ = ["enclose_states"]

_DT = torch.float64
Bounds = tuple[Tensor, Tensor]


def _two_sum_error(a: Tensor, b: Tensor, s: Tensor) -> Tensor:
    """The exact error `(a + b) - s` of `s = fl(a + b)` (TwoSum; exact without overflow)."""
    bb = s - a
    return (a - (s - bb)) + (b - bb)


def _sum_bounds(lo_a: Tensor, lo_b: Tensor, hi_a: Tensor, hi_b: Tensor) -> Bounds:
    """Floats `lo <= lo_a + lo_b` and `hi >= hi_a + hi_b` (the exact sums), tight."""
    lo, hi = lo_a + lo_b, hi_a + hi_b
    lo = torch.where(_two_sum_error(lo_a, lo_b, lo) < 0.0,
                     torch.nextafter(lo, torch.full_like(lo, -torch.inf)), lo)
    hi = torch.where(_two_sum_error(hi_a, hi_b, hi) > 0.0,
                     torch.nextafter(hi, torch.full_like(hi, torch.inf)), hi)
    return lo, hi


def _tracked(part: ChartPart, lower: Tensor, upper: Tensor) -> Bounds:
    """Bounds `(K, k)` of `clip(theta[ref] + theta[err])` over the cells."""
    ref, err = list(part.ref), list(part.err)
    lo, hi = _sum_bounds(lower[:, ref], lower[:, err], upper[:, ref], upper[:, err])
    if part.clip is not None:
        low, high = (torch.tensor(side, dtype=_DT, device=lower.device) for side in part.clip)
        lo, hi = lo.clamp(low, high), hi.clamp(low, high)
    return lo, hi


def _euclidean(part: EuclideanPart, lower: Tensor, upper: Tensor) -> tuple[Bounds, Bounds]:
    ref = list(part.ref)
    star = (lower[:, ref], upper[:, ref])
    return (star if part.err is None else _tracked(part, lower, upper)), star


def _bounds(value: iv.Value, k: int) -> Bounds:
    """`(lower, upper) (K, k)` of an interval `(K, ...)`."""
    if not isinstance(value, iv.Interval):
        value = iv.Interval.point(value)
    return value.lower().reshape(-1, k), value.upper().reshape(-1, k)


def _tighter(a: Bounds, b: Bounds) -> Bounds:
    """Intersection of two enclosures of the same set."""
    return torch.maximum(a[0], b[0]), torch.minimum(a[1], b[1])


def _so3_forms(cell: iv.Interval, err: bool) -> tuple[Bounds, Bounds]:
    """Bounds of `R = R* R_err` and `R*` `(K, 9)` with `rpy = cell[:, :3]`, `cell[:, 3:]`."""
    r_star = iv.rotation_from_euler(cell[:, 0:3])
    rot = iv.matmul(r_star, iv.rotation_from_euler(cell[:, 3:6])) if err else r_star
    return _bounds(rot, 9), _bounds(r_star, 9)


def _so3(part: ChartPart, lower: Tensor, upper: Tensor) -> tuple[Bounds, Bounds]:
    cols = list(part.coordinates())
    box = iv.Interval.from_bounds(lower[:, cols], upper[:, cols])
    first_order = _so3_forms(iv.Interval.cell(box.mid, box.rad), part.err is not None)
    plain = _so3_forms(box, part.err is not None)
    return _tighter(first_order[0], plain[0]), _tighter(first_order[1], plain[1])


def _so2_entries(lo: Tensor, hi: Tensor) -> Bounds:
    """Bounds `(K, 4)` of `vec(exp(a)) = (cos a, -sin a, sin a, cos a)` over `a in [lo, hi]`."""
    angle = iv.Interval.from_bounds(lo, hi)
    (c_lo, c_hi), (s_lo, s_hi) = _bounds(iv.cos(angle), 1), _bounds(iv.sin(angle), 1)
    return torch.cat([c_lo, -s_hi, s_lo, c_lo], 1), torch.cat([c_hi, -s_lo, s_hi, c_hi], 1)


def _so2(part: ChartPart, lower: Tensor, upper: Tensor) -> tuple[Bounds, Bounds]:
    ref = list(part.ref)
    star = _so2_entries(lower[:, ref], upper[:, ref])
    if part.err is None:
        return star, star
    return _so2_entries(*_tracked(part, lower, upper)), star


def _check(structure: ChartStructure, lower: Tensor, upper: Tensor) -> None:
    if not isinstance(structure, ChartStructure):
        raise InputError(f"expected a ChartStructure, got {type(structure).__name__}")
    for name, t in (("lower", lower), ("upper", upper)):
        if not isinstance(t, Tensor) or t.dtype != _DT or t.ndim != 2:
            got = (tuple(t.shape), t.dtype) if isinstance(t, Tensor) else type(t).__name__
            raise InputError(f"cell {name} must be a float64 tensor (K, d), got {got}")
    if lower.shape != upper.shape or lower.shape[1] < structure.min_dim:
        raise InputError(f"cell bounds must share one shape (K, d >= {structure.min_dim}), "
                         f"got {tuple(lower.shape)} and {tuple(upper.shape)}")
    if not bool((torch.isfinite(lower) & torch.isfinite(upper)).all()):
        raise InputError("cell bounds must be finite")
    if not bool((lower <= upper).all()):
        raise InputError("cell bounds must satisfy lower <= upper")


def enclose_states(structure: ChartStructure, lower: Tensor, upper: Tensor
                   ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`(x_lo, x_hi, xs_lo, xs_hi) (K, n)`: floats bounding `x` and `x*` over each cell
    `[lower, upper] (K, d)` of chart coordinates (float64); `InputError` on bad cells."""
    _check(structure, lower, upper)
    k, n = lower.shape[0], structure.n
    out = [lower.new_empty(k, n) for _ in range(4)]
    if k == 0:
        return out[0], out[1], out[2], out[3]
    for part in structure.parts:
        if isinstance(part, EuclideanPart):
            (x_lo, x_hi), (s_lo, s_hi) = _euclidean(part, lower, upper)
        elif part.group == "SO3":
            (x_lo, x_hi), (s_lo, s_hi) = _so3(part, lower, upper)
        else:
            (x_lo, x_hi), (s_lo, s_hi) = _so2(part, lower, upper)
        cols = list(part.state)
        for t, value in zip(out, (x_lo, x_hi, s_lo, s_hi)):
            t[:, cols] = value
    return out[0], out[1], out[2], out[3]

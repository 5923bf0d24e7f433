"""Interval values and the rigorous arithmetic on them (float64, batched).

An `Interval(mid, rad, gen)` with `mid, rad (*S)` and `gen (K, *S)` or None stands for the set
`{mid + sum_k d_k gen[k] + e : d in [-1, 1]^K, |e| <= rad}`; with `gen=None` it is the
midpoint-radius interval `|y - mid| <= rad`. The `K` symbols are shared (the cell coordinates,
`Interval.cell(c, h)`: `xi = c + h * d`), so first-order dependencies cancel exactly and only
second-order terms go to `rad`. `lift` turns a value's remainder into fresh symbols appended
after the existing ones (exact: `|e_j| <= rad_j` is `e_j = d_j rad_j`), so later linear maps and
products keep its signs; values with fewer symbols are zero-padded when combined (a value does
not depend on symbols created after it). Every operation encloses the exact real result and
adds a bound on its own rounding error (`certify.gridding.interval.rounding`; products as in Rump, BIT 39, 1999).
The functions accept tensors or intervals, so one formula serves the point evaluation and the
enclosure. Products act on the last axes, torch broadcasting. Elementary functions live in
`certify.gridding.interval.elementary`; `certify.gridding.interval` gathers both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import torch
from torch import Tensor

from certify.gridding.interval.rounding import UNIT_ROUNDOFF as _U
from certify.gridding.interval.rounding import abs_sum_upper, eig_error_bound, gamma, round_up

__all__ = [
    "Interval", "Value", "add", "sub", "mul", "matmul", "linear", "transpose", "stack",
    "matrix_of", "norm2_upper", "max_deviation", "lift", "symbols",
]

_INF = math.inf


@dataclass(frozen=True)
class Interval:
    """`{mid + sum_k d_k gen[k] + e : |d_k| <= 1, |e| <= rad}`; float64, `gen (K, *mid.shape)`."""

    mid: Tensor
    rad: Tensor
    gen: Optional[Tensor] = None

    def __post_init__(self) -> None:
        parts = [self.mid, self.rad] + ([] if self.gen is None else [self.gen])
        if any(t.dtype != torch.float64 for t in parts):
            raise ValueError("Interval needs float64 tensors")
        if self.mid.shape != self.rad.shape or (
            self.gen is not None and self.gen.shape[1:] != self.mid.shape
        ):
            raise ValueError(f"Interval shapes disagree: {self.mid.shape}, {self.rad.shape}")

    @staticmethod
    def point(x: Tensor) -> "Interval":
        """The degenerate interval `[x, x]`."""
        return Interval(x, torch.zeros_like(x))

    @staticmethod
    def from_bounds(lo: Tensor, hi: Tensor) -> "Interval":
        """Midpoint-radius interval containing `[lo, hi]` (lo <= hi), no generators."""
        mid = 0.5 * (lo + hi)
        gap = torch.maximum(hi - mid, mid - lo)
        return Interval(mid, torch.nextafter(gap, torch.full_like(gap, _INF)).clamp_min(0.0))

    @staticmethod
    def cell(c: Tensor, h: Tensor) -> "Interval":
        """The box `c + h * d`, `d in [-1, 1]^K`, one generator per coordinate: `c, h (B, K)`."""
        return Interval(c, torch.zeros_like(c), torch.diag_embed(h).permute(2, 0, 1))

    @property
    def shape(self) -> torch.Size:
        """Shape of the enclosed values (of `mid`), without the generator axis."""
        return self.mid.shape

    def spread(self) -> Tensor:
        """Upper bound of `|sum_k d_k gen[k]|` over the cube (zeros without generators); cached."""
        cached = self.__dict__.get("_spread")
        if cached is None:
            cached = torch.zeros_like(self.mid) if self.gen is None else abs_sum_upper(self.gen)
            object.__setattr__(self, "_spread", cached)
        return cached

    def radius(self) -> Tensor:
        """Upper bound of `|y - mid|` over the members."""
        return self.rad if self.gen is None else round_up(self.spread() + self.rad, 2)

    def lower(self) -> Tensor:
        """A float that is <= every member."""
        low = self.mid - self.radius()
        return torch.nextafter(low, torch.full_like(low, -_INF))

    def upper(self) -> Tensor:
        """A float that is >= every member."""
        high = self.mid + self.radius()
        return torch.nextafter(high, torch.full_like(high, _INF))

    def contains(self, y: Tensor) -> Tensor:
        """Entrywise membership in the bounding box (bool, broadcast shape)."""
        return (y >= self.lower()) & (y <= self.upper())

    def __getitem__(self, index: object) -> "Interval":
        idx = index if isinstance(index, tuple) else (index,)
        gen = None if self.gen is None else self.gen[(slice(None),) + idx]
        return Interval(self.mid[index], self.rad[index], gen)

    def reshape(self, *shape: int) -> "Interval":
        """The same set with the values reshaped to `shape`; the generator axis stays first."""
        gen = None if self.gen is None else self.gen.reshape(self.gen.shape[0], *shape)
        return Interval(self.mid.reshape(*shape), self.rad.reshape(*shape), gen)


Value = Union[Tensor, Interval]
_Parts = tuple[Union[Tensor, float], Optional[Tensor], Optional[Tensor]]


def _parts(x: Value | float) -> _Parts:
    if isinstance(x, Interval):
        return x.mid, x.rad, x.gen
    return x, None, None


def _spread_of(x: Value | float) -> Optional[Tensor]:
    return x.spread() if isinstance(x, Interval) and x.gen is not None else None


def _abs(x: Tensor | float) -> Tensor:
    return torch.abs(torch.as_tensor(x, dtype=torch.float64))


def _padded(gen: Tensor, k: int) -> Tensor:
    """`gen (K, *S)` with zero generators appended up to `k >= K` symbols."""
    if gen.shape[0] == k:
        return gen
    return torch.cat([gen, gen.new_zeros(k - gen.shape[0], *gen.shape[1:])])


def _gens(ga: Optional[Tensor], gb: Optional[Tensor]) -> tuple[Optional[Tensor], Optional[Tensor]]:
    """Two operands' generators on a common symbol count (the later symbols padded with 0)."""
    if ga is None or gb is None or ga.shape[0] == gb.shape[0]:
        return ga, gb
    k = max(ga.shape[0], gb.shape[0])
    return _padded(ga, k), _padded(gb, k)


def symbols(x: Value | float) -> int:
    """Number of symbols `K` of a value (0 for tensors and intervals without generators)."""
    return x.gen.shape[0] if isinstance(x, Interval) and x.gen is not None else 0


def lift(x: Value, after: int | None = None) -> Value:
    """The same set with its remainder as fresh symbols: `x (B, *S)` (first axis: independent
    cells, which share symbol numbers) gets one new symbol per entry of `S`, numbered from
    `after` (default `symbols(x)`; at least that), zero generators in between; `rad` becomes 0.
    Tensors pass through. Exact (no rounding)."""
    if not isinstance(x, Interval):
        return x
    start = symbols(x) if after is None else after
    if start < symbols(x):
        raise ValueError(f"lift after {start} symbols would reuse {symbols(x)} existing ones")
    if x.mid.ndim < 2:
        raise ValueError(f"lift needs a leading cell axis, got shape {tuple(x.mid.shape)}")
    old = x.mid.new_zeros(start, *x.mid.shape) if x.gen is None else _padded(x.gen, start)
    cells = x.mid.shape[0]
    flat = x.rad.reshape(cells, -1)  # (B, n)
    n = flat.shape[1]
    new = torch.diag_embed(flat).permute(2, 0, 1).reshape(n, *x.mid.shape)  # symbol j: entry j
    return Interval(x.mid, torch.zeros_like(x.rad), torch.cat([old, new]))


def _acc(*terms: Optional[Tensor]) -> Optional[Tensor]:
    """Sum of the terms that are not None (None if all are)."""
    present = [t for t in terms if t is not None]
    if not present:
        return None
    out = present[0]
    for t in present[1:]:
        out = out + t
    return out



def add(a: Value | float, b: Value | float) -> Value:
    """Entrywise `a + b` (broadcast)."""
    (ma, ra, ga), (mb, rb, gb) = _parts(a), _parts(b)
    mid = ma + mb
    if ra is None and rb is None:
        return mid
    gen = _acc(*_gens(ga, gb))
    # rounding: u |mid| for the midpoint, u per generator entry (at most u * spread) for gen
    rad = _acc(_U * torch.abs(mid), ra, rb, None if gen is None else _U * abs_sum_upper(gen))
    return _make(mid, round_up(rad, 4), gen)


def _make(mid: Tensor, rad: Tensor, gen: Optional[Tensor]) -> Interval:
    """Interval with `mid`, `rad` and `gen` broadcast to one shape."""
    lead = () if gen is None else gen.shape[1:]
    shape = torch.broadcast_shapes(mid.shape, rad.shape, lead)
    gen = None if gen is None else gen.expand(gen.shape[0], *shape)
    return Interval(mid.expand(shape), rad.expand(shape), gen)


def sub(a: Value | float, b: Value | float) -> Value:
    """Entrywise `a - b` (broadcast)."""
    if isinstance(b, Interval):
        return add(a, Interval(-b.mid, b.rad, None if b.gen is None else -b.gen))
    return add(a, -b)


def mul(a: Value | float, b: Value | float) -> Value:
    """Entrywise `a * b` (broadcast)."""
    (ma, ra, ga), (mb, rb, gb) = _parts(a), _parts(b)
    mid = ma * mb
    if ra is None and rb is None:
        return mid
    abs_a, abs_b = _abs(ma), _abs(mb)
    ga, gb = _gens(ga, gb)
    gen = _acc(None if gb is None else ma * gb, None if ga is None else ga * mb)
    sa, sb = _spread_of(a), _spread_of(b)
    ta, tb = _acc(sa, ra), _acc(sb, rb)  # total radii
    rad = _acc(
        gamma(3) * _acc(torch.abs(mid), None if sb is None else abs_a * sb,
                         None if sa is None else abs_b * sa),
        None if rb is None else abs_a * rb,
        None if ra is None else ra * abs_b,
        None if ta is None or tb is None else ta * tb,
    )
    return _make(mid, round_up(rad, 10), gen)


def matmul(a: Value, b: Value) -> Value:
    """Matrix product on the last two axes, `(..., i, k) @ (..., k, j)`."""
    (ma, ra, ga), (mb, rb, gb) = _parts(a), _parts(b)
    mid = ma @ mb
    if ra is None and rb is None:
        return mid
    k = ma.shape[-1]
    abs_a, abs_b = torch.abs(ma), torch.abs(mb)
    ga, gb = _gens(ga, gb)
    gen = _acc(None if gb is None else ma @ gb, None if ga is None else ga @ mb)
    sa, sb = _spread_of(a), _spread_of(b)
    ta, tb = _acc(sa, ra), _acc(sb, rb)
    rad = _acc(
        gamma(2 * k) * _acc(abs_a @ abs_b, None if sb is None else abs_a @ sb,
                             None if sa is None else sa @ abs_b),
        None if rb is None else abs_a @ rb,
        None if ra is None else ra @ abs_b,
        None if ta is None or tb is None else ta @ tb,
    )
    return _make(mid, round_up(rad, 2 * k + 8), gen)


def linear(x: Value, weight: Tensor, bias: Tensor | None) -> Value:
    """Affine layer `x @ weight^T + bias`, `x (..., n_in)`, `weight (n_out, n_in)`."""
    mx, rx, gx = _parts(x)
    mid = mx @ weight.transpose(-1, -2)
    if rx is not None:
        abs_w = weight.abs().transpose(-1, -2)
        gen = None if gx is None else gx @ weight.transpose(-1, -2)
        sx = _spread_of(x)
        rad = _acc(rx @ abs_w, gamma(weight.shape[-1]) * (_acc(mx.abs(), sx) @ abs_w))
        mid = _make(mid, round_up(rad, weight.shape[-1] + 4), gen)
    return mid if bias is None else add(mid, bias)


def transpose(x: Value) -> Value:
    """Swap the last two axes."""
    if isinstance(x, Interval):
        gen = None if x.gen is None else x.gen.transpose(-1, -2)
        return Interval(x.mid.transpose(-1, -2), x.rad.transpose(-1, -2), gen)
    return x.transpose(-1, -2)


def stack(items: Sequence[Value], dim: int = -1) -> Value:
    """`torch.stack` of tensors / intervals of one shape; `dim < 0` counts from the end."""
    if dim >= 0:
        raise ValueError("stack needs a negative dim")
    if all(not isinstance(x, Interval) for x in items):
        return torch.stack(list(items), dim=dim)
    ivs = [x if isinstance(x, Interval) else Interval.point(x) for x in items]
    k = max(symbols(x) for x in ivs)
    mid = torch.stack([x.mid for x in ivs], dim=dim)
    rad = torch.stack([x.rad for x in ivs], dim=dim)
    if k == 0:
        return Interval(mid, rad)
    gens = [_padded(x.gen, k) if x.gen is not None else x.mid.new_zeros(k, *x.mid.shape)
            for x in ivs]
    return Interval(mid, rad, torch.stack(gens, dim=dim))


def matrix_of(rows: Sequence[Sequence[Value | float]]) -> Value:
    """Matrix `(..., r, c)` from nested rows of tensors / intervals `(...)` and floats."""
    ref = next(_parts(x)[0] for row in rows for x in row if not isinstance(x, (int, float)))
    full = [[torch.full_like(ref, float(x)) if isinstance(x, (int, float)) else x for x in row]
            for row in rows]
    return stack([stack(row, dim=-1) for row in full], dim=-2)


def norm2_upper(d: Tensor) -> Tensor:
    """Upper bound on `||A||_2` over all `A` with `|A| <= d` entrywise; `d (..., n, n)` symmetric.

    `||A||_2 <= || |A| ||_2 <= ||d||_2 = rho(d)` (Perron-Frobenius monotonicity); rho(d) is taken
    as the smaller of `lambda_max(d) + eig_error_bound(d)` and the largest row sum.
    """
    row_sum = round_up(d.sum(dim=-1).amax(dim=-1), d.shape[-1] + 1)
    by_eig = torch.linalg.eigvalsh(d)[..., -1] + eig_error_bound(d)
    return torch.minimum(round_up(by_eig.clamp_min(0.0), 2), row_sum)


def max_deviation(x: Interval, point: Tensor) -> Tensor:
    """A float tensor `>= |y - point|` for every member `y` of `x` (entrywise)."""
    return round_up(torch.abs(x.mid - point) + x.radius(), 3)


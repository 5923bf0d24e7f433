"""Rigorous interval arithmetic (float64, batched) with optional first-order generators.

An `Interval(mid, rad, gen)` with `mid, rad (*S)` and `gen (K, *S)` or None stands for the set
`{mid + sum_k d_k gen[k] + e : d in [-1, 1]^K, |e| <= rad}`; with `gen=None` it is the
midpoint-radius interval `|y - mid| <= rad`. The `K` symbols are shared (the cell coordinates,
`Interval.cell(c, h)`: `xi = c + h * d`), so first-order dependencies cancel exactly and only
second-order terms go to `rad` (affine arithmetic / first-order Taylor models with an interval
remainder; plain intervals are the special case). Nonlinear functions take, entry by entry, the
narrower of the Taylor enclosure (remainder `0.5 sup|f''| t^2` on the range) and the range itself.

Rigor: every operation encloses the exact real result. It adds a bound on its own rounding error
in round-to-nearest float64 (`u = 2^-53`, `gamma_n = n u / (1 - n u)`, Higham ch. 3; products as
in Rump, BIT 39, 1999), so no rounding-mode control is needed. Assumed: torch's `tanh`, `sin`,
`cos` err by at most `_ULPS` ulps (absolute `_ULPS eps` as |f| <= 1) and `eigvalsh` is backward
stable (`eig_error_bound`). The generic functions accept tensors or intervals, so one formula
serves the point evaluation and the enclosure. Products act on the last axes, torch broadcasting.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional, Sequence, Union

import torch
from torch import Tensor

__all__ = [
    "Interval", "Value", "add", "sub", "mul", "matmul", "linear", "transpose", "stack",
    "matrix_of", "tanh", "dtanh", "sin", "cos", "rotation_from_euler", "eig_error_bound",
    "norm2_upper", "max_deviation", "round_up",
]

_U = 2.0**-53  # unit roundoff of float64
_EPS = 2.0**-52  # ulp of 1.0
_TINY = 1e-290  # covers every underflow error of the products below
_ULPS = 4.0  # assumed accuracy of torch.tanh / sin / cos, in ulps
_INF = math.inf


def _gamma(n: int) -> float:
    return n * _U / (1.0 - n * _U)


def _up(x: Tensor, n: int) -> Tensor:
    """Upper bound of the exact value of a nonnegative sum computed with at most n roundings."""
    return x * (1.0 + 2.0 * _gamma(n)) + _TINY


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
        return self.mid.shape

    def spread(self) -> Tensor:
        """Upper bound of `|sum_k d_k gen[k]|` over the cube (zeros without generators); cached."""
        cached = self.__dict__.get("_spread")
        if cached is None:
            cached = torch.zeros_like(self.mid) if self.gen is None else _spread(self.gen)
            object.__setattr__(self, "_spread", cached)
        return cached

    def radius(self) -> Tensor:
        """Upper bound of `|y - mid|` over the members."""
        return self.rad if self.gen is None else _up(self.spread() + self.rad, 2)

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


def _acc(*terms: Optional[Tensor]) -> Optional[Tensor]:
    """Sum of the terms that are not None (None if all are)."""
    present = [t for t in terms if t is not None]
    if not present:
        return None
    out = present[0]
    for t in present[1:]:
        out = out + t
    return out


def _spread(gen: Tensor) -> Tensor:
    return _up(gen.abs().sum(dim=0), gen.shape[0] + 1)


def add(a: Value | float, b: Value | float) -> Value:
    """Entrywise `a + b` (broadcast)."""
    (ma, ra, ga), (mb, rb, gb) = _parts(a), _parts(b)
    mid = ma + mb
    if ra is None and rb is None:
        return mid
    gen = _acc(ga, gb)
    # rounding: u |mid| for the midpoint, u per generator entry (at most u * spread) for gen
    rad = _acc(_U * torch.abs(mid), ra, rb, None if gen is None else _U * _spread(gen))
    return _make(mid, _up(rad, 4), gen)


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
    gen = _acc(None if gb is None else ma * gb, None if ga is None else ga * mb)
    sa, sb = _spread_of(a), _spread_of(b)
    ta, tb = _acc(sa, ra), _acc(sb, rb)  # total radii
    rad = _acc(
        _gamma(3) * _acc(torch.abs(mid), None if sb is None else abs_a * sb,
                         None if sa is None else abs_b * sa),
        None if rb is None else abs_a * rb,
        None if ra is None else ra * abs_b,
        None if ta is None or tb is None else ta * tb,
    )
    return _make(mid, _up(rad, 10), gen)


def matmul(a: Value, b: Value) -> Value:
    """Matrix product on the last two axes, `(..., i, k) @ (..., k, j)`."""
    (ma, ra, ga), (mb, rb, gb) = _parts(a), _parts(b)
    mid = ma @ mb
    if ra is None and rb is None:
        return mid
    k = ma.shape[-1]
    abs_a, abs_b = torch.abs(ma), torch.abs(mb)
    gen = _acc(None if gb is None else ma @ gb, None if ga is None else ga @ mb)
    sa, sb = _spread_of(a), _spread_of(b)
    ta, tb = _acc(sa, ra), _acc(sb, rb)
    rad = _acc(
        _gamma(2 * k) * _acc(abs_a @ abs_b, None if sb is None else abs_a @ sb,
                             None if sa is None else sa @ abs_b),
        None if rb is None else abs_a @ rb,
        None if ra is None else ra @ abs_b,
        None if ta is None or tb is None else ta @ tb,
    )
    return _make(mid, _up(rad, 2 * k + 8), gen)


def linear(x: Value, weight: Tensor, bias: Tensor | None) -> Value:
    """Affine layer `x @ weight^T + bias`, `x (..., n_in)`, `weight (n_out, n_in)`."""
    mx, rx, gx = _parts(x)
    mid = mx @ weight.transpose(-1, -2)
    if rx is not None:
        abs_w = weight.abs().transpose(-1, -2)
        gen = None if gx is None else gx @ weight.transpose(-1, -2)
        sx = _spread_of(x)
        rad = _acc(rx @ abs_w, _gamma(weight.shape[-1]) * (_acc(mx.abs(), sx) @ abs_w))
        mid = _make(mid, _up(rad, weight.shape[-1] + 4), gen)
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
    k = next((x.gen.shape[0] for x in ivs if x.gen is not None), None)
    mid = torch.stack([x.mid for x in ivs], dim=dim)
    rad = torch.stack([x.rad for x in ivs], dim=dim)
    if k is None:
        return Interval(mid, rad)
    gens = [x.gen if x.gen is not None else x.mid.new_zeros(k, *x.mid.shape) for x in ivs]
    return Interval(mid, rad, torch.stack(gens, dim=dim))


def matrix_of(rows: Sequence[Sequence[Value | float]]) -> Value:
    """Matrix `(..., r, c)` from nested rows of tensors / intervals `(...)` and floats."""
    ref = next(_parts(x)[0] for row in rows for x in row if not isinstance(x, (int, float)))
    full = [[torch.full_like(ref, float(x)) if isinstance(x, (int, float)) else x for x in row]
            for row in rows]
    return stack([stack(row, dim=-1) for row in full], dim=-2)


def _range(lo: Tensor, hi: Tensor, pad: float, floor: float, ceil: float) -> Interval:
    return Interval.from_bounds((lo - pad).clamp(floor, ceil), (hi + pad).clamp(floor, ceil))


def _linearized(x: Interval, value: Tensor, slope: Tensor, rem: Tensor, slope_err: float
                ) -> Interval:
    """`f(y) in value + slope (y - m) + [-rem, rem]` turned into an interval with generators
    (`value` within `_ULPS eps` of `f(m)`, `slope` within `slope_err` of `f'(m)`)."""
    gen = slope * x.gen
    rad = _up(slope.abs() * x.rad + slope_err * x.radius() + rem + _ULPS * _EPS
              + _gamma(2) * _spread(gen), 8)
    return Interval(value, rad, gen)


def _narrower(a: Interval, b: Interval) -> Interval:
    """Entrywise the enclosure with the smaller remainder `rad` (both valid)."""
    use = a.rad <= b.rad
    gb = torch.zeros_like(a.gen) if b.gen is None else b.gen
    return Interval(torch.where(use, a.mid, b.mid), torch.where(use, a.rad, b.rad),
                    torch.where(use, a.gen, gb))


def _unary(x: Interval, f: Callable[[Tensor], Tensor], df: Callable[[Tensor], Tensor],
           rng: Interval, curvature: Tensor, slope_rng: Interval, slope_err: float) -> Interval:
    """`f(m) + f'(m) (y - m) + R` with `|R| <= min(0.5 sup|f''| t^2, sup|f' - f'(m)| t)` (Taylor;
    mean value with the slope range), or the range `rng` where `R` alone is wider than it."""
    if x.gen is None:
        return rng
    t, slope = x.radius(), df(x.mid)
    off = torch.maximum(slope - slope_rng.lower(), slope_rng.upper() - slope).clamp_min(0.0)
    rem = torch.minimum(0.5 * curvature * t * t, _up(off + slope_err, 2) * t)
    return _narrower(_linearized(x, f(x.mid), slope, rem, slope_err), rng)


def _tanh_parts(x: Interval) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    lo, hi = x.lower(), x.upper()
    straddles = (lo <= 0.0) & (hi >= 0.0)
    abs_min = torch.where(straddles, torch.zeros_like(lo), torch.minimum(lo.abs(), hi.abs()))
    return lo, hi, abs_min, torch.maximum(lo.abs(), hi.abs())


def _sech2_range(abs_min: Tensor, abs_max: Tensor) -> Interval:
    pad = 4.0 * _ULPS * _EPS  # |t^2 - t_hat^2| <= 2 ULPS eps plus two roundings
    return _range(1.0 - torch.tanh(abs_max) ** 2, 1.0 - torch.tanh(abs_min) ** 2, pad, 0.0, 1.0)


def _tanh_chord(x: Interval, lo: Tensor, hi: Tensor) -> Interval:
    """`tanh(y) = lam y + g(y)` with `lam <=` the least slope on `[lo, hi]` (an endpoint's, as
    tanh' is unimodal), so `g` increases and `g(y) in [g(lo), g(hi)]` (the DeepZ relaxation)."""
    slope_lo, slope_hi = 1.0 - torch.tanh(lo) ** 2, 1.0 - torch.tanh(hi) ** 2
    lam = (torch.minimum(slope_lo, slope_hi) - 4.0 * _ULPS * _EPS).clamp_min(0.0)
    g_lo, g_hi = torch.tanh(lo) - lam * lo, torch.tanh(hi) - lam * hi
    g_lo = g_lo - _ULPS * _EPS - 2 * _U * (lam * lo).abs() - 2 * _U * g_lo.abs()
    g_hi = g_hi + _ULPS * _EPS + 2 * _U * (lam * hi).abs() + 2 * _U * g_hi.abs()
    mid = lam * x.mid + 0.5 * (g_lo + g_hi)
    gen = lam * x.gen
    rad = lam * x.rad + 0.5 * (g_hi - g_lo) + 2 * _U * (mid.abs() + (lam * x.mid).abs())
    return Interval(mid, _up(rad + _U * _spread(gen), 6), gen)


def tanh(x: Value) -> Value:
    """Entrywise tanh (increasing); `|tanh''| = 2 |t| (1 - t^2) <= 4 / (3 sqrt 3)`."""
    if not isinstance(x, Interval):
        return torch.tanh(x)
    lo, hi, abs_min, abs_max = _tanh_parts(x)
    pad = _ULPS * _EPS
    rng = _range(torch.tanh(lo), torch.tanh(hi), pad, -1.0, 1.0)
    if x.gen is None:
        return rng
    slope_rng = _sech2_range(abs_min, abs_max)
    curv = torch.clamp(2.0 * (torch.tanh(abs_max) + pad) * slope_rng.upper(),
                       max=4.0 / (3.0 * math.sqrt(3.0)) + pad)
    taylor = _unary(x, torch.tanh, lambda m: 1.0 - torch.tanh(m) ** 2, rng, curv, slope_rng,
                    4 * pad)
    return _narrower(taylor, _tanh_chord(x, lo, hi))


def dtanh(x: Value) -> Value:
    """Entrywise tanh'(x) = 1 - tanh(x)^2 (decreasing in |x|); its derivative is `-2 t s` and
    its second derivative `-2 s (1 - 3 t^2)` (`t = tanh`, `s = 1 - t^2`)."""
    if not isinstance(x, Interval):
        return 1.0 - torch.tanh(x) ** 2
    lo, hi, abs_min, abs_max = _tanh_parts(x)
    rng = _sech2_range(abs_min, abs_max)
    if x.gen is None:
        return rng
    pad = 4.0 * _ULPS * _EPS
    t_min, t_max = torch.tanh(abs_min), torch.tanh(abs_max)
    worst = torch.maximum((1.0 - 3.0 * t_min**2).abs(), (1.0 - 3.0 * t_max**2).abs())
    curv = 2.0 * rng.upper() * (worst + pad) + pad
    t_rng = _range(torch.tanh(lo), torch.tanh(hi), _ULPS * _EPS, -1.0, 1.0)
    slope_rng = mul(mul(t_rng, rng), -2.0)
    slope = lambda m: -2.0 * torch.tanh(m) * (1.0 - torch.tanh(m) ** 2)  # noqa: E731
    return _unary(x, lambda m: 1.0 - torch.tanh(m) ** 2, slope, rng, curv, slope_rng, 4 * pad)


def _periodic_range(x: Interval, f: Callable[[Tensor], Tensor], peak: float,
                    trough: float) -> Interval:
    """Range of a 2 pi-periodic f with max 1 at `peak` and min -1 at `trough` (mod 2 pi).

    Deciding whether a critical point lies inside uses rounded arithmetic; a wrong answer can only
    happen within ~1e-13 of an endpoint for |x| < 1e3, where f is within 1e-26 of its extremum.
    """
    lo, hi = x.lower(), x.upper()
    f_lo, f_hi = f(lo), f(hi)
    two_pi = 2.0 * math.pi

    def hits(c: float) -> Tensor:
        return c + two_pi * torch.ceil((lo - c) / two_pi) <= hi

    full = (hi - lo) >= two_pi
    top = torch.where(full | hits(peak), torch.ones_like(lo), torch.maximum(f_lo, f_hi))
    bottom = torch.where(full | hits(trough), -torch.ones_like(lo), torch.minimum(f_lo, f_hi))
    return _range(bottom, top, _ULPS * _EPS, -1.0, 1.0)


def _trig(x: Interval, f: Callable[[Tensor], Tensor], df: Callable[[Tensor], Tensor],
          peak: float) -> Interval:
    """sin (peak pi/2) or cos (peak 0); the derivative's range is the same function's shifted
    by a quarter period, and `|f''| = |f|`."""
    rng = _periodic_range(x, f, peak, peak + math.pi)
    if x.gen is None:
        return rng
    slope_rng = _periodic_range(x, df, peak - 0.5 * math.pi, peak + 0.5 * math.pi)
    curv = torch.maximum(rng.lower().abs(), rng.upper().abs())
    return _unary(x, f, df, rng, curv, slope_rng, _ULPS * _EPS)


def sin(x: Value) -> Value:
    """Entrywise sine."""
    if not isinstance(x, Interval):
        return torch.sin(x)
    return _trig(x, torch.sin, torch.cos, 0.5 * math.pi)


def cos(x: Value) -> Value:
    """Entrywise cosine."""
    if not isinstance(x, Interval):
        return torch.cos(x)
    return _trig(x, torch.cos, lambda m: -torch.sin(m), 0.0)


def rotation_from_euler(rpy: Value) -> Value:
    """`R = Rz(yaw) Ry(pitch) Rx(roll)` from `rpy (..., 3)`; returns `(..., 3, 3)`."""
    c, s = cos(rpy), sin(rpy)
    cr, cp, cy = c[..., 0], c[..., 1], c[..., 2]
    sr, sp, sy = s[..., 0], s[..., 1], s[..., 2]
    rx = matrix_of([[1.0, 0.0, 0.0], [0.0, cr, mul(sr, -1.0)], [0.0, sr, cr]])
    ry = matrix_of([[cp, 0.0, sp], [0.0, 1.0, 0.0], [mul(sp, -1.0), 0.0, cp]])
    rz = matrix_of([[cy, mul(sy, -1.0), 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return matmul(matmul(rz, ry), rx)


def eig_error_bound(a: Tensor) -> Tensor:
    """Bound on |eigvalsh(a) - exact eigenvalues| for symmetric `a (..., n, n)`, shape `(...)`.

    LAPACK's symmetric eigensolvers are backward stable: the computed eigenvalues are exact for
    `a + e` with `||e||_2 <= p(n) u ||a||_2`; by Weyl each eigenvalue moves at most that much. We
    take the generous `p(n) = 64 n^2` and `||a||_F >= ||a||_2`.
    """
    n = a.shape[-1]
    return _up(64.0 * n * n * _U * torch.linalg.matrix_norm(a), n * n + 4)


def norm2_upper(d: Tensor) -> Tensor:
    """Upper bound on `||A||_2` over all `A` with `|A| <= d` entrywise; `d (..., n, n)` symmetric.

    `||A||_2 <= || |A| ||_2 <= ||d||_2 = rho(d)` (Perron-Frobenius monotonicity); rho(d) is taken
    as the smaller of `lambda_max(d) + eig_error_bound(d)` and the largest row sum.
    """
    row_sum = _up(d.sum(dim=-1).amax(dim=-1), d.shape[-1] + 1)
    by_eig = torch.linalg.eigvalsh(d)[..., -1] + eig_error_bound(d)
    return torch.minimum(_up(by_eig.clamp_min(0.0), 2), row_sum)


def max_deviation(x: Interval, point: Tensor) -> Tensor:
    """A float tensor `>= |y - point|` for every member `y` of `x` (entrywise)."""
    return _up(torch.abs(x.mid - point) + x.radius(), 3)


def round_up(value: Tensor, n: int = 4) -> Tensor:
    """Upper bound of the exact value of a nonnegative `value` computed with <= n roundings."""
    return _up(value, n)

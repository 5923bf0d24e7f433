"""Rigorous enclosures of tanh, tanh', sin, cos and the Euler-angle rotation (float64, batched).

Each function takes a tensor (plain evaluation) or a `certify.gridding.interval.core.Interval`. With
generators, entry by entry, the narrower of the first-order Taylor enclosure (remainder
`0.5 sup|f''| t^2`, or the mean value form with the slope's range) and the range itself is kept;
tanh also tries the chord (DeepZ) relaxation. Rounding: `certify.gridding.interval.rounding` (torch's `tanh`, `sin`,
`cos` assumed within `ELEMENTARY_ULPS` ulps).
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor

from certify.gridding.interval.core import Interval, Value, matmul, matrix_of, mul
from certify.gridding.interval.rounding import ELEMENTARY_ULPS as _ULPS
from certify.gridding.interval.rounding import ULP_ONE as _EPS
from certify.gridding.interval.rounding import UNIT_ROUNDOFF as _U
from certify.gridding.interval.rounding import abs_sum_upper, gamma, round_up

__all__ = ["tanh", "dtanh", "sin", "cos", "rotation_from_euler"]


def _range(lo: Tensor, hi: Tensor, pad: float, floor: float, ceil: float) -> Interval:
    return Interval.from_bounds((lo - pad).clamp(floor, ceil), (hi + pad).clamp(floor, ceil))


def _linearized(x: Interval, value: Tensor, slope: Tensor, rem: Tensor, slope_err: float
                ) -> Interval:
    """`f(y) in value + slope (y - m) + [-rem, rem]` turned into an interval with generators
    (`value` within `_ULPS eps` of `f(m)`, `slope` within `slope_err` of `f'(m)`)."""
    gen = slope * x.gen
    rad = round_up(slope.abs() * x.rad + slope_err * x.radius() + rem + _ULPS * _EPS
              + gamma(2) * abs_sum_upper(gen), 8)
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
    rem = torch.minimum(0.5 * curvature * t * t, round_up(off + slope_err, 2) * t)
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
    return Interval(mid, round_up(rad + _U * abs_sum_upper(gen), 6), gen)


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


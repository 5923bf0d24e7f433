"""The state box in `xi = (v, roll, pitch, yaw)` that covers a quadrotor domain's states.

The metric and C1 of the quadrotor depend on the state only through `v` and `R` (`R =
so3.from_euler(rpy) = Rz(yaw) Ry(pitch) Rx(roll)`), so a box in `xi` is the set that gridding
certifies (`certify.gridding.run`) and that training can sample C1 on (`synthesis`). Lengths in `xi`
are measured in the norm `||d xi||_w = sqrt(|dv|^2 + 4 |d rpy|^2)` (`XI_WEIGHTS`), in which
`||d vec R||_F <= 2 |d rpy|`. `box_from_domain` covers every state a `QuadrotorDomain` can
produce; `box_states` turns box points into states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.lie.so3 import from_euler

__all__ = ["XI_NAMES", "XI_WEIGHTS", "StateBox", "error_angle_bound", "box_from_domain",
           "box_states", "sample_box_states"]

XI_WEIGHTS = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)  # ||d xi||_w: v unscaled, angles x2
XI_NAMES = ("vx", "vy", "vz", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class StateBox:
    """Box in `xi = (vx, vy, vz, roll, pitch, yaw)`: `low`, `high` 6 floats, `low <= high`."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        low, high = tuple(float(v) for v in self.low), tuple(float(v) for v in self.high)
        if len(low) != 6 or len(high) != 6:
            raise InputError(
                f"state box needs 6 lows and highs {XI_NAMES}, got {len(low)}, {len(high)}")
        if not all(math.isfinite(v) for v in low + high):
            raise InputError("state box bounds must be finite")
        bad = [n for n, lo, hi in zip(XI_NAMES, low, high) if lo > hi]
        if bad:
            raise InputError(f"empty state box: low > high in {', '.join(bad)}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def tensors(self) -> tuple[Tensor, Tensor]:
        """`low, high` as float64 tensors `(6,)`."""
        return (torch.tensor(self.low, dtype=torch.float64),
                torch.tensor(self.high, dtype=torch.float64))


def error_angle_bound(err_lo: Any, err_hi: Any) -> float:
    """Upper bound of the rotation angle of `R_e = Rz(c) Ry(b) Rx(a)` over the error box.

    With half-angle cosines/sines the quaternion's scalar part is
    `w = ca cb cc + sa sb sc`, so `|w| >= prod cos(A_i / 2) - prod sin(A_i / 2)` with `A_i` the
    largest |angle| of each axis (each <= pi), and the angle is `2 acos|w|`. The triangle
    inequality `sum A_i` is a second bound; the smaller one is returned.
    """
    amax = [min(max(abs(a), abs(b)), math.pi) for a, b in zip(err_lo, err_hi)]
    lower_w = math.prod(math.cos(a / 2) for a in amax) - math.prod(math.sin(a / 2) for a in amax)
    quat = 2.0 * math.acos(min(max(lower_w, 0.0), 1.0))
    return min(quat, sum(amax), math.pi)


def _longitude_widening(theta: float, lat_max: float) -> float:
    """Largest longitude change of a unit vector moved by angle `theta` while its latitude stays
    within `+-lat_max` (haversine: `sin(dlon/2) <= sin(theta/2) / cos(lat_max)`); inf if none."""
    cos_min = math.cos(min(lat_max, 0.5 * math.pi))
    ratio = math.sin(0.5 * min(theta, math.pi)) / cos_min if cos_min > 0.0 else math.inf
    return 2.0 * math.asin(ratio) if ratio < 1.0 else math.inf


def box_from_domain(domain: Any) -> StateBox:
    """The `xi` box covering every `(v, R)` that `QuadrotorDomain.sample` can produce.

    `v = v* + e_v`: `[ref_vel.low + err_vel.low, ref_vel.high + err_vel.high]`. Attitude
    `R = R* R_e`: the rotation angle of `R_e` is at most `theta` (`error_angle_bound`), so every
    unit vector moves by at most `theta`. Roll and pitch of `R` are the spherical coordinates of
    `b = R^T e3 = (-sin p, cos p sin r, cos p cos r)` (latitude `-p`, longitude `r` about the x
    axis), with `b = R_e^T b*`; yaw and pitch are those of `R e1 = (cy cp, sy cp, -sp)`
    (longitude `y` about the z axis, latitude `-p`), with `R e1 = R* (R_e e1)`. Latitude is
    1-Lipschitz, so pitch is widened by `theta`; by the haversine formula a longitude moves by
    at most `2 asin(sin(theta/2) / cos(p_max))`, `p_max` the largest |pitch| of the widened
    range, so roll and yaw are widened by that (full circle when undefined or wider than 2 pi).
    A reference pitch box outside `[-pi/2, pi/2]` gives full roll, pitch and yaw. Ranges are
    padded by 1e-12 for rounding.
    """
    try:
        parts = (domain.ref_vel, domain.err_vel, domain.ref_rpy, domain.err_rpy)
        boxes = [(b.low, b.high) for b in parts]
    except AttributeError as exc:
        raise InputError(f"expected a QuadrotorDomain, got {type(domain).__name__}") from exc
    (rv_lo, rv_hi), (ev_lo, ev_hi), (rr_lo, rr_hi), (er_lo, er_hi) = boxes
    v_lo = [a + b for a, b in zip(rv_lo, ev_lo)]
    v_hi = [a + b for a, b in zip(rv_hi, ev_hi)]
    theta = error_angle_bound(er_lo, er_hi)
    half_pi, pad = 0.5 * math.pi, 1e-12
    full = (-math.pi - pad, math.pi + pad)
    if rr_lo[1] < -half_pi or rr_hi[1] > half_pi:
        return StateBox((*v_lo, full[0], -half_pi - pad, full[0]),
                        (*v_hi, full[1], half_pi + pad, full[1]))
    pitch = (max(rr_lo[1] - theta, -half_pi) - pad, min(rr_hi[1] + theta, half_pi) + pad)
    delta = _longitude_widening(theta, max(abs(pitch[0]), abs(pitch[1]))) + pad

    def widen(axis: int) -> tuple[float, float]:
        lo, hi = rr_lo[axis] - delta, rr_hi[axis] + delta
        return full if not math.isfinite(delta) or hi - lo >= 2.0 * math.pi else (lo, hi)

    roll, yaw = widen(0), widen(2)
    return StateBox((*v_lo, roll[0], pitch[0], yaw[0]), (*v_hi, roll[1], pitch[1], yaw[1]))


def box_states(xi: Tensor) -> Tensor:
    """Quadrotor states `x (B, 15) = (0, v, vec R)` at box points `xi (B, 6) = (v, rpy)`."""
    if xi.ndim != 2 or xi.shape[1] != 6:
        raise InputError(
            f"box points must be (B, 6) = (v, roll, pitch, yaw), got {tuple(xi.shape)}")
    R = from_euler(xi[:, 3:6]).reshape(-1, 9)
    return torch.cat([torch.zeros_like(xi[:, :3]), xi[:, :3], R], dim=1)


def sample_box_states(box: StateBox, n: int, generator: torch.Generator,
                      dtype: torch.dtype = torch.float64,
                      device: torch.device | str | None = None) -> Tensor:
    """`n` states `(n, 15)` with `xi` uniform in `box` (drawn in float64 on the generator's
    device, so a seed gives the same points in every dtype up to rounding)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InputError(f"number of box states must be a positive integer, got {n!r}")
    lo, hi = (t.to(generator.device) for t in box.tensors())
    unit = torch.rand(n, 6, generator=generator, dtype=torch.float64, device=generator.device)
    return box_states(lo + (hi - lo) * unit).to(dtype=dtype, device=device)

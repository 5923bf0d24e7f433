"""The state box that gridding covers, and how it relates to a `QuadrotorDomain`.

Cells live in `xi = (v (3), roll, pitch, yaw)` with `R = from_euler(rpy)` (the metric and C1 of
the quadrotor depend on the state only through `v` and `R`, `certify.grid_conditions`). Lengths
in `xi` are measured in the norm `||d xi||_w = sqrt(|dv|^2 + 4 |d rpy|^2)` (`XI_WEIGHTS`), in
which `||d vec R||_F <= 2 |d rpy|`. `box_from_domain` covers a domain's states by such a box;
`domain_witness` searches a reference state that puts a box point back inside the domain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from certify.interval import rotation_from_euler
from rccm_verify.errors import InputError

__all__ = ["XI_NAMES", "XI_WEIGHTS", "StateBox", "error_angle_bound", "box_from_domain",
           "domain_witness", "finite_number"]

_DT = torch.float64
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
        return torch.tensor(self.low, dtype=_DT), torch.tensor(self.high, dtype=_DT)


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


def domain_witness(domain: Any, x: Tensor, gen: torch.Generator, tries: int = 64) -> Tensor:
    """`(K,) bool`: some reference `x*` (attitude error from the clamped zero and `tries - 1`
    random draws of `err_rpy`, the nearest admissible `v*`, box centres for p, u*, w) makes
    `domain.contains(x, x*, u*, w)` true for the state `x (K, 15)`."""
    k = len(x)
    if k == 0:
        return torch.zeros(0, dtype=torch.bool)
    centre = lambda b: 0.5 * (b.tensors(_DT)[0] + b.tensors(_DT)[1])  # noqa: E731
    e_lo, e_hi = domain.err_rpy.tensors(_DT)
    err = torch.cat([torch.zeros(1, 3, dtype=_DT).clamp(e_lo, e_hi),
                     e_lo + (e_hi - e_lo) * torch.rand(tries - 1, 3, generator=gen, dtype=_DT)])
    rot = x[:, 6:15].reshape(k, 1, 3, 3) @ rotation_from_euler(err).transpose(-1, -2)
    v_lo, v_hi = domain.ref_vel.tensors(_DT)
    v_star = (x[:, 3:6] - centre(domain.err_vel)).clamp(v_lo, v_hi)
    p_star = centre(domain.ref_pos).expand(k, 3)
    x_star = torch.cat([p_star, v_star], dim=1)[:, None].expand(k, tries, 6)
    x_star = torch.cat([x_star, rot.reshape(k, tries, 9)], dim=2).reshape(k * tries, 15)
    states = torch.cat([p_star + centre(domain.err_pos), x[:, 3:15]], dim=1)
    states = states[:, None].expand(k, tries, 15).reshape(k * tries, 15)
    u_star = centre(domain.u_star).expand(k * tries, -1)
    w = centre(domain.w).expand(k * tries, -1)
    return domain.contains(states, x_star, u_star, w).reshape(k, tries).any(dim=1)


def finite_number(value: Any, name: str) -> float:
    """`float(value)`, or `InputError` naming `name` if it is not a finite number."""
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(out):
        raise InputError(f"{name} must be finite, got {value!r}")
    return out

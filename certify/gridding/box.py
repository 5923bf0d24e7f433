"""The gridding box (`rccm_verify.systems.quadrotor.state_box`, re-exported here) and its ties to a domain.

Cells live in `xi = (v (3), roll, pitch, yaw)` with `R = from_euler(rpy)` (the metric and C1 of
the quadrotor depend on the state only through `v` and `R`, `certify.gridding.conditions`); the box,
its `w`-norm and `box_from_domain` are core (`rccm_verify.systems.quadrotor.state_box`, shared with training).
`domain_witness` searches a reference state that puts a box point back inside the domain.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from certify.gridding.interval import rotation_from_euler
from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.state_box import XI_NAMES, XI_WEIGHTS, StateBox, box_from_domain, error_angle_bound

__all__ = ["XI_NAMES", "XI_WEIGHTS", "StateBox", "error_angle_bound", "box_from_domain",
           "domain_witness", "finite_number"]

_DT = torch.float64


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

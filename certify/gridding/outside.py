"""Cells of a domain's gridding box that provably hold no state of the domain.

`box_from_domain` covers the domain's states `(v, R)`, `v = v* + e_v`, `R = R(a) R_e` with `a`
in the reference Euler box `A` and `R_e = R(b)`, `b` in the error box, by a box in `xi = (v,
rpy)`; its corners hold attitudes that no reference reaches. C1 and the metric bound are needed
only at the domain's states, so gridding drops a cell once this test proves it disjoint from them.

Distances on SO(3) are geodesic angles `d(P, Q) = acos((tr(P^T Q) - 1) / 2)`, a metric invariant
under left and right multiplication; `d(R(c), R(c')) <= |dr| + |dp| + |dy|` for the Euler map
`R = Rz(yaw) Ry(pitch) Rx(roll)` (triangle inequality and invariance, one axis at a time).
`A` is covered by a grid of centres `a_j` (spacing `delta_i` per axis, `rho_A = sum delta_i /
2`), and `theta >= angle(R_e)` (`error_angle_bound`). If a cell with centre `c` and half-widths
`h` held a domain state `R(xi) = R(a) R_e`, then with `a_j` the grid point nearest `a`:

    d(R(c), R(a_j)) <= d(R(c), R(xi)) + d(R(xi), R(a)) + d(R(a), R(a_j))
                    <= sum h_rpy + theta + rho_A.

So the cell is outside when `min_j d(R(c), R(a_j)) > sum h_rpy + theta + rho_A + 1e-9` (the pad
covers the float64 rounding of `acos`, which is far smaller at the distances that exclude, i.e.
above `theta`), or when its `v` range misses the domain's `v` box. `min_j d` is one matrix
product: `tr(P^T Q) = vec(P) . vec(Q)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from rccm_verify.errors import InputError
from rccm_verify.lie.so3 import from_euler
from rccm_verify.systems.quadrotor.state_box import error_angle_bound

__all__ = ["OutsideTest", "euler_grid"]

_DT = torch.float64
_PAD = 1e-9  # rad, rounding of acos and of the sums (see module docstring)
_CHUNK = 2048  # cells per matrix product (memory: chunk x grid points floats)


def euler_grid(low: Tensor, high: Tensor, max_points: int) -> tuple[Tensor, float]:
    """Centres `(M, 3)` of a regular subdivision of the Euler box `[low, high]` into at most
    `max_points` sub-boxes of near-equal sides, and `rho_A = sum_i delta_i / 2`: every point of
    the box is within `|.|_1 <= rho_A` of some centre."""
    width = (high - low).clamp(min=0.0)
    positive = width[width > 0]
    if positive.numel() == 0:
        return low[None].clone(), 0.0
    side = float(torch.prod(positive)) ** (1.0 / positive.numel())
    side /= max_points ** (1.0 / positive.numel())
    counts = [max(1, math.ceil(float(w) / side)) if w > 0 else 1 for w in width]
    while math.prod(counts) > max_points:  # rounding up overshot: shrink the largest count
        k = max(range(3), key=lambda i: counts[i])
        counts[k] -= 1
    axes = [low[i] + (torch.arange(n, dtype=_DT) + 0.5) * width[i] / n
            for i, n in enumerate(counts)]
    rho = float(sum(width[i] / (2 * n) for i, n in enumerate(counts)))
    return torch.cartesian_prod(*axes).reshape(-1, 3), rho


@dataclass(frozen=True)
class OutsideTest:
    """Proves cells `(c, h)` in `xi` disjoint from a `QuadrotorDomain`'s states (module
    docstring). `v_low, v_high (3,)`: the domain's velocity box; `ref_rotations (M, 9)`: vec of
    `R(a_j)`; `slack = theta + rho_A` (rad)."""

    v_low: Tensor
    v_high: Tensor
    ref_rotations: Tensor
    slack: float

    @classmethod
    def from_domain(cls, domain: Any, max_points: int = 4096) -> OutsideTest:
        """The test for `domain` with at most `max_points` grid rotations (finer: tighter)."""
        if isinstance(max_points, bool) or not isinstance(max_points, int) or max_points < 1:
            raise InputError(f"max_points must be a positive integer, got {max_points!r}")
        try:
            boxes = [b.tensors(_DT) for b in (domain.ref_vel, domain.err_vel, domain.ref_rpy,
                                              domain.err_rpy)]
        except AttributeError as exc:
            raise InputError(f"expected a QuadrotorDomain, got {type(domain).__name__}") from exc
        (rv_lo, rv_hi), (ev_lo, ev_hi), (ra_lo, ra_hi), (er_lo, er_hi) = boxes
        centres, rho = euler_grid(ra_lo, ra_hi, max_points)
        theta = error_angle_bound(er_lo.tolist(), er_hi.tolist())
        return cls(v_low=rv_lo + ev_lo, v_high=rv_hi + ev_hi,
                   ref_rotations=from_euler(centres).reshape(-1, 9), slack=theta + rho)

    def distance_to_grid(self, rpy: Tensor) -> Tensor:
        """`(N,)` min over the grid of `d(R(rpy), R(a_j))` for `rpy (N, 3)`, float64."""
        rot = from_euler(rpy.to(_DT)).reshape(-1, 9)
        best = [(part @ self.ref_rotations.T).amax(dim=1) for part in rot.split(_CHUNK)]
        trace = torch.cat(best) if best else rot.new_zeros(0)
        return torch.arccos(((trace - 1.0) / 2.0).clamp(-1.0, 1.0))

    def __call__(self, c: Tensor, h: Tensor) -> Tensor:
        """`(N,) bool`: the cells `c, h (N, 6)` (centre, half-widths in `xi`; `h` the full
        extent in every coordinate) hold no state of the domain. Proved, never guessed."""
        if c.ndim != 2 or c.shape[1] != 6 or c.shape != h.shape:
            raise InputError(f"cells must be (N, 6) centres and half-widths, got "
                             f"{tuple(c.shape)}, {tuple(h.shape)}")
        v_lo, v_hi = c[:, :3] - h[:, :3], c[:, :3] + h[:, :3]
        v_out = ((v_hi < self.v_low - _PAD) | (v_lo > self.v_high + _PAD)).any(dim=1)
        reach = h[:, 3:].sum(dim=1) + self.slack + _PAD
        return v_out | (self.distance_to_grid(c[:, 3:]) > reach)

"""Float64 copy of a `DualMetric`'s Theta network for gridding, and its global Lipschitz bounds.

`MetricNetwork` evaluates `Theta`, its directional derivative along a fixed input direction and
`W = Theta^T Theta + I / m_up` on tensors or `certify.gridding.interval` enclosures (one formula for both).
`lipschitz_parts` bounds `Theta`, `d Theta` and their Lipschitz constants over a `StateBox` from
the weights alone (`|tanh'| <= 1`, `|tanh''| <= 4 / (3 sqrt 3)`), in the `w`-norm of
`certify.gridding.box`: the fallback of every cell bound.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from certify.gridding import interval as iv
from certify.gridding.box import StateBox
from rccm_verify.errors import InputError

__all__ = ["MetricNetwork", "lipschitz_parts"]

_DT = torch.float64
_TANH2 = 4.0 / (3.0 * math.sqrt(3.0))  # max |tanh''|


class MetricNetwork:
    """Float64 copy of a `DualMetric`'s Theta network, evaluated on tensors or intervals."""

    def __init__(self, metric: Any) -> None:
        spec, theta = getattr(metric, "spec", None), getattr(metric, "theta", None)
        layers = getattr(theta, "layers", None)
        if spec is None or layers is None or not hasattr(metric, "m_up"):
            raise InputError(
                f"expected a DualMetric (spec, theta.layers, m_up), got {type(metric).__name__}")
        if spec.activation != "tanh" or getattr(spec, "paired", False):
            raise InputError(
                f"gridding supports unpaired tanh metric networks, got {spec.activation!r}")
        self.in_indices = tuple(int(i) for i in spec.in_indices)
        if any(i < 3 or i >= 15 for i in self.in_indices):
            raise InputError(f"gridding needs a metric of v and R only (in_indices within 3..14), "
                             f"got {list(self.in_indices)}")
        self.layers = [(lin.weight.detach().to(_DT).clone(),
                        None if lin.bias is None else lin.bias.detach().to(_DT).clone())
                       for lin in layers]
        if not all(torch.isfinite(w).all() and (b is None or torch.isfinite(b).all())
                   for w, b in self.layers):
            raise InputError("metric weights contain NaN or inf")
        self.rows, self.cols, self.m_up = int(spec.out_rows), int(spec.out_cols), float(metric.m_up)

    def reads(self) -> tuple[bool, ...]:
        """Which of `xi = (vx, vy, vz, roll, pitch, yaw)` the network reads: `v_k` iff state
        index `3 + k` is an input, the angles iff any entry of `vec R` is."""
        rot = any(i >= 6 for i in self.in_indices)
        return tuple(3 + k in self.in_indices for k in range(3)) + (rot, rot, rot)

    def inputs(self, v: iv.Value, R: iv.Value) -> iv.Value:
        """Network input `(B, len(in))` from `v (B, 3)`, `R (B, 3, 3)` (state `[p, v, vec R]`)."""
        entries: list[Any] = [0.0, 0.0, 0.0] + [v[..., i] for i in range(3)]
        entries += [R[..., i, j] for i in range(3) for j in range(3)]
        return iv.stack([entries[i] for i in self.in_indices], dim=-1)

    def theta(self, z: iv.Value, dz: Tensor | None = None, *,
              lift: bool = False) -> tuple[iv.Value, iv.Value | None]:
        """`Theta (B, rows, cols)` and, if `dz (len(in),)` is given, its derivative along dz.

        `lift` (enclosures): the input's remainder and each hidden layer's (tanh and tanh'
        remainders) become fresh symbols (`iv.lift`), so the next linear map keeps their signs
        instead of summing `|W| rad`; `lifted_symbols` counts what that adds."""
        if lift:
            z = iv.lift(z)
        for weight, bias in self.layers[:-1]:
            a = iv.linear(z, weight, bias)
            dz = None if dz is None else iv.mul(iv.dtanh(a), iv.linear(dz, weight, None))
            z = iv.tanh(a)
            if lift:
                z = iv.lift(z, max(iv.symbols(z), iv.symbols(dz)))
                dz = None if dz is None else iv.lift(dz, iv.symbols(z))
        weight, bias = self.layers[-1]
        shape = (*z.shape[:-1], self.rows, self.cols)
        out = iv.linear(z, weight, bias).reshape(*shape)
        return out, None if dz is None else iv.linear(dz, weight, None).reshape(*shape)

    def lifted_symbols(self, derivative: bool) -> int:
        """Symbols `theta(..., lift=True)` adds: one per input, per hidden unit, and per hidden
        unit of the derivative if `derivative`."""
        hidden = sum(w.shape[0] for w, _ in self.layers[:-1])
        return len(self.in_indices) + hidden * (2 if derivative else 1)

    def sup_norms(self, box: StateBox, dz: Tensor | None) -> tuple[float, float]:
        """Upper bounds of `||Theta||_F` and `||d_dz Theta||_F` over the box (one enclosure)."""
        lo, hi = box.tensors()
        cell = iv.Interval.from_bounds(lo, hi)[None]
        R = iv.rotation_from_euler(cell[..., 3:6])
        theta, dtheta = self.theta(self.inputs(cell[..., 0:3], R), dz)

        def norm(t: iv.Interval) -> float:
            return float(iv.round_up(torch.linalg.vector_norm(iv.max_deviation(t, 0.0 * t.mid))))

        return norm(theta), (0.0 if dtheta is None else norm(dtheta))

    def gram(self, theta: iv.Value) -> iv.Value:
        """`W = Theta^T Theta + I / m_up`."""
        eye = torch.eye(self.cols, dtype=_DT) / self.m_up
        return iv.add(iv.matmul(iv.transpose(theta), theta), eye)


def lipschitz_parts(net: MetricNetwork, box: StateBox, dz: Tensor | None) -> dict[str, float]:
    """Global bounds over the box, per unit of `||d xi||_w >= ||d z||_2` (network input z).

    With `P_k = prod_{j<=k} ||W_j||_2`, `Pg_k = ||W_1 dz|| prod_{2<=j<=k} ||W_j||_2` (L layers):
    `Lip(Theta) <= P_L`, `||d_dz Theta|| <= Pg_L`, and differentiating
    `d_dz Theta = W_L D_{L-1} ... D_1 W_1 dz` (`D_k = diag tanh'(a_k)`, `|tanh''| <= c2`) gives
    `Lip(d_dz Theta) <= c2 P_L sum_{k<L} Pg_k`. `||d vec R||_F = sqrt 2 |sum_i drpy_i a_i|` with
    `a = (e1, Rx^T e2, R^T e3)`, whose Gram matrix has norm `1 + |sin p| <= 2`: `<= 2 |d rpy|`.
    """
    norms = [float(torch.linalg.matrix_norm(w, ord=2)) * (1.0 + 1e-12) for w, _ in net.layers]
    prods = [math.prod(norms[: k + 1]) for k in range(len(norms))]
    b_theta, b_dtheta = net.sup_norms(box, dz)
    if len(net.layers) > 1:  # hidden outputs lie in [-1, 1]
        w_last, b_last = net.layers[-1]
        bias = 0.0 if b_last is None else float(torch.linalg.vector_norm(b_last))
        b_theta = min(b_theta, norms[-1] * math.sqrt(w_last.shape[1]) + bias)
    parts = {"b_theta": b_theta * (1.0 + 1e-12), "l_theta": prods[-1]}
    if dz is not None:
        g1 = float(torch.linalg.vector_norm(net.layers[0][0] @ dz)) * (1.0 + 1e-12)
        pg = [g1 * math.prod(norms[1 : k + 1]) for k in range(len(norms))]
        parts["b_dtheta"] = min(b_dtheta, pg[-1]) * (1.0 + 1e-12)
        parts["l_dtheta"] = _TANH2 * prods[-1] * sum(pg[:-1])
    return parts

"""A global upper bound on lambda_max(W(x)) over every state, from the network weights alone.

`W = Theta^T Theta + I/m_up` with `vec(Theta) = W_L h + b_L` and `h = tanh(.)` in `[-1, 1]^H`
(the last hidden layer), so for every input
`lambda_max(W) = ||Theta||_2^2 + 1/m_up <= ||Theta||_F^2 + 1/m_up
             <= (||b_L||_2 + sum_j ||W_L[:, j]||_2)^2 + 1/m_up`.
When this is below `1/m_low` the metric's upper bound holds on the whole state space, and the
metric gridding is unnecessary. Only bounded activations (tanh) qualify.
"""

from __future__ import annotations

import math
from typing import Any

import torch

__all__ = ["ROUNDING_PAD", "metric_saturation_bound"]

ROUNDING_PAD = 1e-12  # relative pad for the float64 rounding of the few sums below


def metric_saturation_bound(metric: Any) -> float:
    """Upper bound of `sup_x lambda_max(W(x))` (inf when the activation is unbounded)."""
    spec = metric.spec
    if spec.activation != "tanh" or not spec.hidden:
        return math.inf
    last = metric.theta.layers[-1]
    with torch.no_grad():
        weight = last.weight.detach().to(torch.float64)
        col = torch.linalg.vector_norm(weight, dim=0).sum()
        bias = (torch.linalg.vector_norm(last.bias.detach().to(torch.float64))
                if last.bias is not None else torch.zeros((), dtype=torch.float64))
    theta_f = float(col + bias) * (1.0 + ROUNDING_PAD)
    return (theta_f * theta_f + 1.0 / metric.m_up) * (1.0 + ROUNDING_PAD)

"""Analytic derivatives through the hidden layers of an MLP (a stack of `nn.Linear` layers, each
followed by an elementwise activation), without `autograd.grad`.

Conventions: batch first; `z (B, k_in)` inputs, `h (B, H)` the last hidden activation; `r`
tangent or cotangent rows per sample. Forward mode: `da = dz W^T`, `dh = act'(a) da`; reverse
mode runs the same chain backwards. `SLOPES` gives `act'` from the pre-activation `a` and the
activation `h = act(a)`.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import Tensor, nn

__all__ = ["SLOPES", "hidden_and_jvp", "hidden_and_pullback"]

Activation = Callable[[Tensor], Tensor]
Slope = Callable[[Tensor, Tensor], Tensor]

# Derivative of each activation from its input `a` and output `h` (forward-mode tangents).
SLOPES: dict[str, Slope] = {
    "tanh": lambda a, h: 1.0 - h * h,
    "relu": lambda a, h: (a > 0).to(a.dtype),
    "softplus": lambda a, h: torch.sigmoid(a),
}


def hidden_and_jvp(hidden: Sequence[nn.Linear], act: Activation, slope: Slope, z: Tensor,
                   dz: Tensor) -> tuple[Tensor, Tensor]:
    """Last hidden activation `h (B, H)` of the layers `hidden` at `z (B, in)` and its tangents
    `dh (B, r, H)` along `dz (B, r, k)`, `k <= in` (the other inputs have zero tangent).

    With no hidden layer, `h = z` and `dh` is `dz` padded with zeros to `(B, r, in)`.
    """
    k = dz.shape[-1]
    if not hidden:
        return z, nn.functional.pad(dz, (0, z.shape[-1] - k))
    h, dh = z, dz
    for i, layer in enumerate(hidden):
        a = layer(h)
        weight = layer.weight[:, :k] if i == 0 else layer.weight
        h = act(a)
        dh = slope(a, h).unsqueeze(1) * (dh @ weight.T)
    return h, dh


def hidden_and_pullback(hidden: Sequence[nn.Linear], act: Activation, slope: Slope,
                        z: Tensor) -> tuple[Tensor, Callable[[Tensor], Tensor]]:
    """Last hidden activation `h (B, H)` of the layers `hidden` at `z (B, in)` and the map
    `g (B, r, H) -> g dh/dz (B, r, in)` (reverse mode; differentiable in the weights and `z`)."""
    saved, h = [], z
    for layer in hidden:
        a = layer(h)
        h = act(a)
        saved.append((layer.weight, slope(a, h)))

    def pullback(g: Tensor) -> Tensor:
        for weight, s in reversed(saved):
            g = (g * s.unsqueeze(1)) @ weight
        return g

    return h, pullback

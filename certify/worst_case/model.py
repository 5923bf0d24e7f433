"""What the worst-case search reads of a checkpoint: float64 weights, plant matrices, boxes.

`CellModel` is what the search, the units, the bounds and the frontier use of a plant: the
chart box `lower, upper (d,)` and its `names`, `read()`, `input_vertices()`, `robust`, the
dimensions `n, m, p` of the states and inputs and `to_states(theta) -> (x, x_star)` (the chart,
for the plain evaluator). `LinearModel` (here) and `certify.worst_case.pvtol_model.PvtolModel`
implement it; `certify.worst_case.plants` picks one by the plant's name and its enclosure
(`plants.enclose(model, lo, hi, gain) -> CellBlocks`: the enclosure modules read the models, so
a method here would make each pair of modules import the other).

`LinearModel.from_checkpoint(ckpt, domain)` copies, once, everything the enclosures need: the
`linear` plant's constant matrices `A (n, n)`, `B (n, m)`, `B_w (n, p)`, `C (l, n)`, `D (l, m)`
(exact float64 copies of the stored ones), the layers of the metric's Theta net and of the
controller's K1, K2 nets (`rccm_verify.networks`: tanh MLPs fed `x[in]`, or `cat(x[in], x*[in])`
when paired), `m_up`, and the domain's boxes: the chart box of `theta = (x_star, err) (2 n,)`
(`BoxDomain.chart()`) and the `(u*, w)` box. `not_applicable_reason` says why a checkpoint is
out of scope (other plants, other network types, chart-input networks); `network_reason` is
the part on the networks, shared with the other plants.

Read coordinates (`LinearModel.read`): `err_i` is always read (the controller's `K2 eps`,
`eps = err`); `x_star_i` is read when `x_i` or `x*_i` feeds a network, or when the metric reads
a state entry `j` whose velocity `xdot_j` has `A[j, i] != 0` (`Wdot` sees `x` through
`xdot = A x + ...`). Nothing else reads `x*`: `Acal = A + B K`, `Ccal = C + D K` and `E_w = B_w`
are constant up to `K`. An unread coordinate is never split: the bound of a cell holds along
its whole range (the enclosure is taken over it and does not depend on it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import Tensor

from rccm_verify.errors import InputError

__all__ = ["CellModel", "LinearModel", "NetLayers", "network_reason", "not_applicable_reason",
           "net_layers"]

_DT = torch.float64
NetLayers = tuple[tuple[Tensor, Tensor | None], ...]  # (weight (out, in), bias (out,) | None)


def _net_reason(spec: Any, name: str) -> str | None:
    if spec is None:
        return f"the {name} has no MLP spec"
    if spec.activation != "tanh":
        return f"the {name} uses activation {spec.activation!r}; enclosures exist for tanh only"
    if getattr(spec, "inputs", "state") != "state":
        return f"the {name} reads chart coordinates; enclosures need state inputs"
    return None


def not_applicable_reason(ckpt: Any, domain: Any) -> str | None:
    """Why `LinearModel` cannot hold `ckpt` over `domain` ("not applicable: ..."), or None."""
    system = getattr(ckpt, "system", None)
    name = getattr(system, "name", None)
    if name != "linear":
        return (f"not applicable: the worst case over cells supports the linear and pvtol "
                f"plants only, got {name!r}")
    if not all(hasattr(domain, k) for k in ("x_star", "err", "u_star", "w", "chart")):
        return ("not applicable: needs a box domain (x_star, err, u_star, w), "
                f"got {type(domain).__name__}")
    return network_reason(ckpt)


def network_reason(ckpt: Any) -> str | None:
    """Why the enclosures cannot hold the networks of `ckpt` ("not applicable: ..."), or None:
    they need a `DualMetric` on state entries (unpaired) and a `Controller`, all tanh MLPs."""
    metric, ctrl = getattr(ckpt, "metric", None), getattr(ckpt, "controller", None)
    if getattr(getattr(metric, "theta", None), "layers", None) is None:
        return f"not applicable: the metric is no DualMetric ({type(metric).__name__})"
    if getattr(metric.spec, "paired", False):
        return "not applicable: the metric network is paired (reads x*)"
    if getattr(ctrl, "k1", None) is None or getattr(ctrl, "k2", None) is None:
        return f"not applicable: the controller is no Controller ({type(ctrl).__name__})"
    for spec, what in ((metric.spec, "metric"), (ctrl.k1.spec, "K1 net"),
                       (ctrl.k2.spec, "K2 net")):
        reason = _net_reason(spec, what)
        if reason is not None:
            return f"not applicable: {reason}"
    return None


def net_layers(net: Any, what: str) -> NetLayers:
    """Float64 copies `((weight (out, in), bias (out,) | None), ...)` of an MLP's layers;
    `InputError` when a weight is not finite."""
    layers = tuple((lin.weight.detach().to(_DT).clone(),
                    None if lin.bias is None else lin.bias.detach().to(_DT).clone())
                   for lin in net.layers)
    if not all(bool(torch.isfinite(w).all()) and (b is None or bool(torch.isfinite(b).all()))
               for w, b in layers):
        raise InputError(f"the {what} weights contain NaN or inf")
    return layers


def _matrix(value: Any) -> Tensor:
    return torch.tensor(value, dtype=_DT)


class CellModel(Protocol):
    """What the branch and bound uses of a plant (module docstring); `d` chart coordinates."""

    names: tuple[str, ...]  # (d,)
    lower: Tensor  # (d,) chart box
    upper: Tensor  # (d,)
    robust: bool

    @property
    def n(self) -> int:
        """Entries of a state `x` (and `x*`)."""

    @property
    def m(self) -> int:
        """Input dimension."""

    @property
    def p(self) -> int:
        """Disturbance dimension."""

    def read(self) -> tuple[bool, ...]:
        """`(d,)`: the chart coordinates some block reads (the others are never split)."""

    def input_vertices(self) -> Tensor:
        """`(2^(m+p), m + p)` vertices of the `(u*, w)` box, in a fixed order."""

    def to_states(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        """`(x, x_star) (N, n)` at chart points `theta (N, d)`, as the domain's chart maps them."""


@dataclass(frozen=True)
class LinearModel:
    """The data of one checkpoint and domain (see the module docstring); shapes in comments."""

    A: Tensor  # (n, n)
    B: Tensor  # (n, m)
    Bw: Tensor  # (n, p); zero when the checkpoint is not robust (plain CCM)
    C: Tensor  # (l, n)
    D: Tensor  # (l, m)
    m_up: float
    metric: NetLayers
    metric_in: tuple[int, ...]
    k1: NetLayers
    k1_in: tuple[int, ...]
    k1_paired: bool
    k2: NetLayers
    k2_in: tuple[int, ...]
    k2_paired: bool
    hidden: int  # H: K1 (m, H), K2 (H, q)
    robust: bool
    names: tuple[str, ...]  # chart coordinate names, (2 n,)
    lower: Tensor  # (2 n,) chart box
    upper: Tensor  # (2 n,)
    input_lower: Tensor  # (m + p,) the (u*, w) box
    input_upper: Tensor  # (m + p,)

    @property
    def n(self) -> int:
        """State dimension (also q for the linear plant)."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Input dimension."""
        return int(self.B.shape[1])

    @property
    def p(self) -> int:
        """Disturbance dimension."""
        return int(self.Bw.shape[1])

    @staticmethod
    def from_checkpoint(ckpt: Any, domain: Any) -> LinearModel:
        """Copy what the enclosures need; `InputError` ("not applicable: ...") when out of scope."""
        reason = not_applicable_reason(ckpt, domain)
        if reason is not None:
            raise InputError(reason)
        params = ckpt.system.params_dict()
        A, B, Bw, C, D = (_matrix(params[k]) for k in ("A", "B", "Bw", "C", "D"))
        if not ckpt.robust:
            Bw = torch.zeros_like(Bw)
        metric, ctrl = ckpt.metric, ckpt.controller
        chart = domain.chart()
        u_box, w_box = domain.input_boxes()
        return LinearModel(
            A=A, B=B, Bw=Bw, C=C, D=D, m_up=float(metric.m_up),
            metric=net_layers(metric.theta, "metric"), metric_in=tuple(metric.spec.in_indices),
            k1=net_layers(ctrl.k1, "K1"), k1_in=tuple(ctrl.k1.spec.in_indices),
            k1_paired=bool(ctrl.k1.spec.paired),
            k2=net_layers(ctrl.k2, "K2"), k2_in=tuple(ctrl.k2.spec.in_indices),
            k2_paired=bool(ctrl.k2.spec.paired), hidden=int(ctrl.hidden_dim),
            robust=bool(ckpt.robust), names=tuple(chart.names),
            lower=chart.lower.to(_DT).clone(), upper=chart.upper.to(_DT).clone(),
            input_lower=torch.tensor(tuple(u_box.low) + tuple(w_box.low), dtype=_DT),
            input_upper=torch.tensor(tuple(u_box.high) + tuple(w_box.high), dtype=_DT))

    def read(self) -> tuple[bool, ...]:
        """`(2 n,)`: which chart coordinates `(x_star, err)` some block reads (module docstring)."""
        n = self.n
        nets = set(self.metric_in) | set(self.k1_in) | set(self.k2_in)
        via_xdot = {i for j in self.metric_in for i in range(n) if float(self.A[j, i]) != 0.0}
        x_star = tuple(i in nets or i in via_xdot for i in range(n))
        return x_star + (True,) * n

    def input_vertices(self) -> Tensor:
        """`(2^(m+p), m + p)` vertices of the `(u*, w)` box, in a fixed order."""
        k = self.m + self.p
        idx = torch.arange(2 ** k)
        bits = ((idx[:, None] >> torch.arange(k)[None, :]) & 1).to(torch.bool)
        return torch.where(bits, self.input_upper, self.input_lower)

    def to_states(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        """`(x, x_star) (N, n)` at chart points `theta = (x_star, err) (N, 2 n)`: `x = x_star +
        err`, as the chart maps it (`BoxDomain.chart`)."""
        n = self.n
        x_star, err = theta[:, :n], theta[:, n:]
        return x_star + err, x_star

"""What the worst-case search reads of a `pvtol` checkpoint (`certify.worst_case.model.CellModel`).

The planar quadrotor (`rccm_verify.systems.pvtol`): states `x = (p, v, vec R, phi_dot) (9,)`,
intrinsic coordinates `(dp, dv, dphi, dphi_dot) (6,)`, `m = 2`, `p = 1`. Its domain's chart
(`PVTOLDomain.chart`) has `d = 12` coordinates `theta = (ref, err)`, each `(p_x, p_z, v_x, v_z,
phi, phi_dot)`: `x* = chart^-1(ref)`, `x = chart^-1(clip(ref + err))` (clipped to the `state`
box when the domain has one), `R = exp(phi)`. `PvtolModel.from_checkpoint` copies the float64
layers of the three nets (state inputs, as `LinearModel`), the plant's constants (gravity, the
input matrix `E (6, 2)` exactly as `PVTOL.E` gives it, the output), the chart box, the clip box
and the `(u*, w)` box; the domain itself is kept for `to_states` (its own chart map).

Read coordinates: every coordinate can move a block, except `p*` without a `state` box (then
`eps_p = err_p` and no net reads `p*`; positions never enter the fields). With a `state` box
`p*` moves `eps_p = clip(p* + err_p) - p*` where the clip is active, so it is split too.
Scope (`pvtol_reason`): the angle error `log(R*^T R)` must equal `phi - phi*` on the whole chart
box (`|phi - phi*| < pi` everywhere), so the enclosure needs no branch of the logarithm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from certify.worst_case.model import NetLayers, net_layers, network_reason
from rccm_verify.errors import InputError

__all__ = ["PvtolModel", "pvtol_reason", "ANGLE"]

_DT = torch.float64
ANGLE = 4  # the angle's column in each half of the chart, (p_x, p_z, v_x, v_z, phi, phi_dot)


def _boxes(domain: Any) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None]:
    """`ref`, `err` bounds `(2, 6)` each and the `state` box's `(6,)` low, high (or None)."""
    ref = torch.tensor((domain.ref.low, domain.ref.high), dtype=_DT)
    err = torch.tensor((domain.err.low, domain.err.high), dtype=_DT)
    state = getattr(domain, "state", None)
    if state is None:
        return ref, err, None, None
    return ref, err, torch.tensor(state.low, dtype=_DT), torch.tensor(state.high, dtype=_DT)


def _largest_angle_error(domain: Any) -> float:
    """An upper bound of `|phi - phi*|` over the chart box, `phi = clip(phi* + e_phi)`: `|e_phi|`
    when nothing clips or the state box holds every `phi*` (a clip onto an interval holding
    `phi*` moves no point away from it), else from the clipped range's ends."""
    ref, err, low, high = _boxes(domain)
    by_err = float(err[:, ANGLE].abs().max())
    if low is None or (low[ANGLE] <= ref[0, ANGLE] and ref[1, ANGLE] <= high[ANGLE]):
        return by_err
    a_lo = torch.clamp(ref[0, ANGLE] + err[0, ANGLE], float(low[ANGLE]), float(high[ANGLE]))
    a_hi = torch.clamp(ref[1, ANGLE] + err[1, ANGLE], float(low[ANGLE]), float(high[ANGLE]))
    return float(torch.maximum(a_hi - ref[0, ANGLE], ref[1, ANGLE] - a_lo).abs())


def pvtol_reason(ckpt: Any, domain: Any) -> str | None:
    """Why `PvtolModel` cannot hold `ckpt` over `domain` ("not applicable: ..."), or None."""
    if getattr(domain, "kind", None) != "pvtol" or not all(
            hasattr(domain, k) for k in ("ref", "err", "u_star", "w", "chart")):
        return f"not applicable: needs a pvtol domain, got {type(domain).__name__}"
    reason = network_reason(ckpt)
    if reason is not None:
        return reason
    if getattr(ckpt.system.params, "output", None) not in ("state", "position"):
        return f"not applicable: unknown pvtol output {ckpt.system.params.output!r}"
    bound = _largest_angle_error(domain)
    if not bound < 0.99 * math.pi:  # margin for the float bound of the box's corners
        return (f"not applicable: the angle error phi - phi* reaches {bound:.3g} rad on the "
                "chart box; the enclosures need it inside (-pi, pi) (no branch of log R*^T R)")
    return None


@dataclass(frozen=True)
class PvtolModel:
    """The data of one pvtol checkpoint and domain (module docstring); shapes in comments."""

    gravity: float
    E: Tensor  # (6, 2), PVTOL.E: rows v_z (1/m, 1/m) and phi_dot (arm/J, -arm/J)
    output: str  # "state" (Ccal = I6) or "position" (Ccal = [I2 0])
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
    names: tuple[str, ...]  # (12,) chart coordinate names
    lower: Tensor  # (12,) chart box
    upper: Tensor  # (12,)
    clip_low: Tensor | None  # (6,) the state box (chart coordinates), None: no clipping
    clip_high: Tensor | None
    input_lower: Tensor  # (3,) the (u*, w) box
    input_upper: Tensor  # (3,)
    domain: Any  # its chart maps the plain evaluator's points

    n = 9  # state entries
    q = 6  # intrinsic coordinates

    @property
    def m(self) -> int:
        """Input dimension (2 rotor thrusts)."""
        return int(self.E.shape[1])

    @property
    def p(self) -> int:
        """Disturbance dimension (1)."""
        return 1

    @property
    def l(self) -> int:  # noqa: E743
        """Output dimension: 6 (`"state"`) or 2 (`"position"`)."""
        return 6 if self.output == "state" else 2

    @staticmethod
    def from_checkpoint(ckpt: Any, domain: Any) -> PvtolModel:
        """Copy what the enclosures need; `InputError` ("not applicable: ...") when out of scope."""
        reason = pvtol_reason(ckpt, domain)
        if reason is not None:
            raise InputError(reason)
        system = ckpt.system
        E = system.E(torch.zeros(1, 9, dtype=_DT))[0].clone()
        metric, ctrl = ckpt.metric, ckpt.controller
        chart = domain.chart()
        _, _, low, high = _boxes(domain)
        u_box, w_box = domain.input_boxes()
        return PvtolModel(
            gravity=float(system.params.gravity), E=E, output=str(system.params.output),
            m_up=float(metric.m_up),
            metric=net_layers(metric.theta, "metric"), metric_in=tuple(metric.spec.in_indices),
            k1=net_layers(ctrl.k1, "K1"), k1_in=tuple(ctrl.k1.spec.in_indices),
            k1_paired=bool(ctrl.k1.spec.paired),
            k2=net_layers(ctrl.k2, "K2"), k2_in=tuple(ctrl.k2.spec.in_indices),
            k2_paired=bool(ctrl.k2.spec.paired), hidden=int(ctrl.hidden_dim),
            robust=bool(ckpt.robust), names=tuple(chart.names),
            lower=chart.lower.to(_DT).clone(), upper=chart.upper.to(_DT).clone(),
            clip_low=low, clip_high=high,
            input_lower=torch.tensor(tuple(u_box.low) + tuple(w_box.low), dtype=_DT),
            input_upper=torch.tensor(tuple(u_box.high) + tuple(w_box.high), dtype=_DT),
            domain=domain)

    def read(self) -> tuple[bool, ...]:
        """`(12,)`: every coordinate but `p*` when nothing clips the tracked state (module
        docstring)."""
        nets = set(self.metric_in) | set(self.k1_in) | set(self.k2_in)
        p_star = self.clip_low is not None or bool(nets & {0, 1})
        return (p_star, p_star) + (True,) * 10

    def input_vertices(self) -> Tensor:
        """`(8, 3)` vertices of the `(u*, w)` box, in the order of `LinearModel.input_vertices`."""
        k = self.m + self.p
        idx = torch.arange(2 ** k)
        bits = ((idx[:, None] >> torch.arange(k)[None, :]) & 1).to(torch.bool)
        return torch.where(bits, self.input_upper, self.input_lower)

    def to_states(self, theta: Tensor) -> tuple[Tensor, Tensor]:
        """`(x, x_star) (N, 9)` at chart points `theta (N, 12)`: the domain's own chart map."""
        return self.domain.chart().to_states(theta)

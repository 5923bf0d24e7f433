"""The networks of a checkpoint: the `metric` and `controller` entries written from a
`DualMetric` and a `Controller`, and read back into modules after every spec and weight tensor
is checked.

    metric {spec, q, m_up, state_dict}
    controller {k1: {spec, state_dict}, k2: {spec, state_dict}}

Specs are `MLPSpec.to_dict()`; state dicts hold detached CPU tensors, each of the shape its spec
gives. A spec without `inputs` reads state entries (every checkpoint written before chart
networks existed); `inputs = "chart"` reads the plant's chart coordinates, so the system must
have the chart hook. Problems raise `CheckpointError` naming the dotted key.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor, nn

from rccm_verify.errors import CheckpointError, UserError
from rccm_verify.io.plain_data import need
from rccm_verify.networks import MLP, Controller, DualMetric, MLPSpec, chart_map_for

__all__ = ["networks_to_dict", "networks_from_dict"]


def _state(module: nn.Module) -> dict[str, Tensor]:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


def networks_to_dict(metric: DualMetric, controller: Controller) -> dict[str, Any]:
    """`{"metric": ..., "controller": ...}`, the two checkpoint entries of the modules."""
    return {
        "metric": {"spec": metric.spec.to_dict(), "q": metric.q, "m_up": metric.m_up,
                   "state_dict": _state(metric.theta)},
        "controller": {name: {"spec": net.spec.to_dict(), "state_dict": _state(net)}
                       for name, net in (("k1", controller.k1), ("k2", controller.k2))},
    }


def _build_mlp(entry: Any, where: str, dtype: torch.dtype) -> tuple[MLPSpec, dict[str, Tensor]]:
    """Spec and validated state dict (cast to `dtype`) of one network entry at path `where`."""
    spec_data = need(entry, "spec", Mapping, where)
    state = need(entry, "state_dict", Mapping, where)
    try:
        spec = MLPSpec.from_dict(spec_data, where=f"{where}.spec")
    except UserError as exc:
        raise CheckpointError(f"invalid network spec: {exc}") from None
    expected = MLP(spec).state_dict()
    for key in state:
        if key not in expected:
            raise CheckpointError(f"{where}.state_dict: unexpected key '{key}' for its spec")
    tensors = {}
    for key, ref in expected.items():
        label = f"{where}.state_dict.{key}"
        if key not in state:
            raise CheckpointError(f"{label}: missing")
        value = state[key]
        if not isinstance(value, Tensor) or not value.is_floating_point():
            raise CheckpointError(f"{label}: expected a floating-point tensor")
        if value.shape != ref.shape:
            raise CheckpointError(
                f"{label}: shape {tuple(value.shape)} does not match the spec's {tuple(ref.shape)}"
            )
        if not torch.isfinite(value).all():
            raise CheckpointError(f"{label}: contains NaN or inf")
        tensors[key] = value.to(dtype)
    return spec, tensors


def networks_from_dict(data: Mapping[str, Any], system: Any, m_up: float, dtype: torch.dtype,
                       trainable: bool) -> tuple[DualMetric, Controller]:
    """The metric and controller of checkpoint dict `data` for `system`, in `dtype`, in eval
    mode with `requires_grad = trainable`; `m_up` is the checkpoint's scalar, which the metric
    entry must repeat."""
    entry = need(data, "metric", Mapping)
    q = need(entry, "q", int, "metric")
    stored_m_up = float(need(entry, "m_up", (int, float), "metric"))
    if q != system.q or stored_m_up != m_up:
        raise CheckpointError(f"metric: q = {q}, m_up = {stored_m_up} disagree with the system "
                              f"(q = {system.q}) or the scalars (m_up = {m_up})")
    ctrl = need(data, "controller", Mapping)
    spec_w, state_w = _build_mlp(entry, "metric", dtype)
    spec_1, state_1 = _build_mlp(need(ctrl, "k1", Mapping, "controller"), "controller.k1", dtype)
    spec_2, state_2 = _build_mlp(need(ctrl, "k2", Mapping, "controller"), "controller.k2", dtype)
    try:
        metric = DualMetric(spec_w, q, m_up, chart=chart_map_for((spec_w,), system))
        controller = Controller(spec_1, spec_2, system)
    except UserError as exc:
        raise CheckpointError(f"networks do not fit the system: {exc}") from None
    # Cast before copying the weights in: a module built in the default dtype (float32) would
    # round float64-stored weights on `load_state_dict`, and the certificate would describe a
    # network other than the stored one.
    metric.to(dtype)
    controller.to(dtype)
    metric.theta.load_state_dict(state_w)
    controller.k1.load_state_dict(state_1)
    controller.k2.load_state_dict(state_2)
    for module in (metric, controller):
        module.eval().requires_grad_(trainable)
    return metric, controller

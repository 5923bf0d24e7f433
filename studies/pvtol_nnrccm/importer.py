"""Convert the NNRCCM planar-quadrotor checkpoints (Sharma, Zhao, Hovakimyan, "Learning
Tube-Certified Control Using Robust Contraction Metrics"; `log_PVTOL/model_best*.pth.tar`) into
ours, for the plant `pvtol`.

The peer's state is `(p_x, p_z, phi, v_x, v_z, phi_dot)`; ours stores `R = exp(phi)`, and our
intrinsic coordinates are `(dp_x, dp_z, dv_x, dv_z, dphi, dphi_dot)`: the peer's coordinate `i`
is our intrinsic coordinate `PEER_TO_OURS[i]`. The peer's networks read `(phi, v_x)` (metric)
and `(phi, v_x, phi_ref, v_x_ref)` (controller), so they become chart networks
(`MLPSpec(inputs="chart")`) on the plant's chart `(p_x, p_z, phi, v_x, v_z, phi_dot)`
(`PVTOL.state_to_chart`, `phi = atan2(R10, R00)`) at its indices `(2, 3)`, with the weights
unchanged but for the permutation of the output rows:
- metric: `W_peer = Rm^T Rm + w_lb I`, `Rm = reshape(model_W(z), (6, 6))`; ours is
  `Theta = Rm P` with `P[i, PEER_TO_OURS[i]] = 1`, so `W = P^T W_peer P`, `m_up = 1 / w_lb`.
- controller: `u = w2 tanh(w1 xe) + uref`, `xe` the peer's error; ours is `K1 = w2`,
  `K2 = w1 P` (our `eps` is the peer's `xe` reordered, with the angle error `log(R*^T R)`, equal
  to `phi - phi_ref` while `|phi - phi_ref| < pi`, as on the peer's domain).
Rates: the peer's NNRCCM conditions use `lambda M` where ours use `2 lam M`, so the robust
models are stored with `lam = lambda / 2` (0.25 for the trained 0.5); the C3M baseline already
uses `2 lambda M`, so its `lam = lambda`. The peer bounds W below only, so `m_low` of the robust
models is the reciprocal of the weights' global bound on `lambda_max(W)`
(`certify.gridding.metric_bound`), valid at every state; the CCM's is its trained `1 / w_ub`.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from certify.gridding.metric_bound import metric_saturation_bound
from rccm_verify.errors import CheckpointError, InputError
from rccm_verify.io.foreign_weights import checked_state_dict
from rccm_verify.io.checkpoint import save_checkpoint
from rccm_verify.io.provenance import sha256_file
from rccm_verify.networks import Controller, DualMetric, MLPSpec
from rccm_verify.systems.pvtol.domain import default_domain
from rccm_verify.systems.pvtol.dynamics import OUTPUTS, PVTOL, PVTOLParams
from studies.pvtol_nnrccm.loader import load_nnrccm_file

__all__ = ["PEER_TO_OURS", "CHART_INPUTS", "SOURCE", "convert_nnrccm", "import_nnrccm"]

SOURCE = "NNRCCM public code (viveksharmaaa/NNRCCM, log_PVTOL; Sharma, Zhao, Hovakimyan)"
PEER_TO_OURS = (0, 1, 4, 2, 3, 5)  # peer coordinate i -> our intrinsic coordinate
CHART_INPUTS = (2, 3)  # (phi, v_x) in the plant's chart, the peer's effective dims 2:4
_HIDDEN = 128
_SHAPES = {
    "model_W": {"0.weight": (128, 2), "0.bias": (128,), "2.weight": (36, 128)},
    "model_u_w1": {"0.weight": (128, 4), "0.bias": (128,), "2.weight": (108, 128),
                   "2.bias": (108,)},
    "model_u_w2": {"0.weight": (128, 4), "0.bias": (128,), "2.weight": (36, 128),
                   "2.bias": (36,)},
}
_TOP = {"args", "precs", "model_W", "model_Wbot", "model_u_w1", "model_u_w2", "alpha", "mu",
        "alpha_ref", "mu_ref"}
_GAIN_KEYS = {"state": ("alpha", "mu"), "position": ("alpha_ref", "mu_ref")}


def _column_rows(rows: int, cols: int) -> list[int]:
    """Row order of a last layer whose `(rows, cols)` output gets its columns permuted:
    our output entry `r * cols + PEER_TO_OURS[j]` is the peer's `r * cols + j`."""
    order = [0] * (rows * cols)
    for r in range(rows):
        for j in range(cols):
            order[r * cols + PEER_TO_OURS[j]] = r * cols + j
    return order


def _state_dict(data: Mapping[str, Any], key: str) -> dict[str, Tensor]:
    sd = data.get(key)
    if not isinstance(sd, Mapping):
        raise CheckpointError(f"missing state dict {key!r} (not an NNRCCM PVTOL model file?)")
    return checked_state_dict(sd, key, _SHAPES[key])


def _positive(data: Mapping[str, Any], key: str) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise CheckpointError(f"{key}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise CheckpointError(f"{key}: expected a positive finite number, got {value}")
    return value


def _args(data: Mapping[str, Any]) -> dict[str, Any]:
    args = data.get("args")
    if not isinstance(args, argparse.Namespace):
        raise CheckpointError("missing 'args' (not an NNRCCM PVTOL model file?)")
    out = {k: v for k, v in vars(args).items()
           if isinstance(v, (str, int, float, bool)) or v is None}
    if out.get("task") != "PVTOL":
        raise CheckpointError(f"args.task is {out.get('task')!r}, not 'PVTOL'")
    for key in ("_lambda", "w_lb"):
        _positive(out, key)
    return out


def _networks(data: Mapping[str, Any], system: PVTOL, w_lb: float
              ) -> tuple[DualMetric, Controller]:
    """Our float64 chart networks holding the peer's weights (output rows permuted)."""
    sd_w, sd_1, sd_2 = (_state_dict(data, k) for k in ("model_W", "model_u_w1", "model_u_w2"))
    metric = DualMetric(MLPSpec(CHART_INPUTS, (_HIDDEN,), 6, 6, out_bias=False, inputs="chart"),
                        q=6, m_up=1.0 / w_lb, chart=system.state_to_chart)
    k1 = MLPSpec(CHART_INPUTS, (_HIDDEN,), 2, 18, paired=True, inputs="chart")
    k2 = MLPSpec(CHART_INPUTS, (_HIDDEN,), 18, 6, paired=True, inputs="chart")
    controller = Controller(k1, k2, system)
    metric.to(torch.float64)
    controller.to(torch.float64)
    rows_w, rows_k2 = _column_rows(6, 6), _column_rows(18, 6)
    with torch.no_grad():
        first, last = metric.theta.layers
        first.weight.copy_(sd_w["0.weight"])
        first.bias.copy_(sd_w["0.bias"])
        last.weight.copy_(sd_w["2.weight"][rows_w])
        for net, sd, rows in ((controller.k1, sd_2, None), (controller.k2, sd_1, rows_k2)):
            first, last = net.layers
            first.weight.copy_(sd["0.weight"])
            first.bias.copy_(sd["0.bias"])
            last.weight.copy_(sd["2.weight"] if rows is None else sd["2.weight"][rows])
            last.bias.copy_(sd["2.bias"] if rows is None else sd["2.bias"][rows])
    return metric, controller


def _resolve_output(data: Mapping[str, Any], output: str | None, source: Any) -> str:
    """The output whose gain the file stores: `state` (alpha, mu) or `position` (the
    refinement's alpha_ref, mu_ref)."""
    if output is not None and output not in OUTPUTS:
        raise InputError(f"--output {output!r}: expected one of {', '.join(OUTPUTS)}")
    held = [name for name, keys in _GAIN_KEYS.items() if all(k in data for k in keys)]
    if not held:
        raise CheckpointError(f"{source}: no alpha/mu or alpha_ref/mu_ref (a robust NNRCCM "
                              "model file? the C3M baseline is format nnrccm-pvtol-ccm)")
    chosen = held[0] if output is None else output
    if chosen not in held:
        other = "model_best_ref.pth.tar" if chosen == "position" else "model_best.pth.tar"
        raise InputError(f"--output {chosen}: {Path(str(source)).name} holds the gain of the "
                         f"{held[0]} output only; the {chosen} output's is in {other}")
    return chosen


def convert_nnrccm(data: Mapping[str, Any], robust: bool = True, output: str | None = None,
                   source: Any = "file") -> dict[str, Any]:
    """The `save_checkpoint` fields (without provenance) and what provenance records, from a
    loaded model dict: `{"fields": {...}, "record": {...}}`."""
    if not isinstance(data, Mapping):
        raise CheckpointError(f"{source}: expected a dict of models, got {type(data).__name__}")
    unexpected = sorted(str(k) for k in set(data) - _TOP)
    if unexpected:
        raise CheckpointError(f"{source}: unexpected key {unexpected[0]!r}")
    args = _args(data)
    if robust:
        output = _resolve_output(data, output, source)
        a_key, m_key = _GAIN_KEYS[output]
        alpha, mu, lam = _positive(data, a_key), _positive(data, m_key), args["_lambda"] / 2.0
    else:
        if output not in (None, "state"):
            raise InputError(f"--output {output!r}: the CCM baseline has no gain, so no output "
                             "to choose (expected state or none)")
        if "alpha" in data or "alpha_ref" in data or "w_ub" not in args:
            raise CheckpointError(f"{source}: not the C3M baseline (it has alpha or no w_ub); "
                                  "robust models are format nnrccm-pvtol")
        output, alpha, mu, lam = "state", 1.0, 1.0, args["_lambda"]
    system = PVTOL(PVTOLParams(output=output))
    metric, controller = _networks(data, system, args["w_lb"])
    if robust:
        m_low = 1.0 / (metric_saturation_bound(metric) * (1.0 + 1e-12))
    else:
        m_low = 1.0 / _positive(args, "w_ub")
    scalars = {"alpha": alpha, "mu": mu, "lam": lam, "m_low": m_low, "m_up": 1.0 / args["w_lb"]}
    precs = data.get("precs")
    record = {
        "args": args,
        "precs": [float(v) for v in precs] if isinstance(precs, (tuple, list)) else [],
        "stored_scalars": {k: float(data[k]) for k in ("alpha", "mu", "alpha_ref", "mu_ref")
                           if k in data},
        "output": output,
        "lambda_peer": args["_lambda"],
        "rate_convention": ("our conditions use 2 lam M; the peer's NNRCCM Contraction uses "
                            "lambda M, so lam = lambda / 2" if robust else
                            "the C3M baseline uses 2 lambda M, as we do, so lam = lambda"),
        "m_low_source": ("1 / the weights' global bound on lambda_max(W) (the peer bounds W "
                         "below only)" if robust else "1 / args.w_ub"),
        "coordinates": "peer (p_x, p_z, phi, v_x, v_z, phi_dot) -> our intrinsic "
                       f"index {list(PEER_TO_OURS)}",
    }
    fields = dict(system=system, metric=metric, controller=controller, scalars=scalars,
                  domain=default_domain(system.params), seed=0, robust=robust,
                  metrics_history=[])
    return {"fields": fields, "record": record}


def import_nnrccm(source: str | os.PathLike[str], out: str | os.PathLike[str],
                  robust: bool = True, output: str | None = None) -> dict[str, Any]:
    """Convert the model file `source` into our checkpoint at `out` (atomic); returns its
    provenance. `robust`: an NNRCCM model (`model_best.pth.tar`, `model_best_ref.pth.tar`) or
    the C3M baseline (`model_best_CCM.pth.tar`, a plain CCM); `output`: "state", "position" or
    None (the output whose gain the file holds)."""
    if output is not None and output not in OUTPUTS:
        raise InputError(f"--output {output!r}: expected one of {', '.join(OUTPUTS)}")
    data = load_nnrccm_file(source)
    converted = convert_nnrccm(data, robust=robust, output=output, source=source)
    provenance = {"source": SOURCE, "source_file": Path(source).name,
                  "source_sha256": sha256_file(source),
                  "kind": "rccm" if robust else "ccm", **converted["record"]}
    save_checkpoint(out, **converted["fields"],
                    config={"imported_from": provenance["source_file"]}, provenance=provenance)
    return provenance

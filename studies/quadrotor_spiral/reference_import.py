"""Convert checkpoints of the public reference implementation (Lo, Qian, Liu; CDC 2026) into ours.

The foreign file is a `torch.save`d dict with `precs` (test loss and fractions), `alpha`, `miu`,
`lambda`, `epoch`, `optimizer` (read only by `infer_kind`), `model_Wbot` (unused) and three
float32 state dicts of `Sequential(Linear, Tanh, Linear)` modules:
- `model_W`: `0.weight (128, 12)`, `0.bias (128,)`, `2.weight (81, 128)` (no output bias);
  `Theta = reshape(W2 tanh(W0 x[3:15] + b0), (9, 9))` row-major, `W = Theta^T Theta + 0.1 I`.
- `model_u_w1`, `model_u_w2`: spectrally normalised layers (`weight_orig`, `weight_u`,
  `weight_v`, `bias`); effective weight `weight_orig / sigma`, `sigma = u . (weight_orig v)`.
  `A1 = reshape(w1(q), (45, 9))`, `A2 = reshape(w2(q), (4, 45))`, `q = [x[3:15], x*[3:15]]`,
  `u = A2 tanh(A1 x_e) + u*`: in our architecture `K1 = A2` (from w2) and `K2 = A1` (from w1).
Its conventions match ours with `tangent_scale = "unit"`, so the converted networks need no
change of coordinates. Robust and plain-CCM files share this layout; they differ in what was
trained: a robust run updates `alpha` and `miu` (the optimizer state holds Adam moments for two
0-d parameters), a CCM run never touches them (they keep their initial 0.8 and 0.4, with no
optimizer state for them). `infer_kind` reads that, and `import_reference` refuses to turn a
file whose alpha was never trained into a robust checkpoint. Loading keeps `weights_only=True`
and allows exactly the numpy scalar and dtype reconstructors the file needs; anything else in
the pickle is refused.
"""

from __future__ import annotations

import math
import os
import pickle
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor

from rccm_verify.io.checkpoint import save_checkpoint
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain
from rccm_verify.errors import CheckpointError
from rccm_verify.io.foreign_weights import checked_state_dict
from rccm_verify.networks import Controller, DualMetric, MLPSpec
from rccm_verify.io.provenance import sha256_file
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, QuadrotorParams

__all__ = [
    "load_reference_file",
    "spectral_effective",
    "reference_domain",
    "convert_reference",
    "infer_kind",
    "import_reference",
]

_M_UP, _M_LOW = 10.0, 0.1  # W = Theta^T Theta + 0.1 I (so M <= 10 I); its upper bound W <= 10 I
_HIDDEN = 128
_VEL_ROT = tuple(range(3, 15))
_ALLOWED_TOP = {"precs", "model_W", "model_Wbot", "model_u_w1", "model_u_w2", "alpha", "miu",
                "lambda", "optimizer", "epoch"}
_REQUIRED_TOP = ("model_W", "model_u_w1", "model_u_w2", "alpha", "miu", "lambda")
_SHAPES_W = {"0.weight": (128, 12), "0.bias": (128,), "2.weight": (81, 128)}


def _sn_shapes(n_in: int, n_out: int) -> dict[str, tuple[int, ...]]:
    return {"0.weight_orig": (_HIDDEN, n_in), "0.weight_u": (_HIDDEN,), "0.weight_v": (n_in,),
            "0.bias": (_HIDDEN,), "2.weight_orig": (n_out, _HIDDEN), "2.weight_u": (n_out,),
            "2.weight_v": (_HIDDEN,), "2.bias": (n_out,)}


_SHAPES_W1 = _sn_shapes(24, 405)
_SHAPES_W2 = _sn_shapes(24, 180)


def _safe_globals() -> list[Any]:
    allowed: list[Any] = [np.dtype]
    core = getattr(np, "_core", None) or np.core
    allowed.append(core.multiarray.scalar)
    for name in ("Float64DType", "Float32DType", "Int64DType", "BoolDType"):
        if hasattr(np.dtypes, name):
            allowed.append(getattr(np.dtypes, name))
    return allowed


def load_reference_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The foreign dict, loaded safely; `CheckpointError` (one line) for any problem."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    try:
        with torch.serialization.safe_globals(_safe_globals()):
            data = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        what = str(exc).split("Unsupported global:")[-1].split(" was not")[0].strip()
        raise CheckpointError(
            f"{path}: refused, the file holds objects other than tensors and numbers ({what[:80]})"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({first[:120]})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: expected a dict of models, got {type(data).__name__}")
    return data


def _state_dict(data: Mapping[str, Any], key: str, shapes: Mapping[str, tuple[int, ...]]
                ) -> dict[str, Tensor]:
    sd = data[key]
    if not isinstance(sd, Mapping):
        raise CheckpointError(f"{key}: expected a state dict, got {type(sd).__name__}")
    return checked_state_dict(sd, key, shapes)


def _scalar(data: Mapping[str, Any], key: str) -> float:
    value = data[key]
    if isinstance(value, Tensor) and value.numel() == 1:
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise CheckpointError(f"{key}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise CheckpointError(f"{key}: expected a positive finite number, got {value}")
    return value


def spectral_effective(weight_orig: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """`weight_orig / sigma`, `sigma = u . (weight_orig v)` (evaluation mode, no power step)."""
    sigma = torch.dot(u, weight_orig @ v)
    if not bool(torch.isfinite(sigma)) or float(sigma) == 0.0:
        raise CheckpointError("spectral normalisation: sigma is zero or not finite")
    return weight_orig / sigma


def reference_domain() -> QuadrotorDomain:
    """The reference implementation's training domain."""
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731 - symmetric box
    return QuadrotorDomain(
        ref_pos=sym(5.0, 5.0, 5.0),
        ref_vel=sym(2.0, 2.0, 2.0),
        ref_rpy=sym(1.0, 1.0, math.pi + 0.1),
        err_pos=sym(1.0, 1.0, 1.0),
        err_vel=sym(0.5, 0.5, 0.5),
        err_rpy=sym(0.3, 0.3, 0.3),
        u_star=Box((6.81, -0.3, -0.3, -0.3), (12.81, 0.3, 0.3, 0.3)),
        w=sym(0.5, 0.5, 0.5, 0.1, 0.1, 0.1),
    )


def convert_reference(data: Mapping[str, Any]) -> tuple[Quadrotor, DualMetric, Controller,
                                                         dict[str, float]]:
    """Our system, metric and controller (float64) and scalars from a loaded foreign dict."""
    unexpected = sorted(str(k) for k in set(data) - _ALLOWED_TOP)
    if unexpected:
        raise CheckpointError(f"unexpected key {unexpected[0]!r} (not a reference checkpoint?)")
    for key in _REQUIRED_TOP:
        if key not in data:
            raise CheckpointError(f"missing key {key!r} (not a reference checkpoint?)")
    sd_w = _state_dict(data, "model_W", _SHAPES_W)
    sd_w1 = _state_dict(data, "model_u_w1", _SHAPES_W1)
    sd_w2 = _state_dict(data, "model_u_w2", _SHAPES_W2)

    system = Quadrotor(QuadrotorParams(tangent_scale="unit"))
    metric = DualMetric(MLPSpec(_VEL_ROT, (_HIDDEN,), 9, 9, out_bias=False), q=9, m_up=_M_UP)
    k1 = MLPSpec(_VEL_ROT, (_HIDDEN,), 4, 45, paired=True)
    k2 = MLPSpec(_VEL_ROT, (_HIDDEN,), 45, 9, paired=True)
    controller = Controller(k1, k2, system)
    metric.to(torch.float64)
    controller.to(torch.float64)
    with torch.no_grad():
        layers = metric.theta.layers
        layers[0].weight.copy_(sd_w["0.weight"])
        layers[0].bias.copy_(sd_w["0.bias"])
        layers[1].weight.copy_(sd_w["2.weight"])
        for net, sd in ((controller.k1, sd_w2), (controller.k2, sd_w1)):
            for ours, theirs in ((0, "0"), (1, "2")):
                net.layers[ours].weight.copy_(spectral_effective(
                    sd[f"{theirs}.weight_orig"], sd[f"{theirs}.weight_u"],
                    sd[f"{theirs}.weight_v"]))
                net.layers[ours].bias.copy_(sd[f"{theirs}.bias"])
    scalars = {"alpha": _scalar(data, "alpha"), "mu": _scalar(data, "miu"),
               "lam": _scalar(data, "lambda"), "m_low": _M_LOW, "m_up": _M_UP}
    return system, metric, controller, scalars


def _plain_precs(precs: Any) -> list[float]:
    if not isinstance(precs, (tuple, list)):
        return []
    return [float(v) for v in precs if isinstance(v, (int, float, np.floating))]


def infer_kind(data: Mapping[str, Any]) -> str | None:
    """"rccm" if the optimizer state holds moments of 0-d parameters (alpha and mu were
    trained), "ccm" if it holds moments of the networks only, None without such a state."""
    opt = data.get("optimizer")
    state = opt.get("state") if isinstance(opt, Mapping) else None
    if not isinstance(state, Mapping) or not state:
        return None
    moments = [v.get("exp_avg") for v in state.values() if isinstance(v, Mapping)]
    if not any(isinstance(m, Tensor) for m in moments):
        return None
    return "rccm" if any(isinstance(m, Tensor) and m.ndim == 0 for m in moments) else "ccm"


def _resolve_kind(kind: str | None, inferred: str | None, source: Any) -> str:
    if kind is None:
        if inferred is None:
            raise CheckpointError(f"{source}: cannot tell a robust model from a plain CCM (no "
                                  "optimizer state in the file): pass --kind rccm or --kind ccm")
        return inferred
    if kind not in ("rccm", "ccm"):
        raise CheckpointError(f"--kind must be rccm or ccm, got {kind!r}")
    if kind == "rccm" and inferred == "ccm":
        raise CheckpointError(
            f"--kind rccm, but {source} is a plain CCM: its alpha and mu were never trained (no "
            "optimizer state for them), so a robust checkpoint would carry its untrained alpha "
            "as a gain; pass --kind ccm")
    return kind


def import_reference(source: str | os.PathLike[str], out: str | os.PathLike[str],
                     kind: str | None = None) -> dict[str, Any]:
    """Convert `source` into our checkpoint format at `out` (atomic); returns its provenance.

    `kind`: "rccm" (robust conditions) or "ccm" (plain CCM: disturbances ignored); None infers
    it (`infer_kind`). "rccm" for a file whose alpha was never trained is refused; "ccm" for a
    robust file is allowed (it claims less) and recorded in `provenance["kind_inferred"]`.
    """
    data = load_reference_file(source)
    system, metric, controller, scalars = convert_reference(data)
    inferred = infer_kind(data)
    kind = _resolve_kind(kind, inferred, source)
    epoch = data.get("epoch")
    provenance = {
        "source": "public reference implementation (loyilok515/CDC2026)",
        "source_file": Path(source).name,
        "source_sha256": sha256_file(source),
        "precs": _plain_precs(data.get("precs")),
        "epoch": int(epoch) if isinstance(epoch, int) else None,
        "kind": kind,
        "kind_inferred": inferred,
        "lambda_stored": scalars["lam"],
    }
    save_checkpoint(
        out, system=system, metric=metric, controller=controller, scalars=scalars,
        domain=reference_domain(), config={"imported_from": provenance["source_file"]},
        seed=0, robust=(kind == "rccm"), metrics_history=[], provenance=provenance,
    )
    return provenance

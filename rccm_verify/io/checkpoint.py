"""Versioned checkpoint format of trained (or imported) RCCM models.

A checkpoint is one `torch.save`d dict of plain data and tensors, loadable with
`torch.load(weights_only=True)` (no pickled code):

    format "rccm-verify-checkpoint", version 1,
    system {name, params}              params = `system.params_dict()` (incl. tangent_scale)
    metric {spec, q, m_up, state_dict}
    controller {k1: {spec, state_dict}, k2: {spec, state_dict}}
    scalars {alpha, mu, lam, m_low, m_up}, robust,
    domain (`{"kind", **domain.to_dict()}` or None; without kind: the system's registered
    domain type, see `rccm_verify.systems.domain`), config (resolved, plain), seed,
    versions, git_commit, metrics_history [dict], provenance {}, extra {} (plain data/tensors)

`save_checkpoint` writes atomically; `load_checkpoint` validates every entry and raises
`CheckpointError` with one line naming the problem, never a traceback from inside torch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from rccm_verify.io.atomic import atomic_path
from rccm_verify.config import dataclass_to_dict
from rccm_verify.systems.domain import Domain, domain_of_system, domain_to_dict
from rccm_verify.errors import CheckpointError, UserError
from rccm_verify.networks import MLP, Controller, DualMetric, MLPSpec
from rccm_verify.io.provenance import git_commit as _git_commit
from rccm_verify.io.provenance import package_versions
from rccm_verify.io.safe_load import safe_torch_load

__all__ = [
    "FORMAT",
    "VERSION",
    "Checkpoint",
    "checkpoint_to_dict",
    "checkpoint_from_dict",
    "save_checkpoint",
    "load_checkpoint",
]

FORMAT = "rccm-verify-checkpoint"
VERSION = 1
SCALARS = ("alpha", "mu", "lam", "m_low", "m_up")
_TOP_KEYS = ("format", "version", "system", "metric", "controller", "scalars", "robust", "domain",
             "config", "seed", "versions", "git_commit", "metrics_history", "provenance", "extra")


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint: the system, the networks (in the requested dtype, eval mode) and the
    stored scalars and records. `sha256` is that of the file's bytes (None for an in-memory dict)."""

    system: Any
    metric: DualMetric
    controller: Controller
    alpha: float
    mu: float
    lam: float
    m_low: float
    m_up: float
    robust: bool
    domain: Domain | None
    config: dict[str, Any]
    seed: int
    versions: dict[str, str]
    git_commit: str
    metrics_history: list[dict[str, Any]]
    provenance: dict[str, Any]
    extra: dict[str, Any]
    sha256: str | None
    path: Path | None


def _plain(value: Any, where: str, *, tensors: bool = False) -> Any:
    """Deep copy of plain data (dict with str keys, list, tuple, str, int, float, bool, None);
    0-d tensors and numpy scalars become Python numbers; other tensors only if `tensors`."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, Mapping):
        bad = [k for k in value if not isinstance(k, str)]
        if bad:
            raise CheckpointError(f"{where}: keys must be strings, got {bad[0]!r}")
        return {k: _plain(v, f"{where}.{k}", tensors=tensors) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]", tensors=tensors) for i, v in enumerate(value)]
    if isinstance(value, Tensor):
        if tensors:
            return value.detach().cpu().clone()
        if value.numel() == 1 and value.ndim == 0:
            return value.item()
    if type(value).__module__ == "numpy" and hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        return value.item()
    raise CheckpointError(f"{where}: cannot store a {type(value).__name__} (plain data only)")


def _state(module: nn.Module) -> dict[str, Tensor]:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


def checkpoint_to_dict(
    *,
    system: Any,
    metric: DualMetric,
    controller: Controller,
    scalars: Mapping[str, float],
    domain: Domain | None,
    config: Mapping[str, Any],
    seed: int,
    robust: bool,
    metrics_history: list[Mapping[str, Any]] | tuple = (),
    provenance: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
    versions: Mapping[str, str] | None = None,
    git_commit: str | None = None,
) -> dict[str, Any]:
    """The checkpoint dict of the given modules and records (validated as `load` would).

    `scalars` holds exactly alpha, mu, lam, m_low, m_up (floats); `config` is a plain dict or a
    config dataclass; `extra` may hold tensors (e.g. optimizer state for resuming); `versions`
    and `git_commit` default to the running environment's. Tensors are detached CPU copies.
    """
    if not isinstance(metric, DualMetric) or not isinstance(controller, Controller):
        raise CheckpointError("save: metric must be a DualMetric and controller a Controller")
    ctrl_sys = controller.system
    if (ctrl_sys.name, ctrl_sys.params_dict()) != (system.name, system.params_dict()):
        raise CheckpointError("save: the controller was built for a different system")
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        config = dataclass_to_dict(config)
    data = {
        "format": FORMAT,
        "version": VERSION,
        "system": {"name": system.name, "params": _plain(system.params_dict(), "system.params")},
        "metric": {"spec": metric.spec.to_dict(), "q": metric.q, "m_up": metric.m_up,
                   "state_dict": _state(metric.theta)},
        "controller": {name: {"spec": net.spec.to_dict(), "state_dict": _state(net)}
                       for name, net in (("k1", controller.k1), ("k2", controller.k2))},
        "scalars": _plain(dict(scalars), "scalars"),
        "robust": robust,
        "domain": None if domain is None else _plain(domain_to_dict(domain), "domain"),
        "config": _plain(config, "config"),
        "seed": seed,
        "versions": _plain(package_versions() if versions is None else versions, "versions"),
        "git_commit": _git_commit() if git_commit is None else git_commit,
        "metrics_history": _plain(list(metrics_history), "metrics_history"),
        "provenance": _plain(provenance or {}, "provenance"),
        "extra": _plain(extra or {}, "extra", tensors=True),
    }
    checkpoint_from_dict(data, dtype=torch.float64, source="refusing to save")  # what load would refuse
    return data


def save_checkpoint(path: str | os.PathLike[str], **fields: Any) -> dict[str, Any]:
    """Write `checkpoint_to_dict(**fields)` to `path` atomically; returns the dict written."""
    data = checkpoint_to_dict(**fields)
    with atomic_path(path) as tmp:
        torch.save(data, tmp)
    return data


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _need(data: Any, key: str, kind: type | tuple[type, ...], where: str = "") -> Any:
    """`data[key]` checked to be of `kind`; `where` is the dotted path of `data`."""
    if not isinstance(data, Mapping):
        raise CheckpointError(f"'{where}' must be a table, got {type(data).__name__}")
    if key not in data:
        raise CheckpointError(f"missing key '{_join(where, key)}'")
    value = data[key]
    numeric = kind in (int, float, (int, float))
    if not isinstance(value, kind) or (numeric and isinstance(value, bool)):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise CheckpointError(f"'{_join(where, key)}' must be {names}, got {type(value).__name__}")
    return value


def _build_mlp(entry: Any, where: str, dtype: torch.dtype) -> tuple[MLPSpec, dict[str, Tensor]]:
    """Spec and validated state dict (cast to `dtype`) of one network entry at path `where`."""
    spec_data = _need(entry, "spec", Mapping, where)
    state = _need(entry, "state_dict", Mapping, where)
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


def _scalars(data: Mapping[str, Any]) -> dict[str, float]:
    scalars = _need(data, "scalars", Mapping)
    unknown = [k for k in scalars if k not in SCALARS]
    if unknown:
        raise CheckpointError(f"unknown key 'scalars.{unknown[0]}'")
    out = {k: float(_need(scalars, k, (int, float), "scalars")) for k in SCALARS}
    bad = [k for k, v in out.items() if not (math.isfinite(v) and v > 0)]
    if bad:
        raise CheckpointError(f"scalars.{bad[0]} must be positive and finite, got {out[bad[0]]}")
    if out["m_low"] > out["m_up"]:
        raise CheckpointError(f"scalars: m_low = {out['m_low']} exceeds m_up = {out['m_up']}")
    return out


def _system(data: Mapping[str, Any]) -> Any:
    from rccm_verify.systems.base import make_system

    entry = _need(data, "system", Mapping)
    name = _need(entry, "name", str, "system")
    params = _need(entry, "params", Mapping, "system")
    try:
        return make_system(name, dict(params))
    except (UserError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"cannot build system {name!r}: {exc}") from None


def _domain(entry: Any, system: Any) -> Domain | None:
    """The stored domain, through the registry of `system`'s domain type (None if none)."""
    if entry is None:
        return None
    try:
        return domain_of_system(entry, system)
    except UserError as exc:
        raise CheckpointError(f"invalid domain: {exc}") from None


def _networks(data: Mapping[str, Any], system: Any, m_up: float, dtype: torch.dtype,
              trainable: bool) -> tuple[DualMetric, Controller]:
    entry = _need(data, "metric", Mapping)
    q = _need(entry, "q", int, "metric")
    stored_m_up = float(_need(entry, "m_up", (int, float), "metric"))
    if q != system.q or stored_m_up != m_up:
        raise CheckpointError(f"metric: q = {q}, m_up = {stored_m_up} disagree with the system "
                              f"(q = {system.q}) or the scalars (m_up = {m_up})")
    ctrl = _need(data, "controller", Mapping)
    spec_w, state_w = _build_mlp(entry, "metric", dtype)
    spec_1, state_1 = _build_mlp(_need(ctrl, "k1", Mapping, "controller"), "controller.k1", dtype)
    spec_2, state_2 = _build_mlp(_need(ctrl, "k2", Mapping, "controller"), "controller.k2", dtype)
    try:
        metric = DualMetric(spec_w, q, m_up)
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


def _parse(data: Any, dtype: torch.dtype, trainable: bool) -> dict[str, Any]:
    """The `Checkpoint` fields of a checkpoint dict (all but sha256 and path)."""
    if not isinstance(data, Mapping) or data.get("format") != FORMAT:
        raise CheckpointError(
            f"not an rccm-verify checkpoint (no format key '{FORMAT}'); reference "
            "checkpoints are converted with `python -m certify import-reference`"
        )
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"unsupported checkpoint version {data.get('version')!r} (this reads {VERSION})"
        )
    unknown = [k for k in data if k not in _TOP_KEYS]
    if unknown:
        raise CheckpointError(f"unknown key '{unknown[0]}'")
    system = _system(data)
    scalars = _scalars(data)
    metric, controller = _networks(data, system, scalars["m_up"], dtype, trainable)
    domain = _domain(data.get("domain"), system)
    history = _need(data, "metrics_history", list)
    if not all(isinstance(h, Mapping) for h in history):
        raise CheckpointError("metrics_history must be a list of tables")
    extra = data.get("extra") or {}
    if not isinstance(extra, Mapping):
        raise CheckpointError(f"'extra' must be a table, got {type(extra).__name__}")
    return dict(
        system=system, metric=metric, controller=controller, **scalars,
        robust=_need(data, "robust", bool), domain=domain,
        config=dict(_need(data, "config", Mapping)), seed=_need(data, "seed", int),
        versions=dict(_need(data, "versions", Mapping)),
        git_commit=_need(data, "git_commit", str), metrics_history=list(history),
        provenance=dict(_need(data, "provenance", Mapping)), extra=dict(extra),
    )


def checkpoint_from_dict(
    data: Any,
    *,
    dtype: torch.dtype = torch.float64,
    source: str = "checkpoint",
    sha256: str | None = None,
    path: Path | None = None,
    trainable: bool = False,
) -> Checkpoint:
    """Validate a checkpoint dict and rebuild system and networks (see `load_checkpoint`).

    Errors read `<source>: <problem naming the dotted key>`.
    """
    try:
        fields = _parse(data, dtype, trainable)
    except CheckpointError as exc:
        raise CheckpointError(f"{source}: {' '.join(str(exc).split())}") from None
    return Checkpoint(**fields, sha256=sha256, path=path)


def load_checkpoint(
    path: str | os.PathLike[str], dtype: torch.dtype = torch.float64, *, trainable: bool = False
) -> Checkpoint:
    """Load and validate a checkpoint file with `torch.load(weights_only=True)` on the CPU.

    Networks come back in `dtype`, in eval mode, with `requires_grad = trainable`. Any problem
    (missing, truncated or foreign file, unknown version, missing key, shape mismatch, non-finite
    weights, inconsistent system) raises `CheckpointError` with one line.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror or exc}") from None
    data = safe_torch_load(raw, f"checkpoint {path}")
    return checkpoint_from_dict(
        data, dtype=dtype, source=str(path), sha256=hashlib.sha256(raw).hexdigest(), path=path,
        trainable=trainable,
    )

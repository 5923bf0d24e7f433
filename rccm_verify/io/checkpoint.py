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
`CheckpointError` with one line naming the problem, never a traceback from inside torch. The
network entries are written and read by `rccm_verify.io.checkpoint_networks`, plain data is
copied and looked up by `rccm_verify.io.plain_data`.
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

from rccm_verify.io.atomic import atomic_path
from rccm_verify.config import dataclass_to_dict
from rccm_verify.systems.domain import Domain, domain_of_system, domain_to_dict
from rccm_verify.errors import CheckpointError, UserError
from rccm_verify.io.checkpoint_networks import networks_from_dict, networks_to_dict
from rccm_verify.io.plain_data import need, plain_copy
from rccm_verify.networks import Controller, DualMetric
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
        "system": {"name": system.name,
                   "params": plain_copy(system.params_dict(), "system.params")},
        **networks_to_dict(metric, controller),
        "scalars": plain_copy(dict(scalars), "scalars"),
        "robust": robust,
        "domain": None if domain is None else plain_copy(domain_to_dict(domain), "domain"),
        "config": plain_copy(config, "config"),
        "seed": seed,
        "versions": plain_copy(package_versions() if versions is None else versions, "versions"),
        "git_commit": _git_commit() if git_commit is None else git_commit,
        "metrics_history": plain_copy(list(metrics_history), "metrics_history"),
        "provenance": plain_copy(provenance or {}, "provenance"),
        "extra": plain_copy(extra or {}, "extra", tensors=True),
    }
    checkpoint_from_dict(data, dtype=torch.float64, source="refusing to save")  # what load would refuse
    return data


def save_checkpoint(path: str | os.PathLike[str], **fields: Any) -> dict[str, Any]:
    """Write `checkpoint_to_dict(**fields)` to `path` atomically; returns the dict written."""
    data = checkpoint_to_dict(**fields)
    with atomic_path(path) as tmp:
        torch.save(data, tmp)
    return data


def _scalars(data: Mapping[str, Any]) -> dict[str, float]:
    scalars = need(data, "scalars", Mapping)
    unknown = [k for k in scalars if k not in SCALARS]
    if unknown:
        raise CheckpointError(f"unknown key 'scalars.{unknown[0]}'")
    out = {k: float(need(scalars, k, (int, float), "scalars")) for k in SCALARS}
    bad = [k for k, v in out.items() if not (math.isfinite(v) and v > 0)]
    if bad:
        raise CheckpointError(f"scalars.{bad[0]} must be positive and finite, got {out[bad[0]]}")
    if out["m_low"] > out["m_up"]:
        raise CheckpointError(f"scalars: m_low = {out['m_low']} exceeds m_up = {out['m_up']}")
    return out


def _system(data: Mapping[str, Any]) -> Any:
    from rccm_verify.systems.base import make_system

    entry = need(data, "system", Mapping)
    name = need(entry, "name", str, "system")
    params = need(entry, "params", Mapping, "system")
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
    metric, controller = networks_from_dict(data, system, scalars["m_up"], dtype, trainable)
    domain = _domain(data.get("domain"), system)
    history = need(data, "metrics_history", list)
    if not all(isinstance(h, Mapping) for h in history):
        raise CheckpointError("metrics_history must be a list of tables")
    extra = data.get("extra") or {}
    if not isinstance(extra, Mapping):
        raise CheckpointError(f"'extra' must be a table, got {type(extra).__name__}")
    return dict(
        system=system, metric=metric, controller=controller, **scalars,
        robust=need(data, "robust", bool), domain=domain,
        config=dict(need(data, "config", Mapping)), seed=need(data, "seed", int),
        versions=dict(need(data, "versions", Mapping)),
        git_commit=need(data, "git_commit", str), metrics_history=list(history),
        provenance=dict(need(data, "provenance", Mapping)), extra=dict(extra),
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

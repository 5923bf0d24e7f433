"""The `Domain` protocol of sampling domains and the registry mapping each system to its type.

A domain is where the certificate's claims are checked: it samples `(x, x*, u*, w)` and decides
membership. Each registered system name maps to one domain class (or to None: a system without
a domain type); a class is known by its `kind`. Checkpoints store `{"kind": ..., **to_dict()}`
(`domain_to_dict`) and restore it with `domain_from_dict`, which reads a table without `kind` as
the system's registered type (checkpoints and TOML files written before kinds existed).

This lives apart from `rccm_verify.systems.base` (the system registry) so that the dynamics stay
free of sampling code; like that registry, the shipped domain modules register themselves and
are imported on first use.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any, NamedTuple, Protocol, runtime_checkable

import torch
from torch import Tensor

from rccm_verify.errors import ConfigError

__all__ = [
    "Domain", "Samples", "register_domain", "registered_domain_kinds", "domain_type",
    "domain_type_of_kind", "domain_from_dict", "domain_to_dict", "strip_kind",
    "check_domain_fits", "domain_of_system",
]


class Samples(NamedTuple):
    """Sampled points `x (B, n)`, `x_star (B, n)`, `u_star (B, m)`, `w (B, p)` (the quadrotor:
    n = 15, m = 4, p = 6)."""

    x: Tensor
    x_star: Tensor
    u_star: Tensor
    w: Tensor


@runtime_checkable
class Domain(Protocol):
    """What the certifier and the trainer ask of a sampling domain (see `QuadrotorDomain`).

    Optional, and so not a member here (a runtime check would demand it): `chart() ->
    rccm_verify.systems.chart.DomainChart`, a box of coordinates mapped differentiably onto
    exactly the domain's states, which the falsifier (`certify.falsification`) climbs in.
    `QuadrotorDomain` and `BoxDomain` have one."""

    kind: str

    def sample(self, n: int, generator: torch.Generator, dtype: torch.dtype = torch.float64,
               device: torch.device | str | None = None) -> Samples:
        """`n` i.i.d. samples, reproducible from `generator`'s state."""

    def contains(self, x: Tensor, x_star: Tensor, u_star: Tensor, w: Tensor,
                 tol: float = 1e-9) -> Tensor:
        """`(B,) bool`: the rows lie in the domain, boxes widened by `tol`."""

    def input_boxes(self) -> tuple[Any, Any]:
        """`(u* box, w box)`, each a `rccm_verify.systems.quadrotor.domain.Box` (`low`/`high` tuples, `dim`): the
        box whose vertices the vertex-exact check visits."""

    def units(self) -> dict[str, str]:
        """`{box name: unit}`, for reports."""

    def to_dict(self) -> dict[str, Any]:
        """The TOML/JSON form (without `kind`), read back by `from_dict`."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> Domain:
        """From the `to_dict` form, optionally with `kind` (which must be `cls.kind`)."""


# system name -> domain class (None: registered without a domain type); shipped ones lazily.
_BY_SYSTEM: dict[str, type | None] = {}
_BUILTIN_MODULES = {"quadrotor": "rccm_verify.systems.quadrotor.domain",
                    "linear": "rccm_verify.systems.box_domain",
                    "pvtol": "rccm_verify.systems.pvtol.domain"}


def _load_builtins() -> None:
    for module in _BUILTIN_MODULES.values():
        importlib.import_module(module)


def register_domain(system: str, cls: type | None) -> None:
    """Register `cls` (a class with a `kind`, or None) as the domain type of system `system`."""
    known = _BY_SYSTEM.get(system, cls)
    if system in _BY_SYSTEM and known is not cls:
        raise ValueError(f"system {system!r} already has domain type {known!r}")
    if cls is not None and not isinstance(getattr(cls, "kind", None), str):
        raise ValueError(f"domain type {cls!r} has no string `kind`")
    _BY_SYSTEM[system] = cls


def registered_domain_kinds() -> tuple[str, ...]:
    """Kinds of the registered domain types, sorted."""
    _load_builtins()
    return tuple(sorted({c.kind for c in _BY_SYSTEM.values() if c is not None}))


def domain_type(system: str) -> type:
    """The domain class registered for system `system`; `ConfigError` for an unregistered
    system (listing the registered ones) or a system without a domain type."""
    from rccm_verify.systems.base import registered_systems

    _load_builtins()
    if system not in registered_systems():
        known = ", ".join(registered_systems())
        raise ConfigError(f"unknown system {system!r} (registered: {known})")
    cls = _BY_SYSTEM.get(system)
    if cls is None:
        raise ConfigError(f"no domain type registered for system {system!r}")
    return cls


def domain_type_of_kind(kind: Any) -> type:
    """The domain class of `kind`; `ConfigError` listing the registered kinds otherwise."""
    _load_builtins()
    for cls in _BY_SYSTEM.values():
        if cls is not None and cls.kind == kind:
            return cls
    known = ", ".join(registered_domain_kinds())
    raise ConfigError(f"unknown domain kind {kind!r} (registered: {known})")


def domain_from_dict(data: Any, *, system: str, where: str = "domain") -> Any:
    """The domain of system `system` from its table `data`, with or without `kind`.

    A `kind` must be registered and be the system's own domain type (else `ConfigError` naming
    both); without `kind` the table is read as the system's registered type.
    """
    label = f"{where}: " if where else ""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{label}expected a table, got {type(data).__name__}")
    expected = domain_type(system)
    if "kind" in data:
        cls = domain_type_of_kind(data["kind"])
        if cls is not expected:
            raise ConfigError(f"{label}a {cls.kind!r} domain does not fit system {system!r} "
                              f"(its domain kind is {expected.kind!r})")
    return expected.from_dict(data, where=where)


def domain_to_dict(domain: Any) -> dict[str, Any]:
    """`{"kind": domain.kind, **domain.to_dict()}`: the stored form `domain_from_dict` reads."""
    return {"kind": domain.kind, **domain.to_dict()}


def strip_kind(data: Any, kind: str, where: str = "") -> Any:
    """`data` less its `kind` key, which must equal `kind` (`ConfigError` otherwise); for the
    `from_dict` of a domain class."""
    if not isinstance(data, Mapping) or "kind" not in data:
        return data
    if data["kind"] != kind:
        label = f"{where}.kind" if where else "kind"
        raise ConfigError(f"{label}: expected {kind!r}, got {data['kind']!r}")
    return {k: v for k, v in data.items() if k != "kind"}


def check_domain_fits(domain: Any, system: Any) -> None:
    """`ConfigError` unless `domain`'s samples have the widths `(n, n, m, p)` of `system`."""
    got = tuple(t.shape[1] for t in domain.sample(1, torch.Generator().manual_seed(0)))
    want = (system.n, system.n, system.m, system.p)
    if got != want:
        raise ConfigError(f"the {domain.kind!r} domain samples (x, x*, u*, w) of widths {got}, "
                          f"but system {system.name!r} needs {want}")


def domain_of_system(data: Any, system: Any, where: str = "domain") -> Any:
    """`domain_from_dict(data, system=system.name)` that also fits `system`'s sizes
    (`check_domain_fits`); `ConfigError` otherwise."""
    domain = domain_from_dict(data, system=system.name, where=where)
    check_domain_fits(domain, system)
    return domain

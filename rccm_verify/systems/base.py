"""Abstract control-affine system `xdot = f(x) + B(x) u + B_w(x) w` on an embedded manifold, and
a registry of named systems (`make_system(name, params)`).

Conventions (docs/design.md): batch first, `x (B, n)`, `u (B, m)`, `w (B, p)`; the manifold is
`{h(x) = 0}` with tangent basis `S(x) (B, n, q)` (tangent vectors `S v`, intrinsic `v (B, q)`);
`B = S E`, `B_w = S E_w`; output `g(x, u) (B, l)` with Jacobians `C (B, l, n)`, `D (B, l, m)`.
All methods are pure torch functions of their inputs, preserve dtype and are differentiable.
"""

from __future__ import annotations

import abc
import importlib
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import torch
from torch import Tensor

from rccm_verify.errors import ConfigError, InputError

__all__ = [
    "ControlAffineSystem",
    "FieldTerms",
    "StateError",
    "SystemParamsError",
    "make_system",
    "register_system",
    "registered_systems",
]


class StateError(InputError, ValueError):
    """A state batch has the wrong shape, non-finite entries or rows off the manifold."""


class SystemParamsError(ConfigError, ValueError):
    """Invalid system parameters or an unknown system name."""


def _row_list(bad: Tensor, limit: int = 10) -> str:
    """'1, 4, 7' (at most `limit` indices, then 'and N more') for a bool mask `bad (B,)`."""
    rows = torch.nonzero(bad).flatten().tolist()
    shown = ", ".join(str(r) for r in rows[:limit])
    return shown + (f" and {len(rows) - limit} more" if len(rows) > limit else "")


class FieldTerms(NamedTuple):
    """Derivatives of the stacked fields `v_k = f, b_1..b_m[, b_w1..b_wp]` (`F = 1 + m [+ p]`).

    `fields (B, F, n)`; `field_jac`: `dv_k/dx (B, F, n, n)` (full) or `dv_k/dx S (B, F, n, q)`
    (tangent only); `S_fields (B, F, q, q)`: `S_vk = (d_vk P_S^T + P_S^T dv_k/dx) S`.
    """

    fields: Tensor
    field_jac: Tensor
    S_fields: Tensor


class ControlAffineSystem(abc.ABC):
    """Batched control-affine system; subclasses set `name, n, q, m, p, l` and the fields.

    Defaults provided here: `xdot`, `P_S = S (S^T S)^-1`, `check_state` (shape, finiteness,
    `max |h(x)| <= tol`) and `field_terms` (None: no closed form, use forward mode).
    """

    name: str
    n: int  # embedding dimension of x
    q: int  # manifold (tangent) dimension
    m: int  # inputs
    p: int  # disturbances
    l: int  # outputs  # noqa: E741

    @abc.abstractmethod
    def f(self, x: Tensor) -> Tensor:
        """Drift `(B, n)`."""

    @abc.abstractmethod
    def B(self, x: Tensor) -> Tensor:
        """Input matrix `(B, n, m)`; column i is the input field b_i."""

    @abc.abstractmethod
    def B_w(self, x: Tensor) -> Tensor:
        """Disturbance matrix `(B, n, p)`; column j is the field b_w,j."""

    def xdot(self, x: Tensor, u: Tensor, w: Tensor | None = None) -> Tensor:
        """`f + B u + B_w w` `(B, n)`; `w = None` means no disturbance."""
        out = self.f(x) + (self.B(x) @ u.unsqueeze(-1)).squeeze(-1)
        if w is not None:
            out = out + (self.B_w(x) @ w.unsqueeze(-1)).squeeze(-1)
        return out

    @abc.abstractmethod
    def g(self, x: Tensor, u: Tensor) -> Tensor:
        """Performance output `(B, l)`."""

    @abc.abstractmethod
    def C(self, x: Tensor, u: Tensor) -> Tensor:
        """`dg/dx` `(B, l, n)`."""

    @abc.abstractmethod
    def D(self, x: Tensor, u: Tensor) -> Tensor:
        """`dg/du` `(B, l, m)`."""

    @abc.abstractmethod
    def S(self, x: Tensor) -> Tensor:
        """Tangent basis `(B, n, q)`, full column rank."""

    def P_S(self, x: Tensor) -> Tensor:
        """`S (S^T S)^-1` `(B, n, q)`, so that `P_S^T S = I_q` (P_S^T is the left inverse).

        Solved by Cholesky of the Gram matrix: in torch 2.13, `vmap(jacfwd(...))` through
        `linalg.solve`/`lu_solve` returns NaN (or wrong values) when `S^T S` is exactly `I`.
        """
        S = self.S(x)
        St = S.transpose(-1, -2)
        L = torch.linalg.cholesky(St @ S)
        return torch.cholesky_solve(St, L).transpose(-1, -2)

    def field_terms(self, x: Tensor, robust: bool = True,
                    full_jacobian: bool = True) -> FieldTerms | None:
        """Optional analytic `FieldTerms` at `x (B, n)` (the `b_w` only when `robust`).

        The default returns None: `rccm_verify.conditions.lmi.system_terms` then differentiates the fields
        and `S` by forward mode. Systems with closed forms override this (it is on the
        training path); an override must agree with that generic computation.
        """
        return None

    @abc.abstractmethod
    def E(self, x: Tensor) -> Tensor:
        """Intrinsic input matrix `(B, q, m)` with `B = S E`."""

    @abc.abstractmethod
    def E_w(self, x: Tensor) -> Tensor:
        """Intrinsic disturbance matrix `(B, q, p)` with `B_w = S E_w`."""

    @abc.abstractmethod
    def E_perp(self, x: Tensor) -> Tensor:
        """Annihilator `(B, q, q - m)`: `E_perp^T E = 0`, full column rank."""

    @abc.abstractmethod
    def h(self, x: Tensor) -> Tensor:
        """Manifold constraint `(B, k)`, zero exactly on the manifold."""

    @abc.abstractmethod
    def eps(self, x: Tensor, x_star: Tensor) -> Tensor:
        """Tracking error in intrinsic coordinates `(B, q)`, `eps(x, x) = 0`."""

    @abc.abstractmethod
    def project(self, x: Tensor) -> Tensor:
        """Nearest point on the manifold `(B, n)`."""

    @abc.abstractmethod
    def params_dict(self) -> dict[str, Any]:
        """Plain (JSON/TOML-ready) parameters with `make_system(self.name, d)` rebuilding self."""

    def check_state(self, x: Tensor, tol: float = 1e-6) -> None:
        """Raise `StateError` (a `ValueError`) for a bad shape, non-finite or off-manifold rows."""
        self._check_shape(x)
        finite = torch.isfinite(x).all(-1)
        _raise_rows(~finite, f"{self.name} state has non-finite entries in rows")
        off = self.h(x).abs().amax(-1) > tol
        _raise_rows(off, f"{self.name} state is off the manifold (|h| > {tol:g}) in rows")

    def _check_shape(self, x: Tensor) -> None:
        if not isinstance(x, Tensor) or x.ndim != 2 or x.shape[-1] != self.n:
            got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise StateError(f"{self.name} state must have shape (B, {self.n}), got {got}")


def _raise_rows(bad: Tensor, message: str) -> None:
    if bool(bad.any()):
        raise StateError(f"{message} {_row_list(bad)}")


Factory = Callable[[Mapping[str, Any]], ControlAffineSystem]
_REGISTRY: dict[str, Factory] = {}
# Systems shipped with the package register themselves on import; make_system imports them
# on first use so that callers need not import the module first.
_BUILTIN_MODULES = {"quadrotor": "rccm_verify.systems.quadrotor.dynamics",
                    "pvtol": "rccm_verify.systems.pvtol.dynamics"}


def register_system(name: str, factory: Factory) -> None:
    """Register `factory(params) -> system` under `name` (the same factory again is a no-op)."""
    known = _REGISTRY.get(name)
    if known is not None and known is not factory:
        raise ValueError(f"system name {name!r} is already registered")
    _REGISTRY[name] = factory


def registered_systems() -> tuple[str, ...]:
    """Names accepted by `make_system` (built-ins included), sorted."""
    return tuple(sorted(set(_REGISTRY) | set(_BUILTIN_MODULES)))


def make_system(name: str, params: Mapping[str, Any] | None = None) -> ControlAffineSystem:
    """Build the registered system `name` from plain `params` (missing keys take defaults).

    Raises `SystemParamsError` (a `ConfigError` and `ValueError`) for an unknown name or bad params.
    """
    if name not in _REGISTRY and name in _BUILTIN_MODULES:
        importlib.import_module(_BUILTIN_MODULES[name])
    factory = _REGISTRY.get(name)
    if factory is None:
        known = ", ".join(registered_systems()) or "none"
        raise SystemParamsError(f"unknown system {name!r} (known: {known})")
    if params is not None and not isinstance(params, Mapping):
        kind = type(params).__name__
        raise SystemParamsError(f"params of system {name!r} must be a mapping, got {kind}")
    return factory(dict(params or {}))

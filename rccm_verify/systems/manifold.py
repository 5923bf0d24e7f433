"""The manifold description a plant gives the geodesic solver: a product of Euclidean factors
and matrix Lie-group factors, each naming its entries of the embedded state and of the intrinsic
tangent coordinates.

Conventions (docs/design.md): the state `x (n,)` embeds the manifold of dimension `q`; a tangent
vector has intrinsic coordinates `v (q,)` with `xdot = S(x) v`.
- `EuclideanFactor(state, tangent)`: `x[state]` is a point of R^k and `v[tangent] = d x[state]/ds`.
- `GroupFactor(group, state, tangent, velocity_scale)`: `x[state]` is a rotation matrix stored
  row-major (`"SO3"`: 9 entries, `"SO2"`: 4 entries), and `v[tangent] = velocity_scale * omega`
  with `omega` the body angular velocity, `R^T dR/ds = hat(omega)` (3 entries for SO(3), 1 for
  SO(2)). A plant whose tangent basis is scaled (the quadrotor's "unit" basis) says so here.
The index sets of the factors partition `range(n)` and `range(q)`. Nothing here computes: the
description is data, read by `certify.tube.geodesic` (which holds the exp/log of each group).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rccm_verify.errors import ConfigError

__all__ = ["EuclideanFactor", "GroupFactor", "Manifold", "GROUP_SIZES", "euclidean_manifold"]

# group name -> (entries of the embedded matrix, tangent dimension)
GROUP_SIZES = {"SO3": (9, 3), "SO2": (4, 1)}


def _indices(name: str, values: tuple[int, ...]) -> tuple[int, ...]:
    out = tuple(int(i) for i in values)
    if not out or any(i < 0 for i in out):
        raise ConfigError(f"{name}: expected non-empty non-negative indices, got {values!r}")
    return out


@dataclass(frozen=True)
class EuclideanFactor:
    """`x[state]` in R^k with `v[tangent] = d x[state] / ds` (both of length k)."""

    state: tuple[int, ...]
    tangent: tuple[int, ...]

    def __post_init__(self) -> None:
        state, tangent = _indices("state", self.state), _indices("tangent", self.tangent)
        if len(state) != len(tangent):
            raise ConfigError(f"Euclidean factor: {len(state)} state entries but "
                              f"{len(tangent)} tangent entries")
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "tangent", tangent)


@dataclass(frozen=True)
class GroupFactor:
    """A rotation group factor: `x[state]` = vec(R) row-major, `v[tangent] = scale * omega`."""

    group: str
    state: tuple[int, ...]
    tangent: tuple[int, ...]
    velocity_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.group not in GROUP_SIZES:
            raise ConfigError(f"group must be one of {sorted(GROUP_SIZES)}, got {self.group!r}")
        state, tangent = _indices("state", self.state), _indices("tangent", self.tangent)
        entries, dim = GROUP_SIZES[self.group]
        if (len(state), len(tangent)) != (entries, dim):
            raise ConfigError(f"{self.group} factor: expected {entries} state and {dim} tangent "
                              f"entries, got {len(state)} and {len(tangent)}")
        scale = float(self.velocity_scale)
        if not (math.isfinite(scale) and scale > 0):
            raise ConfigError(f"velocity_scale must be a positive number, got {scale!r}")
        object.__setattr__(self, "state", state)
        object.__setattr__(self, "tangent", tangent)
        object.__setattr__(self, "velocity_scale", scale)

    @property
    def matrix_size(self) -> int:
        """The side of the rotation matrix (3 or 2)."""
        return 3 if self.group == "SO3" else 2


@dataclass(frozen=True)
class Manifold:
    """A product manifold embedded in R^n with tangent dimension q."""

    n: int
    q: int
    factors: tuple[EuclideanFactor | GroupFactor, ...]

    def __post_init__(self) -> None:
        factors = tuple(self.factors)
        state = sorted(i for f in factors for i in f.state)
        tangent = sorted(i for f in factors for i in f.tangent)
        if state != list(range(self.n)):
            raise ConfigError(f"the factors' state entries must partition range({self.n}), "
                              f"got {state}")
        if tangent != list(range(self.q)):
            raise ConfigError(f"the factors' tangent entries must partition range({self.q}), "
                              f"got {tangent}")
        object.__setattr__(self, "factors", factors)

    @property
    def euclidean(self) -> tuple[EuclideanFactor, ...]:
        """The Euclidean factors, in order."""
        return tuple(f for f in self.factors if isinstance(f, EuclideanFactor))

    @property
    def groups(self) -> tuple[GroupFactor, ...]:
        """The group factors, in order."""
        return tuple(f for f in self.factors if isinstance(f, GroupFactor))

    def describe(self) -> str:
        """E.g. `"R^6 x SO(3)"`, for messages and reports."""
        parts = [f"R^{len(f.state)}" if isinstance(f, EuclideanFactor)
                 else f"SO({f.matrix_size})" for f in self.factors]
        return " x ".join(parts)


def euclidean_manifold(n: int) -> Manifold:
    """R^n with the identity tangent basis (`q = n`, `v = xdot`)."""
    return Manifold(n, n, (EuclideanFactor(tuple(range(n)), tuple(range(n))),))

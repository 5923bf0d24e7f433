"""Euclidean linear system `xdot = A x + B u + B_w w`, output `z = C x + D u` (registered "linear").

A small test system on R^n with closed forms for every RCCM block: the manifold is all of R^n,
so `S = P_S = I` (`q = n`), `E = B`, `E_w = B_w`, `E_perp` is an orthonormal basis of the left
null space of `B` (`(n, n - m)`, from the SVD of `B`), `h(x)` is empty `(B, 0)`,
`eps(x, x*) = x - x*` and `project` is the identity. Matrices are stored in float64 and cast to
the dtype and device of the state at each call. Batch first: `x (B, n)`, `u (B, m)`, `w (B, p)`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor

from rccm_verify.systems.hooks import Benchmark
from rccm_verify.systems.manifold import euclidean_manifold, Manifold

from rccm_verify.systems.base import (
    ControlAffineSystem,
    StateError,
    SystemParamsError,
    _row_list,
    register_system,
)

__all__ = ["LinearSystem"]

_NAMES = ("A", "B", "Bw", "C", "D")


def _matrix(name: str, value: Any) -> Tensor:
    """A finite 2-D float64 tensor from array-like `value`, or `SystemParamsError`."""
    try:
        t = torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError) as exc:
        raise SystemParamsError(f"LinearSystem.{name} is not a numeric matrix: {exc}") from None
    if t.ndim != 2:
        raise SystemParamsError(f"LinearSystem.{name} must be a matrix, got shape {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise SystemParamsError(f"LinearSystem.{name} has non-finite entries")
    return t.detach().clone()


class LinearSystem(ControlAffineSystem):
    """`LinearSystem(A (n,n), B (n,m), Bw (n,p), C (l,n), D (l,m))`, array-likes, `m < n`.

    `B` must have full column rank (so `E_perp` has `n - m` columns). Raises `SystemParamsError`
    (a `ConfigError` and a `ValueError`) naming the offending matrix.
    """

    name = "linear"

    def __init__(self, A: Any, B: Any, Bw: Any, C: Any, D: Any) -> None:
        mats = {k: _matrix(k, v) for k, v in zip(_NAMES, (A, B, Bw, C, D))}
        n = mats["A"].shape[0]
        m, p, l = mats["B"].shape[1], mats["Bw"].shape[1], mats["C"].shape[0]  # noqa: E741
        expected = {"A": (n, n), "B": (n, m), "Bw": (n, p), "C": (l, n), "D": (l, m)}
        for k, shape in expected.items():
            if tuple(mats[k].shape) != shape:
                raise SystemParamsError(
                    f"LinearSystem.{k} must have shape {shape} (n={n}, m={m}, p={p}, l={l}), "
                    f"got {tuple(mats[k].shape)}"
                )
        if n == 0 or not 0 < m < n:
            raise SystemParamsError(f"LinearSystem needs 0 < m < n, got n={n}, m={m}")
        U, sv, _ = torch.linalg.svd(mats["B"], full_matrices=True)
        # numpy.linalg.matrix_rank's default tolerance: max(n, m) * eps * sigma_max.
        if float(sv[-1]) <= n * torch.finfo(torch.float64).eps * float(sv[0]):
            raise SystemParamsError("LinearSystem.B must have full column rank")
        self.n = self.q = n
        self.m, self.p, self.l = m, p, l  # noqa: E741
        eye = torch.eye(n, dtype=torch.float64)
        self._mats = {**mats, "E_perp": U[:, m:].contiguous(), "I": eye}
        self._cache: dict[tuple[str, torch.dtype, torch.device], Tensor] = {}

    def __repr__(self) -> str:
        return f"LinearSystem(n={self.n}, m={self.m}, p={self.p}, l={self.l})"

    def _get(self, key: str, like: Tensor) -> Tensor:
        """Stored matrix `key` in the dtype/device of `like` (cached per dtype and device)."""
        ck = (key, like.dtype, like.device)
        if ck not in self._cache:
            self._cache[ck] = self._mats[key].to(dtype=like.dtype, device=like.device)
        return self._cache[ck]

    def _batched(self, key: str, x: Tensor) -> Tensor:
        mat = self._get(key, x)
        return mat.expand(x.shape[:-1] + mat.shape)

    # -- dynamics and output ---------------------------------------------------------------
    def f(self, x: Tensor) -> Tensor:
        """`A x` `(B, n)`."""
        return x @ self._get("A", x).T

    def B(self, x: Tensor) -> Tensor:
        """`B` broadcast to `(B, n, m)`."""
        return self._batched("B", x)

    def B_w(self, x: Tensor) -> Tensor:
        """`B_w` broadcast to `(B, n, p)`."""
        return self._batched("Bw", x)

    def g(self, x: Tensor, u: Tensor) -> Tensor:
        """`C x + D u` `(B, l)`."""
        return x @ self._get("C", x).T + u @ self._get("D", x).T

    def C(self, x: Tensor, u: Tensor) -> Tensor:
        """`(B, l, n)`."""
        return self._batched("C", x)

    def D(self, x: Tensor, u: Tensor) -> Tensor:
        """`(B, l, m)`."""
        return self._batched("D", x)

    # -- tangent structure (trivial on R^n) ------------------------------------------------
    def S(self, x: Tensor) -> Tensor:
        """`I_n` `(B, n, n)`."""
        return self._batched("I", x)

    def P_S(self, x: Tensor) -> Tensor:
        """`I_n` `(B, n, n)` (exactly, no solve)."""
        return self._batched("I", x)

    def E(self, x: Tensor) -> Tensor:
        """`B` `(B, n, m)`."""
        return self._batched("B", x)

    def E_w(self, x: Tensor) -> Tensor:
        """`B_w` `(B, n, p)`."""
        return self._batched("Bw", x)

    def E_perp(self, x: Tensor) -> Tensor:
        """Orthonormal basis of `{v : B^T v = 0}` `(B, n, n - m)`."""
        return self._batched("E_perp", x)

    def h(self, x: Tensor) -> Tensor:
        """No constraint: `(B, 0)`."""
        return x.new_zeros(x.shape[:-1] + (0,))

    def eps(self, x: Tensor, x_star: Tensor) -> Tensor:
        """`x - x*` `(B, n)`."""
        return x - x_star

    def project(self, x: Tensor) -> Tensor:
        """Identity (every point of R^n is on the manifold)."""
        return x

    def check_state(self, x: Tensor, tol: float = 1e-6) -> None:
        """Raise `StateError` (a `ValueError`) for a bad shape or non-finite rows.

        Overrides the base check, which reduces over `h(x)` and cannot handle its zero width.
        """
        self._check_shape(x)
        bad = ~torch.isfinite(x).all(-1)
        if bool(bad.any()):
            raise StateError(f"linear state has non-finite entries in rows {_row_list(bad)}")

    def equilibrium(self, domain: Any = None) -> tuple[Tensor, Tensor] | None:
        """The origin `x = 0 (n,)`, `u* = 0 (m,)` (an equilibrium of every linear system) with
        zero error and `w = 0`; None if `domain` does not contain it (`rccm_verify.systems.hooks`).
        """
        x = torch.zeros(self.n, dtype=torch.float64)
        u = torch.zeros(self.m, dtype=torch.float64)
        if domain is not None:
            row = x.reshape(1, -1)
            inside = domain.contains(row, row, u.reshape(1, -1),
                                     torch.zeros(1, self.p, dtype=torch.float64), tol=0.0)
            if not bool(inside[0]):
                return None
        return x, u

    def manifold(self) -> Manifold:
        """R^n with `v = xdot` (`rccm_verify.systems.hooks`)."""
        return euclidean_manifold(self.n)

    def benchmark(self, domain: Any = None) -> Benchmark | None:
        """The reference at the centre of the domain's `x_star` box and the start at the upper
        corner of its error box; None without a box domain (`rccm_verify.systems.hooks`)."""
        if not (hasattr(domain, "x_star") and hasattr(domain, "err")):
            return None
        lo, hi = (np.asarray(v, dtype=np.float64) for v in (domain.x_star.low, domain.x_star.high))
        x_star = 0.5 * (lo + hi)
        return Benchmark("domain centre, error at its upper corner",
                         x_star + np.asarray(domain.err.high, dtype=np.float64), x_star)

    def params_dict(self) -> dict[str, Any]:
        """`{"A", "B", "Bw", "C", "D"}` as nested lists of floats."""
        return {k: self._mats[k].tolist() for k in _NAMES}


def _from_params(params: Mapping[str, Any]) -> LinearSystem:
    unknown = sorted(set(params) - set(_NAMES))
    missing = [k for k in _NAMES if k not in params]
    if unknown:
        raise SystemParamsError(
            f"unknown linear-system parameter {unknown[0]!r} (known: A, B, Bw, C, D)")
    if missing:
        raise SystemParamsError(f"linear system needs parameter {missing[0]!r} (A, B, Bw, C, D)")
    return LinearSystem(**{k: params[k] for k in _NAMES})


register_system("linear", _from_params)

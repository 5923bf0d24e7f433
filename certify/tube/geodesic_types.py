"""Plain types and input checks of the geodesic solver (no CasADi here): options, status enum,
result record, metric resolution and endpoint validation.

Shapes: states `(B, n)` and intrinsic dimension q as the plant's manifold description says
(`rccm_verify.systems.manifold`: Euclidean and rotation-group factors, each group factor with the
scale between the body angular velocity and its intrinsic rows).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import numpy as np
import torch

from rccm_verify.errors import InputError
from rccm_verify.lie.so3 import is_rotation, rotation_defect
from rccm_verify.systems.hooks import manifold_of
from rccm_verify.systems.manifold import Manifold

__all__ = [
    "GeodesicStatus",
    "GeodesicOptions",
    "GeodesicResult",
    "MetricSpec",
    "CHART_METRIC_REASON",
    "resolve_metric",
    "validate_pairs",
]

_ROTATION_TOL = 1e-6  # same tolerance as the core's state checks (design.md)


class GeodesicStatus(enum.Enum):
    """Outcome of one geodesic solve. Every status yields a path between the two endpoints."""

    CONVERGED = "converged"
    ACCEPTABLE = "acceptable"
    ITERATION_LIMIT = "iteration_limit"
    TIME_LIMIT = "time_limit"
    FALLBACK_STRAIGHT = "fallback_straight"

    @property
    def hint(self) -> str:
        """One line: what the status means for the energy bound."""
        return _HINTS[self]


_HINTS = {
    GeodesicStatus.CONVERGED: "IPOPT converged to a (local) minimum-energy path",
    GeodesicStatus.ACCEPTABLE: "IPOPT stopped at its acceptable tolerance",
    GeodesicStatus.ITERATION_LIMIT: (
        "iteration cap reached; the last path is still a valid upper bound on the energy"
    ),
    GeodesicStatus.TIME_LIMIT: (
        "time limit reached; the last path is still a valid upper bound on the energy"
    ),
    GeodesicStatus.FALLBACK_STRAIGHT: (
        "IPOPT failed or did not improve; the straight path's energy (an upper bound) is used"
    ),
}


@dataclasses.dataclass(frozen=True)
class GeodesicOptions:
    """Degree D of the Chebyshev path, quadrature nodes (points, default 2D+1), fine re-evaluation
    nodes (default max(4 (nodes-1) + 1, 65)), IPOPT tolerance, iteration cap, wall-time limit [s]."""

    degree: int = 8
    nodes: int | None = None
    fine_nodes: int | None = None
    tol: float = 1e-8
    max_iter: int = 200
    time_limit: float | None = None

    def __post_init__(self) -> None:
        if not _is_int(self.degree) or not 2 <= self.degree <= 64:
            raise InputError(f"degree must be an integer in [2, 64], got {self.degree!r}")
        nodes = 2 * self.degree + 1 if self.nodes is None else self.nodes
        if not _is_int(nodes) or nodes < self.degree + 1:
            raise InputError(f"nodes must be an integer >= degree + 1, got {nodes!r}")
        fine = max(4 * (nodes - 1) + 1, 65) if self.fine_nodes is None else self.fine_nodes
        if not _is_int(fine) or fine < nodes:
            raise InputError(f"fine_nodes must be an integer >= nodes, got {fine!r}")
        if not (isinstance(self.tol, (int, float)) and math.isfinite(self.tol) and self.tol > 0):
            raise InputError(f"tol must be a positive number, got {self.tol!r}")
        if not _is_int(self.max_iter) or self.max_iter < 0:
            raise InputError(f"max_iter must be an integer >= 0, got {self.max_iter!r}")
        limit = self.time_limit
        if limit is not None and not (isinstance(limit, (int, float)) and limit > 0):
            raise InputError(f"time_limit must be a positive number of seconds, got {limit!r}")
        object.__setattr__(self, "nodes", int(nodes))
        object.__setattr__(self, "fine_nodes", int(fine))


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class GeodesicResult:
    """One geodesic. `energy`: the returned path on the solve quadrature; `energy_fine`: the same
    path on `fine_nodes` points; `energy_straight`: the straight path (fine). `s (K,)`, `path
    (K, 15)`: the returned path at the fine nodes. `in_domain`: None when no predicate was given."""

    energy: float
    energy_fine: float
    energy_straight: float
    status: GeodesicStatus
    solver_status: str
    iterations: int
    seconds: float
    build_seconds: float
    s: np.ndarray
    path: np.ndarray
    in_domain: bool | None
    degree: int
    nodes: int
    fine_nodes: int
    message: str = ""

    @property
    def energy_bound(self) -> float:
        """The larger of the two quadratures of the returned path (used for beta)."""
        return max(self.energy, self.energy_fine)

    def to_dict(self, include_path: bool = False) -> dict[str, Any]:
        """JSON-ready summary; the path samples only when `include_path`."""
        out = {
            "energy": self.energy, "energy_fine": self.energy_fine,
            "energy_straight": self.energy_straight, "energy_bound": self.energy_bound,
            "status": self.status.value, "status_hint": self.status.hint,
            "solver_status": self.solver_status, "iterations": self.iterations,
            "seconds": self.seconds, "build_seconds": self.build_seconds,
            "in_domain": self.in_domain, "degree": self.degree, "nodes": self.nodes,
            "fine_nodes": self.fine_nodes, "message": self.message,
        }
        if include_path:
            out["s"] = self.s.tolist()
            out["path"] = self.path.tolist()
        return out


CHART_METRIC_REASON = ("the metric network reads the plant's chart coordinates, and the "
                       "geodesic solver builds metrics of state entries only "
                       "(certify.tube.geodesic.metric_to_casadi)")


@dataclasses.dataclass(frozen=True)
class MetricSpec:
    """Weights of a `DualMetric` in float64: `layers [(weight (out, in), bias (out,) | None)]`."""

    in_indices: tuple[int, ...]
    layers: tuple[tuple[np.ndarray, np.ndarray | None], ...]
    q: int
    m_up: float

    @classmethod
    def from_metric(cls, metric: Any, q: int) -> "MetricSpec":
        """Copy the weights of a tanh `DualMetric` (its `.theta.layers` and `.spec`) to float64;
        the network must output `q x q` values.

        Raises `InputError` for another network, activation, output size or non-finite weights."""
        theta = getattr(metric, "theta", None)
        spec = getattr(metric, "spec", None) or getattr(theta, "spec", None)
        linears = list(getattr(theta, "layers", []))
        if theta is None or spec is None or not linears:
            raise InputError("metric has no `.theta.layers`/`.spec`: not a DualMetric")
        if getattr(spec, "inputs", "state") != "state":
            raise InputError(CHART_METRIC_REASON)
        if getattr(spec, "activation", "tanh") != "tanh":
            raise InputError(f"only tanh metric networks are supported, got {spec.activation!r}")
        if not all(isinstance(layer, torch.nn.Linear) for layer in linears):
            raise InputError("metric.theta.layers must hold only torch.nn.Linear layers")
        layers = tuple(
            (
                layer.weight.detach().to(torch.float64).cpu().numpy(),
                None if layer.bias is None else layer.bias.detach().to(torch.float64).cpu().numpy(),
            )
            for layer in linears
        )
        got = int(getattr(metric, "q", q))
        if layers[-1][0].shape[0] != q * q or got != q:
            raise InputError(f"metric network must output {q}x{q} values (the manifold's "
                             f"dimension), got q={got}")
        for weight, bias in layers:
            if not np.isfinite(weight).all() or (bias is not None and not np.isfinite(bias).all()):
                raise InputError("metric network has non-finite weights")
        return cls(tuple(int(i) for i in spec.in_indices), layers, q, float(metric.m_up))


def _symmetric_matrix(value: Any, name: str, definite: bool, q: int) -> np.ndarray:
    M = np.asarray(value.detach().cpu() if isinstance(value, torch.Tensor) else value, float)
    if M.shape != (q, q) or not np.isfinite(M).all():
        raise InputError(f"{name} must be a finite {q}x{q} matrix, got shape {M.shape}")
    scale = max(1.0, float(np.abs(M).max()))
    if np.abs(M - M.T).max() > 1e-10 * scale:
        raise InputError(f"{name} is not symmetric")
    M = 0.5 * (M + M.T)
    low = float(np.linalg.eigvalsh(M)[0])
    if (definite and low <= 0) or low < -1e-12 * scale:
        kind = "positive definite" if definite else "positive semidefinite"
        raise InputError(f"{name} is not {kind} (smallest eigenvalue {low:.3g})")
    return M


def resolve_metric(source: Any, scale_c: float, N_corr: Any, manifold: Manifold | None
                   ) -> tuple[Any, Manifold, float, np.ndarray | None]:
    """`(metric, manifold, c, N)`: metric is a constant `M (q, q)` array or a DualMetric-like
    module. A checkpoint (`.metric`, `.system`) brings its system's manifold; a bare metric needs
    `manifold`; both given must agree."""
    if not (isinstance(scale_c, (int, float)) and math.isfinite(scale_c) and scale_c >= 0):
        raise InputError(f"scale_c must be a finite number >= 0, got {scale_c!r}")
    system = getattr(source, "system", None)
    if system is not None and hasattr(source, "metric"):
        own = manifold_of(system)
        if own is None:
            raise InputError(f"system {type(system).__name__} has no manifold description "
                             "(hook `manifold()`): no geodesic can be computed")
        if manifold is not None and manifold != own:
            raise InputError(f"manifold {manifold.describe()} conflicts with the checkpoint's "
                             f"{own.describe()} (or its tangent scale)")
        manifold, source = own, source.metric
    if manifold is None:
        raise InputError("a bare metric needs `manifold=` (rccm_verify.systems.manifold)")
    q = manifold.q
    N = None if N_corr is None else _symmetric_matrix(N_corr, "N_corr", definite=False, q=q)
    if scale_c == 0 and N is None:
        raise InputError("scale_c = 0 needs a correction N_corr, or the metric vanishes")
    if isinstance(source, (np.ndarray, torch.Tensor)):
        return _symmetric_matrix(source, "constant metric M", True, q), manifold, scale_c, N
    MetricSpec.from_metric(source, q)  # validates the layout early, with a clear message
    return source, manifold, float(scale_c), N


def _rotation_rows(arr: np.ndarray, factor: Any) -> np.ndarray:
    """`(B,) bool`: the factor's entries of each row form a rotation (within `_ROTATION_TOL`)."""
    k = factor.matrix_size
    R = arr[:, list(factor.state)].reshape(-1, k, k)
    if k == 3:
        return is_rotation(torch.from_numpy(R), _ROTATION_TOL).numpy()
    orth = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(k)).max(axis=(1, 2)) <= _ROTATION_TOL
    return orth & (np.abs(np.linalg.det(R) - 1.0) <= _ROTATION_TOL)


def _rotation_message(name: str, arr: np.ndarray, factor: Any, rows: list[int]) -> str:
    k = factor.matrix_size
    where = f"entries {factor.state[0]}..{factor.state[-1]}"
    if k == 3:
        why = rotation_defect(torch.from_numpy(arr[rows[0], list(factor.state)].reshape(3, 3)),
                              _ROTATION_TOL)
    else:
        why = "R^T R != I or det R != 1"
    return f"{name}: vec(R) ({where}) is not a rotation in row(s) {rows}: row {rows[0]}: {why}"


def validate_pairs(x0: Any, x0star: Any, manifold: Manifold) -> tuple[np.ndarray, np.ndarray]:
    """Both as float64 `(B, n)`; `InputError` for shapes, NaN/inf or non-rotation blocks."""
    n = manifold.n
    out = []
    for value, name in ((x0, "x0"), (x0star, "x0star")):
        try:
            arr = np.asarray(value.detach().cpu() if isinstance(value, torch.Tensor) else value,
                             dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name} is not numeric: {exc}") from None
        arr = arr.reshape(1, -1) if arr.ndim == 1 else arr
        if arr.ndim != 2 or arr.shape[1] != n:
            raise InputError(f"{name} must have shape ({n},) or (B, {n}), got {np.shape(value)}")
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise InputError(f"{name} has NaN/inf entries in row(s) {bad[:10].tolist()}")
        for factor in manifold.groups:
            ok = _rotation_rows(arr, factor)
            if not ok.all():
                rows = np.flatnonzero(~ok)[:10].tolist()
                raise InputError(_rotation_message(name, arr, factor, rows))
        out.append(arr)
    if out[0].shape != out[1].shape:
        raise InputError(f"x0 and x0star differ in shape: {out[0].shape} vs {out[1].shape}")
    return out[0], out[1]

"""C1 and the metric upper bound over a whole state box, by rigorous cell bounds and refinement.

Coordinates. For the quadrotor `C1 = E_perp^T (-d_f W + S_f W + W S_f^T + 2 lam W) E_perp`
(`rccm_verify.lmi`) depends on the state only through `v` and `R`: the metric reads `x[in]` with
`in` inside `v, vec(R)` (checked), `f = [v; g_I; 0]` so `d_f W = (dW/dv) g_I`, `R` does not move
along `f` so `S_f = (d_f P_S^T + P_S^T df/dx) S` is constant (identity in its (p, v) block;
checked numerically), and `E_perp = [[I3, 0], [0, R e1, R e2], [0, 0]]`. Cells live in
`xi = (v (3), roll, pitch, yaw)` with `R = from_euler(rpy)`; `box_from_domain` explains the box.

Cell bound. For a cell with centre `c` and half-widths `h`, `lambda_max(C(xi)) <=
lambda_max(C(c)) + bound` for every `xi` in it, `bound = min(local, global) + eig error`:
- local (the goal): enclose `C` over the cell, `C(c + h d) in S + sum_k d_k G_k + [-E, E]`,
  by interval arithmetic with first-order generators through `R(rpy)`, the network and its
  directional derivative (`certify.interval`); then `||C(xi) - C(c)||_2 <= rho(|S - C(c)| + E)
  + min(sum_k ||G_k||_2, rho(sum_k |G_k|))` (Perron-Frobenius: `||A|| <= rho(D)` if `|A| <= D`)
  and Weyl's inequality;
- global (fallback): `L ||h||_w`, `L` a Lipschitz constant of `xi -> C(xi)` from the weights
  (`|tanh'| <= 1`, `|tanh''| <= 4 / (3 sqrt 3)`) in the norm `||d xi||_w = sqrt(|dv|^2 +
  4 |d rpy|^2)` (`||d vec R||_F <= 2 |d rpy|`, see `_lipschitz_parts`).
A cell is certified if `lambda_max(C(c)) + bound < threshold` (0 for C1, `1/m_low` for W). A
point is a counterexample if `lambda_max >= 0` (C1) or `> 1/m_low` (W) holds for the exact
matrix there, i.e. beyond the eigensolver error and the point's rounding enclosure. Failing cells
get one random probe (seeded) and are halved along their longest side in the `w`-norm; cells are
processed breadth first in vectorized batches. Everything runs in float64 under `no_grad`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import math
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify import interval as iv
from rccm_verify.errors import InputError

__all__ = [
    "StateBox",
    "box_from_domain",
    "error_angle_bound",
    "CellStatus",
    "StopReason",
    "GridResult",
    "C1Condition",
    "MetricCondition",
    "grid_c1",
    "grid_metric_upper",
]

_DT = torch.float64
_WEIGHTS = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)  # ||d xi||_w: v unscaled, angles x2
_CELL_PAD = 2.0**-40  # relative widening of each cell: covers rounding of centres under splitting
_TANH2 = 4.0 / (3.0 * math.sqrt(3.0))  # max |tanh''|
_NAMES = ("vx", "vy", "vz", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class StateBox:
    """Box in `xi = (vx, vy, vz, roll, pitch, yaw)`: `low`, `high` 6 floats, `low <= high`."""

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        low, high = tuple(float(v) for v in self.low), tuple(float(v) for v in self.high)
        if len(low) != 6 or len(high) != 6:
            raise InputError(
                f"state box needs 6 lows and highs {_NAMES}, got {len(low)}, {len(high)}")
        if not all(math.isfinite(v) for v in low + high):
            raise InputError("state box bounds must be finite")
        bad = [n for n, lo, hi in zip(_NAMES, low, high) if lo > hi]
        if bad:
            raise InputError(f"empty state box: low > high in {', '.join(bad)}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def tensors(self) -> tuple[Tensor, Tensor]:
        return torch.tensor(self.low, dtype=_DT), torch.tensor(self.high, dtype=_DT)


def error_angle_bound(err_lo: Any, err_hi: Any) -> float:
    """Upper bound of the rotation angle of `R_e = Rz(c) Ry(b) Rx(a)` over the error box.

    With half-angle cosines/sines the quaternion's scalar part is
    `w = ca cb cc + sa sb sc`, so `|w| >= prod cos(A_i / 2) - prod sin(A_i / 2)` with `A_i` the
    largest |angle| of each axis (each <= pi), and the angle is `2 acos|w|`. The triangle
    inequality `sum A_i` is a second bound; the smaller one is returned.
    """
    amax = [min(max(abs(a), abs(b)), math.pi) for a, b in zip(err_lo, err_hi)]
    lower_w = math.prod(math.cos(a / 2) for a in amax) - math.prod(math.sin(a / 2) for a in amax)
    quat = 2.0 * math.acos(min(max(lower_w, 0.0), 1.0))
    return min(quat, sum(amax), math.pi)


def _longitude_widening(theta: float, lat_max: float) -> float:
    """Largest longitude change of a unit vector moved by angle `theta` while its latitude stays
    within `+-lat_max` (haversine: `sin(dlon/2) <= sin(theta/2) / cos(lat_max)`); inf if none."""
    cos_min = math.cos(min(lat_max, 0.5 * math.pi))
    ratio = math.sin(0.5 * min(theta, math.pi)) / cos_min if cos_min > 0.0 else math.inf
    return 2.0 * math.asin(ratio) if ratio < 1.0 else math.inf


def box_from_domain(domain: Any) -> StateBox:
    """The `xi` box covering every `(v, R)` that `QuadrotorDomain.sample` can produce.

    `v = v* + e_v`: `[ref_vel.low + err_vel.low, ref_vel.high + err_vel.high]`. Attitude
    `R = R* R_e`: the rotation angle of `R_e` is at most `theta` (`error_angle_bound`), so every
    unit vector moves by at most `theta`. Roll and pitch of `R` are the spherical coordinates of
    `b = R^T e3 = (-sin p, cos p sin r, cos p cos r)` (latitude `-p`, longitude `r` about the x
    axis), with `b = R_e^T b*`; yaw and pitch are those of `R e1 = (cy cp, sy cp, -sp)`
    (longitude `y` about the z axis, latitude `-p`), with `R e1 = R* (R_e e1)`. Latitude is
    1-Lipschitz, so pitch is widened by `theta`; by the haversine formula a longitude moves by
    at most `2 asin(sin(theta/2) / cos(p_max))`, `p_max` the largest |pitch| of the widened
    range, so roll and yaw are widened by that (full circle when undefined or wider than 2 pi).
    A reference pitch box outside `[-pi/2, pi/2]` gives full roll, pitch and yaw. Ranges are
    padded by 1e-12 for rounding.
    """
    try:
        parts = (domain.ref_vel, domain.err_vel, domain.ref_rpy, domain.err_rpy)
        boxes = [(b.low, b.high) for b in parts]
    except AttributeError as exc:
        raise InputError(f"expected a QuadrotorDomain, got {type(domain).__name__}") from exc
    (rv_lo, rv_hi), (ev_lo, ev_hi), (rr_lo, rr_hi), (er_lo, er_hi) = boxes
    v_lo = [a + b for a, b in zip(rv_lo, ev_lo)]
    v_hi = [a + b for a, b in zip(rv_hi, ev_hi)]
    theta = error_angle_bound(er_lo, er_hi)
    half_pi, pad = 0.5 * math.pi, 1e-12
    full = (-math.pi - pad, math.pi + pad)
    if rr_lo[1] < -half_pi or rr_hi[1] > half_pi:
        return StateBox((*v_lo, full[0], -half_pi - pad, full[0]),
                        (*v_hi, full[1], half_pi + pad, full[1]))
    pitch = (max(rr_lo[1] - theta, -half_pi) - pad, min(rr_hi[1] + theta, half_pi) + pad)
    delta = _longitude_widening(theta, max(abs(pitch[0]), abs(pitch[1]))) + pad

    def widen(axis: int) -> tuple[float, float]:
        lo, hi = rr_lo[axis] - delta, rr_hi[axis] + delta
        return full if not math.isfinite(delta) or hi - lo >= 2.0 * math.pi else (lo, hi)

    roll, yaw = widen(0), widen(2)
    return StateBox((*v_lo, roll[0], pitch[0], yaw[0]), (*v_hi, roll[1], pitch[1], yaw[1]))


class CellStatus(enum.IntEnum):
    """Status of a leaf cell, stored as small integers in `GridResult.status`."""

    CERTIFIED = 0
    UNCERTIFIED = 1
    COUNTEREXAMPLE = 2

    @property
    def hint(self) -> str:
        return {
            CellStatus.CERTIFIED: "the condition holds at every point of the cell (rigorous bound)",
            CellStatus.UNCERTIFIED: "bound too loose within the budget; neither proved nor refuted",
            CellStatus.COUNTEREXAMPLE: "the cell holds a point where the condition fails",
        }[self]


class StopReason(enum.Enum):
    """Why a gridding run ended."""

    COMPLETE = "complete"
    TIME_BUDGET = "time_budget"
    MAX_CELLS = "max_cells"
    INTERRUPTED = "interrupted"

    @property
    def hint(self) -> str:
        return {
            StopReason.COMPLETE: "every cell was certified or holds a counterexample",
            StopReason.TIME_BUDGET: "the time budget ran out; undecided cells remain",
            StopReason.MAX_CELLS: "the cell budget ran out; undecided cells remain",
            StopReason.INTERRUPTED: "stopped by Ctrl-C; partial result",
        }[self]


@dataclass(frozen=True)
class GridResult:
    """Outcome of a gridding run. Per-leaf arrays (`N` leaves, partition of the box):
    `centres, half_widths (N, 6)` in `xi`, `status (N,)` (`CellStatus` values), `centre_values,
    bounds (N,)` (NaN for cells never evaluated). Counterexamples: `counterexample_xi (K, 6)`,
    `counterexample_states (K, 15)` (`p = 0`), `counterexample_values (K,)` (lambda_max there),
    `counterexample_in_domain (K,) bool` when gridding a domain's box: True where a reference
    state was found that puts the point inside the domain (the box is a superset, so False means
    "no witness found", not "outside").
    `lipschitz_*` are `bound / ||h||_w` over evaluated cells; `lipschitz_global` the fallback's;
    `interval_tighter_fraction`: share of cells where the local enclosure beat it. `stopped` says
    why the run ended; `cells_per_second` counts cell evaluations over the wall time."""

    condition: str
    threshold: float
    box: StateBox
    certified_volume_fraction: float
    counterexample_volume_fraction: float
    n_certified: int
    n_uncertified: int
    n_counterexample: int
    n_evaluated: int
    bound_min: float
    bound_max: float
    lipschitz_min: float
    lipschitz_max: float
    lipschitz_global: float
    interval_tighter_fraction: float
    max_centre_value: float
    max_certified_upper: float
    centres: Tensor
    half_widths: Tensor
    status: Tensor
    centre_values: Tensor
    bounds: Tensor
    counterexample_xi: Tensor
    counterexample_states: Tensor
    counterexample_values: Tensor
    counterexample_in_domain: Tensor | None
    elapsed_s: float
    cells_per_second: float
    stopped: StopReason

    def summary(self) -> dict[str, Any]:
        """JSON-ready numbers (no per-cell arrays; non-finite numbers become None);
        `counterexamples` is the count."""
        keys = ("condition", "threshold", "certified_volume_fraction",
                "counterexample_volume_fraction", "n_certified", "n_uncertified",
                "n_counterexample", "n_evaluated", "bound_min", "bound_max", "lipschitz_min",
                "lipschitz_max", "lipschitz_global", "interval_tighter_fraction",
                "max_centre_value", "max_certified_upper", "elapsed_s", "cells_per_second",
                "stopped")
        def finite(v: Any) -> Any:
            return None if isinstance(v, float) and not math.isfinite(v) else v

        out = {k: finite(getattr(self, k)) for k in keys}
        out["stopped"] = self.stopped.value
        out["box"] = {"names": list(_NAMES), "low": list(self.box.low), "high": list(self.box.high)}
        out["counterexamples"] = int(self.counterexample_values.numel())
        inside = self.counterexample_in_domain
        out["counterexamples_in_domain"] = None if inside is None else int(inside.sum())
        out["worst_counterexample"] = (
            self.counterexample_xi[self.counterexample_values.argmax()].tolist()
            if self.counterexample_values.numel() else None)
        return out


class _Network:
    """Float64 copy of a `DualMetric`'s Theta network, evaluated on tensors or intervals."""

    def __init__(self, metric: Any) -> None:
        spec, theta = getattr(metric, "spec", None), getattr(metric, "theta", None)
        layers = getattr(theta, "layers", None)
        if spec is None or layers is None or not hasattr(metric, "m_up"):
            raise InputError(
                f"expected a DualMetric (spec, theta.layers, m_up), got {type(metric).__name__}")
        if spec.activation != "tanh" or getattr(spec, "paired", False):
            raise InputError(
                f"gridding supports unpaired tanh metric networks, got {spec.activation!r}")
        self.in_indices = tuple(int(i) for i in spec.in_indices)
        if any(i < 3 or i >= 15 for i in self.in_indices):
            raise InputError(f"gridding needs a metric of v and R only (in_indices within 3..14), "
                             f"got {list(self.in_indices)}")
        self.layers = [(lin.weight.detach().to(_DT).clone(),
                        None if lin.bias is None else lin.bias.detach().to(_DT).clone())
                       for lin in layers]
        if not all(torch.isfinite(w).all() and (b is None or torch.isfinite(b).all())
                   for w, b in self.layers):
            raise InputError("metric weights contain NaN or inf")
        self.rows, self.cols, self.m_up = int(spec.out_rows), int(spec.out_cols), float(metric.m_up)

    def inputs(self, v: iv.Value, R: iv.Value) -> iv.Value:
        """Network input `(B, len(in))` from `v (B, 3)`, `R (B, 3, 3)` (state `[p, v, vec R]`)."""
        entries: list[Any] = [0.0, 0.0, 0.0] + [v[..., i] for i in range(3)]
        entries += [R[..., i, j] for i in range(3) for j in range(3)]
        return iv.stack([entries[i] for i in self.in_indices], dim=-1)

    def theta(self, z: iv.Value, dz: Tensor | None = None) -> tuple[iv.Value, iv.Value | None]:
        """`Theta (B, rows, cols)` and, if `dz (len(in),)` is given, its derivative along dz."""
        for weight, bias in self.layers[:-1]:
            a = iv.linear(z, weight, bias)
            dz = None if dz is None else iv.mul(iv.dtanh(a), iv.linear(dz, weight, None))
            z = iv.tanh(a)
        weight, bias = self.layers[-1]
        shape = (*z.shape[:-1], self.rows, self.cols)
        out = iv.linear(z, weight, bias).reshape(*shape)
        return out, None if dz is None else iv.linear(dz, weight, None).reshape(*shape)

    def sup_norms(self, box: StateBox, dz: Tensor | None) -> tuple[float, float]:
        """Upper bounds of `||Theta||_F` and `||d_dz Theta||_F` over the box (one enclosure)."""
        lo, hi = box.tensors()
        cell = iv.Interval.from_bounds(lo, hi)[None]
        R = iv.rotation_from_euler(cell[..., 3:6])
        theta, dtheta = self.theta(self.inputs(cell[..., 0:3], R), dz)

        def norm(t: iv.Interval) -> float:
            return float(iv.round_up(torch.linalg.vector_norm(iv.max_deviation(t, 0.0 * t.mid))))

        return norm(theta), (0.0 if dtheta is None else norm(dtheta))

    def gram(self, theta: iv.Value) -> iv.Value:
        """`W = Theta^T Theta + I / m_up`."""
        eye = torch.eye(self.cols, dtype=_DT) / self.m_up
        return iv.add(iv.matmul(iv.transpose(theta), theta), eye)


def _lipschitz_parts(net: _Network, box: StateBox, dz: Tensor | None) -> dict[str, float]:
    """Global bounds over the box, per unit of `||d xi||_w >= ||d z||_2` (network input z).

    With `P_k = prod_{j<=k} ||W_j||_2`, `Pg_k = ||W_1 dz|| prod_{2<=j<=k} ||W_j||_2` (L layers):
    `Lip(Theta) <= P_L`, `||d_dz Theta|| <= Pg_L`, and differentiating
    `d_dz Theta = W_L D_{L-1} ... D_1 W_1 dz` (`D_k = diag tanh'(a_k)`, `|tanh''| <= c2`) gives
    `Lip(d_dz Theta) <= c2 P_L sum_{k<L} Pg_k`. `||d vec R||_F = sqrt 2 |sum_i drpy_i a_i|` with
    `a = (e1, Rx^T e2, R^T e3)`, whose Gram matrix has norm `1 + |sin p| <= 2`: `<= 2 |d rpy|`.
    """
    norms = [float(torch.linalg.matrix_norm(w, ord=2)) * (1.0 + 1e-12) for w, _ in net.layers]
    prods = [math.prod(norms[: k + 1]) for k in range(len(norms))]
    b_theta, b_dtheta = net.sup_norms(box, dz)
    if len(net.layers) > 1:  # hidden outputs lie in [-1, 1]
        w_last, b_last = net.layers[-1]
        bias = 0.0 if b_last is None else float(torch.linalg.vector_norm(b_last))
        b_theta = min(b_theta, norms[-1] * math.sqrt(w_last.shape[1]) + bias)
    parts = {"b_theta": b_theta * (1.0 + 1e-12), "l_theta": prods[-1]}
    if dz is not None:
        g1 = float(torch.linalg.vector_norm(net.layers[0][0] @ dz)) * (1.0 + 1e-12)
        pg = [g1 * math.prod(norms[1 : k + 1]) for k in range(len(norms))]
        parts["b_dtheta"] = min(b_dtheta, pg[-1]) * (1.0 + 1e-12)
        parts["l_dtheta"] = _TANH2 * prods[-1] * sum(pg[:-1])
    return parts


class _Condition:
    """A symmetric matrix function `matrix(xi)` on the box and its threshold."""

    threshold: float
    strict: bool  # counterexample when lambda_max >= threshold (True) or > threshold (False)
    lipschitz: float  # global Lipschitz constant of xi -> matrix in the w-norm (fallback)
    name: str

    def limits(self) -> tuple[float, float]:
        """Floats `lo <= threshold <= hi` of the exact threshold (0, or 1/m_low rounded): a
        single rounded result `fl(y) < lo` proves `y < threshold`, `fl(y) > hi` proves
        `y > threshold` (round-to-nearest is monotone)."""
        t = torch.tensor(self.threshold, dtype=_DT)
        if self.threshold == 0.0:
            return 0.0, 0.0
        return (float(torch.nextafter(t, torch.tensor(-math.inf, dtype=_DT))),
                float(torch.nextafter(t, torch.tensor(math.inf, dtype=_DT))))

    def matrix(self, xi: iv.Value) -> iv.Value:
        raise NotImplementedError

    def values(self, xi: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """`lambda_max (B,)`, its eigensolver error bound `(B,)` and the (exactly symmetric)
        float matrices at `xi (B, 6)`."""
        mats = self.matrix(xi)
        mats = 0.5 * (mats + mats.transpose(-1, -2))
        return torch.linalg.eigvalsh(mats)[..., -1], iv.eig_error_bound(mats), mats

    def violated(self, xi: Tensor, value: Tensor, err: Tensor, mats: Tensor) -> Tensor:
        """`(B,) bool`: the exact matrix at the float point `xi` provably violates the condition:
        `lambda_max(mats) - err - ||exact - mats||_2` beyond the threshold, the last term
        bounded by enclosing the exact matrix at the point (rounding only)."""
        hi = self.limits()[1]
        beyond = (lambda y: y >= hi) if self.strict else (lambda y: y > hi)  # noqa: E731
        low = value - err
        bad = beyond(low)
        if bool(bad.any()):
            point = iv.Interval.point(xi[bad])
            dev = iv.max_deviation(self.matrix(point), mats[bad])
            # exact - mats is symmetric, so |entry (i, j)| <= min(dev_ij, dev_ji)
            slack = iv.norm2_upper(torch.minimum(dev, dev.transpose(-1, -2)))
            bad[bad.clone()] = beyond(low[bad] - slack)
        return bad

    def evaluate(self, c: Tensor, h: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Per cell `(B,)`: centre lambda_max, its error, the bound, interval < global; and the
        centre matrices."""
        value, err, mats = self.values(c)
        h = iv.round_up(h * (1.0 + _CELL_PAD) + _CELL_PAD * c.abs())
        b_int = _deviation_norm(self.matrix(iv.Interval.cell(c, h)), mats)
        rho = torch.linalg.vector_norm(h * torch.tensor(_WEIGHTS, dtype=_DT), dim=-1)
        b_glob = iv.round_up(self.lipschitz * iv.round_up(rho))
        bound = iv.round_up(torch.fmin(b_int, b_glob) + err)
        return value, err, bound, b_int < b_glob, mats


def _deviation_norm(enc: iv.Interval, point: Tensor) -> Tensor:
    """Upper bound `(B,)` of `||Y - point||_2` over the symmetric members `Y` of `enc (B, n, n)`.

    A symmetric member equals its symmetric part, so `Y - point = (S - point) + sum_k d_k G_k + e`
    with `S, G_k, e` the symmetrised midpoint, generators and remainder (`|d_k| <= 1`):
    `||Y - point|| <= rho(|S - point| + |e|) + min(sum_k ||G_k||_2, rho(sum_k |G_k|))`.
    """
    sym = lambda t: 0.5 * (t + t.transpose(-1, -2))  # noqa: E731
    mid, g = sym(enc.mid), sym(enc.gen)  # g (K, B, n, n)
    slack = 2.0**-52 * (mid.abs() + g.abs().sum(dim=0))  # rounding of the symmetrisation
    dev = iv.round_up((mid - point).abs() + sym(enc.rad) + slack, 4)
    by_eig = torch.linalg.eigvalsh(g).abs().amax(dim=-1) + iv.eig_error_bound(g)
    linear = torch.minimum(iv.round_up(by_eig.sum(dim=0), g.shape[0] + 2),
                           iv.norm2_upper(iv.round_up(g.abs().sum(dim=0), g.shape[0] + 1)))
    return iv.round_up(iv.norm2_upper(dev) + linear, 2)


class C1Condition(_Condition):
    """`C1(xi) (B, 5, 5)` of the quadrotor on the box; see the module docstring."""

    name = "C1"
    strict = True

    def __init__(self, metric: Any, system: Any, lam: float, box: StateBox) -> None:
        from rccm_verify.lmi import system_terms

        self.net, self.lam, self.threshold = _Network(metric), _finite(lam, "lambda"), 0.0
        dims = tuple(getattr(system, k, None) for k in ("n", "q", "m"))
        if dims != (15, 9, 4):
            raise InputError(f"C1 gridding supports the quadrotor (n=15, q=9, m=4), got {system!r}")
        probe = _uniform(box, 8, torch.Generator().manual_seed(0))
        v, R = probe[:, 0:3], iv.rotation_from_euler(probe[:, 3:6])
        x = torch.cat([torch.zeros_like(v), v, R.reshape(-1, 9)], dim=1)
        terms = system_terms(system, x, robust=False)
        drift, s_f = terms.fields[:, 0][:, list(self.net.in_indices)], terms.S_fields[:, 0]
        for what, t in (("f at the metric inputs", drift), ("S_f", s_f)):
            if not torch.allclose(t, t[:1].expand_as(t), rtol=0.0, atol=1e-12):
                raise InputError(f"C1 gridding needs a constant {what} over the box; it varies")
        if not torch.allclose(terms.E_perp, self._e_perp(R), rtol=0.0, atol=1e-12):
            raise InputError("C1 gridding needs E_perp = [[I3, 0], [0, R e1, R e2], [0, 0]]")
        self.dz, self.s_f = drift[0].clone(), s_f[0].clone()
        p = _lipschitz_parts(self.net, box, self.dz)
        b_w, l_w = p["b_theta"] ** 2 + 1.0 / self.net.m_up, 2.0 * p["b_theta"] * p["l_theta"]
        b_dw = 2.0 * p["b_theta"] * p["b_dtheta"]
        l_dw = 2.0 * (p["l_dtheta"] * p["b_theta"] + p["b_dtheta"] * p["l_theta"])
        s_norm = float(torch.linalg.matrix_norm(self.s_f, ord=2)) * (1 + 1e-12)
        k = 2.0 * s_norm + 2.0 * abs(self.lam)
        # C1 = Ep^T X Ep, ||Ep|| = 1, ||d Ep||_2 <= ||d R||_F: Lip(C1) <= Lip(X) + 2 sup ||X||.
        self.lipschitz = (l_dw + k * l_w + 2.0 * (b_dw + k * b_w)) * (1.0 + 1e-12)

    @staticmethod
    def _e_perp(R: iv.Value) -> iv.Value:
        rows: list[list[Any]] = [[1.0 if j == i else 0.0 for j in range(5)] for i in range(3)]
        rows += [[0.0, 0.0, 0.0, R[..., i, 0], R[..., i, 1]] for i in range(3)]
        rows += [[0.0] * 5 for _ in range(3)]
        return iv.matrix_of(rows)

    def matrix_vr(self, v: iv.Value, R: iv.Value) -> iv.Value:
        """`C1 (B, 5, 5)` from `v (B, 3)` and `R (B, 3, 3)`."""
        theta, dtheta = self.net.theta(self.net.inputs(v, R), self.dz)
        w = self.net.gram(theta)
        dw = iv.matmul(iv.transpose(dtheta), theta)
        sw = iv.matmul(self.s_f, w)
        x = iv.add(iv.sub(iv.add(sw, iv.transpose(sw)), iv.add(dw, iv.transpose(dw))),
                   iv.mul(w, 2.0 * self.lam))
        ep = self._e_perp(R)
        return iv.matmul(iv.matmul(iv.transpose(ep), x), ep)

    def matrix(self, xi: iv.Value) -> iv.Value:
        return self.matrix_vr(xi[..., 0:3], iv.rotation_from_euler(xi[..., 3:6]))

    def matrix_at_states(self, x: Tensor) -> Tensor:
        """`C1 (B, 5, 5)` at quadrotor states `x (B, 15)` (to compare with `rccm_verify.lmi`)."""
        return self.matrix_vr(x[:, 3:6].to(_DT), x[:, 6:15].to(_DT).reshape(-1, 3, 3))


class MetricCondition(_Condition):
    """`W(xi) (B, 9, 9)` against `1/m_low`: certifies `lambda_max(W) <= 1/m_low` on the box."""

    name = "metric_upper"
    strict = False

    def __init__(self, metric: Any, m_low: float, box: StateBox) -> None:
        self.net = _Network(metric)
        m_low = _finite(m_low, "m_low")
        if m_low <= 0.0:
            raise InputError(f"m_low must be positive, got {m_low}")
        self.threshold = 1.0 / m_low
        p = _lipschitz_parts(self.net, box, None)
        self.lipschitz = 2.0 * p["b_theta"] * p["l_theta"] * (1.0 + 1e-12)

    def matrix(self, xi: iv.Value) -> iv.Value:
        R = iv.rotation_from_euler(xi[..., 3:6])
        return self.net.gram(self.net.theta(self.net.inputs(xi[..., 0:3], R))[0])


def _finite(value: Any, name: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(out):
        raise InputError(f"{name} must be finite, got {value!r}")
    return out


def _uniform(box: StateBox, n: int, gen: torch.Generator) -> Tensor:
    lo, hi = box.tensors()
    return lo + (hi - lo) * torch.rand(n, 6, generator=gen, dtype=_DT)


@contextlib.contextmanager
def _sigint_flag() -> Iterator[Callable[[], bool]]:
    """First Ctrl-C sets a flag (the loop stops after its batch); a second one interrupts."""
    hit = [False]
    if threading.current_thread() is not threading.main_thread():
        yield lambda: hit[0]
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum: int, frame: Any) -> None:
        hit[0] = True
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: hit[0]
    finally:
        signal.signal(signal.SIGINT, previous)


def _take(pending: deque, k: int) -> tuple[Tensor, Tensor]:
    """Pop up to `k` cells `(c, h)` from the front of a deque of `(c (N, 6), h (N, 6))` chunks."""
    cs, hs, count = [], [], 0
    while pending and count < k:
        c, h = pending.popleft()
        if count + len(c) > k:
            cut = k - count
            pending.appendleft((c[cut:], h[cut:]))
            c, h = c[:cut], h[:cut]
        cs.append(c), hs.append(h)
        count += len(c)
    return torch.cat(cs), torch.cat(hs)


def _split(c: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
    """Halve each cell along its longest `w`-scaled side: `2N` children."""
    dim = (h * torch.tensor(_WEIGHTS, dtype=_DT)).argmax(dim=1)
    rows = torch.arange(len(c))
    h = h.clone()
    h[rows, dim] *= 0.5
    left, right = c.clone(), c.clone()
    left[rows, dim] -= h[rows, dim]
    right[rows, dim] += h[rows, dim]
    return torch.cat([left, right]), torch.cat([h, h])


class _Tally:
    """Accumulates leaves, counterexamples and bound statistics over batches."""

    def __init__(self, h0: Tensor) -> None:
        self.h0 = torch.where(h0 > 0, h0, torch.ones_like(h0))
        self.leaves: list[tuple[Tensor, ...]] = []
        self.cex: list[tuple[Tensor, Tensor]] = []
        self.bounds: list[Tensor] = []
        self.lips: list[Tensor] = []
        self.won = self.evaluated = 0
        self.certified_volume = 0.0
        self.max_upper = -math.inf
        self.max_value = -math.inf

    def volume(self, h: Tensor) -> Tensor:
        return torch.prod(h / self.h0, dim=1)

    def leaf(self, c: Tensor, h: Tensor, status: Tensor, value: Tensor, bound: Tensor) -> None:
        self.leaves.append((c, h, status.to(torch.int8), value, bound))
        self.certified_volume += float(self.volume(h[status == CellStatus.CERTIFIED]).sum())


def _batch(cond: _Condition, c: Tensor, h: Tensor, tally: _Tally,
           gen: torch.Generator) -> tuple[Tensor, Tensor]:
    """Evaluate one batch, record its leaves; return the cells to split further."""
    value, err, bound, won, mats = cond.evaluate(c, h)
    ok = value + bound < cond.limits()[0]
    bad = cond.violated(c, value, err, mats)
    rest = ~ok & ~bad
    probe = c[rest] + h[rest] * (2.0 * torch.rand(h[rest].shape, generator=gen, dtype=_DT) - 1.0)
    p_value, p_err, p_mats = cond.values(probe)
    p_bad = torch.zeros_like(bad)
    p_bad[rest] = cond.violated(probe, p_value, p_err, p_mats)
    split = rest & ~p_bad & ((h * torch.tensor(_WEIGHTS, dtype=_DT)).amax(dim=1) > 0)
    status = torch.full_like(value, float(CellStatus.UNCERTIFIED))
    status[ok] = float(CellStatus.CERTIFIED)
    status[bad | p_bad] = float(CellStatus.COUNTEREXAMPLE)
    keep = ~split
    tally.leaf(c[keep], h[keep], status[keep], value[keep], bound[keep])
    tally.cex += [(c[bad], value[bad]), (probe[p_bad[rest]], p_value[p_bad[rest]])]
    finite = torch.isfinite(bound)
    rho = torch.linalg.vector_norm(h * torch.tensor(_WEIGHTS, dtype=_DT), dim=1)
    tally.bounds.append(bound[finite])
    tally.lips.append((bound / rho)[finite & (rho > 0)])
    tally.won += int(won.sum())
    tally.evaluated += len(c)
    if bool(ok.any()):
        tally.max_upper = max(tally.max_upper, float((value + bound)[ok].max()))
    if bool(torch.isfinite(value).any()):
        tally.max_value = max(tally.max_value, float(value[torch.isfinite(value)].max()))
    return c[split], h[split]


def _refine(cond: _Condition, box: StateBox, time_budget_s: float, max_cells: int, seed: int,
            batch_cells: int, progress: bool, domain: Any = None) -> GridResult:
    """Breadth-first adaptive refinement of the box within the budget (see module docstring)."""
    time_budget_s = _finite(time_budget_s, "time_budget_s")
    for name, value, least in (("max_cells", max_cells, 1), ("batch_cells", batch_cells, 1),
                               ("seed", seed, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise InputError(f"{name} must be an integer >= {least}, got {value!r}")
    if time_budget_s <= 0:
        raise InputError(f"time_budget_s must be positive, got {time_budget_s}")
    lo, hi = box.tensors()
    pending: deque = deque([(((lo + hi) / 2)[None], ((hi - lo) / 2)[None])])
    tally, gen = _Tally((hi - lo) / 2), torch.Generator().manual_seed(seed)
    start, stopped = time.perf_counter(), StopReason.COMPLETE
    with _sigint_flag() as interrupted, tqdm(unit="cell", desc=f"grid {cond.name}",
                                             disable=not progress, leave=False) as bar:
        while pending:
            if interrupted():
                stopped = StopReason.INTERRUPTED
            elif time.perf_counter() - start >= time_budget_s:
                stopped = StopReason.TIME_BUDGET
            elif tally.evaluated >= max_cells:
                stopped = StopReason.MAX_CELLS
            if stopped is not StopReason.COMPLETE:
                break
            c, h = _take(pending, min(batch_cells, max_cells - tally.evaluated))
            try:
                children = _split(*_batch(cond, c, h, tally, gen))
            except KeyboardInterrupt:  # no handler (not the main thread): keep the batch pending
                pending.appendleft((c, h))
                stopped = StopReason.INTERRUPTED
                break
            if len(children[0]):
                pending.append(children)
            bar.update(len(c))
            bar.set_postfix(certified=f"{tally.certified_volume:.4f}")
    for c, h in pending:
        nan = torch.full((len(c),), math.nan, dtype=_DT)
        tally.leaf(c, h, torch.full((len(c),), int(CellStatus.UNCERTIFIED)), nan, nan)
    result = _result(cond, box, tally, time.perf_counter() - start, stopped)
    if domain is None:
        return result
    inside = _domain_witness(domain, result.counterexample_states, gen)
    return dataclasses.replace(result, counterexample_in_domain=inside)


def _domain_witness(domain: Any, x: Tensor, gen: torch.Generator, tries: int = 64) -> Tensor:
    """`(K,) bool`: some reference `x*` (attitude error from the clamped zero and `tries - 1`
    random draws of `err_rpy`, the nearest admissible `v*`, box centres for p, u*, w) makes
    `domain.contains(x, x*, u*, w)` true for the state `x (K, 15)`."""
    k = len(x)
    if k == 0:
        return torch.zeros(0, dtype=torch.bool)
    centre = lambda b: 0.5 * (b.tensors(_DT)[0] + b.tensors(_DT)[1])  # noqa: E731
    e_lo, e_hi = domain.err_rpy.tensors(_DT)
    err = torch.cat([torch.zeros(1, 3, dtype=_DT).clamp(e_lo, e_hi),
                     e_lo + (e_hi - e_lo) * torch.rand(tries - 1, 3, generator=gen, dtype=_DT)])
    rot = x[:, 6:15].reshape(k, 1, 3, 3) @ iv.rotation_from_euler(err).transpose(-1, -2)
    v_lo, v_hi = domain.ref_vel.tensors(_DT)
    v_star = (x[:, 3:6] - centre(domain.err_vel)).clamp(v_lo, v_hi)
    p_star = centre(domain.ref_pos).expand(k, 3)
    x_star = torch.cat([p_star, v_star], dim=1)[:, None].expand(k, tries, 6)
    x_star = torch.cat([x_star, rot.reshape(k, tries, 9)], dim=2).reshape(k * tries, 15)
    states = torch.cat([p_star + centre(domain.err_pos), x[:, 3:15]], dim=1)
    states = states[:, None].expand(k, tries, 15).reshape(k * tries, 15)
    u_star = centre(domain.u_star).expand(k * tries, -1)
    w = centre(domain.w).expand(k * tries, -1)
    return domain.contains(states, x_star, u_star, w).reshape(k, tries).any(dim=1)


def _result(cond: _Condition, box: StateBox, tally: _Tally, elapsed: float,
            stopped: StopReason) -> GridResult:
    c, h, status, value, bound = (torch.cat(parts) for parts in zip(*tally.leaves))
    cex_xi = torch.cat([p for p, _ in tally.cex]) if tally.cex else torch.zeros(0, 6, dtype=_DT)
    cex_val = torch.cat([v for _, v in tally.cex]) if tally.cex else torch.zeros(0, dtype=_DT)
    R = iv.rotation_from_euler(cex_xi[:, 3:6]).reshape(-1, 9)
    states = torch.cat([torch.zeros_like(cex_xi[:, :3]), cex_xi[:, :3], R], dim=1)
    bounds, lips = torch.cat(tally.bounds), torch.cat(tally.lips)
    stat = lambda t, f: float(f(t)) if t.numel() else math.nan  # noqa: E731
    count = lambda s: int((status == s).sum())  # noqa: E731
    return GridResult(
        condition=cond.name, threshold=cond.threshold, box=box,
        certified_volume_fraction=tally.certified_volume,
        counterexample_volume_fraction=float(
            tally.volume(h[status == CellStatus.COUNTEREXAMPLE]).sum()),
        n_certified=count(CellStatus.CERTIFIED), n_uncertified=count(CellStatus.UNCERTIFIED),
        n_counterexample=count(CellStatus.COUNTEREXAMPLE), n_evaluated=tally.evaluated,
        bound_min=stat(bounds, torch.min), bound_max=stat(bounds, torch.max),
        lipschitz_min=stat(lips, torch.min), lipschitz_max=stat(lips, torch.max),
        lipschitz_global=cond.lipschitz,
        interval_tighter_fraction=tally.won / max(tally.evaluated, 1),
        max_centre_value=tally.max_value, max_certified_upper=tally.max_upper,
        centres=c, half_widths=h, status=status, centre_values=value, bounds=bound,
        counterexample_xi=cex_xi, counterexample_states=states, counterexample_values=cex_val,
        counterexample_in_domain=None, elapsed_s=elapsed,
        cells_per_second=tally.evaluated / max(elapsed, 1e-9), stopped=stopped,
    )


def _as_box(box: Any) -> tuple[StateBox, Any]:
    """`(StateBox, domain or None)` from a `StateBox` or a `QuadrotorDomain`."""
    return (box, None) if isinstance(box, StateBox) else (box_from_domain(box), box)


def grid_c1(metric: Any, system: Any, lam: float, box: Any, *, time_budget_s: float = 600.0,
            max_cells: int = 2_000_000, seed: int = 0, batch_cells: int = 4096,
            progress: bool = True) -> GridResult:
    """Certify `C1 < 0` on the whole `box` (`StateBox` or `QuadrotorDomain`) for the quadrotor.

    `metric`: a `DualMetric` of v and R; `lam`: contraction rate. Stops when every cell is
    decided, after `time_budget_s`, after `max_cells` cell evaluations, or at Ctrl-C (partial
    result, `stopped` says which). `seed` drives the random probes of failing cells (and the
    domain-membership witnesses of counterexamples when `box` is a domain).
    """
    with torch.no_grad():
        state_box, domain = _as_box(box)
        cond = C1Condition(metric, system, lam, state_box)
        return _refine(cond, state_box, time_budget_s, max_cells, seed, batch_cells, progress,
                       domain)


def grid_metric_upper(metric: Any, m_low: float, box: Any, *, time_budget_s: float = 600.0,
                      max_cells: int = 2_000_000, seed: int = 0, batch_cells: int = 4096,
                      progress: bool = True) -> GridResult:
    """Certify `lambda_max(W) <= 1/m_low` on the whole `box` (the lower bound `W >= I/m_up`
    holds by construction). Options as in `grid_c1`."""
    with torch.no_grad():
        state_box, domain = _as_box(box)
        cond = MetricCondition(metric, m_low, state_box)
        return _refine(cond, state_box, time_budget_s, max_cells, seed, batch_cells, progress,
                       domain)

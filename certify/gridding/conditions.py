"""The matrix conditions that gridding certifies, and the rigorous bound over one cell.

Coordinates. For the quadrotor `C1 = E_perp^T (-d_f W + S_f W + W S_f^T + 2 lam W) E_perp`
(`rccm_verify.conditions.lmi`) depends on the state only through `v` and `R`: the metric reads `x[in]` with
`in` inside `v, vec(R)` (checked), `f = [v; g_I; 0]` so `d_f W = (dW/dv) g_I`, `R` does not move
along `f` so `S_f = (d_f P_S^T + P_S^T df/dx) S` is constant (identity in its (p, v) block;
checked numerically), and `E_perp = [[I3, 0], [0, R e1, R e2], [0, 0]]`. Cells live in
`xi = (v (3), roll, pitch, yaw)` with `R = from_euler(rpy)` (`certify.gridding.box`).

Cell bound. For a cell with centre `c` and half-widths `h`, `lambda_max(C(xi)) <= value + bound`
for every `xi` in it, `value` the float `lambda_max(C(c))` and `bound` the least of three bounds
(`Condition.cell_bounds`), each with its eigensolver and rounding errors. The local two enclose
`C` over the cell, `C(c + h d) in S + sum_k d_k G_k + [-E, E]` (`|d_k| <= 1`, symmetrised), by
interval arithmetic with first-order generators through `R(rpy)`, the network and its
directional derivative (`certify.gridding.interval`); when that adds at most `LIFT_MAX_SYMBOLS`, the
remainders of the network's input and of every hidden layer are first lifted into fresh symbols
(`MetricNetwork.theta(lift=True)`), so they cross the next layer and the products `Theta^T Theta`
with their signs (for a 32-wide layer, `E` about 6x smaller at equal cell size):
- vertex (the goal): lambda_max is convex and `S + sum_k d_k G_k` affine in `d`, so over the cube
  it is largest at one of the `2^K'` vertices `d in {-1, 1}^K'` (`K' <= 6` cell coordinates
  whose generators are not zero in the batch, 4 for C1 when the metric skips v_x, v_y; symbols
  beyond the cell's, from `iv.lift`, count as remainder); then `lambda_max(C(xi)) <=
  max_d lambda_max(S + sum_k d_k G_k) + rho(E + rounding of the vertex sums)` by Weyl and
  Perron-Frobenius (`||A||_2 <= rho(D)` if `|A| <= D`). Exact up to rounding for an affine `C`;
  for a smooth one the excess is `E`, second order in `h`;
- interval: Weyl at the centre, `||C(xi) - C(c)||_2 <= rho(|S - C(c)| + E) + min(sum_k
  ||G_k||_2, rho(sum_k |G_k|))`, first order in `h`; never tighter than the vertex bound except
  by rounding, and the minimum keeps the cell bound at or below it;
- global (fallback): `L ||h||_w`, `L` a Lipschitz constant of `xi -> C(xi)` from the weights
  (`certify.gridding.network.lipschitz_parts`).
Unread coordinates. `Condition.active` marks the `xi` coordinates the matrix depends on: `v_k`
only if the metric reads it (C1 sees `v` through `W` and `dW/dv g_I` alone), the angles if the
metric reads `vec R` (always for C1, through `E_perp`). The refinement fixes the others at the
box centre, so a cell's bound holds along their whole range.
A cell is certified if `value + bound < threshold` (0 for C1, `1/m_low` for W). A
point is a counterexample if `lambda_max >= 0` (C1) or `> 1/m_low` (W) holds for the exact
matrix there, i.e. beyond the eigensolver error and the point's rounding enclosure. Float64.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, NamedTuple

import torch
from torch import Tensor

from certify.gridding import interval as iv
from certify.gridding.box import XI_WEIGHTS, StateBox, finite_number
from certify.gridding.network import MetricNetwork, lipschitz_parts
from certify.gridding.interval.rounding import gamma
from rccm_verify.errors import InputError

__all__ = ["Condition", "CellBounds", "C1Condition", "MetricCondition", "lambda_max_upper"]

_DT = torch.float64
_CELL_PAD = 2.0**-40  # relative widening of each cell: covers rounding of centres under splitting
# Lift the network's remainders into fresh symbols (`MetricNetwork.theta(lift=True)`) when that
# adds at most this many: the C1 bound of a one-layer, 32-wide metric shrinks ~6x at equal cell
# size for ~4x the cost per cell; two 128-wide layers would need 528 symbols per cell.
LIFT_MAX_SYMBOLS = 128


class CellBounds(NamedTuple):
    """Per cell `(B,)`: the centre's `value` (float lambda_max), its eigensolver error `err`, the
    centre matrices `mats (B, n, n)`, and three floats `b` with `lambda_max(C(xi)) <= value + b`
    (exactly) on the whole cell: `interval` (deviation norm of the enclosure), `vertex` (vertices
    of its affine part) and `lipschitz` (global constant); see the module docstring."""

    value: Tensor
    err: Tensor
    mats: Tensor
    interval: Tensor
    vertex: Tensor
    lipschitz: Tensor


class Condition:
    """A symmetric matrix function `matrix(xi)` on the box and its threshold."""

    threshold: float
    strict: bool  # counterexample when lambda_max >= threshold (True) or > threshold (False)
    lift: bool = False  # enclose with the network's remainders lifted (LIFT_MAX_SYMBOLS)
    lipschitz: float  # global Lipschitz constant of xi -> matrix in the w-norm (fallback)
    name: str
    # which xi coordinates the matrix depends on; the others are fixed at the box centre while
    # gridding, and every cell then covers their whole range (certify.gridding.run)
    active: tuple[bool, ...] = (True,) * 6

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
        """The matrix `(B, n, n)` at `xi (B, 6)`: float for a tensor, a rigorous enclosure for an
        `Interval`."""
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

    def cell_bounds(self, c: Tensor, h: Tensor) -> CellBounds:
        """The centre values and the three cell bounds of `(c, h) (B, 6)` (see `CellBounds`)."""
        value, err, mats = self.values(c)
        h = iv.round_up(h * (1.0 + _CELL_PAD) + _CELL_PAD * c.abs())
        enc = self.matrix(iv.Interval.cell(c, h))
        rho = torch.linalg.vector_norm(h * torch.tensor(XI_WEIGHTS, dtype=_DT), dim=-1)
        b_glob = iv.round_up(self.lipschitz * iv.round_up(rho))
        inf = torch.full_like(value, math.inf)
        return CellBounds(value, err, mats, interval=iv.round_up(_deviation_norm(enc, mats) + err),
                          vertex=torch.nextafter(_vertex_upper(enc, c.shape[-1]) - value, inf),
                          lipschitz=iv.round_up(b_glob + err))

    def evaluate(self, c: Tensor, h: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Per cell `(B,)`: centre lambda_max, its error, the bound (the least of the three in
        `cell_bounds`), whether a local bound beat the global one; and the centre matrices."""
        b = self.cell_bounds(c, h)
        local = torch.fmin(b.interval, b.vertex)
        return b.value, b.err, torch.fmin(local, b.lipschitz), local < b.lipschitz, b.mats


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


def lambda_max_upper(enc: iv.Interval, cell_symbols: int) -> Tensor:
    """Upper bound `(B,)` of `lambda_max(Y)` over the symmetric members `Y` of `enc (B, n, n)`
    whose first `cell_symbols` symbols are the cell's coordinates: the lesser of the vertex bound
    (`_vertex_upper`) and Weyl at the symmetrised midpoint `P` (`lambda_max(P)` + its eigensolver
    error + `_deviation_norm(enc, P)`), both including rounding. For other callers than the
    gridding's `Condition` (e.g. `certify.worst_case`); the same sound test."""
    if enc.gen is None:
        enc = iv.Interval(enc.mid, enc.rad, enc.mid.new_zeros((0, *enc.mid.shape)))
    mid = 0.5 * (enc.mid + enc.mid.transpose(-1, -2))
    value = torch.linalg.eigvalsh(mid)[..., -1]
    slack = iv.round_up(_deviation_norm(enc, mid) + iv.eig_error_bound(mid), 2)
    weyl = torch.nextafter(value + slack, torch.full_like(value, math.inf))
    return torch.fmin(_vertex_upper(enc, cell_symbols), weyl)


def _vertex_upper(enc: iv.Interval, cell_symbols: int) -> Tensor:
    """Upper bound `(B,)` of `lambda_max(Y)` over the symmetric members `Y` of `enc (B, n, n)`,
    whose first `cell_symbols` symbols are the cell's coordinates (`Interval.cell`).

    As in `_deviation_norm`, `Y = A(d) + e` with `A(d) = S + sum_k d_k G_k` (symmetrised floats,
    exactly symmetric; `k` over the cell symbols), `|d_k| <= 1` and `|e| <= sym(rad) + sum_j |G_j|
    over any later symbols (`iv.lift`) + symmetrisation slack`. `A(d)` is a convex combination of
    the vertex matrices `A(s)`, `s in {-1, 1}^K'` (`K' <= cell_symbols` the cell symbols not zero
    in the batch), and lambda_max is convex, so `lambda_max(Y) <= max_s lambda_max(A(s) + e)`.
    The float vertex matrix `V_s` is within `F = gamma_(K'+1) (|S| + sum_k |G_k|)` of `A(s)`
    entrywise, so by Weyl and Perron-Frobenius `lambda_max(Y) <= max_s [eigvalsh(V_s) + eig error]
    + rho(|e| + F)`; the eig error uses `||V_s||_F <= || |S| + sum_k |G_k| + F ||_F`.
    """
    sym = lambda t: 0.5 * (t + t.transpose(-1, -2))  # noqa: E731
    mid = sym(enc.mid)
    g = mid.new_zeros((0, *mid.shape)) if enc.gen is None else sym(enc.gen)
    rest = iv.round_up(g[cell_symbols:].abs().sum(dim=0), g.shape[0] + 1)  # later symbols
    g = g[:cell_symbols]
    g = g[(g != 0).flatten(1).any(dim=1)]  # (K', B, n, n); NaN counts as nonzero
    k = g.shape[0]
    total = iv.round_up(mid.abs() + g.abs().sum(dim=0), k + 1)  # >= |S| + sum_k |G_k|
    forming = gamma(k + 1) * total
    e = iv.round_up(sym(enc.rad) + rest + 2.0**-52 * (total + rest) + forming, 5)
    signs = torch.tensor(list(itertools.product((-1.0, 1.0), repeat=k)), dtype=_DT)
    top = torch.full(mid.shape[:-2], -math.inf, dtype=_DT)
    for chunk in signs.reshape(2**k, k).split(16):  # V_s for 16 sign patterns at a time
        v = mid + torch.einsum("sk,kbij->sbij", chunk, g)
        top = torch.maximum(top, torch.linalg.eigvalsh(v)[..., -1].amax(dim=0))
    up = torch.full_like(top, math.inf)
    top = torch.nextafter(top + iv.eig_error_bound(iv.round_up(total + forming, 1)), up)
    return torch.nextafter(top + iv.norm2_upper(e), up)


class C1Condition(Condition):
    """`C1(xi) (B, 5, 5)` of the quadrotor on the box; see the module docstring."""

    name = "C1"
    strict = True

    def __init__(self, metric: Any, system: Any, lam: float, box: StateBox) -> None:
        from rccm_verify.conditions.lmi import system_terms

        self.net, self.threshold = MetricNetwork(metric), 0.0
        self.lam = finite_number(lam, "lambda")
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
        p = lipschitz_parts(self.net, box, self.dz)
        b_w, l_w = p["b_theta"] ** 2 + 1.0 / self.net.m_up, 2.0 * p["b_theta"] * p["l_theta"]
        b_dw = 2.0 * p["b_theta"] * p["b_dtheta"]
        l_dw = 2.0 * (p["l_dtheta"] * p["b_theta"] + p["b_dtheta"] * p["l_theta"])
        s_norm = float(torch.linalg.matrix_norm(self.s_f, ord=2)) * (1 + 1e-12)
        k = 2.0 * s_norm + 2.0 * abs(self.lam)
        # C1 = Ep^T X Ep, ||Ep|| = 1, ||d Ep||_2 <= ||d R||_F: Lip(C1) <= Lip(X) + 2 sup ||X||.
        self.lipschitz = (l_dw + k * l_w + 2.0 * (b_dw + k * b_w)) * (1.0 + 1e-12)
        # v enters through the metric only (d_f W = dW/dv g_I, S_f constant); R also via E_perp
        self.active = self.net.reads()[:3] + (True, True, True)
        self.lift = 6 + self.net.lifted_symbols(derivative=True) <= LIFT_MAX_SYMBOLS

    @staticmethod
    def _e_perp(R: iv.Value) -> iv.Value:
        rows: list[list[Any]] = [[1.0 if j == i else 0.0 for j in range(5)] for i in range(3)]
        rows += [[0.0, 0.0, 0.0, R[..., i, 0], R[..., i, 1]] for i in range(3)]
        rows += [[0.0] * 5 for _ in range(3)]
        return iv.matrix_of(rows)

    def matrix_vr(self, v: iv.Value, R: iv.Value) -> iv.Value:
        """`C1 (B, 5, 5)` from `v (B, 3)` and `R (B, 3, 3)`."""
        theta, dtheta = self.net.theta(self.net.inputs(v, R), self.dz, lift=self.lift)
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
        """`C1 (B, 5, 5)` at quadrotor states `x (B, 15)` (to compare with `rccm_verify.conditions.lmi`)."""
        return self.matrix_vr(x[:, 3:6].to(_DT), x[:, 6:15].to(_DT).reshape(-1, 3, 3))


class MetricCondition(Condition):
    """`W(xi) (B, 9, 9)` against `1/m_low`: certifies `lambda_max(W) <= 1/m_low` on the box."""

    name = "metric_upper"
    strict = False

    def __init__(self, metric: Any, m_low: float, box: StateBox) -> None:
        self.net = MetricNetwork(metric)
        m_low = finite_number(m_low, "m_low")
        if m_low <= 0.0:
            raise InputError(f"m_low must be positive, got {m_low}")
        self.threshold = 1.0 / m_low
        p = lipschitz_parts(self.net, box, None)
        self.lipschitz = 2.0 * p["b_theta"] * p["l_theta"] * (1.0 + 1e-12)
        self.active = self.net.reads()
        self.lift = 6 + self.net.lifted_symbols(derivative=False) <= LIFT_MAX_SYMBOLS

    def matrix(self, xi: iv.Value) -> iv.Value:
        R = iv.rotation_from_euler(xi[..., 3:6])
        return self.net.gram(self.net.theta(self.net.inputs(xi[..., 0:3], R), lift=self.lift)[0])


def _uniform(box: StateBox, n: int, gen: torch.Generator) -> Tensor:
    lo, hi = box.tensors()
    return lo + (hi - lo) * torch.rand(n, 6, generator=gen, dtype=_DT)

"""Rigorous enclosures over a cell of the chart box of the dual RCCM blocks of the linear plant.

A cell is a box `[lo, hi] (B, 2 n)` of chart coordinates `theta = (x_star, err)`, with
`x = x_star + err` (`BoxDomain.chart()`). Every value is a `certify.gridding.interval` enclosure
with one first-order generator per chart coordinate (`Interval.cell`), so first-order
dependencies cancel. For the linear plant `f = A x`, `B`, `B_w`, `S = I`, `C`, `D` are constant,
so only the networks need enclosures (`rccm_verify.networks`):

- metric: `Theta (B, q, q)` and its Jacobian `dTheta_j` along the state entries `j` it reads,
  `W = Theta^T Theta + I/m_up`, and `Wdot = dT^T Theta + Theta^T dT`, `dT = sum_j xdot_j dTheta_j`;
- controller `u = K1 tanh(K2 eps) + u*`, `eps = err`: with `t = tanh(K2 eps)`,
  `a = K1 diag(1 - t^2)`, the Jacobian `K = du/dx = a K2 + sum_j (a dK2_j eps + dK1_j t) e_j^T`
  (`dK_j` the net's derivative along `x_j`, `x*` fixed), as in `Controller.forward_and_jvp`;
- `xdot = A x + B u + B_w w`, `Acal = A + B K`, `Ccal = C + D K`, `E_w = B_w`.

Dual blocks and why their signs are the primal ones (`M = W^-1`, both positive definite):
- `dual_ccm = -Wdot + Acal W + W Acal^T + 2 lam W = W Ccm W` (as `Mdot = -M Wdot M`): congruent
  to `Ccm`, so by Sylvester's law of inertia `Ccm < 0` iff `dual_ccm < 0`.
- R1 at `(c, mu)` on the metric `c M` is `[[c Ccm, c M E_w], [c E_w^T M, -mu I]]`
  (`certify.gain.closed_form.check_gain`); the congruence `diag(W, I)` and the factor `1/c > 0`
  give `dual_r1 = [[dual_ccm, E_w], [E_w^T, -(mu/c) I]]`, same inertia.
- R2's state block `2 lam c M - Ccal^T Ccal / alpha >= 0` (alpha > 0) is the Schur complement of
  `[[2 lam c M, Ccal^T], [Ccal, alpha I]] >= 0`, congruent by `diag(W, I)` to
  `r2_schur = [[2 lam c W, W Ccal^T], [Ccal W, alpha I]]`. R2's other block `(alpha - mu) I` is a
  constant (`certify.worst_case.bounds`).
`(u*, w)` enter only `xdot` (affinely), so only `Wdot`, `dual_ccm`, `dual_r1` are per vertex of
their box; `u*, w` are exact points there (`iv.Interval.point`). Float64; no matrix inverse.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from certify.gridding import interval as iv
from certify.gridding.interval.rounding import UNIT_ROUNDOFF
from certify.worst_case.model import LinearModel, NetLayers

__all__ = ["CellBlocks", "enclose_cells", "cell_interval", "net_and_jacobian", "net_and_tangent",
           "block", "metric_enclosure", "metric_reads", "MetricCoordinates", "metric_coordinates"]

_DT = torch.float64


def cell_interval(lo: Tensor, hi: Tensor) -> iv.Interval:
    """`Interval.cell` holding the whole box `[lo, hi] (B, d)` (half-widths rounded up)."""
    c = 0.5 * (lo + hi)
    h = iv.round_up(torch.maximum(hi - c, c - lo), 2)
    return iv.Interval.cell(c, h)


def _point(t: Tensor) -> iv.Interval:
    return iv.Interval.point(t)


def net_and_jacobian(layers: NetLayers, z: iv.Value, r: int) -> tuple[iv.Value, iv.Value]:
    """Output `(B, out)` of a tanh MLP at `z (B, k)` and its derivative `(B, r, out)` along the
    first `r` inputs' unit vectors (`dz_k = e_k`, so the first layer's tangent is exactly the
    columns `W1[:, k]`)."""
    weight = layers[0][0]
    return net_and_tangent(layers, z, weight[:, :r].T.contiguous())  # (r, out): exact


def net_and_tangent(layers: NetLayers, z: iv.Value, dz: iv.Value) -> tuple[iv.Value, iv.Value]:
    """Output `(B, out)` of a tanh MLP at `z (B, k)` and its tangents `(B, r, out)` given the
    first layer's pre-activation tangents `dz ((B,) r, out_1)` (`dz_j = W1 dz_in_j` for input
    tangents `dz_in_j`); the tangents then follow the chain rule layer by layer."""
    weight, bias = layers[0]
    if len(layers) == 1:
        return iv.linear(z, weight, bias), dz
    a = iv.linear(z, weight, bias)
    for weight, bias in layers[1:]:
        slope = iv.dtanh(a)
        dz = iv.mul(slope[:, None, :], dz)  # (B, r, H)
        z = iv.tanh(a)
        a = iv.linear(z, weight, bias)
        dz = iv.linear(dz, weight, None)
    return a, dz


def _to_interval(x: iv.Value, k: int, shape: torch.Size) -> iv.Interval:
    """`x` as an interval of `shape` with `k` generators (zero-padded)."""
    if not isinstance(x, iv.Interval):
        x = _point(torch.as_tensor(x, dtype=_DT).expand(shape))
    gen = x.mid.new_zeros(k, *x.shape) if x.gen is None else x.gen
    if gen.shape[0] < k:
        gen = torch.cat([gen, gen.new_zeros(k - gen.shape[0], *gen.shape[1:])])
    lead = (gen.shape[0],) + tuple(shape)
    return iv.Interval(x.mid.expand(shape), x.rad.expand(shape), gen.expand(lead))


def block(a: iv.Value, b: iv.Value, c: iv.Value, d: iv.Value) -> iv.Interval:
    """`[[a, b], [c, d]]` of batched blocks `(B, ., .)` (tensors broadcast, generators padded)."""
    parts = [a, b, c, d]
    k = max(iv.symbols(x) for x in parts)
    batch = next(x.shape[0] for x in parts if isinstance(x, iv.Interval))
    rows = (a.shape[-2], c.shape[-2])
    cols = (a.shape[-1], b.shape[-1])
    full = [_to_interval(x, k, torch.Size((batch, rows[i // 2], cols[i % 2])))
            for i, x in enumerate(parts)]

    def cat(get) -> Tensor:
        top = torch.cat([get(full[0]), get(full[1])], dim=-1)
        return torch.cat([top, torch.cat([get(full[2]), get(full[3])], dim=-1)], dim=-2)

    return iv.Interval(cat(lambda x: x.mid), cat(lambda x: x.rad), cat(lambda x: x.gen))


@dataclass(frozen=True)
class CellBlocks:
    """Enclosures over `B` cells, `V = 2^(m+p)` input vertices (`LinearModel.input_vertices`):
    `W (B, q, q)`, `K (B, m, n)`, `u_net = K1 tanh(K2 eps) (B, m)`, `Wdot` and `dual_ccm`, `dual_r1`
    lists of `V` enclosures `(B, q, q)`, `(B, q + p, q + p)`; `r2_schur (B, q + l, q + l)` (all at
    the gain given to `enclose_cells`). `symbols` = `2 n`, the cell's coordinates;
    `vertex_symbols`: how many of them the bound's vertex form enumerates (None: all;
    `certify.worst_case.bounds`)."""

    W: iv.Interval
    K: iv.Interval
    u_net: iv.Interval
    Wdot: list[iv.Interval]
    dual_ccm: list[iv.Interval]
    dual_r1: list[iv.Interval]
    r2_schur: iv.Interval
    symbols: int
    vertex_symbols: int | None = None


def _metric(model: LinearModel, x: iv.Interval,
            tangents: bool = True) -> tuple[iv.Value, iv.Value, iv.Interval]:
    """`Theta (B, q, q)`, `dTheta (B, r, q, q)` along the metric's inputs (`r = 0` without
    `tangents`), `W (B, q, q)`."""
    q, r = model.n, len(model.metric_in) if tangents else 0
    z = iv.stack([x[:, i] for i in model.metric_in], dim=-1)
    out, dout = net_and_jacobian(model.metric, z, r)
    theta = out.reshape(x.shape[0], q, q)
    dtheta = (dout.reshape(x.shape[0], r, q, q) if isinstance(dout, iv.Interval)
              else dout.reshape(r, q, q))
    eye = torch.eye(q, dtype=_DT) / model.m_up
    shift = iv.Interval(eye, iv.round_up(eye * UNIT_ROUNDOFF, 1))  # I/m_up with its rounding
    gram = iv.matmul(iv.transpose(theta), theta)
    return theta, dtheta, iv.add(gram, shift)


def metric_enclosure(model: LinearModel, lo: Tensor, hi: Tensor) -> iv.Interval:
    """`W (B, q, q)` alone over the cells `[lo, hi] (B, 2 n)`, at `x = x_star + err` (the
    enclosure of `enclose_cells`, without the derivatives)."""
    n = model.n
    theta_c = cell_interval(lo.to(_DT), hi.to(_DT))
    return _metric(model, iv.add(theta_c[:, :n], theta_c[:, n:]), tangents=False)[2]


def metric_reads(model: LinearModel) -> tuple[bool, ...]:
    """`(2 n,)`: the chart coordinates `(x_star, err)` that `W` reads, `x_star_i` and `err_i`
    for the metric's inputs `x_i = x_star_i + err_i`. `W` is constant along the others, and
    `metric_enclosure` takes them over the cell's whole range, so a cell need not be split
    along them: its bound holds along all of it."""
    read = tuple(i in model.metric_in for i in range(model.n))
    return read + read


@dataclass(frozen=True)
class MetricCoordinates:
    """The state coordinates `W` reads, `t_k = clip(theta[ref_k] + theta[err_k], low_k,
    high_k)` of two chart coordinates each (`k < r`; `low, high = -inf, inf`: no clip), named
    `names (r,)`. `W` is a function of `t` alone, and over the chart box each `t_k` ranges
    over exactly `[clip(lo_ref + lo_err), clip(hi_ref + hi_err)]` (a sum of independent
    coordinates, then a monotone clip), independently of the others: a bound over that box of
    `t` holds on the whole chart box."""

    ref: tuple[int, ...]
    err: tuple[int, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    names: tuple[str, ...]


def metric_coordinates(model: LinearModel) -> MetricCoordinates:
    """`t_i = x_i = x_star_i + err_i` for the metric's inputs `i` (no clip)."""
    idx = tuple(sorted(set(model.metric_in)))
    inf = (float("inf"),) * len(idx)
    return MetricCoordinates(idx, tuple(model.n + i for i in idx), tuple(-v for v in inf), inf,
                             tuple(f"x[{i}]" for i in idx))


def _net_input(x: iv.Interval, x_star: iv.Interval, idx: tuple[int, ...],
               paired: bool) -> iv.Interval:
    cols = [x[:, i] for i in idx] + ([x_star[:, i] for i in idx] if paired else [])
    return iv.stack(cols, dim=-1)


def _controller(model: LinearModel, x: iv.Interval, x_star: iv.Interval,
                err: iv.Interval) -> tuple[iv.Interval, iv.Interval]:
    """`u_net = K1 tanh(K2 eps) (B, m)` and `K = du/dx (B, m, n)` (module docstring)."""
    B, n, m, H = x.shape[0], model.n, model.m, model.hidden
    r1, r2 = len(model.k1_in), len(model.k2_in)
    o1, d1 = net_and_jacobian(model.k1, _net_input(x, x_star, model.k1_in, model.k1_paired), r1)
    o2, d2 = net_and_jacobian(model.k2, _net_input(x, x_star, model.k2_in, model.k2_paired), r2)
    k1, k2 = o1.reshape(B, m, H), o2.reshape(B, H, n)
    s = iv.matmul(k2, err.reshape(B, n, 1))  # (B, H, 1)
    t, slope = iv.tanh(s), iv.dtanh(s)
    u_net = iv.matmul(k1, t).reshape(B, m)
    a = iv.mul(k1, iv.transpose(slope))  # K1 diag(1 - t^2), (B, m, H)
    K = iv.matmul(a, k2)  # (B, m, n)
    d1 = d1.reshape(B, r1, m, H) if isinstance(d1, iv.Interval) else d1.reshape(r1, m, H)
    d2 = d2.reshape(B, r2, H, n) if isinstance(d2, iv.Interval) else d2.reshape(r2, H, n)
    via_k2 = iv.matmul(a[:, None], iv.matmul(d2, err.reshape(B, 1, n, 1)))  # (B, r2, m, 1)
    via_k1 = iv.matmul(d1, t[:, None])  # (B, r1, m, 1)
    cols = []
    for j in range(n):
        col = K[:, :, j]
        if j in model.k2_in:
            col = iv.add(col, via_k2[:, model.k2_in.index(j), :, 0])
        if j in model.k1_in:
            col = iv.add(col, via_k1[:, model.k1_in.index(j), :, 0])
        cols.append(col)
    return u_net, iv.stack(cols, dim=-1)


def _wdot(model: LinearModel, theta: iv.Value, dtheta: iv.Value, xdot: iv.Interval) -> iv.Value:
    """`Wdot (B, q, q)` along `xdot (B, n)`."""
    B, q, r = xdot.shape[0], model.n, len(model.metric_in)
    v = iv.stack([xdot[:, j] for j in model.metric_in], dim=-1).reshape(B, 1, r)
    flat = dtheta.reshape(*dtheta.shape[:-3], r, q * q)
    dt = iv.matmul(v, flat).reshape(B, q, q)
    half = iv.matmul(iv.transpose(theta), dt)
    return iv.add(half, iv.transpose(half))


def enclose_cells(model: LinearModel, lo: Tensor, hi: Tensor, lam: float, c: float,
                  mu: float, alpha: float) -> CellBlocks:
    """Enclosures of the dual blocks over the cells `[lo, hi] (B, 2 n)` (module docstring)."""
    n, B = model.n, lo.shape[0]
    theta_c = cell_interval(lo.to(_DT), hi.to(_DT))
    x_star, err = theta_c[:, :n], theta_c[:, n:]
    x = iv.add(x_star, err)
    theta, dtheta, W = _metric(model, x)
    u_net, K = _controller(model, x, x_star, err)
    Acal = iv.add(model.A, iv.matmul(model.B, K))
    AW = iv.matmul(Acal, W)
    common = iv.add(iv.add(AW, iv.transpose(AW)), iv.mul(W, 2.0 * lam))
    drift = iv.add(iv.linear(x, model.A, None), iv.linear(u_net, model.B, None))
    Ew = model.Bw.expand(B, n, model.p)
    p = model.p
    mu_c = torch.tensor(mu / c, dtype=_DT)  # mu / c with its rounding
    corner = iv.Interval(-mu_c * torch.eye(p, dtype=_DT).expand(B, p, p),
                         iv.round_up(mu_c.abs() * UNIT_ROUNDOFF * torch.eye(p, dtype=_DT), 1)
                         .expand(B, p, p))
    wdots, ccms, r1s = [], [], []
    for vertex in model.input_vertices():
        us, w = (_point(t.expand(B, t.shape[0]).contiguous())
                 for t in (vertex[:model.m], vertex[model.m:]))
        xdot = iv.add(drift, iv.add(iv.linear(us, model.B, None), iv.linear(w, model.Bw, None)))
        wdot = _wdot(model, theta, dtheta, xdot)
        ccm = iv.sub(common, wdot)
        wdots.append(wdot)
        ccms.append(ccm)
        r1s.append(block(ccm, Ew, Ew.transpose(-1, -2), corner))
    Ccal = iv.add(model.C, iv.matmul(model.D, K))  # (B, l, n)
    WCt = iv.matmul(W, iv.transpose(Ccal))
    top = iv.mul(iv.mul(W, 2.0 * lam), c)
    l = model.C.shape[0]  # noqa: E741
    corner2 = alpha * torch.eye(l, dtype=_DT).expand(B, l, l)
    r2 = block(top, WCt, iv.transpose(WCt), corner2)
    return CellBlocks(W=W, K=K, u_net=u_net, Wdot=wdots, dual_ccm=ccms, dual_r1=r1s,
                      r2_schur=r2, symbols=2 * n)

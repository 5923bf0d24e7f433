"""Rigorous enclosures over a cell of the pvtol chart of the dual RCCM blocks.

A cell is a box `[lo, hi] (B, 12)` of `theta = (ref, err)` (`certify.worst_case.pvtol_model`);
every value is a `certify.gridding.interval` enclosure with one generator per chart coordinate.
What is enclosed is each block of `rccm_verify.conditions.lmi.assemble` (the plain evaluator's
formulas, `full_jacobian=True`) as an exact real function of the exact chart state, which lies
on `SO(2)` (`R = exp(phi)`), so the identities of the rotation group hold exactly:

- states: `t = clip(ref + err)` per coordinate (the state box; in a cell that the clip crosses,
  `clip(y) = clip(m) + s (y - m)` with a slope `s in [0, 1]`, enclosed as `clip(m) + (y - m)/2
  +- |y - m|/2`), `phi = t_phi`, `(c, s) = (cos phi, sin phi)`, `x = (t_p, t_v, c, -s, s, c,
  t_rate)` and `x*` from `ref` alike; `eps = t - ref` (`= err` where nothing clips), its angle
  `log(R*^T R) = phi - phi*` (the scope keeps `|phi - phi*| < pi`);
- tangent map `S` (`PVTOL.S`): a net's input tangents along the intrinsic directions are
  `S[in, j]`: 1 for `p, v, rate`, and along `dphi` the column `vec(R hat 1) = (-s, -c, c, -s)`
  for `vec R`; `d eps S = I6` (the logarithm's derivative along `R hat 1` is 1), so
  `K S = a K2 + sum_j (a dK2_j eps + dK1_j t) e_j^T` (`a = K1 diag(1 - tanh^2)`, `t = tanh(K2
  eps)`, `dK_j` along `S e_j`, `x*` fixed): `Controller.forward_and_jvp` contracted with `S`;
- `xi = P_S^T xdot` (intrinsic velocities): `(R v, omega v_z - g s + w c, -omega v_x - g c +
  E_vz u, omega, E_rate u)`, `u = u* + K1 tanh(K2 eps)`, `w` only when robust;
  `Wdot = sum_j xi_j d_{S e_j} W` (the evaluator's directions `S e_j`, combined by `xi`);
- `Acal = S_f + w S_bw + E K S` with `S_v = P_S^T (dv/dx S - d_v S)` worked out for the
  fields (`S_b = 0` for the constant input columns): `S_f` has columns `dv_x: (c, s, 0, -omega,
  0, 0)`, `dv_z: (-s, c, omega, 0, 0, 0)`, `dphi: (-s v_x - c v_z, c v_x - s v_z, -g c, g s, 0,
  0)`, `dphi_dot: (0, 0, v_z, -v_x, |vec(R hat 1)|^2 / 2 = 1, 0)`; `S_bw` the `dphi` column
  `(0, 0, -s, -c, 0, 0)`; `E_w = (0, 0, c, -s, 0, 0)^T`; `Ccal = C S = I6` (`"state"`: the
  angle row of `C` is `d atan2/d vec R`, 1 along `vec(R hat 1)`) or `[I2 0]` (`"position"`).
The dual blocks follow `certify.worst_case.enclosure` (congruence by `W`): `dual_ccm = -Wdot +
Acal W + W Acal^T + 2 lam W`, `dual_r1`, `r2_schur`, with `(u*, w)` at the exact vertices.
The constants `g` and `E` are the plant's float64 values, as the evaluator uses them.
"""

from __future__ import annotations

import torch
from torch import Tensor

from certify.gridding import interval as iv
from certify.gridding.interval.rounding import UNIT_ROUNDOFF
from certify.worst_case.enclosure import (
    CellBlocks, MetricCoordinates, block, cell_interval, net_and_jacobian, net_and_tangent)
from certify.worst_case.model import NetLayers
from certify.worst_case.pvtol_model import ANGLE, PvtolModel

__all__ = ["enclose_pvtol", "chart_states", "metric_enclosure", "metric_reads",
           "metric_coordinates"]

_DT = torch.float64
Col = iv.Interval  # one coordinate over the batch, (B,)
# The chart coordinate (of each half, `ref` and `err`) that each state entry of `chart_states`
# is formed from: `x = (t_p, t_v, cos, -sin, sin, cos of t_phi, t_rate)`.
STATE_FROM = (0, 1, 2, 3, ANGLE, ANGLE, ANGLE, ANGLE, 5)


def _neg(x: iv.Interval) -> iv.Interval:
    return iv.Interval(-x.mid, x.rad, None if x.gen is None else -x.gen)


def _full(x: iv.Interval, k: int) -> iv.Interval:
    """`x` with exactly `k` generators (zero-padded)."""
    gen = x.mid.new_zeros(k, *x.shape) if x.gen is None else x.gen
    if gen.shape[0] < k:
        gen = torch.cat([gen, gen.new_zeros(k - gen.shape[0], *gen.shape[1:])])
    return iv.Interval(x.mid, x.rad, gen)


def _where(cond: Tensor, a: iv.Interval, b: iv.Interval, k: int) -> iv.Interval:
    """Entrywise `a` where `cond`, else `b` (each a valid enclosure where it is chosen)."""
    a, b = _full(a, k), _full(b, k)
    return iv.Interval(torch.where(cond, a.mid, b.mid), torch.where(cond, a.rad, b.rad),
                       torch.where(cond, a.gen, b.gen))


def _clip(ref: Col, err: Col, low: float, high: float, k: int) -> tuple[Col, Col]:
    """`t = clip(ref + err, low, high)` and `t - ref` over the cell (module docstring)."""
    s = iv.add(ref, err)
    lower, upper = s.lower(), s.upper()
    inside, below, above = (lower >= low) & (upper <= high), upper <= low, lower >= high
    half = iv.Interval(s.mid.clamp(low, high), iv.round_up(0.5 * s.rad + 0.5 * s.radius(), 2),
                       0.5 * s.gen)
    bound = iv.Interval.point(torch.where(below, torch.full_like(s.mid, low),
                                          torch.full_like(s.mid, high)))
    t = _where(inside, s, _where(below | above, bound, half, k), k)
    return t, _where(inside, err, iv.sub(t, ref), k)


def chart_states(model: PvtolModel, theta: iv.Interval) -> tuple[list[Col], list[Col], Col]:
    """State entries of `x`, `x*` (9 columns each, `(B,)`) and `eps (B, 6)` over the cell
    `theta (B, 12)` (module docstring)."""
    k = iv.symbols(theta)
    ref, err = [theta[:, i] for i in range(6)], [theta[:, 6 + i] for i in range(6)]
    t, e = [], []
    for i in range(6):
        if model.clip_low is None:
            ti, ei = iv.add(ref[i], err[i]), err[i]
        else:
            ti, ei = _clip(ref[i], err[i], float(model.clip_low[i]), float(model.clip_high[i]),
                           k)
        t.append(ti)
        e.append(ei)

    def state(c: list[Col]) -> list[Col]:
        co, si = iv.cos(c[ANGLE]), iv.sin(c[ANGLE])
        return [c[0], c[1], c[2], c[3], co, _neg(si), si, co, c[5]]

    return state(t), state(ref), iv.stack(e, dim=-1)


def metric_enclosure(model: PvtolModel, lo: Tensor, hi: Tensor) -> iv.Interval:
    """`W (B, 6, 6)` alone over the cells `[lo, hi] (B, 12)` (the enclosure of
    `enclose_pvtol`, without the derivatives: the net along no direction)."""
    theta_c = cell_interval(lo.to(_DT), hi.to(_DT))
    x = chart_states(model, theta_c)[0]
    z = iv.stack([x[i] for i in model.metric_in], dim=-1)
    out = net_and_jacobian(model.metric, z, 0)[0]
    return _gram_shift(out.reshape(lo.shape[0], model.q, model.q), model.q, model.m_up)


def metric_reads(model: PvtolModel) -> tuple[bool, ...]:
    """`(12,)`: the chart coordinates that `W` reads: `ref_c` and `err_c` for each coordinate
    `c = STATE_FROM[i]` of the metric's inputs `x_i` (`t_c = clip(ref_c + err_c)`, one
    coordinate at a time). `W` is constant along the others, and `metric_enclosure` takes
    them over the cell's whole range, so a cell need not be split along them: its bound
    holds along all of it."""
    used = {STATE_FROM[i] for i in model.metric_in}
    half = tuple(c in used for c in range(6))
    return half + half


def metric_coordinates(model: PvtolModel) -> MetricCoordinates:
    """`t_c = clip(ref_c + err_c)` (the `state` box, when the domain has one) for the chart
    coordinates `c = STATE_FROM[i]` of the metric's inputs `x_i`, named as the state's."""
    used = tuple(sorted({STATE_FROM[i] for i in model.metric_in}))
    inf = float("inf")
    low = tuple(-inf if model.clip_low is None else float(model.clip_low[c]) for c in used)
    high = tuple(inf if model.clip_high is None else float(model.clip_high[c]) for c in used)
    return MetricCoordinates(used, tuple(6 + c for c in used), low, high,
                             tuple(model.names[c].rstrip("*") for c in used))


def _tangent_rows(x: list[Col]) -> dict[int, dict[int, Col | float]]:
    """`S[i, j]` by state entry `i`: `{direction j: value}` (`PVTOL.S`, `R = [[c, -s], [s, c]]`:
    `vec(R hat 1) = (R01, -R00, R11, -R10)`)."""
    return {0: {0: 1.0}, 1: {1: 1.0}, 2: {2: 1.0}, 3: {3: 1.0}, 4: {4: x[5]},
            5: {4: _neg(x[4])}, 6: {4: x[7]}, 7: {4: _neg(x[6])}, 8: {5: 1.0}}


def _net(layers: NetLayers, idx: tuple[int, ...], paired: bool, x: list[Col], x_star: list[Col],
         rows: dict[int, dict[int, Col | float]]) -> tuple[iv.Value, iv.Value, list[int]]:
    """A net's output `(B, out)`, its tangents `(B, r, out)` along the directions `S e_j` it
    sees (`x*` fixed) and those directions `j` (ascending)."""
    z = iv.stack([x[i] for i in idx] + ([x_star[i] for i in idx] if paired else []), dim=-1)
    dirs = sorted({j for i in idx for j in rows[i]})
    like = x[0].mid
    coef = iv.stack([iv.stack([_entry(rows[i].get(j, 0.0), like) for i in idx], dim=-1)
                     for j in dirs], dim=-2)  # (B, r, k)
    weight = layers[0][0]
    dz = iv.linear(coef, weight[:, :len(idx)].contiguous(), None)  # (B, r, H1)
    out, dout = net_and_tangent(layers, z, dz)
    return out, dout, dirs


def _entry(v: Col | float, like: Tensor) -> iv.Interval:
    return v if isinstance(v, iv.Interval) else iv.Interval.point(torch.full_like(like, v))


def _gram_shift(theta: iv.Value, q: int, m_up: float) -> iv.Interval:
    eye = torch.eye(q, dtype=_DT) / m_up
    shift = iv.Interval(eye, iv.round_up(eye * UNIT_ROUNDOFF, 1))  # I/m_up with its rounding
    return iv.add(iv.matmul(iv.transpose(theta), theta), shift)


def _controller(model: PvtolModel, x: list[Col], x_star: list[Col], eps: iv.Interval,
                rows: dict) -> tuple[iv.Value, iv.Value]:
    """`u_net = K1 tanh(K2 eps) (B, m)` and `K S (B, m, 6)` (module docstring)."""
    B, m, H, q = eps.shape[0], model.m, model.hidden, model.q
    o1, d1, j1 = _net(model.k1, model.k1_in, model.k1_paired, x, x_star, rows)
    o2, d2, j2 = _net(model.k2, model.k2_in, model.k2_paired, x, x_star, rows)
    k1, k2 = o1.reshape(B, m, H), o2.reshape(B, H, q)
    s = iv.matmul(k2, eps.reshape(B, q, 1))  # (B, H, 1)
    t, slope = iv.tanh(s), iv.dtanh(s)
    u_net = iv.matmul(k1, t).reshape(B, m)
    a = iv.mul(k1, iv.transpose(slope))  # K1 diag(1 - t^2), (B, m, H)
    KS = iv.matmul(a, k2)  # (B, m, q): d eps S = I
    d1 = d1.reshape(B, len(j1), m, H)
    d2 = d2.reshape(B, len(j2), H, q)
    via_k2 = iv.matmul(a[:, None], iv.matmul(d2, eps.reshape(B, 1, q, 1)))  # (B, r2, m, 1)
    via_k1 = iv.matmul(d1, t[:, None])  # (B, r1, m, 1)
    cols = []
    for j in range(q):
        col = KS[:, :, j]
        if j in j2:
            col = iv.add(col, via_k2[:, j2.index(j), :, 0])
        if j in j1:
            col = iv.add(col, via_k1[:, j1.index(j), :, 0])
        cols.append(col)
    return u_net, iv.stack(cols, dim=-1)


def _xi(model: PvtolModel, x: list[Col], u: iv.Value, w: Tensor | None) -> list[iv.Value]:
    """Intrinsic velocities `xi (6 columns, (B,))` at `u (B, m)`, `w (B,)` (None: not robust)."""
    c, s, vx, vz, om = x[4], x[6], x[2], x[3], x[8]
    g, E = model.gravity, model.E
    xi2 = iv.sub(iv.mul(om, vz), iv.mul(s, g))
    if w is not None:
        xi2 = iv.add(xi2, iv.mul(c, w))
    xi3 = iv.add(iv.sub(_neg(iv.mul(om, vx)), iv.mul(c, g)), iv.linear(u, E[3:4], None)[:, 0])
    return [iv.sub(iv.mul(c, vx), iv.mul(s, vz)), iv.add(iv.mul(s, vx), iv.mul(c, vz)), xi2,
            xi3, om, iv.linear(u, E[5:6], None)[:, 0]]


def _s_fields(model: PvtolModel, x: list[Col], w: Tensor | None) -> iv.Value:
    """`S_f + w S_bw (B, 6, 6)` (module docstring)."""
    c, s, vx, vz, om = x[4], x[6], x[2], x[3], x[8]
    g = model.gravity
    p0 = iv.sub(_neg(iv.mul(s, vx)), iv.mul(c, vz))
    p1 = iv.sub(iv.mul(c, vx), iv.mul(s, vz))
    v2, v3 = _neg(iv.mul(c, g)), iv.mul(s, g)
    if w is not None:
        v2, v3 = iv.sub(v2, iv.mul(s, w)), iv.sub(v3, iv.mul(c, w))
    return iv.matrix_of([
        [0.0, 0.0, c, _neg(s), p0, 0.0],
        [0.0, 0.0, s, c, p1, 0.0],
        [0.0, 0.0, 0.0, om, v2, vz],
        [0.0, 0.0, _neg(om), 0.0, v3, _neg(vx)],
        [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])


def enclose_pvtol(model: PvtolModel, lo: Tensor, hi: Tensor, lam: float, c: float, mu: float,
                  alpha: float) -> CellBlocks:
    """Enclosures of the dual blocks over the cells `[lo, hi] (B, 12)` (module docstring);
    `K` is `K S (B, 2, 6)`; the bounds use the Weyl form (`vertex_symbols = 0`: `2^12` sign
    vertices per block would dominate the cost)."""
    B, q, m, p = lo.shape[0], model.q, model.m, model.p
    theta_c = cell_interval(lo.to(_DT), hi.to(_DT))
    x, x_star, eps = chart_states(model, theta_c)
    rows = _tangent_rows(x)
    out, dout, jw = _net(model.metric, model.metric_in, False, x, x_star, rows)
    theta = out.reshape(B, q, q)
    dtheta = dout.reshape(B, len(jw), q, q)
    W = _gram_shift(theta, q, model.m_up)
    u_net, KS = _controller(model, x, x_star, eps, rows)
    EKS = iv.matmul(model.E, KS)
    if model.robust:
        Ew = iv.stack([_entry(0.0, lo[:, 0]), _entry(0.0, lo[:, 0]), x[4], x[5],
                       _entry(0.0, lo[:, 0]), _entry(0.0, lo[:, 0])], dim=-1).reshape(B, q, 1)
    else:
        Ew = torch.zeros(B, q, p, dtype=_DT)
    mu_c = torch.tensor(mu / c, dtype=_DT)  # mu / c with its rounding
    corner = iv.Interval(-mu_c * torch.eye(p, dtype=_DT).expand(B, p, p),
                         iv.round_up(mu_c.abs() * UNIT_ROUNDOFF * torch.eye(p, dtype=_DT), 1)
                         .expand(B, p, p))
    two_lam_W = iv.mul(W, 2.0 * lam)
    wdots, ccms, r1s = [], [], []
    for vertex in model.input_vertices():
        us = vertex[:m].expand(B, m)
        w = vertex[m:].expand(B, p)[:, 0].contiguous() if model.robust else None
        u = iv.add(u_net, us)
        xi = _xi(model, x, u, w)
        v = iv.stack([xi[j] for j in jw], dim=-1).reshape(B, 1, len(jw))
        dt = iv.matmul(v, dtheta.reshape(B, len(jw), q * q)).reshape(B, q, q)
        half = iv.matmul(iv.transpose(theta), dt)
        wdot = iv.add(half, iv.transpose(half))
        Acal = iv.add(_s_fields(model, x, w), EKS)
        AW = iv.matmul(Acal, W)
        ccm = iv.sub(iv.add(iv.add(AW, iv.transpose(AW)), two_lam_W), wdot)
        wdots.append(wdot)
        ccms.append(ccm)
        r1s.append(block(ccm, Ew, iv.transpose(Ew), corner))
    l = model.l  # noqa: E741
    Ccal = torch.eye(q, dtype=_DT)[:l]  # C S (module docstring); D = 0
    WCt = iv.matmul(W, Ccal.T.contiguous())
    top = iv.mul(two_lam_W, c)
    r2 = block(top, WCt, iv.transpose(WCt), alpha * torch.eye(l, dtype=_DT).expand(B, l, l))
    return CellBlocks(W=W, K=KS, u_net=u_net, Wdot=wdots, dual_ccm=ccms, dual_r1=r1s,
                      r2_schur=r2, symbols=lo.shape[1], vertex_symbols=0)

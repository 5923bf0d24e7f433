"""Evaluate a checkpoint's RCCM blocks at many points in float64, chunk by chunk.

`evaluate_points` assembles every block (rccm_verify.conditions.lmi) at N sampled points and keeps only what
the later stages need: the contraction block `Ccm`, `M`, `E_w`, `Ccal`, `Acal` (for the corrected
metric family) and per-point scalars (eigenvalues of W, of C1, residuals of C2/C3).

`evaluate_vertices` implements the vertex-exact check over the input and disturbance boxes. For
fixed `(x, x*)`, `u*` and `w` enter the blocks only through `u = k(x, x*) + u*` and `w`, which
appear linearly in `A`, `xdot`, `Wdot` and `dP_S^T/dt`; `K` and `Ccal` do not depend on them. So
`Ccm` and `Acal` are affine in `(u*, w)`: with the box centre `c` and half-widths `h`,
`Ccm(c + s * h) = Ccm(c) + sum_k s_k D_k` with `D_k = Ccm(c + h_k e_k) - Ccm(c)`, `s in [-1, 1]`.
`lambda_max(Ccm)` and `mu0` are convex in an affine argument, so their maxima over the box sit at
its `2^(m+p)` vertices `s in {-1, 1}^(m+p)`; `vertex_worst` evaluates all of them.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor
from tqdm.auto import tqdm

from certify.executor.base import Executor
from certify.executor.payload import CheckpointPayload, checkpoint_payload
from certify.executor.serial import SerialExecutor
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.quadrotor.domain import Samples
from rccm_verify.errors import InputError
from rccm_verify.conditions.lmi import assemble

__all__ = [
    "MIN_UNIT_POINTS",
    "POINT_KEYS",
    "PointData",
    "VertexData",
    "VertexWorst",
    "evaluate_points",
    "evaluate_vertices",
    "concat_vertex_data",
    "vertex_signs",
    "vertex_worst",
    "ccm_at_lambda",
]


@dataclass
class PointData:
    """Float64 data at N points, at the contraction rate `lam` they were assembled with.

    `Ccm, M, Acal (N, q, q)`, `E_w (N, q, p)`, `Ccal (N, l, q)`; `C1 (N, q-m, q-m)` and
    `C1_W = E_perp^T W E_perp (N, q-m, q-m)` (so `C1(lam') = C1 + 2 (lam' - lam) C1_W`);
    `W_eig (N, q)` ascending eigenvalues of W; `c2_fro (N, m)`, `c3_fro (N, p)` Frobenius norms.
    """

    samples: Samples
    lam: float
    Ccm: Tensor
    M: Tensor
    Acal: Tensor
    E_w: Tensor
    Ccal: Tensor
    C1: Tensor
    C1_W: Tensor
    W_eig: Tensor
    c2_fro: Tensor
    c3_fro: Tensor

    @property
    def n(self) -> int:
        """Number of points N."""
        return int(self.Ccm.shape[0])


def ccm_at_lambda(Ccm: Tensor, M: Tensor, lam_from: float, lam_to: float) -> Tensor:
    """`Ccm` at another rate: `Ccm(lam') = Ccm(lam) + 2 (lam' - lam) M` (only `2 lam M` moves)."""
    return Ccm + 2.0 * (lam_to - lam_from) * M


def _blocks(ckpt: Checkpoint, x: Tensor, x_star: Tensor, u_star: Tensor, w: Tensor, lam: float):
    return assemble(ckpt.system, ckpt.metric, ckpt.controller, x, x_star, u_star, w,
                    lam, 1.0, 1.0, robust=ckpt.robust)


POINT_KEYS = (  # the per-point blocks PointData keeps
    "Ccm", "M", "Acal", "E_w", "Ccal", "C1", "C1_W", "W_eig", "c2_fro", "c3_fro")
MIN_UNIT_POINTS = 1000  # smallest work unit handed to an executor (points)


def _point_unit(shared: tuple[Checkpoint | CheckpointPayload, float, int],
                unit: tuple[Tensor, ...]) -> dict[str, Tensor]:
    """The kept blocks at one unit of points `(x, x_star, u_star, w)` (each `(b, .)`),
    assembled `chunk` points at a time; `shared = (checkpoint or its payload, lam, chunk)`. A
    pure top-level function, so an executor may run it in another process."""
    source, lam, chunk = shared
    ckpt = source.rebuild() if isinstance(source, CheckpointPayload) else source
    x_all, xs_all, us_all, w_all = unit
    parts: dict[str, list[Tensor]] = {k: [] for k in POINT_KEYS}
    with torch.no_grad():
        for start in range(0, x_all.shape[0], chunk):
            sl = slice(start, start + chunk)
            blk = _blocks(ckpt, x_all[sl], xs_all[sl], us_all[sl], w_all[sl], lam)
            E_perp = ckpt.system.E_perp(x_all[sl])
            parts["Ccm"].append(blk.Ccm)
            parts["M"].append(blk.M)
            parts["Acal"].append(blk.Acal)
            parts["E_w"].append(blk.E_w)
            parts["Ccal"].append(blk.Ccal)
            parts["C1"].append(blk.C1)
            parts["C1_W"].append(E_perp.transpose(-1, -2) @ blk.W @ E_perp)
            parts["W_eig"].append(torch.linalg.eigvalsh(blk.W))
            parts["c2_fro"].append(torch.linalg.matrix_norm(blk.C2))
            parts["c3_fro"].append(torch.linalg.matrix_norm(blk.C3))
    return {k: torch.cat(v) for k, v in parts.items()}


def evaluate_points(ckpt: Checkpoint, samples: Samples, lam: float, *, chunk: int = 2048,
                    progress: bool = True, desc: str = "points: assembly",
                    executor: Executor | None = None) -> PointData:
    """Assemble the blocks at every sample (float64, no grad) and keep what certification needs.

    `desc` labels the progress bar (the stage: the points or the design sample). The points
    are cut into work units of `chunk * ceil(1000 / chunk)` points, each assembled `chunk`
    points at a time (the same batches whatever runs them), and mapped by `executor`
    (`certify.executor`; default: serially in this process). Every backend gives the same
    bits: the checkpoint travels to workers as its plain dict (`certify.executor.payload`),
    the units as copies."""
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise InputError(f"chunk must be a positive integer, got {chunk!r}")
    n = samples.x.shape[0]
    unit = chunk * -(-MIN_UNIT_POINTS // chunk)
    fields = (samples.x, samples.x_star, samples.u_star, samples.w)
    units = [tuple(t[s:s + unit].clone() for t in fields) for s in range(0, n, unit)]
    runner = executor if executor is not None else SerialExecutor()
    source = ckpt if isinstance(runner, SerialExecutor) else checkpoint_payload(ckpt)
    with tqdm(total=n, desc=desc, unit="pt", disable=not progress) as bar:
        sizes = iter([len(u[0]) for u in units])
        results = runner.map(_point_unit, units, shared=(source, float(lam), chunk),
                             on_done=lambda: bar.update(next(sizes)))
    if not results:
        results = [_point_unit((ckpt, float(lam), chunk), tuple(t[:0] for t in fields))]
    data = {k: torch.cat([r[k] for r in results]) for k in POINT_KEYS}
    return PointData(samples=samples, lam=float(lam), **data)


@dataclass
class VertexData:
    """Affine representation of `Ccm` and `Acal` over the `(u*, w)` box at V sampled states.

    `index (V,)` rows of the point samples used; `Ccm0, Acal0 (V, q, q)` at the box centre;
    `dCcm, dAcal (V, m+p, q, q)` the change from the centre to `centre + h_k e_k`;
    `M (V, q, q)`, `E_w (V, q, p)`, `Ccal (V, l, q)` (independent of `u*` and `w`);
    `centre, half (m+p,)` the box in `(u*, w)` coordinates.
    """

    index: Tensor
    lam: float
    Ccm0: Tensor
    dCcm: Tensor
    Acal0: Tensor
    dAcal: Tensor
    M: Tensor
    E_w: Tensor
    Ccal: Tensor
    centre: Tensor
    half: Tensor

    @property
    def n_states(self) -> int:
        """Number of sampled states V."""
        return int(self.Ccm0.shape[0])


def evaluate_vertices(ckpt: Checkpoint, samples: Samples, index: Tensor, lam: float, *,
                      chunk: int = 512, progress: bool = True,
                      desc: str = "points: vertex assembly",
                      domain: Any = None) -> VertexData:
    """Affine data of `Ccm` and `Acal` over the `(u*, w)` box of `domain` (default: the
    checkpoint's) at `samples[index]` (`desc` labels the progress bar). The box must be the one
    the samples were drawn from: `certify run --domain FILE` passes the file's."""
    dom = domain if domain is not None else ckpt.domain
    if dom is None:
        raise InputError("the checkpoint stores no domain: pass --domain FILE.toml")
    u_box, w_box = dom.input_boxes()
    lo = torch.tensor(tuple(u_box.low) + tuple(w_box.low), dtype=samples.x.dtype)
    hi = torch.tensor(tuple(u_box.high) + tuple(w_box.high), dtype=samples.x.dtype)
    centre, half = (hi + lo) / 2, (hi - lo) / 2
    m = ckpt.system.m
    n_in = centre.shape[0]
    out: dict[str, list[Tensor]] = {k: [] for k in (
        "Ccm0", "dCcm", "Acal0", "dAcal", "M", "E_w", "Ccal")}
    V = index.shape[0]
    with torch.no_grad(), tqdm(total=V, desc=desc, unit="state",
                               disable=not progress) as bar:
        for start in range(0, V, chunk):
            idx = index[start:start + chunk]
            b = idx.shape[0]
            x, xs = samples.x[idx], samples.x_star[idx]
            inputs = centre.expand(1 + n_in, n_in).clone()
            inputs[1:] += torch.diag(half)
            inputs = inputs.unsqueeze(1).expand(1 + n_in, b, n_in).reshape(-1, n_in)
            rep = lambda t: t.unsqueeze(0).expand(1 + n_in, *t.shape).reshape(-1, *t.shape[1:])
            blk = _blocks(ckpt, rep(x), rep(xs), inputs[:, :m], inputs[:, m:], lam)
            Ccm = blk.Ccm.reshape(1 + n_in, b, *blk.Ccm.shape[1:])
            Acal = blk.Acal.reshape(1 + n_in, b, *blk.Acal.shape[1:])
            out["Ccm0"].append(Ccm[0])
            out["dCcm"].append((Ccm[1:] - Ccm[0]).transpose(0, 1))
            out["Acal0"].append(Acal[0])
            out["dAcal"].append((Acal[1:] - Acal[0]).transpose(0, 1))
            out["M"].append(blk.M[:b])
            out["E_w"].append(blk.E_w[:b])
            out["Ccal"].append(blk.Ccal[:b])
            bar.update(b)
    data = {k: torch.cat(v) for k, v in out.items()}
    return VertexData(index=index, lam=float(lam), centre=centre, half=half, **data)


def concat_vertex_data(first: VertexData | None, second: VertexData | None
                       ) -> VertexData | None:
    """The states of `first`, then those of `second` (either may be None), as one
    `VertexData`; both must be at the same rate and over the same `(u*, w)` box. `index` keeps
    each part's own row numbers (they refer to different sample sets)."""
    if first is None or first.n_states == 0:
        return second
    if second is None or second.n_states == 0:
        return first
    if first.lam != second.lam or not (torch.equal(first.centre, second.centre)
                                       and torch.equal(first.half, second.half)):
        raise InputError("vertex data at different rates or over different (u*, w) boxes "
                         "cannot be joined")
    keys = ("index", "Ccm0", "dCcm", "Acal0", "dAcal", "M", "E_w", "Ccal")
    return VertexData(lam=first.lam, centre=first.centre, half=first.half,
                      **{k: torch.cat([getattr(first, k), getattr(second, k)]) for k in keys})


def vertex_signs(n_inputs: int, dtype: torch.dtype = torch.float64) -> Tensor:
    """All `2^n_inputs` sign vectors `s in {-1, 1}^n_inputs`, `(2^n, n)`."""
    return torch.tensor(list(itertools.product((-1.0, 1.0), repeat=n_inputs)), dtype=dtype)


@dataclass
class VertexWorst:
    """Per sampled state, the worst vertex of the `(u*, w)` box.

    `max_eig (V,)` max over vertices of `lambda_max(Ccm)`, `argmax_eig (V,)` its vertex;
    `mu0 (V,)` max over vertices of `mu0` (NaN if some vertex has `Ccm` not negative definite),
    `argmax_mu0 (V,)`; `signs (2^(m+p), m+p)`.
    """

    max_eig: Tensor
    argmax_eig: Tensor
    mu0: Tensor
    argmax_mu0: Tensor
    signs: Tensor


def _mu0_fast(C: Tensor, ME: Tensor) -> Tensor:
    """`mu0 = lambda_max(Y^T Y)`, `Y = L^-1 M E_w` with `L L^T = -C` (NaN where -C is not PD).

    The same quantity as `certify.gain.closed_form.mu0`, with `M E_w` precomputed per state; the tests
    compare the two.
    """
    L, info = torch.linalg.cholesky_ex(-C)
    ok = info == 0
    eye = torch.eye(C.shape[-1], dtype=C.dtype).expand_as(C)
    L = torch.where(ok[:, None, None], L, eye)
    Y = torch.linalg.solve_triangular(L, ME, upper=False)
    val = torch.linalg.eigvalsh(Y.transpose(-1, -2) @ Y)[:, -1]
    return torch.where(ok, val, torch.full_like(val, float("nan")))


def _worst_in_chunk(Ccm0: Tensor, dCcm: Tensor, ME: Tensor, signs: Tensor
                    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`(max_eig, argmax_eig, mu0, argmax_mu0)`, each `(b,)`, over the `nv` vertices `signs
    (nv, m+p)` of `b` states: `Ccm0 (b,q,q)`, `dCcm (b,m+p,q,q)`, `ME = M E_w (b,q,p)`. Every
    temporary `(b, nv, q, q)` block is freed when it returns."""
    b, nv = Ccm0.shape[0], signs.shape[0]
    Cv = Ccm0.unsqueeze(1) + torch.einsum("vk,bkij->bvij", signs, dCcm)
    Cv = 0.5 * (Cv + Cv.transpose(-1, -2))
    eig = torch.linalg.eigvalsh(Cv)[..., -1]  # (b, nv)
    me, ae = eig.max(dim=1)
    ME = ME.unsqueeze(1).expand(b, nv, *ME.shape[1:]).reshape(-1, *ME.shape[1:])
    mu = _mu0_fast(Cv.reshape(-1, *Cv.shape[2:]), ME).reshape(b, nv)
    bad = torch.isnan(mu).any(dim=1)
    mm, am = torch.nan_to_num(mu, nan=-torch.inf).max(dim=1)
    mm = torch.where(bad, torch.full_like(mm, float("nan")), mm)
    return me, ae, mm, am


def vertex_worst(Ccm0: Tensor, dCcm: Tensor, M: Tensor, E_w: Tensor, *, chunk: int = 32,
                 progress: bool = False, desc: str = "vertex eigenvalues") -> VertexWorst:
    """Worst `lambda_max(Ccm)` and `mu0` over all box vertices, for each of V states, `chunk`
    states at a time (`desc` labels the progress bar).

    Each chunk's results are copied into `(V,)` tensors allocated before the loop: kept as
    one small tensor per chunk, they would lie between the chunks' large freed temporaries
    (`chunk * 2^(m+p)` blocks, about 100 MB at 2^10 vertices) and split the freed space, and
    glibc's heap would grow by tens of MB per chunk (GBs for thousands of states)."""
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise InputError(f"chunk must be a positive integer, got {chunk!r}")
    V, n_in = dCcm.shape[0], dCcm.shape[1]
    signs = vertex_signs(n_in, Ccm0.dtype)
    ME_all = M @ E_w
    out = (torch.empty(V, dtype=Ccm0.dtype), torch.empty(V, dtype=torch.long),
           torch.empty(V, dtype=Ccm0.dtype), torch.empty(V, dtype=torch.long))
    for start in tqdm(range(0, V, chunk), desc=desc, disable=not progress):
        sl = slice(start, min(start + chunk, V))
        for dst, part in zip(out, _worst_in_chunk(Ccm0[sl], dCcm[sl], ME_all[sl], signs)):
            dst[sl] = part
    return VertexWorst(*out, signs=signs)

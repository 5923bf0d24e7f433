"""Evaluate a checkpoint's conditions at user-given points (`python -m certify points`).

Input arrays: `x (N, n)`, `xstar (N, n)`, `ustar (N, m)`, `w (N, p)` of the checkpoint's system
(the quadrotor's `n, m, p = 15, 4, 6` without a system); with `chart=True`, `x` and `xstar` are
the plant's chart coordinates (`chart_names`, hook `chart_to_state` of
`rccm_verify.systems.hooks`: the pvtol's `(p_x, p_z, phi, v_x, v_z, phi_dot)`, the quadrotor's
`(p, v, roll, pitch, yaw)`). States are checked on the manifold (`system.check_state`, and every
SO(3) block of the plant's manifold as a rotation, reflections named). Output arrays:
`W (N, q, q)`, `u (N, m)`, `K (N, m, n)`, `maxeig_ccm`, `maxeig_r1_dual`, `maxeig_c1`,
`mineig_r2` (of R2's upper-left block `2 lambda M - Ccal^T Ccal / alpha`), `mu0` (NaN where Ccm
is not negative definite) and `alpha0`, each `(N,)`; `in_domain (N,)` bool (the domain's
`contains`, when a domain is given); with a metric scale `c` (a certificate's gain, metric c M)
also `r1_max_eig`, `r2_min_eig` and the pass masks `r1_ok`, `r2_ok` of `certify.gain.closed_form.check_gain`
at `(lambda, alpha, mu, c)`; and the scalars `lambda`, `alpha`, `mu`, `c` they were evaluated at.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from certify.gain.closed_form import alpha0, check_gain, mu0
from certify.gain.problem import GainProblem
from rccm_verify.io.atomic import atomic_path
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.quadrotor.domain import QuadrotorDomain
from rccm_verify.errors import InputError
from rccm_verify.conditions.lmi import assemble
from rccm_verify.lie.so3 import is_rotation, rotation_defect
from rccm_verify.systems.hooks import chart_to_state, manifold_of

__all__ = ["ROTATION_TOL", "read_points", "evaluate_user_points", "write_points"]

ROTATION_TOL = 1e-6  # |R^T R - I| allowed for a state to count as on the manifold
_KEYS = {"x": 15, "xstar": 15, "ustar": 4, "w": 6}


def _widths(system: Any, chart: bool) -> dict[str, int]:
    if system is None:
        if chart:
            raise InputError("chart coordinates need the checkpoint's system")
        return dict(_KEYS)
    width = len(getattr(system, "chart_names", ())) if chart else system.n
    return {"x": width, "xstar": width, "ustar": system.m, "w": system.p}


def _rotation_blocks(system: Any) -> list[tuple[int, int]]:
    """`(start, stop)` of each SO(3) block of the state (the quadrotor's `6:15` without a
    system)."""
    if system is None:
        return [(6, 15)]
    manifold = manifold_of(system)
    groups = [] if manifold is None else [f for f in manifold.groups if f.group == "SO3"]
    return [(min(f.state), max(f.state) + 1) for f in groups]


def _check_manifold(key: str, x: torch.Tensor, system: Any) -> None:
    for lo, hi in _rotation_blocks(system):
        rot = x[:, lo:hi].reshape(-1, 3, 3)
        bad = torch.nonzero(~is_rotation(rot, ROTATION_TOL)).flatten().tolist()
        if bad:
            shown = ", ".join(str(i) for i in bad[:20]) + (" ..." if len(bad) > 20 else "")
            raise InputError(f"{key}: {len(bad)} rows are not on the manifold, "
                             f"{key}[:, {lo}:{hi}] is not a rotation (row-major R): rows {shown}; "
                             f"row {bad[0]}: {rotation_defect(rot[bad[0]], ROTATION_TOL)}")
    if system is not None:
        try:
            system.check_state(x, ROTATION_TOL)
        except ValueError as exc:
            raise InputError(f"{key}: {exc}") from None


def read_points(path: str | os.PathLike[str], system: Any = None,
                chart: bool = False) -> dict[str, torch.Tensor]:
    """Load and validate `x, xstar, ustar, w` from an `.npz` file (float64 tensors, states
    `(N, n)`); `chart`: `x`, `xstar` are given in the plant's chart coordinates."""
    keys = _widths(system, chart)
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc})") from None
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise InputError(f"{path}: missing array {missing[0]!r} (need x, xstar, ustar, w)")
    n = arrays["x"].shape[0] if arrays["x"].ndim == 2 else -1
    out = {}
    for key, width in keys.items():
        a = arrays[key]
        if a.ndim != 2 or a.shape[1] != width or a.shape[0] != n or n < 1:
            raise InputError(f"{key}: expected shape (N, {width}) with the same N as x "
                             f"(N >= 1), got {a.shape}")
        if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
            raise InputError(f"{key}: contains NaN, inf or non-numbers")
        out[key] = torch.as_tensor(a, dtype=torch.float64)
    for key in ("x", "xstar"):
        if chart:
            out[key] = chart_to_state(system, out[key])
        _check_manifold(key, out[key], system)
    return out


def evaluate_user_points(ckpt: Checkpoint, pts: dict[str, torch.Tensor], lam: float,
                         alpha: float, mu: float, chunk: int = 2048, *, c: float | None = None,
                         domain: QuadrotorDomain | None = None) -> dict[str, np.ndarray]:
    """Per-point quantities at the given `(lam, alpha, mu)` (float64); R1/R2 of the metric
    `c M` when `c` is given (robust checkpoints); `in_domain` when `domain` is given."""
    if not all(np.isfinite(v) and v > 0 for v in (lam, alpha, mu)):
        raise InputError(f"lambda, alpha, mu must be positive, got {lam}, {alpha}, {mu}")
    if c is not None and not (np.isfinite(c) and c > 0):
        raise InputError(f"the metric scale c must be positive, got {c}")
    parts: dict[str, list[torch.Tensor]] = {}
    n = pts["x"].shape[0]
    with torch.no_grad():
        for start in range(0, n, chunk):
            sl = slice(start, min(start + chunk, n))
            b = assemble(ckpt.system, ckpt.metric, ckpt.controller, pts["x"][sl],
                         pts["xstar"][sl], pts["ustar"][sl], pts["w"][sl], lam, alpha, mu,
                         robust=ckpt.robust)
            top = b.R2[:, : ckpt.system.q, : ckpt.system.q]
            vals = {
                "W": b.W, "u": b.u, "K": b.K,
                "maxeig_ccm": torch.linalg.eigvalsh(b.Ccm)[:, -1],
                "maxeig_r1_dual": torch.linalg.eigvalsh(b.dual_R1)[:, -1],
                "maxeig_c1": torch.linalg.eigvalsh(b.C1)[:, -1],
                "mineig_r2": torch.linalg.eigvalsh(top)[:, 0],
                "mu0": mu0(b.Ccm, b.M, b.E_w),
                "alpha0": alpha0(b.Ccal, b.M, lam),
            }
            if c is not None and ckpt.robust:
                chk = check_gain(GainProblem(b.Ccm, b.M, b.E_w, b.Ccal, lam), c, mu, alpha)
                vals.update(r1_max_eig=chk.max_eig_r1, r2_min_eig=chk.min_eig_r2,
                            r1_ok=chk.r1_ok, r2_ok=chk.r2_ok)
            if domain is not None:
                vals["in_domain"] = domain.contains(pts["x"][sl], pts["xstar"][sl],
                                                    pts["ustar"][sl], pts["w"][sl])
            for k, v in vals.items():
                parts.setdefault(k, []).append(v)
    out = {k: torch.cat(v).numpy() for k, v in parts.items()}
    scalars = {"lambda": lam, "alpha": alpha, "mu": mu, "c": 1.0 if c is None else c}
    out.update({k: np.float64(v) for k, v in scalars.items()})
    return out


def write_points(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> None:
    """Write the output `.npz` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)

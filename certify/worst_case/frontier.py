"""The branch and bound's frontier file: the whole tree after a finished round, so a stopped
run (wall-time cap, Ctrl-C, a lost worker) can resume exactly where it stopped.

Format: a frontier file (`certify.frontier_file`: a NumPy `.npz` archive read with
`allow_pickle=False`, the run's settings as JSON and a SHA-256 digest of everything). It holds
every cell evaluated so far in creation order (`lo`, `hi (N, d)`, `status (N, 3) int8`,
`bound (N, 3)`, `leaf (N,) bool`), the counterexample points found (`p_cell`, `p_cond`,
`p_value`, `p_tol`, `p_x`, `p_x_star`, `p_u_star`, `p_w`), the counts `evaluated` and `rounds`,
and the settings: everything that defines the run except the wall-time cap, with a SHA-256 of
the plant data and the networks. Loading checks the digest, the settings against the resuming
run, the shapes, the statuses and that the leaves tile the box (their volume fractions sum to
1): a corrupt or foreign file is refused with one line. The certificate records that the run
was resumed and from how many cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from certify.worst_case.bounds import CONDITIONS
from certify.worst_case.model import CellModel
from certify.worst_case.result import CounterexamplePoint
from certify.worst_case.units import FoundPoint
from certify.frontier_file import check_settings, fingerprint, read_arrays, refuse, write_arrays

__all__ = ["FORMAT", "Frontier", "load_frontier", "read_frontier", "run_settings",
           "save_frontier"]

FORMAT = "rccm-verify worst-case frontier 1"
_TREE = ("lo", "hi", "status", "bound", "leaf")
_POINTS = ("p_cell", "p_cond", "p_value", "p_tol", "p_x", "p_x_star", "p_u_star", "p_w")


def run_settings(model: CellModel, gain: Any, *, seed: int, max_cells: int, batch: int,
                 round_parents: int, stall_cells: int) -> dict[str, Any]:
    """What defines a run (the frontier must match it to resume): floats as exact hex."""
    return {"format": FORMAT, "model_sha256": fingerprint(model),
            "lam": float(gain.lam).hex(), "c": float(gain.c).hex(), "mu": float(gain.mu).hex(),
            "alpha": float(gain.alpha).hex(), "seed": seed, "max_cells": max_cells,
            "batch": batch, "round_parents": round_parents, "stall_cells": stall_cells}


@dataclass(frozen=True)
class Frontier:
    """A loaded frontier: the tree tensors, the points (creation order), the counts."""

    lo: Tensor
    hi: Tensor
    status: Tensor
    bound: Tensor
    leaf: Tensor
    points: tuple[FoundPoint, ...]
    evaluated: int
    rounds: int


def _arrays(tree: Any, points: list[FoundPoint], evaluated: int, rounds: int,
            dims: tuple[int, int, int]) -> dict[str, np.ndarray]:
    n, m, p = dims
    pts = [pt for _, _, pt in points]
    rows = lambda attr, k: np.array([getattr(q, attr) for q in pts],  # noqa: E731
                                    dtype=np.float64).reshape(len(pts), k)
    return {"lo": tree.lo.numpy(), "hi": tree.hi.numpy(), "status": tree.status.numpy(),
            "bound": tree.bound.numpy(), "leaf": tree.leaf.numpy(),
            "p_cell": np.array([c for c, _, _ in points], dtype=np.int64),
            "p_cond": np.array([j for _, j, _ in points], dtype=np.int64),
            "p_value": np.array([q.value for q in pts], dtype=np.float64),
            "p_tol": np.array([q.tolerance for q in pts], dtype=np.float64),
            "p_x": rows("x", n), "p_x_star": rows("x_star", n), "p_u_star": rows("u_star", m),
            "p_w": rows("w", p), "evaluated": np.array(evaluated, dtype=np.int64),
            "rounds": np.array(rounds, dtype=np.int64)}


def save_frontier(path: Path, settings: dict[str, Any], tree: Any, points: list[FoundPoint],
                  evaluated: int, rounds: int, dims: tuple[int, int, int]) -> None:
    """Write the frontier atomically (a crash never leaves half a file at `path`)."""
    write_arrays(path, settings, _arrays(tree, points, evaluated, rounds, dims))


def read_frontier(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """`(settings, arrays)` of the frontier at `path`, its SHA-256 checked; `InputError` (one
    line) when it is missing, unreadable, incomplete or corrupt. `certify run --resume` calls it
    before any computation, so a damaged file is refused at once."""
    return read_arrays(path, FORMAT, required=(*_TREE, *_POINTS, "evaluated", "rounds"))


def load_frontier(path: Path, settings: dict[str, Any], dims: tuple[int, int, int], *,
                  chart_dim: int | None = None) -> Frontier:
    """The frontier at `path`, checked (module docstring); `InputError` (one line) otherwise.
    `dims = (n, m, p)`; the cells have `chart_dim` coordinates (None: `2 n`)."""
    stored, arrays = read_frontier(path)
    check_settings(path, stored, settings)
    return _frontier(path, arrays, dims, 2 * dims[0] if chart_dim is None else chart_dim)


def _frontier(path: Path, a: dict[str, np.ndarray], dims: tuple[int, int, int],
              d: int) -> Frontier:
    n, m, p = dims
    N = a["lo"].shape[0] if a["lo"].ndim == 2 else -1
    P = a["p_cell"].shape[0] if a["p_cell"].ndim == 1 else -1
    shapes = {"lo": ((N, d), np.float64), "hi": ((N, d), np.float64),
              "status": ((N, 3), np.int8), "bound": ((N, 3), np.float64),
              "leaf": ((N,), np.bool_), "p_cell": ((P,), np.int64), "p_cond": ((P,), np.int64),
              "p_value": ((P,), np.float64), "p_tol": ((P,), np.float64),
              "p_x": ((P, n), np.float64), "p_x_star": ((P, n), np.float64),
              "p_u_star": ((P, m), np.float64), "p_w": ((P, p), np.float64),
              "evaluated": ((), np.int64), "rounds": ((), np.int64)}
    for key, (shape, dtype) in shapes.items():
        if N < 1 or P < 0 or a[key].shape != shape or a[key].dtype != dtype:
            raise refuse(path, f"array {key} has shape {a[key].shape} and type {a[key].dtype}")
    lo, hi = torch.from_numpy(a["lo"].copy()), torch.from_numpy(a["hi"].copy())
    status, leaf = torch.from_numpy(a["status"].copy()), torch.from_numpy(a["leaf"].copy())
    if not (bool(torch.isfinite(lo).all()) and bool(torch.isfinite(hi).all())
            and bool((lo <= hi).all()) and bool(((status >= 0) & (status <= 2)).all())
            and int(a["evaluated"]) == N and int(a["rounds"]) >= 0
            and bool(((a["p_cell"] >= 0) & (a["p_cell"] < N)).all())
            and bool(((a["p_cond"] >= 0) & (a["p_cond"] < 3)).all())):
        raise refuse(path, "inconsistent cells or counts")
    box_lo, box_hi = lo[0], hi[0]
    width = box_hi - box_lo
    frac = torch.where(width > 0, (hi - lo) / width.clamp_min(1e-300), torch.ones_like(lo))
    if not math.isclose(float(frac[leaf].prod(dim=1).sum()), 1.0, rel_tol=1e-9):
        raise refuse(path, "its leaves do not tile the box")
    points = tuple(
        (int(a["p_cell"][i]), int(a["p_cond"][i]), CounterexamplePoint(
            CONDITIONS[int(a["p_cond"][i])], float(a["p_value"][i]), float(a["p_tol"][i]),
            tuple(a["p_x"][i].tolist()), tuple(a["p_x_star"][i].tolist()),
            tuple(a["p_u_star"][i].tolist()), tuple(a["p_w"][i].tolist())))
        for i in range(P))
    return Frontier(lo, hi, status, torch.from_numpy(a["bound"].copy()), leaf, points,
                    int(a["evaluated"]), int(a["rounds"]))

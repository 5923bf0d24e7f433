"""The gridding's frontier file: the refinement's state between waves, so a run stopped by its
wall-time cap, Ctrl-C or a lost worker can resume exactly where it stopped
(`certify.gridding.run`; the file mechanics are `certify.frontier_file`'s).

Arrays (`N` rows of cells `(N, 6)` in `xi`, float64 unless said): the cells still queued, in
order, `q_c, q_h` (may hold domain states) and `qo_c, qo_h` (proved free of them), with their
chunk sizes `q_sizes, qo_sizes` int64 and the current round (`round_left` int64, `round_out`
bool); the tally's leaves `leaf_c, leaf_h, leaf_status int8, leaf_value, leaf_bound`, its
counterexamples `cex_xi, cex_value`, its finite bounds `bounds` and Lipschitz values `lips`,
the counts `won, evaluated, outside_violated` int64 and the running figures `certified_volume,
max_upper, max_value`. The settings name the condition and its parameters (floats as exact
hex), the SHA-256 of everything the condition and the outside test compute with (the metric's
weights as read, the system's terms, the rate or threshold, the Lipschitz constant, the
domain's rotations), the box, `seed`, `max_cells`, `batch_cells` and whether the outside test
runs: everything that defines the run except the wall-time cap, the executor and its waves
(which change no bit). Loading checks them, the shapes, the statuses, the counts and that the
leaves and queued cells tile the box; otherwise the file is refused with one line.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from certify.frontier_file import check_settings, fingerprint, read_arrays, refuse, write_arrays
from certify.gridding.box import StateBox, finite_number
from certify.gridding.cells import _Queues, _Tally
from certify.gridding.result import CellStatus, StopReason
from rccm_verify.errors import InputError

__all__ = ["FORMAT", "Saver", "run_settings"]

FORMAT = "rccm-verify gridding frontier 1"
_DT = torch.float64
_F, _I, _B = np.float64, np.int64, np.bool_
_QUEUES = ("q", "qo")  # the queue of cells that may hold domain states, of those free of them
_LEAF = ("c", "h", "status", "value", "bound")
_SCALARS = {"round_left": _I, "round_out": _B, "won": _I, "evaluated": _I,
            "outside_violated": _I, "certified_volume": _F, "max_upper": _F, "max_value": _F}


def run_settings(cond: Any, box: StateBox, outside: Any, *, params: dict[str, float],
                 seed: int, max_cells: int, batch_cells: int) -> dict[str, Any]:
    """What defines a gridding run (module docstring); a frontier must match it to resume."""
    return {"format": FORMAT, "condition": cond.name,
            "parameters": {k: float(v).hex() for k, v in sorted(params.items())},
            "condition_sha256": fingerprint(cond),
            "outside_sha256": None if outside is None else fingerprint(outside),
            "box_low": [float(v).hex() for v in box.low],
            "box_high": [float(v).hex() for v in box.high],
            "seed": seed, "max_cells": max_cells, "batch_cells": batch_cells,
            "outside_test": outside is not None}


def _cat(parts: list[Tensor], empty: Tensor) -> np.ndarray:
    return (torch.cat(parts) if parts else empty).numpy()


def _state(queues: _Queues, tally: _Tally) -> dict[str, np.ndarray]:
    """The arrays of the module docstring, from the queues and tally between waves."""
    cells, rows = torch.zeros(0, 6, dtype=_DT), torch.zeros(0, dtype=_DT)
    out: dict[str, np.ndarray] = {}
    for key, queue in (("q", queues.pending), ("qo", queues.pending_out)):
        out[f"{key}_c"] = _cat([c for c, _ in queue], cells)
        out[f"{key}_h"] = _cat([h for _, h in queue], cells)
        out[f"{key}_sizes"] = np.array([len(c) for c, _ in queue], dtype=_I)
    leaves = list(zip(*tally.leaves)) or [[]] * 5
    for name, parts, empty in zip(_LEAF, leaves,
                                  (cells, cells, torch.zeros(0, dtype=torch.int8), rows, rows)):
        out[f"leaf_{name}"] = _cat(list(parts), empty)
    out["cex_xi"] = _cat([p for p, _ in tally.cex], cells)
    out["cex_value"] = _cat([v for _, v in tally.cex], rows)
    out["bounds"], out["lips"] = _cat(tally.bounds, rows), _cat(tally.lips, rows)
    left, is_out = queues.round
    values = {"round_left": left, "round_out": is_out, "won": tally.won,
              "evaluated": tally.evaluated, "outside_violated": tally.outside_violated,
              "certified_volume": tally.certified_volume, "max_upper": tally.max_upper,
              "max_value": tally.max_value}
    out.update({k: np.array(values[k], dtype=dt) for k, dt in _SCALARS.items()})
    return out


def _shapes(a: dict[str, np.ndarray]) -> dict[str, tuple[tuple[int, ...], type]]:
    """The shape and dtype every array must have, given the row counts it claims."""
    n = lambda k: a[k].shape[0] if a[k].ndim >= 1 else -1  # noqa: E731
    want = {k: ((), dt) for k, dt in _SCALARS.items()}
    for key in _QUEUES:
        rows, chunks = n(f"{key}_c"), n(f"{key}_sizes")
        want.update({f"{key}_c": ((rows, 6), _F), f"{key}_h": ((rows, 6), _F),
                     f"{key}_sizes": ((chunks,), _I)})
    leaves, cex = n("leaf_c"), n("cex_xi")
    want.update({"leaf_c": ((leaves, 6), _F), "leaf_h": ((leaves, 6), _F),
                 "leaf_status": ((leaves,), np.int8), "leaf_value": ((leaves,), _F),
                 "leaf_bound": ((leaves,), _F), "cex_xi": ((cex, 6), _F),
                 "cex_value": ((cex,), _F), "bounds": ((n("bounds"),), _F),
                 "lips": ((n("lips"),), _F)})
    return want


def _consistent(a: dict[str, np.ndarray], t: dict[str, Tensor], max_cells: int) -> bool:
    """Whether the arrays (of the right shapes) hold finite cells, chunk sizes that add up, a
    round within its queue, known statuses, and counts that agree with the leaves."""
    status, evaluated = t["leaf_status"], int(a["evaluated"])
    queue = a["qo_c" if bool(a["round_out"]) else "q_c"]
    cells = ("q_c", "q_h", "qo_c", "qo_h", "leaf_c", "leaf_h", "cex_xi")
    return (all(bool(torch.isfinite(t[k]).all()) for k in cells)
            and all(bool((t[k] >= 0).all()) for k in ("q_h", "qo_h", "leaf_h"))
            and all(bool((a[f"{k}_sizes"] > 0).all())
                    and int(a[f"{k}_sizes"].sum()) == len(a[f"{k}_c"]) for k in _QUEUES)
            and 0 <= int(a["round_left"]) <= len(queue)
            and bool(((status >= 0) & (status <= max(CellStatus))).all())
            and len(status) <= evaluated <= max_cells and 0 <= int(a["won"]) <= evaluated
            and int(a["outside_violated"]) >= 0
            and len(a["cex_xi"]) == int((status == CellStatus.COUNTEREXAMPLE).sum()))


def _restore(path: Path, a: dict[str, np.ndarray], h0: Tensor, active: Tensor,
             max_cells: int) -> tuple[_Queues, _Tally]:
    """The queues and tally the arrays `a` hold, checked (module docstring)."""
    for key, (shape, dtype) in _shapes(a).items():
        if min(shape, default=0) < 0 or a[key].shape != shape or a[key].dtype != dtype:
            raise refuse(path, f"array {key} has shape {a[key].shape} and type {a[key].dtype}")
    t = {k: torch.from_numpy(v.copy()) for k, v in a.items()}
    if not _consistent(a, t, max_cells):
        raise refuse(path, "inconsistent cells or counts")
    tally = _Tally(h0, active)
    share = float(tally.volume(t["leaf_h"]).sum() + tally.volume(tally.extent(t["q_h"])).sum()
                  + tally.volume(tally.extent(t["qo_h"])).sum())
    if not math.isclose(share, 1.0, rel_tol=1e-9):
        raise refuse(path, "its cells do not tile the box")
    tally.leaves = [tuple(t[f"leaf_{k}"] for k in _LEAF)]
    tally.cex = [(t["cex_xi"], t["cex_value"])]
    tally.bounds, tally.lips = [t["bounds"]], [t["lips"]]
    tally.won, tally.evaluated = int(a["won"]), int(a["evaluated"])
    tally.outside_violated = int(a["outside_violated"])
    tally.certified_volume = float(a["certified_volume"])
    tally.max_upper, tally.max_value = float(a["max_upper"]), float(a["max_value"])
    q, qo = (deque(zip(t[f"{k}_c"].split(a[f"{k}_sizes"].tolist()),
                       t[f"{k}_h"].split(a[f"{k}_sizes"].tolist()))) for k in _QUEUES)
    return _Queues.resumed(q, qo, int(a["round_left"]), bool(a["round_out"])), tally


class Saver:
    """Writes a run's frontier at `path` (none when None) at least every `every_s` seconds
    between waves and when the run stops short; removes it once the run is complete or has
    spent its cell budget (resuming it would add nothing)."""

    def __init__(self, path: str | Path | None, settings: dict[str, Any],
                 every_s: float) -> None:
        if not finite_number(every_s, "save_every_s") >= 0:
            raise InputError(f"save_every_s must be >= 0, got {every_s}")
        self.path = None if path is None else Path(path)
        self.settings, self.every_s = settings, float(every_s)
        self.last = time.monotonic()

    def save(self, queues: _Queues, tally: _Tally, *, force: bool = False) -> None:
        """Write the state (between waves: the queues and tally agree) if it is time, or now."""
        if self.path is None or not (force or time.monotonic() - self.last >= self.every_s):
            return
        write_arrays(self.path, self.settings, _state(queues, tally))
        self.last = time.monotonic()

    def finish(self, stopped: StopReason, queues: _Queues, tally: _Tally) -> None:
        """Keep the state of a run stopped short (time, Ctrl-C); remove the file otherwise."""
        if stopped in (StopReason.TIME_BUDGET, StopReason.INTERRUPTED):
            self.save(queues, tally, force=True)
        elif self.path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()

    def load(self, h0: Tensor, active: Tensor) -> tuple[_Queues, _Tally]:
        """The queues and tally of the frontier at `path`, after checking that it is sound and
        was written by a run of these settings; `InputError` (one line) otherwise."""
        if self.path is None:
            raise InputError("resume needs a frontier file")
        stored, arrays = read_arrays(self.path, FORMAT, required=_names())
        check_settings(self.path, stored, self.settings)
        return _restore(self.path, arrays, h0, active, int(self.settings["max_cells"]))


def _names() -> tuple[str, ...]:
    """Every array name a gridding frontier holds."""
    rows = tuple(f"{k}_{s}" for k in _QUEUES for s in ("c", "h", "sizes"))
    return (*rows, *(f"leaf_{s}" for s in _LEAF), "cex_xi", "cex_value", "bounds", "lips",
            *_SCALARS)

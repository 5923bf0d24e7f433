"""Benchmark of the C1 gridding on the executor seam (`certify.gridding.run.grid_c1`): cells per
second in this process without an executor, on 2 spawned processes and on a 2-worker dask
LocalCluster, each worker one torch thread; every result is checked to be bitwise equal to the
one in this process (all fields but the timings).

Each parallel backend is started and warmed up (one small map, so its workers have imported the
gridding) before the timed run; its start-up time is reported apart, and so is the load average
(the machine may be shared). Usage: `python bench/gridding_executor.py [CKPT] [--cells N]
[--workers W] [--lam LAM] [--batch-cells B] [--wave-units U]`; the checkpoint defaults to the
shipped `checkpoints/quadrotor_rccm.pt`, the rate to the checkpoint's own, the box to its
domain. The last line is one JSON object `{"cells_per_s": {"serial": ..., "processes": ...,
"dask": ...}, "start_s": {...}, ...}`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import torch

from certify.executor import ExecutorSpec, make_executor
from certify.gridding.run import grid_c1
from rccm_verify.io.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]
_CLOCK_FIELDS = ("elapsed_s", "cells_per_second")


def _warm(_: int) -> int:
    """A unit that imports the gridding in a worker."""
    import certify.gridding.units  # noqa: F401

    return 0


def _same_bits(a, b) -> bool:
    """Every field of two `GridResult`s but the timings equal, float tensors bit for bit."""
    for f in dataclasses.fields(a):
        if f.name in _CLOCK_FIELDS:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor):
            if x.dtype == torch.float64:
                x, y = x.contiguous().view(torch.int64), y.contiguous().view(torch.int64)
            if x.shape != y.shape or not torch.equal(x, y):
                return False
        elif x != y and not (isinstance(x, float) and x != x and y != y):
            return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?",
                        default=str(ROOT / "checkpoints" / "quadrotor_rccm.pt"))
    parser.add_argument("--cells", type=int, default=20_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--lam", type=float, default=None)
    parser.add_argument("--batch-cells", type=int, default=4096)
    parser.add_argument("--wave-units", type=int, default=8)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    lam = ckpt.lam if args.lam is None else args.lam

    def run(executor=None):
        return grid_c1(ckpt.metric, ckpt.system, lam, ckpt.domain, max_cells=args.cells,
                       time_budget_s=1e9, batch_cells=args.batch_cells, progress=False,
                       executor=executor, wave_units=args.wave_units)

    rate, start, equal = {}, {}, {}
    ref = run()
    rate["serial"] = ref.n_evaluated / ref.elapsed_s
    for name, spec in (("processes", ExecutorSpec("processes", workers=args.workers)),
                       ("dask", ExecutorSpec("dask-local", workers=args.workers))):
        t0 = time.perf_counter()
        with make_executor(spec) as ex:
            ex.map(_warm, list(range(2 * args.workers)))
            start[name] = time.perf_counter() - t0
            got = run(ex)
            rate[name] = got.n_evaluated / got.elapsed_s
        equal[name] = _same_bits(ref, got)
    for name, value in rate.items():
        extra = f", start-up {start[name]:.1f} s" if name in start else ""
        print(f"{name:10s} {value:10.0f} cells/s{extra}")
    print(json.dumps({"cells_per_s": {k: round(v, 1) for k, v in rate.items()},
                      "start_s": {k: round(v, 2) for k, v in start.items()},
                      "cells": ref.n_evaluated, "stopped_by": ref.stopped_by, "lam": lam,
                      "batch_cells": args.batch_cells, "wave_units": args.wave_units,
                      "workers": args.workers,
                      "load_average_1min": round(os.getloadavg()[0], 2),
                      "bitwise_equal": equal}))


if __name__ == "__main__":
    main()

"""Benchmark of the executor seam (`certify.executor`): points per second of the float64 block
assembly (`certify.sampling.evaluate.evaluate_points`) serially, on 2 spawned processes and on
a 2-worker dask LocalCluster, each worker one torch thread; the results are checked to be
bitwise equal to the serial ones.

Each parallel backend is started and warmed up (one small map, so workers have imported torch)
before the timed map; its start-up time is reported apart, and so is the load average (the
machine may be shared). Usage: `python bench/executor.py
[CKPT] [--points N] [--workers W]`; the checkpoint defaults to the shipped
`checkpoints/quadrotor_rccm.pt`. The last line is one JSON object
`{"points_per_s": {"serial": ..., "processes": ..., "dask": ...}, "start_s": {...}, ...}`.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from certify.executor import ExecutorSpec, make_executor
from certify.sampling.evaluate import POINT_KEYS, evaluate_points
from rccm_verify.io.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?",
                        default=str(ROOT / "checkpoints" / "quadrotor_rccm.pt"))
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.checkpoint)
    samples = ckpt.domain.sample(args.points, torch.Generator().manual_seed(1), torch.float64)
    # Two units per worker, so that every worker has imported torch before the timed map.
    warm = ckpt.domain.sample(2 * 2048 * args.workers, torch.Generator().manual_seed(2),
                              torch.float64)
    rate, start, equal = {}, {}, {}
    t0 = time.perf_counter()
    ref = evaluate_points(ckpt, samples, ckpt.lam, progress=False)
    rate["serial"] = args.points / (time.perf_counter() - t0)
    for name, spec in (("processes", ExecutorSpec("processes", workers=args.workers)),
                       ("dask", ExecutorSpec("dask-local", workers=args.workers))):
        t0 = time.perf_counter()
        with make_executor(spec) as ex:
            evaluate_points(ckpt, warm, ckpt.lam, progress=False, executor=ex)
            start[name] = time.perf_counter() - t0
            t0 = time.perf_counter()
            got = evaluate_points(ckpt, samples, ckpt.lam, progress=False, executor=ex)
            rate[name] = args.points / (time.perf_counter() - t0)
        equal[name] = all(torch.equal(getattr(got, k), getattr(ref, k)) for k in POINT_KEYS)
    for name, value in rate.items():
        extra = f", start-up {start[name]:.1f} s" if name in start else ""
        print(f"{name:10s} {value:10.0f} points/s{extra}")
    print(json.dumps({"points_per_s": {k: round(v, 1) for k, v in rate.items()},
                      "start_s": {k: round(v, 2) for k, v in start.items()},
                      "points": args.points, "workers": args.workers,
                      "load_average_1min": round(os.getloadavg()[0], 2),
                      "bitwise_equal": equal}))


if __name__ == "__main__":
    main()

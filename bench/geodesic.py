"""Benchmark: wall time per geodesic (CasADi + IPOPT) at degree D = 8 for a batch of pairs.

Pairs `(x, x*)` are drawn from the checkpoint's domain (or the default domain); the metric is the
checkpoint's, or else a random `DualMetric` of the paper's shape (two hidden layers of 128 tanh
units on x[3:15]) at PyTorch's default initialisation. The solver is built once and reused, as
`certify run` does. Reports the build time, the median / mean / max time per pair, the total and
the statuses, and the process CPU time per pair (less sensitive to other load on a shared
machine); the LAST line is one JSON object
`{"median_s", "mean_s", "max_s", "total_s", "build_s", "cpu_s_per_pair", "pairs", "degree",
"statuses"}`.

    python bench/geodesic.py [--checkpoint CKPT] [--pairs 100] [--degree 8] [--seed 0]
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import time

import torch

from certify.tube.geodesic import GeodesicSolver
from certify.tube.geodesic_types import GeodesicOptions
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.networks import DualMetric, default_quadrotor_specs

__all__ = ["main"]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="checkpoint (default: random metric)")
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--degree", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    if args.checkpoint:
        source = load_checkpoint(args.checkpoint)
        domain = source.domain or default_domain()
    else:
        source = DualMetric(default_quadrotor_specs().metric, 9, 10.0).double()
        domain = default_domain()
    x, x_star, _, _ = domain.sample(args.pairs, torch.Generator().manual_seed(args.seed))
    start = time.perf_counter()
    solver = GeodesicSolver(source, options=GeodesicOptions(degree=args.degree))
    build = time.perf_counter() - start
    times, statuses = [], collections.Counter()
    cpu_start = time.process_time()
    for i in range(args.pairs):
        tic = time.perf_counter()
        result = solver.solve(x[i].numpy(), x_star[i].numpy())
        times.append(time.perf_counter() - tic)
        statuses[result.status.value] += 1
    cpu = (time.process_time() - cpu_start) / args.pairs
    summary = {
        "median_s": statistics.median(times), "mean_s": statistics.fmean(times),
        "max_s": max(times), "total_s": build + sum(times), "build_s": build,
        "cpu_s_per_pair": cpu, "pairs": args.pairs, "degree": args.degree,
        "statuses": dict(statuses),
    }
    print(f"build {build:.2f} s; per pair median {summary['median_s']:.3f} s, mean "
          f"{summary['mean_s']:.3f} s, max {summary['max_s']:.3f} s, CPU {cpu:.3f} s; {args.pairs} pairs in "
          f"{summary['total_s']:.1f} s; statuses {dict(statuses)}")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()

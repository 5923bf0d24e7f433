"""Benchmark of the planar quadrotor's closed-loop simulator (`studies.pvtol_tracking`): wall and
CPU time of one 10 s run at 100 Hz (1000 control steps, group RK4, zero-order hold, the
sinusoidal disturbance over the w box), from the benchmark start along the default manoeuvre,
median of `--repeat` runs after one warm-up; and of the whole study (the run, its deviations,
domain flags and summary) for one case.

Usage: `python bench/pvtol_simulate.py [CKPT] [--repeat N] [--threads T]`; the default
checkpoint is the shipped `checkpoints/pvtol_ccm.pt` (its controller, two hidden layers). Target:
under 1 s per run. The last line is one JSON object: `seconds_per_10s_run` (wall),
`cpu_seconds_per_10s_run`, `study_seconds` and the controller's label.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.pvtol.domain import default_domain
from studies.pvtol_tracking.case_study import run_tracking_study
from studies.pvtol_tracking.reference import Manoeuvre
from studies.pvtol_tracking.simulation import PlanarField, SinusoidalDisturbance, simulate

ROOT = Path(__file__).resolve().parents[1]


def _median_time(fn, repeat: int) -> tuple[float, float]:
    """Median wall and CPU seconds after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", default=str(ROOT / "checkpoints" / "pvtol_ccm.pt"))
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ckpt = load_checkpoint(args.checkpoint, torch.float64)
    domain = ckpt.domain or default_domain(ckpt.system.params)
    bench = ckpt.system.benchmark(domain)
    dt, steps = 0.01, 1000
    ref = Manoeuvre(start=(float(bench.x0_star[0]), float(bench.x0_star[1])))(
        torch.arange(steps, dtype=torch.float64) * dt, ckpt.system.params)
    field = PlanarField.of(ckpt.system.params)
    w = SinusoidalDisturbance.of_box(domain.w)
    net = ckpt.controller
    run = lambda: simulate(field, net, ref.x_star, ref.u_star, bench.x0, dt, w)  # noqa: E731
    wall, cpu = _median_time(run, args.repeat)
    study, _ = _median_time(lambda: run_tracking_study(ckpt, domain=domain),
                            max(1, args.repeat // 2))
    label = Path(args.checkpoint).name
    print(f"controller: {label}; one 10 s run ({steps} steps at 100 Hz), median of "
          f"{args.repeat}, {args.threads} thread(s): {wall:.3f} s wall, {cpu:.3f} s CPU; "
          f"whole study (one case): {study:.3f} s")
    print(json.dumps({"seconds_per_10s_run": wall, "cpu_seconds_per_10s_run": cpu,
                      "study_seconds": study, "controller": label}))


if __name__ == "__main__":
    main()

"""Benchmark of the closed-loop simulator: wall time of one 15 s run (dt = 0.01, zero-order hold,
case-study disturbance, spiral) per controller, median of `--repeat` runs.

Usage: `python bench/simulate.py [CKPT] [--repeat N] [--threads T]`. Without a checkpoint (or if
the shipped `checkpoints/quadrotor_rccm.pt` is absent) the neural controller is a random network
of the paper's shapes (two hidden layers of 128). Target: under 5 s for a neural controller. The
last line is one JSON object with wall and CPU seconds per case (`neural_s`, `neural_cpu_s`,
`neural_ude_s`, ..., `geometric_cpu_s`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.quadrotor.geometric import GeometricController
from rccm_verify.networks import Controller, default_quadrotor_specs
from rccm_verify.systems.quadrotor.planner import Spiral
from rccm_verify.systems.quadrotor.dynamics import Quadrotor
from rccm_verify.systems.quadrotor.simulation import (
    NeuralController,
    PlannedReference,
    case_study_disturbance,
    perturb,
    simulate,
)
from rccm_verify.systems.quadrotor.ude import UDE

ROOT = Path(__file__).resolve().parents[1]


def _controller(path: str | None):
    if path is not None and Path(path).is_file():
        ckpt = load_checkpoint(path)
        return ckpt.system, ckpt.controller, Path(path).name
    torch.manual_seed(0)
    system = Quadrotor()
    specs = default_quadrotor_specs()
    return system, Controller(specs.k1, specs.k2, system).double(), "random (128, 128)"


def _median_time(fn, repeat: int) -> tuple[float, float]:
    """Median wall and CPU seconds (CPU time is the fairer number on a shared machine)."""
    wall, cpu = [], []
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?",
                        default=str(ROOT / "checkpoints" / "quadrotor_rccm.pt"))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    system, net, label = _controller(args.checkpoint)
    reference = PlannedReference(Spiral())
    # x*(0) plus a fixed error of the case study's size (this script cannot import `certify`:
    # bench/certify.py would shadow the package when run as `python bench/simulate.py`).
    err = torch.tensor([[0.39, 0.21, 0.55, 0.07, 0.12, -0.16, 0.05, -0.03, -0.09]],
                       dtype=torch.float64)
    x_star0 = reference(torch.zeros(1, dtype=torch.float64)).x_star
    x0 = perturb(x_star0, err[:, 0:3], err[:, 3:6], err[:, 6:9])
    run = lambda controller, estimator=None: simulate(  # noqa: E731
        system, controller, reference, x0, t_final=15.0, dt=0.01,
        disturbance=case_study_disturbance, estimator=estimator)
    timed = {
        "neural": _median_time(lambda: run(NeuralController(net)), args.repeat),
        "neural_ude": _median_time(lambda: run(NeuralController(net), UDE()), args.repeat),
        "geometric": _median_time(lambda: run(GeometricController()), args.repeat),
    }
    print(f"controller: {label}; one 15 s run (1500 steps), median of {args.repeat}, "
          f"{args.threads} thread(s)")
    results = {}
    for name, (wall, cpu) in timed.items():
        print(f"  {name:<11} {wall:6.2f} s wall, {cpu:6.2f} s CPU")
        results[f"{name}_s"], results[f"{name}_cpu_s"] = wall, cpu
    print(json.dumps(results))


if __name__ == "__main__":
    main()

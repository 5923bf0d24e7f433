"""Benchmark: median milliseconds to assemble every RCCM block for the quadrotor.

B points (default 1024), the paper's network shapes (two hidden layers of 128, tanh): W on
x[3:15] -> 9 x 9, K1 on (x, x*)[3:15] -> 4 x 45, K2 -> 45 x 9. Cases (see CASES):
- `float32_grad*`: float32, parameters and alpha require grad, assembly plus backward of a
  scalar built from every block (what one training step differentiates); `_tangent` with
  `full_jacobian=False` (the training setting), `_cached` with the system terms precomputed;
- `float64_nograd*`: float64 under `torch.no_grad()` (certification);
- `system_terms_float64*`: the network-independent part alone.
Median wall-clock and process-CPU times (the CPU time is less sensitive to other load on a
shared machine). Run `python bench/lmi_assembly.py [--batch B] [--repeats R] [--threads T]`;
the last line of the output is JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from typing import Callable

import torch

from rccm_verify.conditions.lmi import RCCMBlocks, assemble, system_terms
from rccm_verify.networks import Controller, DualMetric, default_quadrotor_specs
from rccm_verify.systems.quadrotor.dynamics import Quadrotor, state_from
from rccm_verify.lie.so3 import exp

__all__ = ["main"]


def _points(batch: int, dtype: torch.dtype, gen: torch.Generator):
    def rand(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=gen, dtype=dtype)

    x = state_from(rand(batch, 3), rand(batch, 3), exp(rand(batch, 3)))
    x_star = state_from(rand(batch, 3), rand(batch, 3), exp(rand(batch, 3)))
    u_star = torch.cat([9.81 + rand(batch, 1), rand(batch, 3)], dim=1)
    return x, x_star, u_star, 0.1 * rand(batch, 6)


def _scalar_of(blocks: RCCMBlocks) -> torch.Tensor:
    """Sum of every entry of every block: the backward reaches all of them at minimal cost."""
    return sum(getattr(blocks, k).sum() for k in blocks.__dataclass_fields__)


def _median_ms(fn: Callable[[], None], repeats: int) -> tuple[float, float]:
    """Median wall-clock and process-CPU milliseconds of `fn` after one warm-up call."""
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return 1e3 * statistics.median(walls), 1e3 * statistics.median(cpus)


# name: (dtype, grad + backward, full_jacobian, system terms precomputed)
CASES = {
    "float32_grad": (torch.float32, True, True, False),
    "float32_grad_tangent": (torch.float32, True, False, False),
    "float32_grad_tangent_cached": (torch.float32, True, False, True),
    "float64_nograd": (torch.float64, False, True, False),
    "float64_nograd_tangent": (torch.float64, False, False, False),
}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    system = Quadrotor()
    specs = default_quadrotor_specs((128, 128))
    metric = DualMetric(specs.metric, system.q, m_up=10.0)
    controller = Controller(specs.k1, specs.k2, system)
    lam, mu = 0.5, 1.0
    wall, cpu = {}, {}

    for name, (dtype, grad, full, cached) in CASES.items():
        metric.to(dtype), controller.to(dtype)
        pts = _points(args.batch, dtype, torch.Generator().manual_seed(1))
        alpha = torch.tensor(2.0, dtype=dtype, requires_grad=grad)
        terms = system_terms(system, pts[0], True, full) if cached else None

        def step() -> None:
            if not grad:
                with torch.no_grad():
                    assemble(system, metric, controller, *pts, lam, alpha, mu, full_jacobian=full)
                return
            metric.zero_grad(set_to_none=True), controller.zero_grad(set_to_none=True)
            blocks = assemble(system, metric, controller, *pts, lam, alpha, mu, terms=terms,
                              full_jacobian=full)
            _scalar_of(blocks).backward()

        wall[name], cpu[name] = (round(v, 2) for v in _median_ms(step, args.repeats))
        params = [*metric.parameters(), *controller.parameters()]
        if grad and not all(p.grad is not None and bool(torch.isfinite(p.grad).all())
                            for p in params):
            raise RuntimeError("a network parameter got no finite gradient")

    for full in (True, False):
        x = _points(args.batch, torch.float64, torch.Generator().manual_seed(2))[0]
        key = "system_terms_float64" + ("" if full else "_tangent")
        with torch.no_grad():
            wall[key], cpu[key] = (round(v, 2) for v in _median_ms(
                lambda: system_terms(system, x, True, full), args.repeats))
    print(f"{'case':>30s}  {'wall ms':>9s}  {'cpu ms':>9s}")
    for key in wall:
        print(f"{key:>30s}  {wall[key]:9.2f}  {cpu[key]:9.2f}")
    report = {"benchmark": "lmi_assembly", "batch": args.batch, "threads": args.threads,
              "repeats": args.repeats, "median_wall_ms": wall, "median_cpu_ms": cpu,
              "torch": torch.__version__}
    print(json.dumps(report))
    assert all(math.isfinite(v) for v in wall.values())
    return report


if __name__ == "__main__":
    main()

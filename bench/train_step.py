"""Benchmark one training step (assemble + loss + backward + Adam) of the paper's quadrotor RCCM.

Networks of the paper's shapes (two hidden layers of 128 tanh units), float32, exact `L_PD`.
Prints the median wall-clock step time for each batch size and torch thread count, the median
CPU time of the process (less sensitive to other load on a shared machine), the peak resident
memory, and as its LAST line one JSON object:
`{"step_s": {"256": {"1": s, "2": s}, "1024": {"1": s, "2": s}}, "peak_rss_mb": mb}`.

    python bench/train_step.py [--steps 7] [--batches 256 1024] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import torch

from rccm_verify.systems.base import make_system
from synthesis.config import TrainConfig
from synthesis.model import build_model
from synthesis.train import TRAIN_DTYPE, batch_loss


def time_steps(cfg: TrainConfig, batch: int, threads: int, steps: int) -> tuple[float, float]:
    """Median (wall, CPU) seconds of `steps` training steps after two warm-up steps."""
    torch.set_num_threads(threads)
    system = make_system(cfg.system.name, cfg.system.params)
    model = build_model(cfg, system, seed=0)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr)
    data = cfg.domain.sample(batch * (steps + 2), torch.Generator().manual_seed(0), TRAIN_DTYPE)
    walls, cpus = [], []
    for k in range(steps + 2):
        batch_data = type(data)(*(t[k * batch:(k + 1) * batch] for t in data))
        w0, c0 = time.perf_counter(), time.process_time()
        terms, _ = batch_loss(model, system, batch_data, cfg)
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        optimizer.step()
        if k >= 2:
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=7, help="timed steps per setting")
    parser.add_argument("--batches", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    cfg = TrainConfig()
    result: dict[str, dict[str, float]] = {}
    for batch in args.batches:
        for threads in args.threads:
            wall, cpu = time_steps(cfg, batch, threads, args.steps)
            result.setdefault(str(batch), {})[str(threads)] = round(wall, 4)
            print(f"batch {batch:5d}  threads {threads}  median step {wall:.3f} s wall, "
                  f"{cpu:.3f} s CPU (process)", flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB
    print(f"peak RSS {peak_mb:.0f} MB")
    print(json.dumps({"step_s": result, "peak_rss_mb": round(peak_mb, 1)}))


if __name__ == "__main__":
    main()

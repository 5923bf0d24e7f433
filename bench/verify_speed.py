"""Benchmark: wall and CPU time of `certify verify` on a shipped certificate.

Runs `certify.verification.verify.verify_certificate` on `--report` against `--checkpoint` with the default
`--sample 2000` recomputed points and `--fresh 1000` fresh points, and once with every point of
the certificate recomputed (`--sample N`). Prints one JSON object on the last line:
`{"default_s", "default_cpu_s", "full_s", "full_cpu_s", "n_points", "torch_threads"}`.

    python bench/verify_speed.py [--report reports/quadrotor_rccm]
        [--checkpoint checkpoints/quadrotor_rccm.pt] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from certify.verification.verify import verify_certificate

__all__ = ["main"]


def _timed(report: str, ckpt: str, sample: int) -> tuple[float, float, int]:
    t0, c0 = time.perf_counter(), time.process_time()
    res = verify_certificate(report, ckpt, sample=sample, progress=False)
    if not res.ok:
        raise SystemExit(f"verification failed ({res.step}): {res.problem}")
    return time.perf_counter() - t0, time.process_time() - c0, res.n_points


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report", default="reports/quadrotor_rccm")
    parser.add_argument("--checkpoint", default="checkpoints/quadrotor_rccm.pt")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    default_s, default_cpu, n = _timed(args.report, args.checkpoint, 2000)
    full_s, full_cpu, _ = _timed(args.report, args.checkpoint, n)
    out = {"default_s": default_s, "default_cpu_s": default_cpu, "full_s": full_s,
           "full_cpu_s": full_cpu, "n_points": n, "torch_threads": args.threads}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

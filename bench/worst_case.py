"""Benchmark: the worst case over cells (`certify.worst_case.worst_case`) on a trained linear
model at its certificate's gain: how the certified volume grows with the cell budget, cells per
second on every executor backend, peak memory and the frontier file's size.

Reads lambda, alpha, mu, c from the certificate's `certified_gain`. Part 1 runs the search at
each budget of `--budgets` and each factor of `--relax` (mu and alpha times the factor; 1 is the
certified gain itself, where R1 and R2 are tight at the worst sample, so the search cannot
finish there), serially. Part 2 runs it at `--backend-relax` and `--backend-budget` serially, on
`--workers` spawned processes and on a `--workers`-worker dask LocalCluster (started and warmed
up before the timed run; each worker one torch thread) and checks that every result equals the
serial one. Part 3 writes the frontier of that run (as a stopped run would) and reports its
size. Peak resident memory of this process and of its largest child (the workers, and the
`certify run` of the preparation) is read from `getrusage`. The last line is one JSON object
`{"cells_per_s": {"serial": ..., "processes": ..., "dask": ...}, "volume_certified": {...},
"peak_rss_mb": {...}, "frontier_mb": ..., "runs": [...]}`. When the checkpoint is missing it is
trained and certified first:

    python -m synthesis train --config synthesis/configs/linear_rccm.toml --out /tmp/bench_lin
    python -m certify run /tmp/bench_lin/bench_lin.pt --no-progress \
        --out /tmp/bench_lin_cert --force
    python bench/worst_case.py [--checkpoint /tmp/bench_lin/bench_lin.pt]
        [--certificate /tmp/bench_lin_cert/certificate.json] [--budgets 20000,100000]
        [--relax 1.0,1.01] [--batch 1000] [--backend-budget 60000] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from certify.executor import ExecutorSpec, make_executor
from certify.worst_case import worst_case
from rccm_verify.io.checkpoint import load_checkpoint

__all__ = ["main"]

_CONFIG = "synthesis/configs/linear_rccm.toml"


def _prepare(ckpt: Path, cert: Path) -> None:
    """Train the linear model and certify it when either file is missing."""
    if not ckpt.exists():
        subprocess.run([sys.executable, "-m", "synthesis", "train", "--config", _CONFIG,
                        "--out", str(ckpt.parent)], check=True, stdout=subprocess.DEVNULL)
    if not cert.exists():
        # exit 0 or 3 (CERTIFIED_ON_SAMPLES or INCOMPLETE) both write the certificate
        subprocess.run([sys.executable, "-m", "certify", "run", str(ckpt), "--no-progress",
                        "--out", str(cert.parent), "--force"], check=False,
                       stdout=subprocess.DEVNULL)


def _numbers(text: str, kind: type) -> list:
    return [kind(v) for v in text.split(",") if v.strip()]


def _peak_mb() -> dict[str, float]:
    """Peak resident memory, MB: this process, and the largest child waited for (Linux: KB)."""
    return {"self": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "largest_child": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}


def _numbers_of(res) -> dict:
    d = res.to_dict()
    for key in ("seconds", "backend", "resumed_cells"):
        d.pop(key)
    return d


def _budgets(args, ckpt, gain, runs: list, volumes: dict) -> tuple[int, float]:
    """Part 1: serial runs over budgets and relax factors; `(cells, seconds)` in total."""
    cells, seconds = 0, 0.0
    for relax in _numbers(args.relax, float):
        for budget in _numbers(args.budgets, int):
            res = worst_case(ckpt, ckpt.domain, gain["lambda"], gain["c"], gain["mu"] * relax,
                             gain["alpha"] * relax, max_cells=budget, batch=args.batch)
            cells, seconds = cells + res.cells["evaluated"], seconds + res.seconds
            per = {c.name: c.certified for c in res.conditions}
            volumes.setdefault(str(relax), {})[str(budget)] = res.volume_certified
            runs.append({"relax": relax, "budget": budget, "evaluated": res.cells["evaluated"],
                         "stopped_by": res.stopped_by, "volume_certified": res.volume_certified,
                         "certified_everywhere": res.certified_everywhere,
                         "per_condition": per, "undecided_volume": res.undecided_volume,
                         "counterexamples": res.counterexamples, "seconds": res.seconds})
            print(f"relax {relax}: budget {budget}, {res.cells['evaluated']} cells in "
                  f"{res.seconds:.1f} s ({res.stopped_by}): certified {res.volume_certified:.4f} "
                  f"(ccm {per['ccm']:.4f}, r1 {per.get('r1', 1.0):.4f}, "
                  f"r2 {per.get('r2', 1.0):.4f}), undecided {res.undecided_volume:.4f}, "
                  f"{res.counterexamples} counterexamples")
    return cells, seconds


def _backends(args, ckpt, gain) -> tuple[dict, dict, dict, float]:
    """Part 2 and 3: cells/s per backend, start-up seconds, equality, frontier MB."""
    run = lambda **kw: worst_case(  # noqa: E731
        ckpt, ckpt.domain, gain["lambda"], gain["c"], gain["mu"] * args.backend_relax,
        gain["alpha"] * args.backend_relax, max_cells=args.backend_budget, batch=args.batch,
        **kw)
    ref = run()
    rate, start, equal = {"serial": ref.cells["evaluated"] / ref.seconds}, {}, {}
    for name, spec in (("processes", ExecutorSpec("processes", workers=args.workers)),
                       ("dask", ExecutorSpec("dask-local", workers=args.workers))):
        t0 = time.perf_counter()
        with make_executor(spec) as ex:
            worst_case(ckpt, ckpt.domain, gain["lambda"], gain["c"], gain["mu"] * 2,
                       gain["alpha"] * 2, max_cells=4 * args.batch * args.workers,
                       batch=args.batch, executor=ex)  # warm-up: every worker imports torch
            start[name] = time.perf_counter() - t0
            got = run(executor=ex)
        rate[name] = got.cells["evaluated"] / got.seconds
        equal[name] = _numbers_of(got) == _numbers_of(ref)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frontier.npz"
        stopped = worst_case(ckpt, ckpt.domain, gain["lambda"], gain["c"],
                             gain["mu"] * args.backend_relax, gain["alpha"] * args.backend_relax,
                             max_cells=args.backend_budget, batch=args.batch, frontier=path,
                             time_cap_s=0.5 * ref.seconds)
        frontier_mb = path.stat().st_size / 2**20 if path.exists() else 0.0
        print(f"frontier after {stopped.cells['evaluated']} cells ({stopped.stopped_by}): "
              f"{frontier_mb:.1f} MB")
    for name, value in rate.items():
        extra = f", start-up {start[name]:.1f} s, equal to serial: {equal[name]}" \
            if name in start else ""
        print(f"{name:10s} {value:8.0f} cells/s over {ref.cells['evaluated']} cells{extra}")
    return rate, start, equal, frontier_mb


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="/tmp/bench_lin/bench_lin.pt")
    parser.add_argument("--certificate", default="/tmp/bench_lin_cert/certificate.json")
    parser.add_argument("--budgets", default="20000,100000")
    parser.add_argument("--relax", default="1.0,1.01")
    parser.add_argument("--batch", type=int, default=1000)
    parser.add_argument("--backend-budget", type=int, default=60_000)
    parser.add_argument("--backend-relax", type=float, default=1.01)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    ckpt_path, cert_path = Path(args.checkpoint), Path(args.certificate)
    _prepare(ckpt_path, cert_path)
    ckpt = load_checkpoint(ckpt_path, torch.float64)
    gain = json.loads(cert_path.read_text(encoding="utf-8"))["certified_gain"]
    if not gain:
        raise SystemExit("error: the certificate has no certified gain")
    runs: list = []
    volumes: dict[str, dict[str, float]] = {}
    cells, seconds = _budgets(args, ckpt, gain, runs, volumes)
    rate, start, equal, frontier_mb = _backends(args, ckpt, gain)
    load = os.getloadavg()
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; peak memory {_peak_mb()}")
    out = {"cells_per_s": rate, "serial_budget_runs_cells_per_s":
           cells / seconds if seconds > 0 else None, "start_s": start, "equal_to_serial": equal,
           "volume_certified": volumes, "peak_rss_mb": _peak_mb(), "frontier_mb": frontier_mb,
           "load_average": load, "runs": runs}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

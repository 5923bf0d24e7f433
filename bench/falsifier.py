"""Benchmark: the falsifier (`certify.falsification.falsify`) on a checkpoint at its
certificate's gain.

Reads lambda, alpha, mu, c from the certificate's `certified_gain` (else `gain`), runs the
`ccm` search alone (timed: time to its first confirmed counterexample) and then every
condition with the default budget, and prints each condition's worst value and where, then one
JSON object on the last line: `{"ccm_seconds", "ccm_found", "ccm_worst", "seconds": {cond},
"worst": {cond}, "counterexamples": {cond}, "evaluations": {cond}, "cpu_s"}`.
`--stored-gain` reads the checkpoint's own `lam, mu, alpha` (with `c = 1`) instead.
`--workers N` then times every condition in one call, serially and on `N` worker processes
(their start-up included), and adds `{"workers", "all_serial_s", "all_processes_s",
"same_result", "load_average"}` (the 1-minute load average before and after).

    python bench/falsifier.py [--checkpoint tests/fixtures/quadrotor_rccm_corner_violation.pt]
        [--certificate reports/quadrotor_rccm/certificate.json | --stored-gain] [--seed 0]
        [--ccm-only] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import os
import time

from certify.executor import ProcessExecutor
from certify.falsification import falsify
from rccm_verify.io.checkpoint import load_checkpoint

__all__ = ["main"]


def _gain(path: str) -> dict[str, float]:
    with open(path, encoding="utf-8") as fh:
        cert = json.load(fh)
    g = cert.get("certified_gain")
    if g:
        return {"lam": g["lambda"], "c": g["c"], "mu": g["mu"], "alpha": g["alpha"]}
    g = cert["gain"]
    return {"lam": g["lambda"], "c": g["scale_c"], "mu": g["mu_star"], "alpha": g["alpha_star"]}


def _parallel(ckpt, gain: dict, seed: int, workers: int) -> dict:
    """Every condition in one call, serially and on `workers` processes."""
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    serial = falsify(ckpt, ckpt.domain, seed=seed, **gain)
    t1 = time.perf_counter()
    with ProcessExecutor(workers) as ex:
        par = falsify(ckpt, ckpt.domain, seed=seed, executor=ex, **gain)
    t2 = time.perf_counter()
    print(f"all conditions: {t1 - t0:.1f} s serially, {t2 - t1:.1f} s on {workers} processes")
    return {"workers": workers, "all_serial_s": t1 - t0, "all_processes_s": t2 - t1,
            "same_result": serial.to_dict() == par.to_dict(),
            "load_average": [load0, os.getloadavg()[0]]}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="tests/fixtures/quadrotor_rccm_corner_violation.pt")
    parser.add_argument("--certificate", default="reports/quadrotor_rccm/certificate.json")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stored-gain", action="store_true")
    parser.add_argument("--ccm-only", action="store_true")
    parser.add_argument("--workers", type=int, default=0)
    args = parser.parse_args(argv)
    if args.workers < 0:
        parser.error(f"--workers must be >= 0, got {args.workers}")
    ckpt = load_checkpoint(args.checkpoint)
    gain = ({"lam": ckpt.lam, "c": 1.0, "mu": ckpt.mu, "alpha": ckpt.alpha}
            if args.stored_gain else _gain(args.certificate))
    cpu0 = time.process_time()
    out: dict = {"seconds": {}, "worst": {}, "counterexamples": {}, "evaluations": {}}
    conds = ("ccm",) if args.ccm_only or not ckpt.robust else ("ccm", "r1", "r2")
    for cond in conds:
        t0 = time.perf_counter()
        res = falsify(ckpt, ckpt.domain, seed=args.seed, conditions=(cond,), **gain)
        out["seconds"][cond] = time.perf_counter() - t0
        r = res.condition(cond)
        out["worst"][cond] = r.worst.value
        out["counterexamples"][cond] = len(r.counterexamples)
        out["evaluations"][cond] = r.evaluations
        print(f"{cond}: worst {r.worst.value:+.4f} in {out['seconds'][cond]:.1f} s, "
              f"{len(r.counterexamples)} counterexamples, {r.evaluations} evaluations; "
              f"at lower {list(r.worst.at_lower)}, at upper {list(r.worst.at_upper)}")
        print("  theta " + ", ".join(f"{n}={v:.3f}" for n, v in
                                     zip(ckpt.domain.chart().names, r.worst.theta)))
        print(f"  u* {[round(v, 3) for v in r.worst.u_star]}, w {[round(v, 3) for v in r.worst.w]}")
    out["ccm_seconds"] = out["seconds"]["ccm"]
    out["ccm_found"] = out["counterexamples"]["ccm"] > 0
    out["ccm_worst"] = out["worst"]["ccm"]
    out["cpu_s"] = time.process_time() - cpu0
    if args.workers > 0:
        out.update(_parallel(ckpt, gain, args.seed, args.workers))
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

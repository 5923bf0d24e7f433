"""Benchmark: the falsifier (`certify.falsification.falsify`) on a checkpoint at its
certificate's gain.

Reads lambda, alpha, mu, c from the certificate's `certified_gain` (else `gain`), runs the
`ccm` search alone (timed: time to its first confirmed counterexample) and then every
condition with the default budget, and prints each condition's worst value and where, then one
JSON object on the last line: `{"ccm_seconds", "ccm_found", "ccm_worst", "seconds": {cond},
"worst": {cond}, "counterexamples": {cond}, "evaluations": {cond}, "cpu_s"}`.

    python bench/falsifier.py [--checkpoint tests/fixtures/quadrotor_rccm_corner_violation.pt]
        [--certificate reports/quadrotor_rccm/certificate.json] [--seed 0] [--ccm-only]
"""

from __future__ import annotations

import argparse
import json
import time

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


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="tests/fixtures/quadrotor_rccm_corner_violation.pt")
    parser.add_argument("--certificate", default="reports/quadrotor_rccm/certificate.json")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ccm-only", action="store_true")
    args = parser.parse_args(argv)
    ckpt, gain = load_checkpoint(args.checkpoint), _gain(args.certificate)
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
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

"""Benchmark: wall and CPU time of the hover gain floor (`certify.gain.floor.floor_summary`).

One call solves the floor SDP at the 25 rates of `default_rates()` plus the certificate's rate,
as `certify run` does once per certificate. Repeats `--repeats` times on the default domain and
prints one JSON object on the last line: `{"median_s", "cpu_s", "sdps", "repeats",
"min_alpha_floor"}`.

    python bench/gain_floor.py [--repeats 3] [--lam 0.5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from certify.gain.floor import default_rates, floor_summary
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.systems.quadrotor.dynamics import Quadrotor

__all__ = ["main"]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--lam", type=float, default=0.5)
    args = parser.parse_args(argv)
    system, domain = Quadrotor(), default_domain()
    walls, cpu0, summary = [], time.process_time(), {}
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        summary = floor_summary(system, domain, args.lam, None)
        walls.append(time.perf_counter() - t0)
    out = {"median_s": statistics.median(walls),
           "cpu_s": (time.process_time() - cpu0) / args.repeats,
           "sdps": len(default_rates()) + 1, "repeats": args.repeats,
           "min_alpha_floor": summary.get("min_alpha_floor")}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

"""Benchmark: the worst case over cells (`certify.worst_case.worst_case`) on a trained linear
model at its certificate's gain, and how the certified volume grows with the cell budget.

Reads lambda, alpha, mu, c from the certificate's `certified_gain`; runs the search at each
budget of `--budgets` and each factor of `--relax` (mu and alpha times the factor; 1 is the
certified gain itself, where R1 and R2 are tight at the worst sample, so the search cannot
finish there), serially, and prints one line per run, then one JSON object on the last line:
`{"cells_per_s": {"serial": ...}, "volume_certified": {relax: {budget: overall}},
"runs": [...]}`. When the checkpoint is missing it is trained and certified first:

    python -m synthesis train --config synthesis/configs/linear_rccm.toml --out /tmp/bench_lin
    python -m certify run /tmp/bench_lin/bench_lin.pt --no-progress \
        --out /tmp/bench_lin_cert --force
    python bench/worst_case.py [--checkpoint /tmp/bench_lin/bench_lin.pt]
        [--certificate /tmp/bench_lin_cert/certificate.json] [--budgets 20000,100000]
        [--relax 1.0,1.01] [--batch 4000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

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


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="/tmp/bench_lin/bench_lin.pt")
    parser.add_argument("--certificate", default="/tmp/bench_lin_cert/certificate.json")
    parser.add_argument("--budgets", default="20000,100000")
    parser.add_argument("--relax", default="1.0,1.01")
    parser.add_argument("--batch", type=int, default=4000)
    args = parser.parse_args(argv)
    ckpt_path, cert_path = Path(args.checkpoint), Path(args.certificate)
    _prepare(ckpt_path, cert_path)
    ckpt = load_checkpoint(ckpt_path, torch.float64)
    gain = json.loads(cert_path.read_text(encoding="utf-8"))["certified_gain"]
    if not gain:
        raise SystemExit("error: the certificate has no certified gain")
    runs, cells, seconds = [], 0, 0.0
    volumes: dict[str, dict[str, float]] = {}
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
    out = {"cells_per_s": {"serial": cells / seconds if seconds > 0 else None},
           "volume_certified": volumes, "runs": runs}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

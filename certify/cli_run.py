"""`python -m certify run CKPT [--points N] [--seed S] [--lambda auto|VALUE] [--domain FILE]
[--config FILE] [--out DIR] [--simulate] ...`: certify a checkpoint and write the report."""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import torch

from certify.run_config import CertifyConfig
from rccm_verify.checkpoint import load_checkpoint
from rccm_verify.config import load_dataclass
from rccm_verify.domain import QuadrotorDomain
from rccm_verify.errors import ConfigError

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", help="checkpoint (.pt) written by synthesis or the importer")
    parser.add_argument("--out", help="output folder (default reports/<checkpoint name>)")
    parser.add_argument("--config", help="TOML file with CertifyConfig keys")
    parser.add_argument("--domain", help="TOML domain file (default: the checkpoint's domain)")
    parser.add_argument("--points", type=int, help="number of fresh samples (default 100000)")
    parser.add_argument("--seed", type=int, help="sampling seed")
    parser.add_argument("--lambda", dest="lam", help="'auto' (search) or a fixed rate")
    parser.add_argument("--vertex-states", type=int, help="states with the vertex-exact check")
    parser.add_argument("--no-vertices", action="store_true", help="skip the vertex check")
    parser.add_argument("--no-sdp", action="store_true", help="skip the SDP cross-checks")
    parser.add_argument("--no-grid", action="store_true", help="skip the C1/metric gridding")
    parser.add_argument("--grid-time", type=float, help="C1 gridding budget in seconds")
    parser.add_argument("--no-tube", action="store_true", help="skip the geodesic tube")
    parser.add_argument("--simulate", action="store_true", help="add the four-case simulation")
    parser.add_argument("--ccm", help="CCM checkpoint for the simulation's CCM case")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _overrides(args: argparse.Namespace) -> dict:
    over: dict = {"points": args.points, "seed": args.seed, "vertex_states": args.vertex_states,
                  "grid_time_s": args.grid_time}
    if args.lam is not None:
        if args.lam == "auto":
            over["lambda_mode"] = "auto"
        else:
            try:
                over["lambda_value"], over["lambda_mode"] = float(args.lam), "fixed"
            except ValueError:
                raise ConfigError(f"--lambda: expected 'auto' or a number, got {args.lam!r}") from None
            if not over["lambda_value"] > 0:
                raise ConfigError(f"--lambda: a fixed rate must be positive, got {args.lam}")
    for flag, key in (("no_vertices", "vertices"), ("no_sdp", "sdp"), ("no_grid", "grid"),
                      ("no_tube", "tube"), ("no_progress", "progress")):
        if getattr(args, flag):
            over[key] = False
    if args.simulate:
        over["simulate"] = True
    return over


def main(args: argparse.Namespace) -> int:
    from certify.certificate import write_certificate
    from certify.pipeline import certify_checkpoint

    config = load_dataclass(CertifyConfig, args.config, _overrides(args))
    ckpt = load_checkpoint(args.checkpoint, dtype=torch.float64)
    domain = load_dataclass(QuadrotorDomain, args.domain) if args.domain else None
    out = Path(args.out) if args.out else Path("reports") / Path(args.checkpoint).stem
    command = " ".join(shlex.quote(a) for a in ["python", "-m", "certify", *sys.argv[1:]])
    t0 = time.perf_counter()
    result = certify_checkpoint(ckpt, config, domain, ccm_path=args.ccm)
    cert = write_certificate(result, out, command)
    from certify.summary import format_summary
    from certify.report import render_report

    render_report(out)
    print(format_summary(cert))
    print(f"report: {out / 'certificate.html'} (and certificate.md, certificate.json); "
          f"{time.perf_counter() - t0:.0f} s")
    return result.verdict.exit_code

"""`python -m certify simulate CKPT [--ccm CKPT] [--out DIR] [--seed S | --x0 X0] [--alpha A |
--certificate CERT] ...`: run the case study, print the table, write sim.npz, summary.json and
figures. Only parses arguments; the work is `studies.quadrotor_spiral.case_study.run_case_study`.
The verb reaches `python -m certify` as a plug-in command (`certify.plugins`).

With `--certificate` (checked by `certify.verification.verify.certificate_for_use`: digests, consistency, the
checkpoint's SHA-256; VIOLATED refused, INCOMPLETE warned) the tube is drawn with the
certificate's `certified_gain.alpha` and `certified_gain.wbar`; otherwise alpha is `--alpha` or
the checkpoint's trained value, and the table says it is NOT certified.
"""

from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path
from typing import Any

import numpy as np

from studies.quadrotor_spiral.case_study import run_case_study
from studies.quadrotor_spiral.outputs import format_table, write_outputs
from certify.verification.verify import CertificateRejected, certificate_for_use
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint
from rccm_verify.errors import InputError

__all__ = ["HELP", "add_arguments", "main", "parse_x0", "gain_from_certificate"]

HELP = "closed-loop simulation of the quadrotor spiral case study"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `simulate` arguments: checkpoints, output folder, initial state and run settings."""
    parser.add_argument("checkpoint", help="RCCM checkpoint (.pt); its domain gives the flags")
    parser.add_argument("--ccm", help="CCM checkpoint of the 4th case (default: shipped, if any)")
    parser.add_argument("--out", help="output folder (default certify-out/<checkpoint>-simulation-"
                        "<UTC time>, outside the tracked reports)")
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--seed", type=int, help="seed of a random initial error in the box")
    start.add_argument("--x0", help="initial state: 15 comma-separated numbers or a .npy file")
    gain = parser.add_mutually_exclusive_group()
    gain.add_argument("--alpha", type=float, help="alpha* of the tube (overrides the checkpoint's)")
    gain.add_argument("--certificate",
                      help="certificate.json whose certified_gain (alpha, wbar) draws the tube")
    parser.add_argument("--beta", type=float, help="energy offset beta of the time-varying bound")
    parser.add_argument("--t-final", type=float, default=15.0, help="simulated time in s (15)")
    parser.add_argument("--dt", type=float, default=0.01, help="control period in s (0.01)")
    parser.add_argument("--substeps", type=int, default=1, help="RK4 substeps per control step (1)")
    parser.add_argument("--lambda-d", type=float, default=0.5, help="UDE bandwidth in 1/s (0.5)")
    parser.add_argument("--no-rate-disturbance", action="store_true",
                        help="inject only the force disturbance (as the reference code's plant)")
    parser.add_argument("--ude-variant", choices=("principled", "reference"), default="principled",
                        help="UDE case: our estimator and planner (default) or an emulation of "
                             "the reference code's (for the cross-check, see studies/quadrotor_spiral/reference_emulation.py)")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")


def parse_x0(text: str) -> np.ndarray:
    """15 comma-separated numbers or a `.npy` file holding 15 numbers; `InputError` otherwise."""
    if text.endswith(".npy"):
        try:
            values = np.load(text, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read --x0 file {text}: {exc}") from None
    else:
        try:
            values = np.array([float(v) for v in text.split(",")])
        except ValueError:
            raise InputError(f"--x0: expected 15 comma-separated numbers, got {text!r}") from None
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size != 15 or not np.isfinite(values).all():
        raise InputError(f"--x0: expected 15 finite numbers, got {values.size}")
    return values


def gain_from_certificate(path: str, ckpt: Checkpoint) -> dict[str, Any]:
    """`{"alpha", "wbar", "source"}` of the certificate's `certified_gain`; `CertificateRejected`
    unless `certificate_for_use` accepts the certificate for `ckpt`."""
    cert = certificate_for_use(path, ckpt)
    cg = cert["certified_gain"]
    return {"alpha": float(cg["alpha"]), "wbar": float(cg["wbar"]),
            "source": f"certificate ({cert['verdict']})"}


def main(args: argparse.Namespace) -> int:
    """Run the case study and write `sim.npz`, `summary.json` and the figures; return 0 (1 when
    the certificate is refused).

    The gain alpha* comes from `--alpha`, else from `--certificate`, else from the checkpoint
    (trained alpha); the output folder defaults to a new `certify-out/<checkpoint>-simulation-<UTC time>`."""
    ckpt = load_checkpoint(args.checkpoint)
    gain: dict[str, Any] = {"alpha": ckpt.alpha, "wbar": None,
                            "source": "checkpoint (trained alpha, NOT certified)"}
    if args.alpha is not None:
        gain.update(alpha=args.alpha, source="command line (NOT certified)")
    elif args.certificate is not None:
        try:
            gain = gain_from_certificate(args.certificate, ckpt)
        except CertificateRejected as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    x0 = parse_x0(args.x0) if args.x0 is not None else None
    result = run_case_study(
        ckpt, args.ccm, x0=x0, seed=args.seed, alpha_star=gain["alpha"],
        alpha_source=gain["source"], beta=args.beta, wbar=gain["wbar"], t_final=args.t_final,
        dt=args.dt, substeps=args.substeps, lambda_d=args.lambda_d,
        rate_disturbance=not args.no_rate_disturbance, ude_variant=args.ude_variant,
    )
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    default_out = Path("certify-out") / f"{Path(args.checkpoint).stem}-simulation-{stamp}"
    out = Path(args.out) if args.out else default_out
    write_outputs(result, out, figures=not args.no_figures)
    print(format_table(result))
    if result.provenance["disturbance"]["inside_w_box"] is False:
        print("warning: the injected disturbance leaves the domain's w box: the tube does not "
              "apply to this run", file=sys.stderr)
    figures = "" if args.no_figures else f", {out / 'figures'}/"
    print(f"wrote {out / 'sim.npz'}, {out / 'summary.json'}{figures}")
    return 0

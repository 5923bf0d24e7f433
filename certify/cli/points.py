"""`python -m certify points CKPT --input PTS.npz --output OUT.npz [--chart] [--certificate CERT |
--lambda L --alpha A --mu M]`.

`--chart`: `x` and `xstar` are given in the plant's chart coordinates (pvtol: `(p_x, p_z, phi,
v_x, v_z, phi_dot)`, the order its published model writes; quadrotor: `(p, v, roll, pitch,
yaw)`), converted by the plant's `chart_to_state` hook. `--lambda` is our rate: the conditions
use `2 lambda M` (docs/design.md), so a model published with a rate `lambda' M` is evaluated at
`--lambda lambda'/2` (the NNRCCM models' 0.5 is 0.25 here).

With `--certificate` (checked by `certify.verification.verify.certificate_for_use`: digests, consistency,
the checkpoint's SHA-256; VIOLATED refused, INCOMPLETE warned) the conditions are evaluated at
its `certified_gain` (lambda, alpha, mu and the metric c M, with R1/R2 at c). Without it they
are evaluated at the checkpoint's trained (alpha, mu, lambda), or the flags, and are NOT
certified. Each point is flagged `in_domain` by the certificate's (else the checkpoint's)
domain.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from certify.sampling.points import evaluate_user_points, read_points, write_points
from certify.report.schema import certificate_domain
from certify.verification.verify import CertificateRejected, certificate_for_use
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.errors import InputError

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `points` arguments: checkpoint, `--input`, `--output`, the certificate or gain."""
    parser.add_argument("checkpoint", help="checkpoint (.pt)")
    parser.add_argument("--input", required=True, help=".npz with x, xstar, ustar, w")
    parser.add_argument("--output", required=True, help="where to write the results (.npz)")
    parser.add_argument("--chart", action="store_true",
                        help="x and xstar are the plant's chart coordinates (pvtol: p_x, p_z, "
                             "phi, v_x, v_z, phi_dot; quadrotor: p, v, roll, pitch, yaw)")
    parser.add_argument("--certificate", default=None,
                        help="certificate.json: evaluate at its certified_gain (lambda, alpha, "
                             "mu, metric c M)")
    parser.add_argument("--lambda", dest="lam", type=float,
                        help="rate lambda of our conditions, which use 2 lambda M (default: the "
                             "checkpoint's)")
    parser.add_argument("--alpha", type=float, help="gain alpha (default: checkpoint's)")
    parser.add_argument("--mu", type=float, help="mu (default: checkpoint's)")


def main(args: argparse.Namespace) -> int:
    """Evaluate the conditions at the points of `args.input` and write them to `args.output`: at
    the certificate's certified gain with `--certificate`, else at the checkpoint's trained (or
    the flags') lambda, alpha, mu. Returns 0, or 1 when the certificate is rejected."""
    ckpt = load_checkpoint(args.checkpoint, dtype=torch.float64)
    pts = read_points(args.input, ckpt.system, chart=args.chart)
    domain, c = ckpt.domain, None
    if args.certificate is not None:
        if any(v is not None for v in (args.lam, args.alpha, args.mu)):
            raise InputError("give either --certificate or --lambda/--alpha/--mu, not both")
        try:
            cert = certificate_for_use(args.certificate, ckpt)
        except CertificateRejected as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        cg = cert["certified_gain"]
        lam, alpha, mu, c = cg["lambda"], cg["alpha"], cg["mu"], cg["c"]
        domain = certificate_domain(cert, where="certificate domain")
        source = f"at the certificate's certified_gain ({cert['verdict']}, metric c M)"
    else:
        lam = ckpt.lam if args.lam is None else args.lam
        alpha = ckpt.alpha if args.alpha is None else args.alpha
        mu = ckpt.mu if args.mu is None else args.mu
        given = any(v is not None for v in (args.lam, args.alpha, args.mu))
        source = ("at the given" if given else "at the checkpoint's trained") + \
            " (alpha, mu, lambda), metric M: NOT certified"
    arrays = evaluate_user_points(ckpt, pts, lam, alpha, mu, c=c, domain=domain)
    arrays["certified"] = np.bool_(args.certificate is not None)
    write_points(args.output, arrays)
    n = len(arrays["maxeig_ccm"])
    n_bad = int((arrays["maxeig_ccm"] >= 0).sum())
    print(f"values {source}: lambda {lam:.6g}, alpha {alpha:.6g}, mu {mu:.6g}"
          + ("" if c is None else f", c {c:.6g}"))
    outside = "no domain to flag points by" if domain is None else \
        f"{int((~arrays['in_domain']).sum())} outside the domain"
    extra = ""
    if "r1_ok" in arrays:
        extra = (f", R1 fails at {int((~arrays['r1_ok']).sum())}, R2 fails at "
                 f"{int((~arrays['r2_ok']).sum())}")
    print(f"wrote {args.output}: {n} points, {outside}, Ccm < 0 fails at {n_bad}{extra}")
    return 0

"""`python -m certify verify CERT --checkpoint CKPT [--sample K] [--fresh F] [--seed S]`: check
that a certificate is what `certify run` wrote for this checkpoint, that its numbers follow from
it, and that its claims hold at fresh points.

CERT is a certificate.json (with certificate_data.npz beside it) or its folder. Exit 0 when
every step agrees (a short summary and the time taken), 1 with one line naming the first
disagreement, 2 for unreadable or corrupt files. The work is `certify.verification.verify.verify_certificate`.
"""

from __future__ import annotations

import argparse

from certify.verification.verify import PER_POINT_ATOL, PER_POINT_RTOL, verify_certificate

__all__ = ["DESCRIPTION", "add_arguments", "main"]

DESCRIPTION = (
    "Check a certificate against its checkpoint, in order: schema, the digests of "
    "certificate.json and certificate_data.npz, the checkpoint's SHA-256, internal consistency "
    "(verdict ladder, claims, closed form against SDP and the gain floor, fractions, scenario "
    "eps, certified gain), then re-draw the recorded sample and re-evaluate --sample of its "
    "points and every worst point against the npz, then check every claim at --fresh new "
    "points of the domain (a failure there is a counterexample). Exit 0 when everything agrees (whatever the "
    "certificate's verdict, which is printed), 1 with one line naming the first disagreement, "
    "2 for unreadable or corrupt files."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `verify` arguments: the certificate, `--checkpoint`, `--sample`, `--seed`."""
    parser.add_argument("certificate", help="certificate.json or the folder that holds it")
    parser.add_argument("--checkpoint", required=True, help="the checkpoint it certifies (.pt)")
    parser.add_argument("--sample", type=int, default=2000,
                        help="points re-evaluated, besides the worst points (default 2000)")
    parser.add_argument("--fresh", type=int, default=1000,
                        help="new points of the domain at which every claim is checked "
                        "(default 1000; 0 skips)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed choosing which points are re-evaluated and the fresh points "
                        "(default 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")


def main(args: argparse.Namespace) -> int:
    """Verify the certificate against the checkpoint; print the summary and return 0, or print the
    first disagreement and return 1."""
    res = verify_certificate(args.certificate, args.checkpoint, sample=args.sample,
                             seed=args.seed, fresh=args.fresh, progress=not args.no_progress)
    if not res.ok:
        print(f"verification failed ({res.step}): {res.problem}")
        return 1
    worst = max(res.max_abs_diff.values(), default=0.0)
    fresh = (f"the claims held at {res.n_fresh} fresh points" if res.n_fresh else
             "no fresh points (a VIOLATED certificate claims nothing to test)"
             if res.verdict == "VIOLATED" else "no fresh points (--fresh 0)")
    print(f"verified: {res.verdict} certificate; schema, digests, checkpoint hash and "
          f"consistency agree; {res.n_recomputed} of {res.n_points} points recomputed, largest "
          f"difference {worst:.3g} (tolerance {PER_POINT_ATOL:g} + {PER_POINT_RTOL:g} "
          f"relative); {fresh}; {res.seconds:.1f} s")
    return 0

"""`python -m certify points CKPT --input PTS.npz --output OUT.npz [--lambda L --alpha A --mu M]`."""

from __future__ import annotations

import argparse

import torch

from certify.points import evaluate_user_points, read_points, write_points
from rccm_verify.checkpoint import load_checkpoint

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `points` arguments: checkpoint, `--input`, `--output` and the gain overrides."""
    parser.add_argument("checkpoint", help="checkpoint (.pt)")
    parser.add_argument("--input", required=True, help=".npz with x, xstar, ustar, w")
    parser.add_argument("--output", required=True, help="where to write the results (.npz)")
    parser.add_argument("--lambda", dest="lam", type=float, help="rate (default: checkpoint's)")
    parser.add_argument("--alpha", type=float, help="gain alpha (default: checkpoint's)")
    parser.add_argument("--mu", type=float, help="mu (default: checkpoint's)")


def main(args: argparse.Namespace) -> int:
    """Evaluate the checkpoint's conditions at the points of `args.input` and write them to
    `args.output`; `lambda`, `alpha`, `mu` default to the checkpoint's. Returns 0."""
    ckpt = load_checkpoint(args.checkpoint, dtype=torch.float64)
    pts = read_points(args.input)
    lam = ckpt.lam if args.lam is None else args.lam
    alpha = ckpt.alpha if args.alpha is None else args.alpha
    mu = ckpt.mu if args.mu is None else args.mu
    arrays = evaluate_user_points(ckpt, pts, lam, alpha, mu)
    write_points(args.output, arrays)
    n_bad = int((arrays["maxeig_ccm"] >= 0).sum())
    print(f"wrote {args.output}: {len(arrays['maxeig_ccm'])} points, Ccm < 0 fails at {n_bad}")
    return 0

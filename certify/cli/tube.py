"""`python -m certify tube CKPT --x0 X0 --x0star X0S [--certificate CERT] [--wbar W] [--json OUT]`:
geodesic energy between two initial states, the offset beta and the tracking tube.

X0 and X0S: 15 comma-separated numbers `p, v, vec(R) row-major` or a `.npy` file of shape (15,).
With `--certificate` (a certificate.json with its npz beside it, checked by
`certify.verification.verify.certificate_for_use`: digests, consistency, the checkpoint's SHA-256, not
VIOLATED; INCOMPLETE only with a warning) the gain, rate and metric are the certificate's
`certified_gain`: alpha, lambda and the metric c M. Without it the checkpoint's trained alpha
and lambda (c = 1) are used, and the output says that they are NOT certified. `wbar` is
sup_t ||w(t)||_2, the L-infinity norm of the disturbance signal with the Euclidean norm at each
time (`certified_gain.wbar`, or `certify.tube.bound.disturbance_bound` of the checkpoint's domain).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from certify.tube.geodesic import geodesic_energy
from certify.tube.bound import beta_offset, disturbance_bound, domain_predicate, tube_bound
from certify.verification.verify import CertificateRejected, certificate_for_use
from rccm_verify.io.atomic import write_text_atomic
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint
from rccm_verify.errors import InputError
from rccm_verify.io.provenance import package_versions

__all__ = ["add_arguments", "main", "parse_state", "gain_from_certificate"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `tube` arguments: checkpoint, `--x0`, `--x0star`, gain source, solver options."""
    parser.add_argument("checkpoint", help="trained checkpoint (.pt)")
    parser.add_argument("--x0", required=True, help="initial state: 15 numbers a,b,... or .npy")
    parser.add_argument("--x0star", required=True, help="initial reference state, same format")
    parser.add_argument("--wbar", type=float, default=None,
                        help="disturbance bound sup_t ||w(t)||_2 (L-infinity norm of the signal, "
                             "Euclidean norm at each time; default: the certificate's "
                             "certified_gain.wbar, else the largest ||w||_2 over the domain's "
                             "w box)")
    parser.add_argument("--certificate", default=None,
                        help="certificate.json of `certify run`: its certified_gain (alpha, "
                             "lambda, metric c M) is used")
    parser.add_argument("--json", default=None, help="write the result as JSON to this file")
    parser.add_argument("--degree", type=int, default=8, help="Chebyshev degree D (default 8)")
    parser.add_argument("--nodes", type=int, default=None, help="quadrature nodes (default 2D+1)")
    parser.add_argument("--tol", type=float, default=1e-8, help="IPOPT tolerance (default 1e-8)")
    parser.add_argument("--max-iter", type=int, default=200, help="IPOPT iteration cap")
    parser.add_argument("--time-limit", type=float, default=None, help="IPOPT wall time [s]")
    parser.add_argument("--t-final", type=float, default=None,
                        help="end of the bound's time grid [s] (default 5 / lambda)")
    parser.add_argument("--t-points", type=int, default=201, help="points of the time grid")


def _is_file(text: str) -> bool:
    try:
        return Path(text).is_file()
    except OSError:  # e.g. 15 long numbers are too long for a file name
        return False


def parse_state(text: str, name: str) -> np.ndarray:
    """`(15,)` float64 from `a,b,...` or a `.npy` file; `InputError` otherwise."""
    if text.endswith(".npy") or _is_file(text):
        try:
            arr = np.load(text, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise InputError(f"--{name}: cannot read {text}: {exc}") from None
        if not isinstance(arr, np.ndarray):
            raise InputError(f"--{name}: {text} holds no single array (an .npz archive?)")
    else:
        try:
            arr = np.array([float(v) for v in text.split(",")])
        except ValueError:
            raise InputError(
                f"--{name}: expected 15 comma-separated numbers, got {text!r}"
            ) from None
    arr = np.asarray(arr, dtype=np.float64).reshape(-1) if np.size(arr) == 15 else arr
    if np.shape(arr) != (15,):
        raise InputError(f"--{name}: expected 15 numbers, got shape {np.shape(arr)}")
    return arr


NOT_CERTIFIED = ("NOT certified: alpha and lambda are the checkpoint's trained values "
                 "(c = 1); pass --certificate for a certified tube")


def gain_from_certificate(path: str, ckpt: Checkpoint) -> dict[str, Any]:
    """`{"alpha", "lambda", "scale_c", "wbar", "verdict"}` of the certificate's `certified_gain`
    (metric c M); `CertificateRejected` unless `certificate_for_use` accepts it for `ckpt`."""
    cert = certificate_for_use(path, ckpt)
    cg = cert["certified_gain"]
    return {"alpha": float(cg["alpha"]), "lambda": float(cg["lambda"]),
            "scale_c": float(cg["c"]), "wbar": float(cg["wbar"]), "verdict": cert["verdict"]}


def _trained_gain(ckpt: Checkpoint) -> dict[str, Any]:
    wbar = None if ckpt.domain is None else disturbance_bound(ckpt.domain)
    return {"alpha": ckpt.alpha, "lambda": ckpt.lam, "scale_c": 1.0, "wbar": wbar,
            "verdict": None}


def main(args: argparse.Namespace) -> int:
    """Compute the geodesic energy, beta and the tube for `--x0`, `--x0star`; print one line and,
    with `--json`, write the result there. The gain comes from `--certificate` or else from the
    checkpoint. Returns 0, or 1 when the certificate is rejected."""
    ckpt = load_checkpoint(args.checkpoint)
    try:
        gain = (gain_from_certificate(args.certificate, ckpt) if args.certificate is not None
                else _trained_gain(ckpt))
    except CertificateRejected as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    from_cert = args.certificate is not None
    x0, x0star = parse_state(args.x0, "x0"), parse_state(args.x0star, "x0star")
    inside = None if ckpt.domain is None else domain_predicate(ckpt.domain, x0star)
    result = geodesic_energy(
        ckpt, x0, x0star, scale_c=gain["scale_c"], degree=args.degree, nodes=args.nodes,
        tol=args.tol, max_iter=args.max_iter, time_limit=args.time_limit, in_domain=inside,
    )[0]
    wbar = args.wbar if args.wbar is not None else gain["wbar"]
    if from_cert and args.wbar is not None and args.wbar > gain["wbar"]:
        print(f"warning: --wbar {args.wbar:g} exceeds certified_gain.wbar {gain['wbar']:.6g}: the "
              "gain is certified only for disturbances inside the domain's w box",
              file=sys.stderr)
    tube = None
    if wbar is not None:
        tube = tube_bound(gain["alpha"], gain["lambda"], result.energy_bound, wbar, args.t_final,
                          args.t_points)
    beta = beta_offset(gain["alpha"], gain["lambda"], result.energy_bound)
    out = {
        **result.to_dict(), "beta": beta, "alpha": gain["alpha"], "lambda": gain["lambda"],
        "scale_c": gain["scale_c"], "metric": "c M",
        "certified": gain["verdict"] in ("CERTIFIED", "CERTIFIED_ON_SAMPLES"),
        "gain_source": (f"certificate ({gain['verdict']})" if from_cert else NOT_CERTIFIED),
        "wbar_source": ("--wbar" if args.wbar is not None else
                        "certified_gain.wbar" if from_cert else "the domain's w box"),
        "x0": x0.tolist(), "x0star": x0star.tolist(),
        "tube": None if tube is None else tube.to_dict(), "checkpoint_sha256": ckpt.sha256,
        "versions": package_versions(),
    }
    if args.json:
        write_text_atomic(args.json, json.dumps(out, indent=2) + "\n")
    if not from_cert:
        print(NOT_CERTIFIED)
    radius = "n/a" if tube is None else f"{tube.radius_inf:.6g}"
    print(f"energy {result.energy:.6g} (fine {result.energy_fine:.6g}, straight "
          f"{result.energy_straight:.6g}), status {result.status.value}, beta {beta:.6g}, "
          f"alpha {gain['alpha']:.6g}, lambda {gain['lambda']:.6g}, radius_inf {radius}, "
          f"in_domain {result.in_domain}, {result.seconds:.2f} s")
    return 0

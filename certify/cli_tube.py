"""`python -m certify tube CKPT --x0 X0 --x0star X0S [--wbar W] [--json OUT]`: geodesic energy
between two initial states, the offset beta and the tracking tube.

X0 and X0S: 15 comma-separated numbers `p, v, vec(R) row-major` or a `.npy` file of shape (15,).
Gain and rate come from `--certificate certificate.json` (`gain.alpha_star`, `gain.lambda`,
`gain.scale_c`; `gain.metric_correction` with `N` and its own `c` and `alpha` when it is marked
verified)
or else from the checkpoint (trained alpha, lambda, c = 1).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from certify.geodesic import geodesic_energy
from certify.tube import beta_offset, disturbance_bound, domain_predicate, tube_bound
from rccm_verify.atomic import write_text_atomic
from rccm_verify.checkpoint import load_checkpoint
from rccm_verify.errors import InputError
from rccm_verify.provenance import package_versions

__all__ = ["add_arguments", "main", "parse_state", "gain_from_certificate"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `tube` arguments: checkpoint, `--x0`, `--x0star`, gain source, solver options."""
    parser.add_argument("checkpoint", help="trained checkpoint (.pt)")
    parser.add_argument("--x0", required=True, help="initial state: 15 numbers a,b,... or .npy")
    parser.add_argument("--x0star", required=True, help="initial reference state, same format")
    parser.add_argument("--wbar", type=float, default=None,
                        help="disturbance bound ||w - w*||_inf (default: the domain's w box)")
    parser.add_argument("--certificate", default=None,
                        help="certificate.json of `certify run` (gain, rate, metric correction)")
    parser.add_argument("--json", default=None, help="write the result as JSON to this file")
    parser.add_argument("--degree", type=int, default=8, help="Chebyshev degree D (default 8)")
    parser.add_argument("--nodes", type=int, default=None, help="quadrature nodes (default 2D+1)")
    parser.add_argument("--tol", type=float, default=1e-8, help="IPOPT tolerance (default 1e-8)")
    parser.add_argument("--max-iter", type=int, default=200, help="IPOPT iteration cap")
    parser.add_argument("--time-limit", type=float, default=None, help="IPOPT wall time [s]")
    parser.add_argument("--t-final", type=float, default=None,
                        help="end of the bound's time grid [s] (default 5 / lambda)")
    parser.add_argument("--t-points", type=int, default=201, help="points of the time grid")


def parse_state(text: str, name: str) -> np.ndarray:
    """`(15,)` float64 from `a,b,...` or a `.npy` file; `InputError` otherwise."""
    if text.endswith(".npy") or Path(text).is_file():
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


def _number(data: dict, key: str, where: str) -> float:
    value = data.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"certificate: {where}.{key} missing or not a finite number")
    return float(value)


def gain_from_certificate(path: str, checkpoint_sha256: str | None) -> dict[str, Any]:
    """`{"alpha", "lambda", "scale_c", "N_corr"}` from a certificate.json (checked against the
    checkpoint's SHA-256 when the certificate records one). The metric correction (`N`, its `c`
    and `alpha`) is used only when the certificate marks it verified (eigenvalue re-check)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read certificate {path}: {exc}") from None
    gain = data.get("gain") if isinstance(data, dict) else None
    if not isinstance(gain, dict):
        raise InputError(f"certificate {path} has no `gain` section")
    recorded = data.get("checkpoint_sha256")
    if recorded and checkpoint_sha256 and recorded != checkpoint_sha256:
        raise InputError(f"certificate {path} belongs to another checkpoint (SHA-256 differs)")
    out = {"alpha": _number(gain, "alpha_star", "gain"), "lambda": _number(gain, "lambda", "gain"),
           "scale_c": _number(gain, "scale_c", "gain"), "N_corr": None}
    corr = gain.get("metric_correction")
    verified = isinstance(corr, dict) and corr.get("verified", True) is True
    if verified and corr.get("vertex_verified") is not False and corr.get("N") is not None:
        out["N_corr"] = np.asarray(corr["N"], dtype=np.float64)
        for key, target in (("c", "scale_c"), ("alpha", "alpha")):
            if key in corr:
                out[target] = _number(corr, key, "gain.metric_correction")
    return out


def main(args: argparse.Namespace) -> int:
    """Compute the geodesic energy, beta and the tube for `--x0`, `--x0star`; print one line and,
    with `--json`, write the result there. The gain comes from `--certificate` or else from the
    checkpoint. Returns 0."""
    ckpt = load_checkpoint(args.checkpoint)
    if args.certificate is not None:
        gain = gain_from_certificate(args.certificate, ckpt.sha256)
    else:
        gain = {"alpha": ckpt.alpha, "lambda": ckpt.lam, "scale_c": 1.0, "N_corr": None}
    x0, x0star = parse_state(args.x0, "x0"), parse_state(args.x0star, "x0star")
    inside = None if ckpt.domain is None else domain_predicate(ckpt.domain, x0star)
    result = geodesic_energy(
        ckpt, x0, x0star, scale_c=gain["scale_c"], N_corr=gain["N_corr"], degree=args.degree,
        nodes=args.nodes, tol=args.tol, max_iter=args.max_iter, time_limit=args.time_limit,
        in_domain=inside,
    )[0]
    wbar = args.wbar
    if wbar is None and ckpt.domain is not None:
        wbar = disturbance_bound(ckpt.domain)
    tube = None
    if wbar is not None:
        tube = tube_bound(gain["alpha"], gain["lambda"], result.energy_bound, wbar, args.t_final,
                          args.t_points)
    beta = beta_offset(gain["alpha"], gain["lambda"], result.energy_bound)
    out = {
        **result.to_dict(), "beta": beta, "alpha": gain["alpha"], "lambda": gain["lambda"],
        "scale_c": gain["scale_c"], "metric_corrected": gain["N_corr"] is not None,
        "gain_source": "certificate" if args.certificate else "checkpoint (trained)",
        "x0": x0.tolist(), "x0star": x0star.tolist(),
        "tube": None if tube is None else tube.to_dict(), "checkpoint_sha256": ckpt.sha256,
        "versions": package_versions(),
    }
    if args.json:
        write_text_atomic(args.json, json.dumps(out, indent=2) + "\n")
    radius = "n/a" if tube is None else f"{tube.radius_inf:.6g}"
    print(f"energy {result.energy:.6g} (fine {result.energy_fine:.6g}, straight "
          f"{result.energy_straight:.6g}), status {result.status.value}, beta {beta:.6g}, "
          f"alpha {gain['alpha']:.6g}, lambda {gain['lambda']:.6g}, radius_inf {radius}, "
          f"in_domain {result.in_domain}, {result.seconds:.2f} s")
    return 0

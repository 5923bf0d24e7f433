"""Step (f) of `certify verify`: try to falsify the certificate's claims at fresh points.

K new points are drawn from the certificate's domain with a seed of their own (never one of
the seeds `certify run` used: points, tube, design sample), and every claim the certificate
makes is checked there by the pipeline's float64 code: Ccm < 0 at the certificate's rate, the
metric bounds, and, when a gain is certified, R1 <= 0 and R2 >= 0 at (c*, mu*, alpha*). A
failure is a counterexample to a claim, not a disagreement of numbers: by the scenario bound a
CERTIFIED_ON_SAMPLES certificate fails at a fresh point with probability at most eps, so a
failure here is rare, and real. VIOLATED certificates claim nothing and are not checked.
"""

from __future__ import annotations

from typing import Any

import torch

from certify.sampling.evaluate import evaluate_points
from certify.gain.closed_form import check_gain, closed_form_gain
from certify.gain.problem import GainProblem
from certify.pipeline import METRIC_BOUND_RTOL
from certify.report.schema import certificate_domain
from rccm_verify.io.checkpoint import Checkpoint

__all__ = ["FRESH_SEED_OFFSET", "fresh_seed", "fresh_point_problem"]

FRESH_SEED_OFFSET = 1_000_003  # far from the run's seed, seed + 1 (tube) and seed + 2 (design)


def fresh_seed(cert: dict[str, Any], seed: int) -> int:
    """The fresh sample's seed: the certificate's seed + `FRESH_SEED_OFFSET` + `seed`."""
    return int(cert["seed"]) + FRESH_SEED_OFFSET + int(seed)


def fresh_point_problem(cert: dict[str, Any], ckpt: Checkpoint, k: int, seed: int = 0, *,
                        progress: bool = False) -> str | None:
    """The first claim that fails at one of `k` fresh points, as one line, or None.

    `cert` must already have passed the consistency checks (its keys are trusted here)."""
    if k <= 0 or cert["verdict"] == "VIOLATED":
        return None
    domain = certificate_domain(cert)
    gen = torch.Generator().manual_seed(fresh_seed(cert, seed))
    s = domain.sample(k, gen, torch.float64)
    lam = cert["gain"]["lambda"]
    with torch.no_grad():
        pd = evaluate_points(ckpt, s, lam, progress=progress, desc="verify: fresh points")
        problem = GainProblem(pd.Ccm, pd.M, pd.E_w, pd.Ccal, lam)
        closed = closed_form_gain(problem)
        bounds = cert["points"]["metric_bounds"]
        lower, upper = bounds["lower"], bounds["upper"]
        w_min, w_max = pd.W_eig[:, 0], pd.W_eig[:, -1]
        metric_ok = (w_min >= lower * (1 - METRIC_BOUND_RTOL)) & \
            (w_max <= upper * (1 + METRIC_BOUND_RTOL))
        where = f"of {k} fresh points (seed {fresh_seed(cert, seed)})"
        bad = int((closed.ccm_max_eig >= 0).sum())
        if bad:
            worst = float(closed.ccm_max_eig.max())
            return f"claim Ccm fails at {bad} {where}: lambda_max(Ccm) up to {worst:.6g}"
        if not bool(metric_ok.all()):
            return f"claim metric_bounds fails at {int((~metric_ok).sum())} {where}"
        gain = cert.get("certified_gain")
        if gain:
            chk = check_gain(problem, gain["c"], gain["mu"], gain["alpha"])
            if not chk.all_ok:
                return (f"claim R1 fails at {int((~chk.r1_ok).sum())} and R2 at "
                        f"{int((~chk.r2_ok).sum())} {where} at the certified gain "
                        f"alpha = {gain['alpha']:.6g}")
    return None

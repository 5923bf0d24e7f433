"""`certify verify` on `gain.search_states`: the states the search added to the gain's pool.

Consistency: the count, the rounds (their states added sum to it, the last round's gain is the
certified one) and the scenario's count agree; `stopped_by` is one of the loop's reasons and
`clean` only when the falsifier found nothing. Recomputation: each state's worst-vertex `mu0`
and its `alpha0` at the certificate's rate, by the pipeline's own code from the checkpoint, must
equal the recorded ones, and `U0`, `A0` must be at least their maxima: a certificate cannot
claim a gain that the search's own states refute.

Certificates without the block (no search ran) pass both checks.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from certify.gain.closed_form import alpha0
from certify.sampling.evaluate import evaluate_vertices, vertex_worst
from certify.verification.recorded_numbers import REL_TOL, finite_number
from rccm_verify.io.checkpoint import Checkpoint
from rccm_verify.systems.domain import Samples

__all__ = ["STOP_REASONS", "RECOMPUTE_RTOL", "search_states_problems",
           "search_states_recomputation_problem"]

STOP_REASONS = ("clean", "ccm", "no_gain", "rounds", "not_applicable")
# Recomputing runs the same float64 code on the same inputs: agreement to rounding. mu0 passes
# through a Cholesky solve of -Ccm, whose relative error grows with cond(-Ccm) (up to ~1e4 at
# the near-singular corners the search finds), so 1e-9 relative leaves room for BLAS orderings.
RECOMPUTE_RTOL = 1e-9


def _block(cert: dict[str, Any]) -> dict[str, Any] | None:
    block = cert.get("gain", {}).get("search_states")
    return block if isinstance(block, dict) else None


def search_states_problems(cert: dict[str, Any]) -> list[str]:
    """The block's counts, rounds and stop reason against each other and the certificate."""
    block = _block(cert)
    if block is None:
        return []
    n, states, rounds = block.get("n"), block.get("states"), block.get("rounds")
    if not (isinstance(n, int) and n >= 0 and isinstance(states, list)
            and isinstance(rounds, list)):
        return ["gain.search_states needs n (a count), states and rounds (lists)"]
    out = []
    if len(states) != n:
        out.append(f"gain.search_states.n = {n} but it lists {len(states)} states")
    added = sum(r.get("added", 0) for r in rounds if isinstance(r, dict))
    if added != n:
        out.append(f"gain.search_states.rounds add {added} states, not n = {n}")
    if block.get("stopped_by") not in STOP_REASONS:
        out.append(f"gain.search_states.stopped_by {block.get('stopped_by')!r} is not one of "
                   f"{', '.join(STOP_REASONS)}")
    fz = cert.get("falsifier")
    found = fz.get("counterexamples") if isinstance(fz, dict) else None
    if block.get("stopped_by") == "clean" and found not in (0, None):
        out.append(f"gain.search_states.stopped_by is clean but the falsifier found {found}")
    scen = cert.get("scenario", {}).get("search_states")
    if scen is not None and scen != n:
        out.append(f"scenario.search_states = {scen!r} is not gain.search_states.n = {n}")
    alpha = cert.get("gain", {}).get("alpha_star")
    last = rounds[-1] if rounds and isinstance(rounds[-1], dict) else None
    if n and finite_number(alpha) and last is not None and finite_number(last.get("alpha")) \
            and not math.isclose(last["alpha"], alpha, rel_tol=REL_TOL):
        out.append(f"the last search round tested alpha = {last['alpha']!r}, not the "
                   f"certificate's alpha* = {alpha!r}")
    return out


def search_states_recomputation_problem(cert: dict[str, Any], ckpt: Checkpoint,
                                        domain: Any) -> str | None:
    """The first search state whose `mu0`/`alpha0` the checkpoint does not reproduce, or a gain
    (`U0`, `A0`) below them; None when all agree. `domain`: the certificate's."""
    block = _block(cert)
    if block is None or not block.get("states"):
        return None
    g = cert["gain"]
    lam = g["lambda"]
    rows = block["states"]
    s = Samples(*(torch.tensor([r[k] for r in rows], dtype=torch.float64)
                  for k in ("x", "x_star", "u_star", "w")))
    with torch.no_grad():
        vd = evaluate_vertices(ckpt, s, torch.arange(len(rows)), lam, progress=False,
                               domain=domain)
        vw = vertex_worst(vd.Ccm0, vd.dCcm, vd.M, vd.E_w)
        got_a = alpha0(vd.Ccal, vd.M, lam)
    for i, row in enumerate(rows):
        for name, got in (("mu0", float(vw.mu0[i])), ("alpha0", float(got_a[i]))):
            rec = row.get(name)
            if rec is None and not math.isfinite(got):
                continue  # NaN (Ccm fails at a vertex there) is written as null
            if not (finite_number(rec) and math.isclose(got, rec, rel_tol=RECOMPUTE_RTOL,
                                                        abs_tol=1e-300)):
                return (f"gain.search_states.states[{i}].{name} is {rec!r} but recomputed "
                        f"{got!r} at the state it names")
    passing = torch.isfinite(vw.mu0)  # U0 and A0 run over the states where Ccm < 0 holds
    for key, name, vals in (("U0", "mu0", vw.mu0), ("A0", "alpha0", got_a)):
        vals = vals[passing]
        if vals.numel() == 0:
            continue
        top = float(vals.max())
        if finite_number(g.get(key)) and g[key] < top * (1 - REL_TOL):
            return f"gain.{key} = {g[key]!r} is below the search states' largest {name} {top!r}"
    return None

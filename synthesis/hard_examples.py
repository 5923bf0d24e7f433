"""Hard training examples: box-vertex inputs/disturbances and mining of violating points.

Why vertices: `u*` enters the closed loop additively (`u = K1 tanh(K2 eps) + u*`) and `w` through
`B_w w`, so the contraction block `Ccm` and `R1` are affine in `(u*, w)` at a fixed state and
their largest eigenvalue is convex there: its maximum over the `(u*, w)` box is attained at a
vertex. `snap_to_vertices` moves a fraction of the rows to random vertices (each coordinate at
`low` or `high` with probability 1/2), which trains the case the vertex-exact check certifies.

Mining (`mine_hard`): draw a fresh pool, keep the `keep` rows with the largest violation score
(`lambda_max(R1)` for the RCCM, `lambda_max(Ccm)` for the CCM), then improve each kept row by
projected sign-gradient ascent of the score in `(u*, w)` (projection = clamping to the boxes,
exact for boxes); a step is accepted per row only where it raises the score. States stay where
the pool drew them, so every mined point lies in the domain. Rows are `Samples` `(B, .)`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from rccm_verify.systems.domain import Domain, Samples
from rccm_verify.conditions.lmi import assemble

__all__ = ["snap_to_vertices", "violation_score", "mine_hard"]


def snap_to_vertices(samples: Samples, domain: Domain, fraction: float,
                     generator: torch.Generator) -> Samples:
    """A copy of `samples` with `round(fraction * B)` random rows' `u* (B, 4)` and `w (B, 6)` at
    uniformly random vertices of the boxes `domain.input_boxes()`; states are unchanged."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"vertex fraction must lie in [0, 1], got {fraction!r}")
    n = samples.x.shape[0]
    k = int(round(fraction * n))
    u_star, w = samples.u_star.clone(), samples.w.clone()
    if k == 0:
        return Samples(samples.x, samples.x_star, u_star, w)
    dev = generator.device
    rows = torch.randperm(n, generator=generator, device=dev)[:k].to(u_star.device)
    for target, box in zip((u_star, w), domain.input_boxes()):
        low, high = box.tensors(target.dtype, target.device)
        bits = torch.rand(k, box.dim, generator=generator, dtype=torch.float64, device=dev) < 0.5
        target[rows] = torch.where(bits.to(target.device), high, low)
    return Samples(samples.x, samples.x_star, u_star, w)


def violation_score(blocks: Any, robust: bool) -> Tensor:
    """`(B,)` largest eigenvalue of `R1` (robust) or `Ccm` (plain); positive = violated."""
    A = blocks.R1 if robust else blocks.Ccm
    return torch.linalg.eigvalsh(0.5 * (A + A.transpose(-1, -2))).amax(dim=-1)


def _score(model, system, s: Samples, lam: float, robust: bool) -> Tensor:
    blocks = assemble(system, model.metric, model.controller, s.x, s.x_star, s.u_star, s.w,
                      lam, model.alpha, model.mu, robust=robust, full_jacobian=False)
    return violation_score(blocks, robust)


def _pool_scores(model, system, pool: Samples, lam: float, robust: bool, chunk: int) -> Tensor:
    with torch.no_grad():
        return torch.cat([_score(model, system, Samples(*(t[i:i + chunk] for t in pool)), lam,
                                 robust) for i in range(0, pool.x.shape[0], chunk)])


def _ascend(model, system, s: Samples, domain: Domain, lam: float, robust: bool,
            steps: int, step_size: float) -> tuple[Samples, Tensor]:
    """`steps` projected sign-gradient steps in `(u*, w)`, step `step_size` x box width;
    returns the improved rows and their scores (never below the starting scores)."""
    boxes = [b.tensors(s.u_star.dtype, s.u_star.device) for b in domain.input_boxes()]
    cur = [s.u_star.detach().clone(), s.w.detach().clone()]
    best = _pool_scores(model, system, s, lam, robust, s.x.shape[0])
    for _ in range(steps):
        var = [c.clone().requires_grad_(True) for c in cur]
        score = _score(model, system, Samples(s.x, s.x_star, *var), lam, robust)
        # the plain CCM's Ccm does not depend on w (no disturbance channel): a zero gradient
        grads = torch.autograd.grad(score.sum(), var, allow_unused=True)
        grads = [torch.zeros_like(c) if g is None else g for c, g in zip(cur, grads)]
        with torch.no_grad():
            trial = [torch.minimum(torch.maximum(c + step_size * (hi - lo) * g.sign(), lo), hi)
                     for c, g, (lo, hi) in zip(cur, grads, boxes)]
            new = _pool_scores(model, system, Samples(s.x, s.x_star, *trial), lam, robust,
                               s.x.shape[0])
            up = new > best
            cur = [torch.where(up[:, None], t, c) for t, c in zip(trial, cur)]
            best = torch.where(up, new, best)
    return Samples(s.x, s.x_star, cur[0], cur[1]), best


def mine_hard(model, system, domain: Domain, *, pool: int, keep: int, lam: float,
              robust: bool, generator: torch.Generator, dtype: torch.dtype,
              vertex_fraction: float = 0.0, steps: int = 3, step_size: float = 0.5,
              chunk: int = 4096, device: str = "cpu") -> tuple[Samples, Tensor]:
    """The `keep` worst of `pool` fresh samples (vertex-snapped like the training set), each
    pushed up by `_ascend`; returns `(Samples (keep, .), scores (keep,))`."""
    if not 0 < keep <= pool:
        raise ValueError(f"need 0 < keep <= pool, got keep={keep}, pool={pool}")
    cand = domain.sample(pool, generator, dtype, device)
    cand = snap_to_vertices(cand, domain, vertex_fraction, generator)
    scores = _pool_scores(model, system, cand, lam, robust, chunk)
    top = scores.topk(keep).indices
    worst = Samples(*(t[top] for t in cand))
    return _ascend(model, system, worst, domain, lam, robust, steps, step_size)

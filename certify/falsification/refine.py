"""The gain over the samples and the search's points: a cutting-plane loop around the falsifier.

A gain computed over i.i.d. samples is, for a state-dependent model, typically beaten at the
corners of the domain, which samples almost never reach. `refine_gain` alternates:

1. the falsifier (`run_falsification`) at the current rate and gain;
2. if it finds R1 or R2 counterexamples and no Ccm one, their states join the gain's pool as
   further vertex states (their worst `(u*, w)` vertex, exactly as for sampled vertex states),
   and the closed form is recomputed on the grown pool;

for at most `rounds` rounds. A Ccm counterexample ends the loop: the gain cannot repair the
contraction block, which depends on the rate only. The last falsifier run is the one the
certificate reports: a counterexample there makes the verdict VIOLATED as before.

Why the scenario bound still holds for the grown pool's gain (docs/certificate.md): at the
closed-form optimum a point fails iff `Ccm < 0` fails there, `mu0 > U0` or `alpha0 > A0`
(`certify.gain.closed_form`). Adding points can only raise `U0` and `A0`, so every point that
fails the grown pool's gain also fails the samples-only gain: the violation probability of the
reported gain is at most that of the samples-only decision, which the scenario bound speaks of.

Intermediate rounds run the closed form only; the caller re-runs the full gain stage (SDP,
corrected metric) once on the final pool. Work is fixed by the settings (rounds, starts,
steps), never by the clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import torch

from certify.falsification.result import FalsificationResult, FoundPoint
from certify.falsification.search import falsify
from certify.falsification.stage import run_falsification, worst_samples
from certify.gain.closed_form import closed_form_gain
from certify.gain.stage import build_pool
from certify.sampling.evaluate import VertexData, concat_vertex_data, evaluate_vertices
from rccm_verify.systems.domain import Samples

__all__ = ["RATE_SEED_OFFSET", "RateRound", "RateRefinement", "RefinementRound", "Refinement",
           "refine_gain", "refine_rate", "search_samples"]

GAIN_CONDITIONS = ("r1", "r2")
RATE_SEED_OFFSET = 4  # the design side's search uses the certification seed + 4


@dataclass(frozen=True)
class RefinementRound:
    """One round: the gain it tested (`alpha, mu, c`, with the pool's `U0, A0`), the falsifier's
    counterexample counts at it per condition, and how many states it added to the pool."""

    alpha: float
    mu: float
    c: float
    U0: float
    A0: float
    counterexamples: dict[str, int]
    added: int


@dataclass(frozen=True)
class Refinement:
    """The loop's record: its `rounds` in order (the last one is the reported falsifier run),
    the states added to the pool (`states`, None when none) and why it ended: `clean` (the
    last search found nothing), `ccm` (a Ccm counterexample, which the gain cannot repair),
    `no_gain` (no finite gain to refine) or `rounds` (the round budget, possibly zero, ran out
    with R1/R2 counterexamples left); `not_applicable` when the falsifier does not apply."""

    rounds: tuple[RefinementRound, ...]
    states: Samples | None
    stopped_by: str
    max_rounds: int

    @property
    def n_states(self) -> int:
        """Number of states the search added to the gain's pool."""
        return 0 if self.states is None else int(self.states.x.shape[0])


def search_samples(points: list[FoundPoint], dtype: torch.dtype = torch.float64) -> Samples:
    """The states `(x, x*, u*, w)` of `points` as one batch of `Samples`."""
    cols = [[getattr(p, k) for p in points] for k in ("x", "x_star", "u_star", "w")]
    return Samples(*(torch.tensor(c, dtype=dtype) for c in cols))


def _counts(fals: FalsificationResult) -> dict[str, int]:
    return {r.condition: len(r.counterexamples) for r in fals.conditions}


def _gain_round(gain: Any, fals: FalsificationResult, added: int) -> RefinementRound:
    closed = gain.closed
    return RefinementRound(float(closed.alpha_star), float(closed.mu_star),
                           float(closed.c_star), float(closed.U0), float(closed.A0),
                           _counts(fals), added)


def _vertex_data(ckpt: Any, states: Samples, lam: float, domain: Any) -> VertexData:
    """Vertex data of `states` at `lam` (each round assembles only the states it adds)."""
    return evaluate_vertices(ckpt, states, torch.arange(states.x.shape[0]), lam,
                             progress=False, domain=domain)


def _join(old: Samples | None, new: Samples) -> Samples:
    if old is None:
        return new
    return Samples(*(torch.cat([a, b]) for a, b in zip(old, new)))


def refine_gain(ckpt: Any, config: Any, domain: Any, samples: Samples, gain: Any,
                regain: Callable[[VertexData], Any], *, vertex_lam: float,
                executor: Any = None
                ) -> tuple[Any, FalsificationResult | None, str | None, Refinement]:
    """Run the falsifier and grow the gain's pool with its R1/R2 counterexamples, at most
    `config.falsify_rounds` times. `regain(search_states)` returns the gain stage's result
    (closed form) on the pool with the given search states; `vertex_lam` is the rate at which
    the vertex data of the pool is assembled; `executor` runs the searches' starts. Returns
    `(gain, falsification, reason,
    refinement)`: the last gain and falsifier result, and `reason` when the falsifier does not
    apply to the domain (then both other results are the inputs and None)."""
    max_rounds = int(config.falsify_rounds)
    fals, reason = run_falsification(ckpt, config, domain, samples, gain, executor)
    if fals is None:
        return gain, None, reason, Refinement((), None, "not_applicable", max_rounds)
    states: Samples | None = None
    vd: VertexData | None = None
    rounds: list[RefinementRound] = []
    for _ in range(max_rounds):
        if _stop_reason(fals) is not None:
            break
        found = [p for r in fals.conditions if r.condition in GAIN_CONDITIONS
                 for p in r.counterexamples]
        rounds.append(_gain_round(gain, fals, len(found)))
        new = search_samples(found)
        states = _join(states, new)
        vd = concat_vertex_data(vd, _vertex_data(ckpt, new, vertex_lam, domain))
        gain = regain(vd)
        fals, _ = run_falsification(ckpt, config, domain, samples, gain, executor)
    rounds.append(_gain_round(gain, fals, 0))
    stopped = _stop_reason(fals) or "rounds"
    return gain, fals, None, Refinement(tuple(rounds), states, stopped, max_rounds)


def _stop_reason(fals: FalsificationResult) -> str | None:
    """Why the loop cannot or need not go on (`Refinement.stopped_by`), None if it can."""
    counts = _counts(fals)
    if not fals.violated:
        return "clean"
    if counts.get("ccm", 0):
        return "ccm"
    if not any(c in counts for c in GAIN_CONDITIONS):
        return "no_gain"
    return None


@dataclass(frozen=True)
class RateRound:
    """One design-side round: the rate chosen, the design pool's closed-form `alpha` there
    (inf without a finite gain), the counterexamples found per condition, states added."""

    lam: float
    alpha: float
    counterexamples: dict[str, int]
    added: int


@dataclass(frozen=True)
class RateRefinement:
    """The design side's loop: its rounds and the number of states added to the design pool."""

    rounds: tuple[RateRound, ...]
    n_states: int
    max_rounds: int


def refine_rate(ckpt: Any, config: Any, domain: Any, design: Samples, pd: Any, vd: Any,
                choose: Callable[[VertexData | None], tuple[float, Any]],
                executor: Any = None) -> tuple[float, Any, RateRefinement]:
    """Choose the rate on the design sample and the states a search finds there.

    `choose(search_states)` is the rate choice (`certify.gain.stage.choose_lambda`) on the
    design pool `(pd, vd)` plus those states. Each round searches every condition at the chosen
    rate and the design pool's closed-form gain (Ccm alone without a finite gain), from the
    design sample's worst states, faces, corners and random points (seed + `RATE_SEED_OFFSET`),
    adds the counterexamples' states and chooses again, at most `config.falsify_rounds`
    times. The certification points take no part, so the rate stays independent of them (the
    scenario bound needs no union bound over the rate). `executor` runs the searches' starts.
    Returns `(lam, search, record)`.
    """
    lam, search = choose(None)
    states: Samples | None = None
    extra = None
    rounds: list[RateRound] = []
    for _ in range(int(config.falsify_rounds)):
        closed = closed_form_gain(build_pool(pd, vd, lam, search=extra).problem)
        has_gain = (ckpt.robust and closed.all_ccm_ok and math.isfinite(closed.alpha_star)
                    and math.isfinite(closed.c_star))
        c, mu, alpha = ((closed.c_star, closed.mu_star, closed.alpha_star) if has_gain
                        else (1.0, 1.0, 1.0))
        fals = falsify(ckpt, domain, lam, c, mu, alpha,
                       worst_points=worst_samples(design, closed.ccm_max_eig,
                                                  config.falsify_worst),
                       n_random=config.falsify_random, n_corners=config.falsify_corners,
                       steps=config.falsify_steps, seed=config.seed + RATE_SEED_OFFSET,
                       conditions=("ccm", "r1", "r2") if has_gain else ("ccm",),
                       executor=executor, unit_starts=config.falsify_unit_starts)
        found = [p for r in fals.conditions for p in r.counterexamples]
        rounds.append(RateRound(float(lam), float(alpha) if has_gain else math.inf,
                                _counts(fals), len(found)))
        if not found:
            break
        new = search_samples(found)
        states = _join(states, new)
        extra = concat_vertex_data(extra, _vertex_data(ckpt, new, pd.lam, domain))
        lam, search = choose(extra)
    n = 0 if states is None else int(states.x.shape[0])
    return lam, search, RateRefinement(tuple(rounds), n, int(config.falsify_rounds))

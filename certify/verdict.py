"""The verdict of `certify run`: which claims the certificate makes, which stage refuted them,
which checks ran below the default strength, and the verdict ladder (docs/certificate.md).

Ladder: `VIOLATED` (any stage found a counterexample to a claim) > `INCOMPLETE` (no
counterexample, but a check a claim rests on was skipped or weaker than the default, or the
scenario eps exceeds `max_scenario_eps`) > `CERTIFIED` (the branch and bound proved Ccm, R1
and R2 on every cell, and the metric's upper bound is proved on the whole domain: by its own
cells or by the weights alone) > `CERTIFIED_ON_SAMPLES`. Pure functions of the
stage results; nothing here computes a block or writes a file.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.verdict_strength import (
    METRIC_UNPROVED_WARNING, NO_CHART_WARNING, NO_FALSIFIER_WARNING, domain_warnings,
    metric_warnings, strength_shortfalls)

__all__ = ["ClaimStatus", "Claim", "Violation", "VerdictReport", "StageEvidence",
           "decide", "strength_shortfalls", "domain_warnings", "SCOPE_GAIN", "SCOPE_CCM",
           "NOT_CLAIMED", "NO_CHART_WARNING", "NO_FALSIFIER_WARNING", "METRIC_UNPROVED_WARNING"]

SCOPE_GAIN = "contraction and L-infinity gain"
SCOPE_CCM = "contraction only, no gain"
NOT_CLAIMED = (
    ("C1", "a training guide (Killing-type condition on W along the input directions); "
           "no gain reads it. It is reported and gridded, never part of the verdict"),
    ("C2", "a training guide (residual reported at the points); the gain uses the explicit "
           "controller, not C2"),
    ("C3", "a training guide (residual reported at the points); the gain uses the explicit "
           "controller, not C3"),
)

_STATEMENTS = {
    "Ccm": "the contraction block Ccm at the certificate's rate lambda is negative definite",
    "metric_bounds": "the dual metric satisfies I/m_up <= W(x) <= I/m_low",
    "R1": "R1 <= 0 at (lambda, mu*, c*)",
    "R2": "R2 >= 0 at (lambda, alpha*, mu*, c*)",
    "gain_floor": "alpha* is no smaller than the gain floor at the domain's equilibrium (hover "
                  "for the quadrotor)",
}


class ClaimStatus(enum.Enum):
    """Outcome of one claim over every stage that tested it."""

    HELD = "held"
    VIOLATED = "violated"
    NOT_CHECKED = "not_checked"


@dataclass(frozen=True)
class Violation:
    """A counterexample to `claim` found by `stage` (points, vertices, metric_grid, ...)."""

    claim: str
    stage: str
    detail: str

    def to_dict(self) -> dict[str, str]:
        """JSON form `{claim, stage, detail}`."""
        return {"claim": self.claim, "stage": self.stage, "detail": self.detail}


@dataclass(frozen=True)
class Claim:
    """One claim of the certificate, the stages that tested it and its status."""

    name: str
    statement: str
    checks: tuple[str, ...]
    status: ClaimStatus

    def to_dict(self) -> dict[str, Any]:
        """JSON form `{name, statement, status, checks}`."""
        return {"name": self.name, "statement": self.statement, "status": self.status.value,
                "checks": list(self.checks)}


@dataclass(frozen=True)
class StageEvidence:
    """What each stage found, reduced to counts (built by `certify.pipeline`).

    Counts of failures: `ccm_points`, `ccm_vertices` (vertex states), `metric_points`,
    `metric_grid_in_domain` (metric-grid counterexamples with a witness in the domain; None
    when that grid did not run), `gain_check` (points where R1 or R2 fail at the gain; None when
    no gain was checked), and the flags below. `n_*` are the sizes the counts refer to.
    `metric_grid_stopped_by`: why the metric gridding ended ("time": its wall-time cap cut it
    short of its cell budget, a shortfall of strength).
    """

    robust: bool
    n_points: int
    ccm_points: int
    n_vertex_states: int | None
    ccm_vertices: int
    metric_points: int
    metric_grid_ran: bool
    metric_grid_in_domain: int | None
    metric_grid_worst: float | None
    lambda_feasible: bool | None
    gain_finite: bool
    gain_all_points: bool
    gain_check_failed: int | None
    r1_failed: int | None
    r2_failed: int | None
    methods_agree: bool | None
    alpha_star: float | None
    alpha_floor: float | None
    floor_consistent: bool | None
    metric_grid_stopped_by: str | None = None  # GridResult.stopped_by; None: it did not run
    # states the search for counterexamples added to the gain's pool, and how many of them
    # fail Ccm < 0 at a vertex of the (u*, w) box (`certify.falsification.refine`)
    n_search_states: int = 0
    ccm_search_states: int = 0
    # the branch and bound (`certify.worst_case`): None when it did not run; else
    # (certified_everywhere, {condition: counterexamples}, worst value, stopped_by)
    worst_case: tuple[bool, dict[str, int], float | None, str] | None = None
    # the metric bound over cells (`certify.worst_case.metric_worst_case`): None when it did
    # not run; else (certified_everywhere, counterexample cells, worst value, volume certified)
    metric_cells: tuple[bool, int, float | None, float] | None = None
    # the falsifier per searched condition: (condition, counterexamples, worst value, where);
    # None when it did not run; `falsifier_applicable` False when the domain has no chart
    falsifier: tuple[tuple[str, int, float, str], ...] | None = None
    falsifier_applicable: bool = True


@dataclass(frozen=True)
class VerdictReport:
    """The verdict with its scope, claims, counterexamples, shortfalls and warnings."""

    verdict: Verdict
    scope: str
    claims: tuple[Claim, ...]
    violations: tuple[Violation, ...]
    incomplete: tuple[str, ...]
    warnings: tuple[str, ...]

    @property
    def failures(self) -> list[str]:
        """One line per counterexample (the `detail` of each violation)."""
        return [v.detail for v in self.violations]

    @property
    def gain_certified(self) -> bool:
        """True when the certificate may quote a gain (robust and not violated)."""
        return self.scope == SCOPE_GAIN and self.verdict is not Verdict.VIOLATED


def _violations(ev: StageEvidence) -> list[Violation]:
    out: list[Violation] = []
    if ev.lambda_feasible is False:
        out.append(Violation("Ccm", "lambda_search", "no rate certifies: no positive lambda "
                             "makes Ccm < 0 at every point of the design sample"))
    if ev.ccm_points:
        out.append(Violation("Ccm", "points",
                             f"Ccm < 0 fails at {ev.ccm_points} of {ev.n_points} points"))
    if ev.ccm_vertices:
        out.append(Violation("Ccm", "vertices", f"Ccm < 0 fails at a box vertex for "
                             f"{ev.ccm_vertices} of {ev.n_vertex_states} vertex states"))
    if ev.metric_points:
        out.append(Violation("metric_bounds", "points",
                             f"metric bounds fail at {ev.metric_points} of {ev.n_points} points"))
    if ev.metric_grid_in_domain:
        worst = "" if ev.metric_grid_worst is None else \
            f" (worst lambda_max(W) = {ev.metric_grid_worst:.6g})"
        out.append(Violation("metric_bounds", "metric_grid",
                             f"lambda_max(W) <= 1/m_low fails at {ev.metric_grid_in_domain} "
                             f"in-domain counterexamples of the metric gridding{worst}"))
    if ev.metric_cells is not None and ev.metric_cells[1]:
        worst = "" if ev.metric_cells[2] is None else \
            f" (worst lambda_max(W) - 1/m_low = {ev.metric_cells[2]:+.6g})"
        out.append(Violation("metric_bounds", "metric_worst_case",
                             f"lambda_max(W) <= 1/m_low fails at in-domain points of "
                             f"{ev.metric_cells[1]} cells of the metric's branch and "
                             f"bound{worst}"))
    if ev.ccm_search_states:
        out.append(Violation("Ccm", "falsification",
                             f"Ccm < 0 fails at a box vertex for {ev.ccm_search_states} of "
                             f"{ev.n_search_states} states found by the search"))
    out.extend(_falsifier_violations(ev))
    out.extend(_worst_case_violations(ev))
    if ev.robust:
        out.extend(_gain_violations(ev))
    return out


_FALSIFIED = {"ccm": ("Ccm", "lambda_max(Ccm)", "Ccm < 0"),
              "r1": ("R1", "lambda_max(R1)", "R1 <= 0 at (mu*, c*)"),
              "r2": ("R2", "-lambda_min(R2)", "R2 >= 0 at (alpha*, mu*, c*)")}


def _falsifier_violations(ev: StageEvidence) -> list[Violation]:
    out = []
    for condition, count, worst, where in ev.falsifier or ():
        if count:
            claim, quantity, statement = _FALSIFIED[condition]
            out.append(Violation(claim, "falsification",
                                 f"{statement} fails at {count} in-domain points found by "
                                 f"projected ascent: worst {quantity} = {worst:+.6g} ({where})"))
    return out


def _worst_case_violations(ev: StageEvidence) -> list[Violation]:
    if ev.worst_case is None:
        return []
    _, found, worst, _ = ev.worst_case
    out = []
    for condition, count in found.items():
        if count:
            claim, quantity, statement = _FALSIFIED[condition]
            value = "" if worst is None else f": worst value {worst:+.6g}"
            out.append(Violation(claim, "worst_case",
                                 f"{statement} fails at {count} in-domain points of cells of the "
                                 f"branch and bound{value}"))
    return out


def _gain_violations(ev: StageEvidence) -> list[Violation]:
    out: list[Violation] = []
    if ev.lambda_feasible is False or ev.ccm_points or ev.ccm_vertices or ev.ccm_search_states:
        return out  # no gain exists; the Ccm violation already says why
    if not ev.gain_finite:
        out.append(Violation("R2", "gain_check", "no finite gain: the closed form has no "
                             "feasible scaling c"))
        return out
    if ev.gain_check_failed is None:
        out.append(Violation("R1", "gain_check", "the eigenvalue check of R1/R2 did not run"))
    elif ev.gain_check_failed:
        if ev.r1_failed:
            out.append(Violation("R1", "gain_check", f"R1 <= 0 fails at {ev.r1_failed} points "
                                 "at (mu*, c*)"))
        if ev.r2_failed:
            out.append(Violation("R2", "gain_check", f"R2 >= 0 fails at {ev.r2_failed} points "
                                 "at (alpha*, mu*, c*)"))
        if not (ev.r1_failed or ev.r2_failed):
            out.append(Violation("R2", "gain_check", f"the eigenvalue check of R1/R2 fails at "
                                 f"{ev.gain_check_failed} points"))
    if ev.methods_agree is False:
        out.append(Violation("R2", "sdp", "closed form and SDP disagree beyond 1e-6 relative: "
                             "alpha* is not confirmed as the optimum"))
    if ev.floor_consistent is False and ev.alpha_star is not None and ev.alpha_floor is not None:
        out.append(Violation("gain_floor", "floor",
                             f"alpha* = {ev.alpha_star:.6g} is below the gain floor "
                             f"{ev.alpha_floor:.6g} at hover: it cannot hold on the whole domain"))
    return out


def _claims(ev: StageEvidence, violations: list[Violation], config: CertifyConfig) -> list[Claim]:
    checks: dict[str, list[str]] = {"Ccm": ["points"], "metric_bounds": ["points"]}
    searched = {c for c, *_ in ev.falsifier or ()}
    if ev.n_vertex_states:
        checks["Ccm"].append("vertices")
    if "ccm" in searched:
        checks["Ccm"].append("falsification")
    if ev.worst_case is not None:
        checks["Ccm"].append("worst_case")
    if ev.metric_grid_ran:
        checks["metric_bounds"].append("metric_grid")
    if ev.metric_cells is not None:
        checks["metric_bounds"].append("metric_worst_case")
    if ev.robust:
        gain_checks = ["gain_check"] + (["vertices"] if ev.n_vertex_states else [])
        checks["R1"] = gain_checks + (["falsification"] if "r1" in searched else [])
        checks["R2"] = (gain_checks + (["sdp"] if ev.methods_agree is not None else [])
                        + (["falsification"] if "r2" in searched else []))
        if ev.worst_case is not None:
            checks["R1"].append("worst_case")
            checks["R2"].append("worst_case")
        checks["gain_floor"] = ["floor"] if ev.floor_consistent is not None else []
    refuted = {v.claim for v in violations}
    no_gain = ev.robust and (ev.lambda_feasible is False or ev.ccm_points or ev.ccm_vertices
                             or ev.ccm_search_states)
    out = []
    for name, stages in checks.items():
        if name in refuted:
            status = ClaimStatus.VIOLATED
        elif not stages or (no_gain and name in ("R1", "R2", "gain_floor")):
            status = ClaimStatus.NOT_CHECKED
        else:
            status = ClaimStatus.HELD
        out.append(Claim(name, _STATEMENTS[name], tuple(stages), status))
    return out


def decide(ev: StageEvidence, config: CertifyConfig, scenario_eps: float,
           metric_grid_needed: bool, domain: Any, *,
           metric_grid_applicable: bool = True) -> VerdictReport:
    """The verdict ladder over the stage evidence (see the module docstring).

    `metric_grid_applicable=False` (the plant has no gridding chart): the metric gridding is
    not applicable, which is not a skipped check; the metric bound then rests on the points
    and, where it ran, on the metric's own cells (`ev.metric_cells`; its claim's checks say
    which), and a warning says what is left unproved. CERTIFIED needs the metric bound proved
    on the whole domain: every metric cell certified, or the weights alone
    (`metric_grid_needed` False).
    """
    violations = _violations(ev)
    needed = metric_grid_needed and metric_grid_applicable
    incomplete = strength_shortfalls(config, ev.robust, scenario_eps, needed,
                                     metric_grid_stopped_by=ev.metric_grid_stopped_by,
                                     falsifier_applicable=ev.falsifier_applicable)
    warnings = domain_warnings(domain) + metric_warnings(ev.metric_cells, metric_grid_applicable)
    if not ev.falsifier_applicable:
        warnings.append(NO_FALSIFIER_WARNING)
    metric_proved = not metric_grid_needed or (ev.metric_cells is not None
                                               and ev.metric_cells[0])
    cells_proved = ev.worst_case is not None and ev.worst_case[0]
    if violations:
        verdict = Verdict.VIOLATED
    elif incomplete:
        verdict = Verdict.INCOMPLETE
    elif cells_proved and metric_proved:
        verdict = Verdict.CERTIFIED
    else:
        verdict = Verdict.CERTIFIED_ON_SAMPLES
        if cells_proved:
            warnings.append(METRIC_UNPROVED_WARNING)
    return VerdictReport(verdict, SCOPE_GAIN if ev.robust else SCOPE_CCM,
                         tuple(_claims(ev, violations, config)), tuple(violations),
                         tuple(incomplete), tuple(warnings))

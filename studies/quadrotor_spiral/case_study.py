"""The case study: four closed-loop runs on the spiral, summarised against the certified tube.

Cases (names used in `summary.json` and `sim.npz`): `rccm` (neural RCCM), `rccm_ude` (neural RCCM
with the UDE re-planning the reference, `w* = [f_hat/m, 0]`), `geometric` (Lee et al.) and `ccm`
(neural CCM, when a CCM checkpoint is given or shipped). All share the initial state, the injected
disturbance of the case study and the zero-order hold at `dt`. The tube: asymptotic radius
`alpha* wbar`, `wbar` the certificate's disturbance bound (sup_t ||w(t)||_2 over the domain's w
box, `certify.tube.bound.disturbance_bound`; the injected signal's own `max_k ||w(t_k)||` and whether
it stays in the w box are recorded under `provenance.disturbance`), and with an energy offset
`beta` the bound
`sqrt(alpha*^2 wbar^2 + beta exp(-2 lambda t))`. Domain flags are those of the RCCM checkpoint's
domain at `(x, x*, u*, w - w*)`. Times "after 3 s" include `t = 3`. `ude_variant="reference"`
replaces the UDE case's estimator and re-planned rates by the public reference implementation's
(`studies.quadrotor_spiral.reference_emulation`, which explains the differences); the default is the principled one.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from studies.quadrotor_spiral.reference_emulation import ReferenceSpiral, ReferenceUDE
from certify.tube.bound import disturbance_bound
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint
from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.geometric import GeometricController
from rccm_verify.systems.quadrotor.planner import FlatTrajectory, Spiral
from rccm_verify.io.provenance import git_commit, package_versions
from rccm_verify.systems.quadrotor.simulation import (
    NeuralController,
    PlannedReference,
    SimulationResult,
    case_study_disturbance,
    perturb,
    simulate,
)
from rccm_verify.systems.quadrotor.benchmark import REFERENCE_X0
from rccm_verify.systems.quadrotor.ude import UDE

__all__ = [
    "CASES",
    "UDE_VARIANTS",
    "REFERENCE_X0",
    "ERROR_BOX",
    "SHIPPED_CCM",
    "CaseSummary",
    "CaseStudyResult",
    "initial_state",
    "summarize",
    "run_case_study",
]

CASES = ("rccm", "rccm_ude", "geometric", "ccm")
UDE_VARIANTS = ("principled", "reference")
# Half-widths of the box of random initial errors drawn by `--seed`: position (m), velocity
# (m/s), Euler angles of R_e = R*^T R (rad).
ERROR_BOX = {"pos": 0.75, "vel": 0.2, "rpy": 0.1}
SHIPPED_CCM = Path(__file__).resolve().parents[2] / "checkpoints" / "quadrotor_ccm.pt"


@dataclass(frozen=True)
class CaseSummary:
    """Per-case numbers of `summary.json` (deviations in output units, times in seconds)."""

    max_dev: float
    max_dev_after_3s: float | None  # None when the run ends before 3 s (7 s)
    max_dev_after_7s: float | None
    time_in_tube_s: float
    time_outside_domain_s: float | None

    def to_dict(self) -> dict[str, float | None]:
        """The fields by name, as in `summary.json`."""
        return asdict(self)


@dataclass(frozen=True)
class CaseStudyResult:
    """Runs by case name, their summaries and the tube. `bound` is `(T,)` or None without beta."""

    t: np.ndarray
    cases: dict[str, SimulationResult]
    summaries: dict[str, CaseSummary]
    alpha_star: float
    alpha_source: str
    wbar: float
    lam: float
    beta: float | None
    x0: np.ndarray
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def radius(self) -> float:
        """Asymptotic tube radius `alpha* wbar`."""
        return self.alpha_star * self.wbar

    @property
    def bound(self) -> np.ndarray | None:
        """Time-varying bound `sqrt(alpha*^2 wbar^2 + beta exp(-2 lambda t))` or None."""
        if self.beta is None:
            return None
        return np.sqrt(self.radius**2 + self.beta * np.exp(-2.0 * self.lam * self.t))

    def summary_dict(self) -> dict[str, Any]:
        """The `summary.json` content: the gain and its source, `wbar`, each case, provenance."""
        return {
            "alpha_star": self.alpha_star,
            "alpha_source": self.alpha_source,
            "wbar": self.wbar,
            "cases": {name: s.to_dict() for name, s in self.summaries.items()},
            "provenance": self.provenance,
        }


def initial_state(x_star0: torch.Tensor, x0: Any = None, seed: int | None = None) -> torch.Tensor:
    """`x0 (15,)`: given (15 numbers), or `x*(0)` plus an error drawn from `ERROR_BOX` with
    `seed`, or (neither) `x*(0)` itself. Both given raises `InputError`."""
    if x0 is not None and seed is not None:
        raise InputError("give an initial state or a seed, not both")
    if x0 is not None:
        x0 = torch.as_tensor(np.asarray(x0, dtype=np.float64).reshape(-1))
        if x0.shape != (15,):
            raise InputError(f"initial state must have 15 entries, got {x0.shape[0]}")
        return x0
    if seed is None:
        return x_star0.clone()
    rng = np.random.default_rng(seed)
    half = np.repeat([ERROR_BOX["pos"], ERROR_BOX["vel"], ERROR_BOX["rpy"]], 3)
    err = torch.as_tensor(rng.uniform(-half, half))[None]
    return perturb(x_star0[None], err[:, 0:3], err[:, 3:6], err[:, 6:9])[0]


def summarize(result: SimulationResult, radius: float, dt: float) -> CaseSummary:
    """Maxima of `||z - z*||` over all t, t >= 3 s, t >= 7 s; time inside `radius`; time
    outside the domain (None without domain flags). Uses batch row 0."""
    dev = result.z_err_norm[0].cpu().numpy()
    t = result.t.cpu().numpy()
    tol = 1e-9 * dt  # sample times are k*dt in floating point

    def max_after(t0: float) -> float | None:
        sel = dev[t >= t0 - tol]
        return float(sel.max()) if sel.size else None

    outside = None
    if result.in_domain is not None:
        outside = float(dt * np.count_nonzero(~result.in_domain[0].cpu().numpy()))
    return CaseSummary(
        max_dev=float(dev.max()),
        max_dev_after_3s=max_after(3.0),
        max_dev_after_7s=max_after(7.0),
        time_in_tube_s=float(dt * np.count_nonzero(dev <= radius)),
        time_outside_domain_s=outside,
    )


def _load(ckpt: Checkpoint | str | Path) -> Checkpoint:
    return ckpt if isinstance(ckpt, Checkpoint) else load_checkpoint(ckpt)


def _without_rates(t: torch.Tensor) -> torch.Tensor:
    """The case-study disturbance with its body-rate part removed."""
    w = case_study_disturbance(t)
    return torch.cat((w[:, 0:3], torch.zeros_like(w[:, 3:6])), -1)


def run_case_study(
    ckpt: Checkpoint | str | Path,
    ccm_ckpt: Checkpoint | str | Path | None = None,
    *,
    x0: Any = None,
    seed: int | None = None,
    alpha_star: float | None = None,
    alpha_source: str | None = None,
    beta: float | None = None,
    wbar: float | None = None,
    t_final: float = 15.0,
    dt: float = 0.01,
    substeps: int = 1,
    lambda_d: float = 0.5,
    rate_disturbance: bool = True,
    trajectory: FlatTrajectory | None = None,
    ude_variant: str = "principled",
) -> CaseStudyResult:
    """Run the cases and summarise them (see the module docstring).

    `alpha_star` defaults to the checkpoint's alpha (`alpha_source` "checkpoint"); `ccm_ckpt`
    defaults to `SHIPPED_CCM` when that file exists, else the CCM case is skipped.
    `rate_disturbance=False` injects only the force part (the public reference implementation's
    plant ignores omega_d). The default `x0` is `REFERENCE_X0` on the default spiral, else `x*(0)`.
    `wbar` (the tube's disturbance bound) defaults to `disturbance_bound` of the RCCM checkpoint's
    domain (the injected signal's maximum norm when it stores no domain).
    `ude_variant="reference"` emulates the reference's UDE case (needs a spiral; see the module
    docstring of `certify.sim_reference`).
    """
    if ude_variant not in UDE_VARIANTS:
        raise InputError(f"ude_variant must be one of {', '.join(UDE_VARIANTS)}, "
                         f"got {ude_variant!r}")
    rccm = _load(ckpt)
    if ccm_ckpt is None and SHIPPED_CCM.is_file():
        ccm_ckpt = SHIPPED_CCM
    ccm = _load(ccm_ckpt) if ccm_ckpt is not None else None
    if alpha_star is None:
        alpha_star, alpha_source = rccm.alpha, "checkpoint"
    if not (math.isfinite(alpha_star) and alpha_star > 0):
        raise InputError(f"alpha* must be a positive number, got {alpha_star!r}")
    if beta is not None and not (math.isfinite(beta) and beta >= 0):
        raise InputError(f"beta must be a non-negative number, got {beta!r}")
    if wbar is not None and not (math.isfinite(wbar) and wbar >= 0):
        raise InputError(f"wbar must be a non-negative number, got {wbar!r}")
    system = rccm.system
    params = system.params_dict()
    mass, gravity = float(params["mass"]), float(params["gravity"])
    traj = trajectory if trajectory is not None else Spiral()
    reference = PlannedReference(traj, mass=mass, gravity=gravity)
    x_star0 = reference(torch.zeros(1, dtype=torch.float64)).x_star[0]
    if x0 is None and seed is None and traj == Spiral():
        x0 = REFERENCE_X0
    x_init = initial_state(x_star0, x0, seed)
    disturbance = case_study_disturbance if rate_disturbance else _without_rates

    ude_case = (NeuralController(rccm.controller), UDE(lambda_d, mass, gravity), reference)
    if ude_variant == "reference":
        ude_case = (NeuralController(rccm.controller), ReferenceUDE(lambda_d, mass, gravity),
                    ReferenceSpiral(traj, mass=mass, gravity=gravity))
    controllers = {
        "rccm": (NeuralController(rccm.controller), None, reference),
        "rccm_ude": ude_case,
        "geometric": (GeometricController(), None, reference),
    }
    if ccm is not None:
        controllers["ccm"] = (NeuralController(ccm.controller), None, reference)
    runs, seconds = {}, {}
    for name, (controller, estimator, planned) in controllers.items():
        start = time.perf_counter()
        runs[name] = simulate(
            system, controller, planned, x_init, t_final=t_final, dt=dt, substeps=substeps,
            disturbance=disturbance, estimator=estimator, domain=rccm.domain,
        )
        seconds[name] = time.perf_counter() - start
    signal = _signal_check(runs["rccm"].w[0], rccm.domain)
    if wbar is None:
        wbar = signal["signal_max_norm"] if rccm.domain is None else \
            disturbance_bound(rccm.domain)
    radius = alpha_star * wbar
    settings = {"t_final": t_final, "dt": dt, "substeps": substeps, "lambda_d": lambda_d,
                "rate_disturbance": rate_disturbance, "ude_variant": ude_variant, "seed": seed,
                "beta": beta,
                "trajectory": repr(traj)}
    provenance = {
        "checkpoint_sha256": rccm.sha256,
        "ccm_checkpoint_sha256": None if ccm is None else ccm.sha256,
        "x0": [float(v) for v in x_init], "settings": settings, "seconds": seconds,
        "disturbance": signal,
        "versions": package_versions(), "git_commit": git_commit(),
    }
    return CaseStudyResult(
        t=runs["rccm"].t.cpu().numpy(), cases=runs,
        summaries={name: summarize(run, radius, dt) for name, run in runs.items()},
        alpha_star=float(alpha_star), alpha_source=alpha_source or "given", wbar=wbar,
        lam=float(rccm.lam), beta=beta, x0=x_init.cpu().numpy(), provenance=provenance,
    )


def _signal_check(w: torch.Tensor, domain: Any) -> dict[str, Any]:
    """The injected signal `w (T, 6)`: its largest Euclidean norm and whether every sample lies
    in the domain's w box (None without a domain)."""
    inside = None if domain is None else bool(domain.w.contains(w).all())
    return {"signal_max_norm": float(torch.linalg.vector_norm(w, dim=-1).max()),
            "inside_w_box": inside}

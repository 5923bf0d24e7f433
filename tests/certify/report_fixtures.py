"""Small synthetic certificates for the report tests, following docs/certificate.md.

`make_certificate(verdict)` returns `(data, arrays)`: the `certificate.json` dict and the
`certificate_data.npz` arrays of a fake run on `n` points, internally consistent (the gain, the
quantiles, the worst points and the grid counts are derived from the arrays the way
`certify run` derives them). `"CERTIFIED_ON_SAMPLES"` fills every section; `"VIOLATED"` has
failing points, a counterexample cell, a null scenario eps and no simulation, so that the nulls
and the missing-figure notes get rendered. `write_certificate(dir, data, arrays)` writes both.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["make_certificate", "write_certificate", "GRID_NAMES", "SIM_CASES"]

GRID_NAMES = ("vx", "vy", "vz", "roll", "pitch", "yaw")
SIM_CASES = ("rccm", "rccm_ude", "geometric", "ccm")
_BOX_LOW = np.array([-2.0, -2.0, -2.0, -1.0, -1.0, -math.pi])
_BOX_HIGH = -_BOX_LOW
_M_LOW, _M_UP = 0.5, 10.0  # metric bounds: eig(W) in [1/m_up, 1/m_low] = [0.1, 2]


def _grid(violated: bool) -> dict[str, np.ndarray]:
    """A partition of the 6-D box: 3 x 2 x 2 x 3 x 2 x 2 cells, the first split once more."""
    divisions = (3, 2, 2, 3, 2, 2)
    edges = [np.linspace(lo, hi, k + 1) for lo, hi, k in zip(_BOX_LOW, _BOX_HIGH, divisions)]
    centres, halves = [], []
    for idx in itertools.product(*(range(k) for k in divisions)):
        lo = np.array([e[i] for e, i in zip(edges, idx)])
        hi = np.array([e[i + 1] for e, i in zip(edges, idx)])
        centres.append((lo + hi) / 2)
        halves.append((hi - lo) / 2)
    first_c, first_h = centres.pop(0), halves.pop(0)
    for sign in (-1.0, 1.0):  # split the first cell along vx
        h = first_h.copy()
        h[0] /= 2
        c = first_c.copy()
        c[0] += sign * h[0]
        centres.append(c)
        halves.append(h)
    status = np.zeros(len(centres), dtype=np.int64)
    status[[3, 40, 77]] = 1
    if violated:
        status[-1] = 2
    return {"grid_centres": np.array(centres), "grid_half": np.array(halves),
            "grid_status": status, "grid_names": np.array(GRID_NAMES)}


def _grid_summary(grid: dict[str, np.ndarray]) -> dict[str, Any]:
    volume = np.prod(2 * grid["grid_half"], axis=1)
    status = grid["grid_status"]
    counts = {name: int((status == k).sum())
              for k, name in enumerate(("certified", "uncertified", "counterexample"))}
    centres = grid["grid_centres"][status == 2]
    return {
        "certified_volume_fraction": float(volume[status == 0].sum() / volume.sum()),
        "counterexamples": counts["counterexample"],
        "cells": {**counts, "total": int(status.size)},
        "bound": {"tightest": 1.25e-3, "loosest": 0.8125},
        "box": {"names": list(GRID_NAMES), "low": _BOX_LOW.tolist(), "high": _BOX_HIGH.tolist()},
        "seconds": 12.5, "cells_per_second": status.size / 12.5,
        "counterexample_points": centres.tolist(),
    }


def _point_arrays(n: int, rng: np.random.Generator, violated: bool) -> dict[str, np.ndarray]:
    ccm = -np.exp(rng.normal(-2.0, 1.2, n))
    if violated:
        ccm[[5, 17, 42]] = [4.5e-2, 1.2e-2, 3.0e-3]
    w_min = 0.1 + np.exp(rng.normal(-2.0, 0.5, n))
    mu0 = np.exp(rng.normal(-1.0, 0.4, n))
    mu0[ccm >= 0] = np.nan
    return {
        "ccm_max_eig": ccm,
        "r1_max_eig": -np.exp(rng.normal(-3.0, 1.0, n)),
        "r2_min_eig": np.exp(rng.normal(-1.0, 0.8, n)),
        "c1_max_eig": -np.exp(rng.normal(-1.5, 0.7, n)),
        "w_min_eig": w_min,
        "w_max_eig": np.minimum(w_min + np.exp(rng.normal(-0.5, 0.3, n)), 1.9),
        "mu0": mu0,
        "alpha0": np.exp(rng.normal(0.0, 0.3, n)),
    }


def _quantiles(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    qs = {"q0": 0.0, "q50": 0.5, "q90": 0.9, "q99": 0.99, "q999": 0.999}
    return {**{k: float(np.quantile(v, p)) for k, p in qs.items()}, "max": float(v.max())}


def _gain(arrays: dict[str, np.ndarray], violated: bool) -> dict[str, Any]:
    mu0, alpha0 = arrays["mu0"], arrays["alpha0"]
    u0, a0 = float(np.nanmax(mu0)), float(alpha0.max())
    c = math.sqrt(a0 / u0)
    alpha_star, mu_star = math.sqrt(u0 * a0), c * u0
    lam = np.linspace(0.5, 3.0, 11)
    alpha_lam = alpha_star * (1.0 + 0.4 * (lam - 1.5) ** 2)
    alpha_lam[-1] = np.nan  # Ccm fails at the largest rate
    return {
        "lambda": 1.5, "alpha_star": alpha_star, "mu_star": mu_star, "scale_c": c,
        "status": "passing_subset" if violated else "ok",
        "status_hint": "synthetic closed-form status hint",
        "alpha_sdp": alpha_star * (1 + 3e-8), "mu_sdp": mu_star * (1 - 2e-8),
        "scale_c_sdp": c * (1 + 1e-8), "sdp_status": "optimal", "sdp_verified": True,
        "sdp_seconds": 4.25, "sdp_active_points": 12,
        "closed_form_vs_sdp_rel_diff": 3e-8, "methods_agree": True,
        "alpha_trained": 2.5, "mu_trained": 0.8, "lambda_trained": 1.0,
        "trained_values_certify": not violated,
        "subset": "passing_subset" if violated else "all",
        "U0": u0, "A0": a0, "argmax_mu0": int(np.nanargmax(mu0)),
        "argmax_alpha0": int(alpha0.argmax()),
        "metric_correction": None if violated else {
            "status": "optimal", "alpha": 0.93 * alpha_star, "mu": 0.9 * mu_star, "c": 1.1 * c,
            "N": (0.01 * np.eye(9)).tolist(), "verified": True, "vertex_verified": True,
            "theta": 1.0, "alpha_sdp_metric": 0.93 * alpha_star, "c_sdp_metric": 1.1 * c,
            "N_sdp_metric": (0.01 * np.eye(9)).tolist(), "converged": True,
            "scenario_d": 48, "scenario_eps": 2.3e-3, "seconds": 6.5},
        "lambda_search": {"mode": "auto", "lambda": lam.tolist(),
                          "alpha_star": [None if not np.isfinite(a) else float(a)
                                         for a in alpha_lam],
                          "n_evaluated": int(lam.size), "bracket": [0.5, 2.75]},
    }, {"lambda_grid": lam, "alpha_of_lambda": alpha_lam}


def _simulation(alpha: float, wbar: float, rng: np.random.Generator) -> tuple[dict, dict]:
    t = np.arange(0.0, 15.0, 0.01)
    arrays = {"sim_t": t, "sim_radius": np.float64(alpha * wbar),  # what `certify run` adds
              "sim_bound": np.sqrt(alpha**2 * wbar**2 + 0.75 * np.exp(-3.0 * t))}
    cases = {}
    for k, case in enumerate(SIM_CASES):
        dev = (0.3 + 0.15 * k) * np.exp(-0.4 * t) + 0.05 * (k + 1) + 0.01 * rng.random(t.size)
        inside = np.ones(t.size, dtype=bool)
        inside[(t > 1.0 + k) & (t < 1.5 + 1.2 * k)] = False
        arrays[f"sim_{case}_dev"], arrays[f"sim_{case}_in_domain"] = dev, inside
        cases[case] = {"max_dev": float(dev.max()), "max_dev_after_3s": float(dev[t >= 3].max()),
                       "max_dev_after_7s": float(dev[t >= 7].max()),
                       "time_in_tube_s": float(0.01 * (dev <= alpha * wbar).sum()),
                       "time_outside_domain_s": float(0.01 * (~inside).sum())}
    return {"alpha_star": alpha, "wbar": wbar, "cases": cases}, arrays


def _state(rng: np.random.Generator) -> list[float]:
    return np.concatenate([rng.normal(size=6), np.eye(3).reshape(-1)]).tolist()


def make_certificate(verdict: str = "CERTIFIED_ON_SAMPLES", *, n: int = 400,
                     seed: int = 0) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """`(certificate.json dict, certificate_data.npz arrays)` of a synthetic run on `n` points."""
    violated = verdict == "VIOLATED"
    rng = np.random.default_rng(seed)
    arrays = _point_arrays(n, rng, violated)
    gain, lam_arrays = _gain(arrays, violated)
    grid = _grid(violated)
    arrays.update(lam_arrays, **grid)
    wbar, alpha, beta, lam = 1.04, gain["alpha_star"], 0.75, gain["lambda"]
    arrays["tube_t"] = np.linspace(0.0, 10.0, 101)
    arrays["tube_bound"] = np.sqrt(alpha**2 * wbar**2 + beta * np.exp(-2 * lam * arrays["tube_t"]))
    simulation = None
    if not violated:
        simulation, sim_arrays = _simulation(alpha, wbar, rng)
        arrays.update(sim_arrays)
    ccm = arrays["ccm_max_eig"]
    order = np.argsort(-ccm)[:10]
    data = {
        "schema_version": 2, "verdict": verdict,
        "verdict_hint": "synthetic hint: " + ("a condition failed" if violated else "all held"),
        "scope": "contraction and L-infinity gain",
        "claims": [{"name": name, "statement": f"synthetic statement of {name}",
                    "status": "violated" if violated and name == "Ccm" else "held",
                    "checks": ["points", "vertices"]}
                   for name in ("Ccm", "metric_bounds", "R1", "R2", "gain_floor")],
        "not_claimed": [{"name": "C1", "why": "a training guide"}],
        "violations": [{"claim": "Ccm", "stage": "points",
                        "detail": "Ccm < 0 fails at 3 of the sampled points"}] if violated else [],
        "incomplete": ["--points 400 is below the default 100000"]
        if verdict == "INCOMPLETE" else [],
        "warnings": [],
        "failures": ["Ccm < 0 fails at 3 of the sampled points"] if violated else [],
        "certified_gain": None if violated else {
            "alpha": alpha, "mu": gain["mu_star"], "c": gain["scale_c"], "lambda": lam,
            "metric": "c M", "wbar": wbar, "radius": alpha * wbar},
        "output": {"description": "z = [diag(Q) p; diag(Rw) u] (synthetic)", "l": 7},
        "domain_units": {"ref_pos": "m", "err_rpy": "rad", "u_star": "m/s^2, rad/s"},
        "checkpoint_sha256": "ab12" * 16,
        "checkpoint": {"path": "checkpoints/quad_rccm.pt", "name": "quad_rccm",
                       "system": "quadrotor", "robust": True, "tangent_scale": "unit",
                       "provenance": {"git_commit": "0123abc", "created": "2025-01-02T03:04:05"}},
        "created": "2025-02-03T04:05:06+00:00",
        "command": "python -m certify run checkpoints/quad_rccm.pt --points 400 | tee log",
        "gain": gain,
        "points": {
            "n": n, "seed": 12345, "ccm_fraction_ok": float((ccm < 0).mean()),
            "worst_ccm_eig": float(ccm.max()), "worst_ccm_index": int(ccm.argmax()),
            "r1_fraction_ok": float((arrays["r1_max_eig"] <= 0).mean()),
            "r1_worst_eig": float(arrays["r1_max_eig"].max()),
            "r2_worst_eig": float(arrays["r2_min_eig"].min()),
            "r2_fraction_ok": float((arrays["r2_min_eig"] >= 0).mean()),
            "metric_bounds": {"fraction_ok": 1.0, "min_eig_W": float(arrays["w_min_eig"].min()),
                              "max_eig_W": float(arrays["w_max_eig"].max()),
                              "lower": 1 / _M_UP, "upper": 1 / _M_LOW},
            "c1": {"fraction_ok": 1.0, "worst_eig": float(arrays["c1_max_eig"].max())},
            "c2_residual": {"max": 0.0123, "mean": 0.00123},
            "c3_residual": {"max": 0.0456, "mean": 0.00456},
            "mu0_quantiles": _quantiles(arrays["mu0"]),
            "alpha0_quantiles": _quantiles(arrays["alpha0"]),
        },
        "vertices": {"n_states": 50, "n_vertices": 1024,
                     "ccm_fraction_ok": 0.98 if violated else 1.0,
                     "worst_ccm_eig": 0.021 if violated else -0.0123, "U0": 0.9},
        "scenario": {"N": n, "d": 3, "eps": None if violated else 0.0461,
                     "confidence": 1 - 1e-6, "n_hypotheses": 11,
                     "assumptions": ["points drawn i.i.d. uniformly from the domain",
                                     "zero violated samples at a fixed lambda"]},
        "c1_grid": _grid_summary(grid),
        "metric_grid": {
            **_grid_summary({**grid, "grid_status": np.zeros_like(grid["grid_status"])}),
            "bound": {"tightest": 2.5e-3, "loosest": 0.5}},
        "tube": {"wbar": wbar, "asymptotic_radius": alpha * wbar, "lambda": lam, "alpha": alpha,
                 "default": {"x0": _state(rng), "x0star": _state(rng), "energy": 0.5,
                             "energy_fine": 0.5000004, "energy_straight": 0.61,
                             "beta": beta, "status": "optimal", "seconds": 0.42,
                             "in_domain": True},
                 "random": [{"energy": 0.3, "energy_fine": 0.3, "beta": 0.45,
                             "status": "optimal"}]},
        "simulation": simulation,
        "worst_points": [{"condition": "ccm", "value": float(ccm[i]), "index": int(i),
                          "x": _state(rng), "x_star": _state(rng),
                          "u_star": [9.81, 0.0, 0.1, -0.2], "w": [0.1] * 6} for i in order],
        "domain": {"ref_pos": {"low": [-5.0] * 3, "high": [5.0] * 3},
                   "err_rpy": {"low": [-0.1] * 3, "high": [0.1] * 3},
                   "u_star": {"low": [6.81, -1, -1, -1], "high": [12.81, 1, 1, 1]}},
        "settings": {"points": n, "lambda": "auto", "vertices": True,
                     "grid": {"time_budget_s": 600.0, "max_cells": 100000}},
        "seed": 12345,
        "timings": {"sample": 0.5, "assemble": 3.25, "gain": 0.125, "sdp": 4.25, "grid": 12.5},
        "versions": {"python": "3.11.2", "torch": "2.13.0", "numpy": "2.4.6"},
        "git_commit": "deadbeef",
    }
    return data, arrays


def write_certificate(out_dir: Path, data: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Write `certificate.json` and `certificate_data.npz` into `out_dir` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "certificate.json").write_text(json.dumps(data, indent=2), encoding="utf-8")
    np.savez(out_dir / "certificate_data.npz", **arrays)

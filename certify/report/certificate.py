"""Turn a `CertifyResult` into `certificate.json` and `certificate_data.npz` (docs/certificate.md).

Only formatting of already computed numbers happens here: NaN and inf become `null`, tensors
become lists. Both files are written atomically.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from certify.gain.stage import quantiles
from certify.gain.scenario import eps as scenario_eps
from certify.report.digest import DIGEST_KEY, content_digest, file_digest
from certify.pipeline import CertifyResult
from certify.report.schema import SCHEMA_VERSION
from certify.report.search_blocks import (falsifier_block, rate_refinement_block,
                                           metric_worst_case_block, search_states_block,
                                           worst_case_block)
from certify.tube.bound import disturbance_bound
from rccm_verify.io.atomic import atomic_path, write_text_atomic
from rccm_verify.io.provenance import git_commit, package_versions

__all__ = ["SCHEMA_VERSION", "build_certificate", "certificate_arrays", "write_certificate",
           "to_jsonable", "certified_gain", "seal_certificate"]

N_WORST = 10


def to_jsonable(value: Any) -> Any:
    """Plain JSON data: non-finite floats -> None, tensors/arrays -> lists, enums -> values."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, (torch.Tensor, np.ndarray)):
        return to_jsonable(np.asarray(value.detach().cpu() if isinstance(value, torch.Tensor)
                                      else value).tolist())
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return to_jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if hasattr(value, "value") and hasattr(value, "name"):  # enums
        return value.value
    return value


def _sdp_block(r: Any) -> dict[str, Any] | None:
    if r is None:
        return None
    return {"status": r.status.value, "verified": r.verified, "converged": r.converged,
            "alpha": r.alpha, "mu": r.mu, "c": r.c,
            "N": None if r.N_corr is None else np.asarray(r.N_corr).tolist(),
            "active_points": int(len(r.active)), "iterations": r.iterations}


def _gain(res: CertifyResult) -> dict[str, Any]:
    g, ck = res.gain, res.ckpt
    closed, sdp = g.closed, g.sdp
    rich = None if g.corrected is None else g.corrected.sdp
    trained_ok = g.trained_check is not None and g.trained_check.all_ok and (
        g.trained_vertex_ok is not False)
    search = g.search
    robust = res.ckpt.robust
    rich_block = _sdp_block(rich)
    no_rate = search is not None and not search.feasible  # no rate certifies: no alpha* at all
    if rich_block is not None:
        d_rich = 3 + rich.N_corr.shape[0] * (rich.N_corr.shape[0] + 1) // 2 \
            if rich.N_corr is not None else None
        rich_block["scenario_d"] = d_rich
        # The scenario bound is for the optimum of the sampled program; a metric inside the
        # segment (theta < 1) is not that optimum, so it gets no bound of its own.
        on_sdp = g.corrected.theta is None or g.corrected.theta == 1.0
        rich_block["scenario_eps"] = None if d_rich is None or not on_sdp else scenario_eps(
            res.config.points, d_rich, res.config.confidence, 1)
        cg = g.corrected
        rich_block["alpha_sdp_metric"], rich_block["c_sdp_metric"] = rich.alpha, rich.c
        rich_block["N_sdp_metric"] = rich_block["N"]
        rich_block["alpha"], rich_block["mu"] = cg.alpha, cg.mu
        rich_block["c"] = cg.c
        rich_block["N"] = None if cg.N is None else np.asarray(cg.N).tolist()
        rich_block["theta"] = cg.theta
        rich_block["verified"] = cg.verified
        rich_block["vertex_verified"] = cg.vertex_ok
        rich_block["seconds"] = g.timings.get("metric_correction")
        rich_block["use"] = ("information only: the certified gain, the tube and the simulation "
                             "use the metric c* M")
    gain_ok = robust and not no_rate
    return {
        "applicable": robust,
        "lambda": g.lam, "alpha_star": closed.alpha_star if gain_ok else None,
        "mu_star": closed.mu_star if gain_ok else None,
        "scale_c": closed.c_star if gain_ok else None,
        "status": closed.status.value if robust else "not_applicable",
        "status_hint": closed.status.hint if robust else (
            "plain CCM: no disturbance input, so no L-infinity gain; only Ccm < 0 is checked"),
        "alpha_sdp": None if sdp is None else sdp.alpha,
        "mu_sdp": None if sdp is None else sdp.mu, "scale_c_sdp": None if sdp is None else sdp.c,
        "sdp_status": None if sdp is None else sdp.status.value,
        "sdp_verified": None if sdp is None else sdp.verified,
        "sdp_seconds": g.timings.get("sdp"),
        "sdp_active_points": None if sdp is None else int(len(sdp.active)),
        "closed_form_vs_sdp_rel_diff": g.rel_diff, "methods_agree": g.methods_agree,
        "alpha_trained": ck.alpha, "mu_trained": ck.mu, "lambda_trained": ck.lam,
        "trained_values_certify": bool(trained_ok),
        "subset": "all" if closed.all_ccm_ok else "passing_subset",
        "U0": closed.U0, "A0": closed.A0, "argmax_mu0": closed.argmax_mu0,
        "argmax_alpha0": closed.argmax_alpha0,
        "metric_correction": rich_block,
        "floor": res.gain_floor,
        "search_states": search_states_block(res),
        "lambda_search": {
            "mode": g.lambda_mode,
            "lambda": [] if search is None else search.curve_lam.tolist(),
            "alpha_star": [] if search is None else search.curve_alpha.tolist(),
            "n_evaluated": 1 if search is None else search.n_tried,
            "bracket": None if search is None else list(search.bracket),
            "feasible": None if search is None else search.feasible,
            "search_states": rate_refinement_block(res),
        },
    }


def _points(res: CertifyResult) -> dict[str, Any]:
    ch, pd, g = res.checks, res.points, res.gain
    n = pd.n
    worst = int(torch.argmax(ch.ccm_max_eig))
    chk = g.check
    return {
        "n": n, "seed": res.config.seed,
        "ccm_fraction_ok": float((ch.ccm_max_eig < 0).double().mean()),
        "worst_ccm_eig": float(ch.ccm_max_eig.max()), "worst_ccm_index": worst,
        "r1_fraction_ok": None if chk is None else float(chk.r1_ok[:n].double().mean()),
        "r2_fraction_ok": None if chk is None else float(chk.r2_ok[:n].double().mean()),
        "r1_worst_eig": None if chk is None else float(chk.max_eig_r1[:n].max()),
        "r2_worst_eig": None if chk is None else float(chk.min_eig_r2[:n].min()),
        "metric_bounds": {"fraction_ok": float(ch.metric_ok.double().mean()),
                          "min_eig_W": float(ch.w_min_eig.min()),
                          "max_eig_W": float(ch.w_max_eig.max()),
                          "lower": ch.lower, "upper": ch.upper},
        "c1": {"fraction_ok": float((ch.c1_max_eig < 0).double().mean()),
               "worst_eig": float(ch.c1_max_eig.max())},
        "c2_residual": {"max": float(pd.c2_fro.max()), "mean": float(pd.c2_fro.mean())},
        "c3_residual": {"max": float(pd.c3_fro.max()), "mean": float(pd.c3_fro.mean())},
        "mu0_quantiles": quantiles(g.closed.mu0[:n]) if res.ckpt.robust else None,
        "alpha0_quantiles": quantiles(g.closed.alpha0[:n]),
    }


def _vertices(res: CertifyResult) -> dict[str, Any] | None:
    vw = res.gain.pool.vertex_part(search=False)
    if vw is None:
        return None
    mu = vw.mu0
    return {"n_states": int(vw.max_eig.numel()), "n_vertices": int(vw.signs.shape[0]),
            "ccm_fraction_ok": float((vw.max_eig < 0).double().mean()),
            "worst_ccm_eig": float(vw.max_eig.max()),
            "U0": None if bool(torch.isnan(mu).any()) else float(mu.max())}


def _grid(gr: Any) -> dict[str, Any] | None:
    if gr is None:
        return None
    s = gr.summary()
    return {
        "certified_volume_fraction": s["certified_volume_fraction"],
        "counterexamples": s["counterexamples"],
        "counterexamples_in_domain": s.get("counterexamples_in_domain"),
        "outside_volume_fraction": s["outside_volume_fraction"],
        "outside_violated": s["outside_violated"], "outside_slack": s["outside_slack"],
        "cells": {"certified": s["n_certified"], "uncertified": s["n_uncertified"],
                  "counterexample": s["n_counterexample"], "outside": s["n_outside"],
                  "evaluated": s["n_evaluated"], "budget": s["max_cells"]},
        "undecided_volume_fraction": s["undecided_volume_fraction"],
        "bound": {"tightest": s["bound_min"], "loosest": s["bound_max"]},
        "lipschitz": {"tightest": s["lipschitz_min"], "loosest": s["lipschitz_max"],
                      "global_fallback": s["lipschitz_global"]},
        "box": s["box"], "seconds": s["elapsed_s"], "cells_per_second": s["cells_per_second"],
        "stopped": s["stopped"], "stopped_by": s["stopped_by"],
        "worst_counterexample": s["worst_counterexample"],
        "max_centre_value": s["max_centre_value"], "threshold": s["threshold"],
    }


def _not_applicable(res: CertifyResult, stage: str) -> dict[str, Any] | None:
    """`{"applicable": false, "reason"}` when `stage` does not apply to the plant, else None."""
    reason = getattr(res, "not_applicable", {}).get(stage)
    return None if reason is None else {"applicable": False, "reason": reason}


def _metric_grid(res: CertifyResult) -> dict[str, Any] | None:
    """The metric-bound gridding, or the weight-only global bound when that already suffices."""
    bound = res.metric_global_bound
    if res.metric_grid is None and bound is not None and bound <= 1.0 / res.ckpt.m_low:
        return {"method": "global bound from the weights (tanh saturation)",
                "certified_volume_fraction": 1.0, "counterexamples": 0,
                "global_bound": bound, "threshold": 1.0 / res.ckpt.m_low}
    out = _grid(res.metric_grid)
    if out is not None:
        out["method"] = "gridding"
        out["global_bound"] = bound
    return out


def _worst_points(res: CertifyResult) -> list[dict[str, Any]]:
    eig = res.checks.ccm_max_eig
    idx = torch.argsort(eig, descending=True)[:N_WORST]
    s = res.samples
    return [{"condition": "lambda_max(Ccm)", "value": float(eig[i]), "index": int(i),
             "x": s.x[i].tolist(), "x_star": s.x_star[i].tolist(),
             "u_star": s.u_star[i].tolist(), "w": s.w[i].tolist()} for i in idx]


def certified_gain(res: CertifyResult) -> dict[str, Any] | None:
    """The one gain every verb uses (tube, simulate, report), or None when none is certified:
    a VIOLATED verdict, a plain CCM, or no rate that certifies. `wbar` = max of ||w||_2 over the
    domain's w box (`certify.tube.bound.disturbance_bound`); `radius` = alpha wbar."""
    g = res.gain
    if not res.report.gain_certified or (g.search is not None and not g.search.feasible):
        return None
    values = getattr(res, "certified_values", None)
    alpha, mu, c, lam = values() if callable(values) else (
        float(g.closed.alpha_star), float(g.closed.mu_star), float(g.closed.c_star),
        float(g.lam))
    if not math.isfinite(alpha):
        return None
    wbar = disturbance_bound(res.domain)
    worst = res.report.verdict.value == "CERTIFIED"
    return {"alpha": alpha, "mu": mu, "c": c, "lambda": lam, "metric": "c M", "wbar": wbar,
            "radius": alpha * wbar,
            "basis": "worst case over cells (branch and bound)" if worst else
                     "samples, box vertices and the search for counterexamples"}


def _output(res: CertifyResult) -> dict[str, Any]:
    """The performance output z behind alpha: `{description, l}`."""
    system = res.ckpt.system
    text = getattr(system, "output_description", None)
    return {"description": text if text else f"z = g(x, u), {system.l} outputs", "l": system.l}


def _verdict_section(res: CertifyResult) -> dict[str, Any]:
    rep = res.report
    from certify.verdict import NOT_CLAIMED

    return {"verdict": rep.verdict.value, "verdict_hint": rep.verdict.hint,
            "scope": rep.scope, "claims": [c.to_dict() for c in rep.claims],
            "not_claimed": [{"name": n, "why": why} for n, why in NOT_CLAIMED],
            "violations": [v.to_dict() for v in rep.violations],
            "incomplete": list(rep.incomplete), "warnings": list(rep.warnings),
            "failures": rep.failures, "certified_gain": certified_gain(res)}


def build_certificate(res: CertifyResult, command: str) -> dict[str, Any]:
    """The `certificate.json` dict (schema in docs/certificate.md), without the digests."""
    ck = res.ckpt
    cert = {
        "schema_version": SCHEMA_VERSION, **_verdict_section(res),
        "checkpoint_sha256": ck.sha256,
        "checkpoint": {"path": str(ck.path), "name": Path(str(ck.path)).stem,
                       "system": ck.system.name, "robust": ck.robust,
                       "tangent_scale": getattr(getattr(ck.system, "params", None),
                                                "tangent_scale", None),
                       "provenance": ck.provenance},
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command": command, "gain": _gain(res), "points": _points(res),
        "vertices": _vertices(res), "scenario": res.scenario,
        "c1_grid": _not_applicable(res, "c1_grid") or _grid(res.c1_grid),
        "metric_grid": _not_applicable(res, "metric_grid") or _metric_grid(res),
        "tube": _not_applicable(res, "tube") or res.tube,
        "simulation": _not_applicable(res, "simulation") or res.simulation,
        "falsifier": _not_applicable(res, "falsification") or falsifier_block(res),
        "metric_worst_case": (_not_applicable(res, "metric_worst_case")
                              or metric_worst_case_block(res)),
        "worst_case": _not_applicable(res, "worst_case") or worst_case_block(res),
        "output": _output(res),
        "worst_points": _worst_points(res), "domain": res.domain.to_dict(),
        "domain_units": res.domain.units() if hasattr(res.domain, "units") else None,
        "settings": dataclasses.asdict(res.config), "seed": res.config.seed,
        "executor": {"backend": res.backend},
        "timings": res.timings, "versions": package_versions(),
        "git_commit": res.git_commit if res.git_commit is not None else git_commit(),
    }
    return to_jsonable(cert)


def certificate_arrays(res: CertifyResult) -> dict[str, np.ndarray]:
    """Per-point arrays of `certificate_data.npz` (docs/certificate.md)."""
    n, g, ch = res.points.n, res.gain, res.checks
    f = lambda t: np.asarray(t.detach().cpu(), dtype=np.float64)  # noqa: E731
    out: dict[str, np.ndarray] = {
        "ccm_max_eig": f(ch.ccm_max_eig), "c1_max_eig": f(ch.c1_max_eig),
        "w_min_eig": f(ch.w_min_eig), "w_max_eig": f(ch.w_max_eig),
        "mu0": f(g.closed.mu0[:n]), "alpha0": f(g.closed.alpha0[:n]),
    }
    if g.check is not None:
        out["r1_max_eig"] = f(g.check.max_eig_r1[:n])
        out["r2_min_eig"] = f(g.check.min_eig_r2[:n])
    if g.search is not None:
        out["lambda_grid"] = np.asarray(g.search.curve_lam, dtype=np.float64)
        out["alpha_of_lambda"] = np.asarray(g.search.curve_alpha, dtype=np.float64)
    gr = res.c1_grid
    if gr is not None:
        out["grid_centres"] = f(gr.centres)
        out["grid_half"] = f(gr.half_widths)
        out["grid_status"] = np.asarray(gr.status.cpu(), dtype=np.int64)
        out["grid_names"] = np.asarray(gr.summary()["box"]["names"])
    if res.tube is not None:
        out["tube_t"] = np.asarray(res.tube["curve"]["t"], dtype=np.float64)
        out["tube_bound"] = np.asarray(res.tube["curve"]["bound"], dtype=np.float64)
    if res.simulation_arrays is not None:
        out.update(res.simulation_arrays)
    return out


def write_certificate(res: CertifyResult, out_dir: str | Path, command: str) -> dict[str, Any]:
    """Write `certificate.json` and `certificate_data.npz` into `out_dir` (atomically)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cert = build_certificate(res, command)
    arrays = certificate_arrays(res)
    with atomic_path(out_dir / "certificate_data.npz") as tmp:
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **arrays)
    seal_certificate(cert, out_dir / "certificate_data.npz")
    write_text_atomic(out_dir / "certificate.json", json.dumps(cert, indent=2) + "\n")
    return cert


def seal_certificate(cert: dict[str, Any], data_path: str | Path) -> dict[str, Any]:
    """Add `data_sha256` (of the npz at `data_path`) and then `content_sha256` to `cert`."""
    cert.pop(DIGEST_KEY, None)
    cert["data_sha256"] = file_digest(data_path)
    cert[DIGEST_KEY] = content_digest(cert)
    return cert

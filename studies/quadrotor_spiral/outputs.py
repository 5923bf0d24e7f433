"""What the case study writes: the plain-text table, `sim.npz` (every record of every case,
batch row 0) and `summary.json`, atomically, and optionally the figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rccm_verify.io.atomic import write_text_atomic, write_with_atomic
from studies.quadrotor_spiral.case_study import CaseStudyResult

__all__ = ["format_table", "write_outputs"]


def format_table(result: CaseStudyResult) -> str:
    """Plain-text table of the summaries (one line per case)."""
    head = (f"alpha* = {result.alpha_star:.4g} ({result.alpha_source}), wbar = {result.wbar:.4f}, "
            f"tube radius alpha* wbar = {result.radius:.4f}")
    signal = result.provenance.get("disturbance")
    if signal:
        head += f"; injected max ||w(t_k)|| = {signal['signal_max_norm']:.4f}"
        if signal["inside_w_box"] is False:
            head += " (OUTSIDE the domain's w box: the tube does not apply)"
    cols = (f"{'case':<10} {'max':>8} {'max t>=3':>9} {'max t>=7':>9} {'in tube s':>10} "
            f"{'out dom s':>10}")
    lines = [head, cols, "-" * len(cols)]
    for name, s in result.summaries.items():
        out = "n/a" if s.time_outside_domain_s is None else f"{s.time_outside_domain_s:.2f}"
        after = ["n/a" if v is None else f"{v:.4f}"
                 for v in (s.max_dev_after_3s, s.max_dev_after_7s)]
        lines.append(f"{name:<10} {s.max_dev:>8.4f} {after[0]:>9} {after[1]:>9} "
                     f"{s.time_in_tube_s:>10.2f} {out:>10}")
    return "\n".join(lines)


def _arrays(result: CaseStudyResult) -> dict[str, np.ndarray]:
    """The `sim.npz` content: `t`, tube scalars and per case `<case>_<record>` (batch row 0)."""
    out = {"t": result.t, "alpha_star": np.float64(result.alpha_star),
           "wbar": np.float64(result.wbar), "radius": np.float64(result.radius)}
    if result.bound is not None:
        out["bound"] = result.bound
    for name, run in result.cases.items():
        records = {"x": run.x, "x_star": run.x_star, "u": run.u, "u_star": run.u_star,
                   "w": run.w, "w_star": run.w_star, "z_err": run.z_err,
                   "z_err_norm": run.z_err_norm, "in_domain": run.in_domain,
                   "f_hat": run.f_hat, "f_err": run.f_err}
        for key, value in records.items():
            if value is not None:
                out[f"{name}_{key}"] = value[0].cpu().numpy()
    return out


def write_outputs(
    result: CaseStudyResult, out_dir: str | Path, *, figures: bool = True
) -> list[Path]:
    """Write `sim.npz`, `summary.json` and (optionally) `figures/*.png|svg` atomically."""
    out = Path(out_dir)
    arrays = _arrays(result)

    def save_npz(tmp: Path) -> None:
        with open(tmp, "wb") as handle:  # a handle: np.savez would append ".npz" to a name
            np.savez_compressed(handle, **arrays)

    written = [out / "sim.npz", out / "summary.json"]
    write_with_atomic(written[0], save_npz)
    write_text_atomic(written[1], json.dumps(result.summary_dict(), indent=2) + "\n")
    if figures:
        from studies.quadrotor_spiral.figures import write_figures

        written += write_figures(result, out / "figures")
    return written

"""Benchmark of `certify run`'s hot stages (float64, CPU).

- points per second of steps 3-4: block assembly at sampled points plus the closed-form gain;
- the cutting-plane SDP time at N = 10^5 points;
- the segment search of the corrected metric (`certify.gain.metric_segment`) at N = 10^5 points, from
  c* M to c* (M + 0.1 I) (its cost barely depends on the segment's end);
- gridding cells per second (C1 over the state box, fixed short budget);
- cells per second of the outside-the-domain test (`certify.gridding.outside`) on random cells.

Usage: `python bench/certify_speed.py [CKPT] [--points N] [--threads T]`; the checkpoint defaults to
the shipped `checkpoints/quadrotor_rccm.pt`. The last line is one JSON object
`{"points_per_s": ..., "sdp_s_at_1e5": ..., "segment_s_at_1e5": ..., "cells_per_s": ...,
"outside_cells_per_s": ...}`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from certify.sampling.evaluate import evaluate_points
from certify.gain.closed_form import closed_form_gain
from certify.gain.problem import GainProblem
from certify.gridding.outside import OutsideTest
from certify.gridding.run import box_from_domain, grid_c1
from certify.gain.metric_segment import segment_gain
from certify.gain.sdp import scaling_sdp
from rccm_verify.io.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", nargs="?", default=str(ROOT / "checkpoints" /
                                                            "quadrotor_rccm.pt"))
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--grid-seconds", type=float, default=30.0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ckpt = load_checkpoint(args.checkpoint)
    samples = ckpt.domain.sample(args.points, torch.Generator().manual_seed(1), torch.float64)

    t0 = time.perf_counter()
    pd = evaluate_points(ckpt, samples, ckpt.lam, progress=False)
    problem = GainProblem(pd.Ccm, pd.M, pd.E_w, pd.Ccal, ckpt.lam, pd.Acal)
    gain = closed_form_gain(problem)
    t_points = time.perf_counter() - t0
    print(f"assembly + closed form: {args.points} points in {t_points:.1f} s "
          f"({args.points / t_points:.0f} points/s), alpha* = {gain.alpha_star:.4g}")

    ok = gain.ccm_ok
    t0 = time.perf_counter()
    sdp = scaling_sdp(problem.subset(ok))
    t_sdp = time.perf_counter() - t0
    print(f"cutting-plane SDP on {int(ok.sum())} points: {t_sdp:.1f} s, alpha = {sdp.alpha:.6g} "
          f"({sdp.status.value}, {sdp.iterations} iterations, {len(sdp.active)} active)")

    q = pd.M.shape[-1]
    t0 = time.perf_counter()
    seg = segment_gain(problem.subset(ok), gain.c_star, gain.c_star,
                       0.1 * gain.c_star * torch.eye(q, dtype=torch.float64).numpy())
    t_seg = time.perf_counter() - t0
    print(f"segment search on {int(ok.sum())} points: {t_seg:.1f} s, {seg.evaluations} gain "
          f"evaluations, theta = {seg.theta:.3f}, alpha = {seg.alpha:.6g}")

    grid = grid_c1(ckpt.metric, ckpt.system, ckpt.lam, ckpt.domain,
                   time_budget_s=args.grid_seconds, progress=False)
    print(f"C1 gridding: {grid.n_evaluated} cells in {grid.elapsed_s:.1f} s "
          f"({grid.cells_per_second:.0f} cells/s), certified volume "
          f"{100 * grid.certified_volume_fraction:.2f} %, outside the domain's states "
          f"{100 * grid.outside_volume_fraction:.2f} %")

    box, n_cells = box_from_domain(ckpt.domain), 200_000
    lo, hi = box.tensors()
    gen = torch.Generator().manual_seed(2)
    centres = lo + (hi - lo) * torch.rand(n_cells, 6, generator=gen, dtype=torch.float64)
    half = (hi - lo) / 64 * torch.rand(n_cells, 1, generator=gen, dtype=torch.float64)
    t0 = time.perf_counter()
    test = OutsideTest.from_domain(ckpt.domain)
    outside = test(centres, half)
    t_out = time.perf_counter() - t0
    print(f"outside test: {n_cells} cells in {t_out:.2f} s ({n_cells / t_out:.0f} cells/s, "
          f"{len(test.ref_rotations)} grid rotations), {100 * float(outside.double().mean()):.1f} "
          f"% outside")
    scale = 1e5 / args.points
    print(json.dumps({"points_per_s": args.points / t_points, "sdp_s_at_1e5": t_sdp * scale,
                      "segment_s_at_1e5": t_seg * scale,
                      "cells_per_s": grid.cells_per_second,
                      "outside_cells_per_s": n_cells / t_out}))


if __name__ == "__main__":
    main()

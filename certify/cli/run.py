"""`python -m certify run CKPT [--out DIR] [--force] [--config FILE] [--points N] ...`: certify a
checkpoint and write the report.

Without `--out` the report goes to a new folder `certify-out/<checkpoint stem>-<UTC time>` under
the current directory, so the shipped reports are never overwritten by accident; a folder that
already holds a `certificate.json` is refused unless `--force`. The output folder is created and
probed for writing before any computation. Errors name the flag (or the `--config` file and its
TOML key) that set the bad value.
"""

from __future__ import annotations

import argparse
import datetime
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import torch

from certify.frontier_file import FRONTIER_FILES
from certify.run_config import CertifyConfig, field_problem
from certify.executor import ExecutorSpec, make_executor
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.config import dataclass_from_dict, load_dataclass, load_toml, merge_overrides
from rccm_verify.systems.domain import domain_of_system
from rccm_verify.errors import ConfigError, UserError

__all__ = ["DESCRIPTION", "DEFAULT_OUT_ROOT", "FRONTIER_NAME", "add_arguments", "default_out",
           "WORKERS_ENV", "default_workers", "executor_spec", "main"]

DESCRIPTION = (
    "Certify a checkpoint: draw fresh samples from its domain, check every condition in float64 "
    "(also at the vertices of the input and disturbance boxes), compute the tightest gain "
    "(alpha, mu, c) for a rate lambda by closed form and by SDP, bound the scenario risk, grid "
    "C1 and the metric bound over the state box, compute the tube, and write certificate.json, "
    "certificate.md and certificate.html to the output folder."
)
DEFAULT_OUT_ROOT = Path("certify-out")
_CERTIFICATE = "certificate.json"
FRONTIER_NAME = FRONTIER_FILES["worst_case"]  # the branch and bound's tree of a stopped run
# CertifyConfig field -> the flag that sets it (errors name the flag the user typed).
_FLAGS = {"points": "--points", "seed": "--seed", "vertex_states": "--vertex-states",
          "grid_time_s": "--grid-time", "metric_grid_time_s": "--metric-grid-time",
          "grid_cells": "--grid-cells", "metric_grid_cells": "--metric-grid-cells",
          "max_scenario_eps": "--max-scenario-eps", "lambda_mode": "--lambda",
          "lambda_value": "--lambda", "vertices": "--no-vertices", "sdp": "--no-sdp",
          "grid": "--no-grid", "tube": "--no-tube", "progress": "--no-progress",
          "simulate": "--simulate", "falsify": "--no-falsify",
          "falsify_steps": "--falsify-steps", "falsify_random": "--falsify-starts",
          "falsify_corners": "--falsify-corners", "falsify_rounds": "--falsify-rounds",
          "worst_case": "--no-worst-case", "worst_case_cells": "--worst-case-cells",
          "worst_case_margin": "--worst-case-margin", "worst_case_time_s": "--worst-case-time",
          "worst_case_stall_cells": "--worst-case-stall",
          "metric_worst_case": "--no-metric-worst-case"}
_D = CertifyConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `run` arguments: the checkpoint and the flags that override `CertifyConfig` keys."""
    parser.add_argument("checkpoint", help="checkpoint (.pt) written by synthesis or the importer")
    parser.add_argument("--out", metavar="DIR", help=f"output folder (default: a new folder "
                        f"{DEFAULT_OUT_ROOT}/<checkpoint name>-<UTC time> in the current one)")
    parser.add_argument("--force", action="store_true",
                        help=f"overwrite a folder that already holds a {_CERTIFICATE}")
    parser.add_argument("--config", metavar="FILE",
                        help="TOML file with CertifyConfig keys (flags override it)")
    parser.add_argument("--domain", metavar="FILE",
                        help="TOML domain file (default: the checkpoint's domain)")
    parser.add_argument("--points", type=int, metavar="N",
                        help=f"number of fresh samples (default {_D.points})")
    parser.add_argument("--seed", type=int, metavar="S", help=f"sampling seed (default {_D.seed})")
    parser.add_argument("--lambda", dest="lam", metavar="auto|RATE",
                        help=f"'auto' (search) or a fixed rate (default {_D.lambda_mode})")
    parser.add_argument("--vertex-states", type=int, metavar="N",
                        help=f"states with the vertex-exact check (default {_D.vertex_states})")
    parser.add_argument("--no-vertices", action="store_true", help="skip the vertex check")
    parser.add_argument("--no-sdp", action="store_true", help="skip the SDP cross-checks")
    parser.add_argument("--no-grid", action="store_true", help="skip the C1/metric gridding")
    parser.add_argument("--grid-cells", type=int, metavar="N",
                        help=f"C1 gridding cell budget, which defines the run "
                        f"(default {_D.grid_cells})")
    parser.add_argument("--metric-grid-cells", type=int, metavar="N",
                        help=f"metric-bound gridding cell budget (default {_D.metric_grid_cells})")
    parser.add_argument("--grid-time", type=float, metavar="SECONDS",
                        help=f"wall-time cap of the C1 gridding; it only stops a run early "
                        f"(default {_D.grid_time_s:g})")
    parser.add_argument("--metric-grid-time", type=float, metavar="SECONDS",
                        help=f"wall-time cap of the metric-bound gridding "
                        f"(default {_D.metric_grid_time_s:g})")
    parser.add_argument("--max-scenario-eps", type=float, metavar="EPS",
                        help="largest scenario eps, in (0, 1), that still certifies; above it "
                        f"the verdict is INCOMPLETE (default {_D.max_scenario_eps:g})")
    parser.add_argument("--no-falsify", action="store_true",
                        help="skip the search for counterexamples (the verdict is then "
                        "INCOMPLETE)")
    parser.add_argument("--falsify-steps", type=int, metavar="N",
                        help=f"ascent steps per falsifier start (default {_D.falsify_steps})")
    parser.add_argument("--falsify-starts", type=int, metavar="N",
                        help=f"uniform random falsifier starts (default {_D.falsify_random}; "
                        f"also {_D.falsify_corners} box corners, every face centre and the "
                        f"{_D.falsify_worst} worst samples)")
    parser.add_argument("--falsify-corners", type=int, metavar="N",
                        help=f"random box corners as falsifier starts (default "
                        f"{_D.falsify_corners})")
    parser.add_argument("--falsify-rounds", type=int, metavar="N",
                        help=f"times the rate (on the design sample) and the gain are "
                        f"chosen again with the search's counterexample states added to their "
                        f"points and searched again (default {_D.falsify_rounds}; 0: the "
                        f"samples alone)")
    parser.add_argument("--no-metric-worst-case", action="store_true",
                        help="skip the metric's upper bound over cells (plants with cell "
                        "enclosures): the bound then rests on the points, and CERTIFIED is "
                        "out of reach")
    parser.add_argument("--no-worst-case", action="store_true",
                        help="skip the branch and bound over the domain (the verdict then "
                        "stops at CERTIFIED_ON_SAMPLES)")
    parser.add_argument("--worst-case-cells", type=int, metavar="N",
                        help=f"cell budget of the branch and bound (default "
                        f"{_D.worst_case_cells})")
    parser.add_argument("--worst-case-margin", type=float, metavar="F",
                        help=f"the branch and bound proves (mu*, alpha*) x (1 + F) (default "
                        f"{_D.worst_case_margin:g}; at F = 0 the tight optimum rarely "
                        "completes)")
    parser.add_argument("--worst-case-stall", type=int, metavar="N",
                        help=f"stop the branch and bound as stalled when N cells have certified "
                        f"none for any condition (default {_D.worst_case_stall_cells}; 0: never)")
    parser.add_argument("--worst-case-time", type=float, metavar="S",
                        help=f"wall-time cap of the branch and bound, seconds (default "
                        f"{_D.worst_case_time_s:g}; recorded as stopped by time)")
    parser.add_argument("--resume", action="store_true",
                        help="go on from the frontier files "
                        f"({', '.join(FRONTIER_FILES.values())}) that a gridding or branch and bound stopped short (time cap, Ctrl-C, a "
                        "lost worker) left in --out (needs --out; the same settings give the "
                        "result of a run never stopped; the certificate there is replaced)")
    parser.add_argument("--no-tube", action="store_true", help="skip the geodesic tube")
    parser.add_argument("--simulate", action="store_true",
                        help="add the case study registered for the plant (the quadrotor: the "
                        "four-case spiral simulation; the planar quadrotor: its tracking manoeuvre)")
    parser.add_argument("--ccm", metavar="CKPT",
                        help="CCM checkpoint for the simulation's CCM case")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="run the parallel stages (points, falsifier, gridding, branch and "
                        "bound) in N local processes (default: one per core, or "
                        f"${WORKERS_ENV}; 1: in this process), or N Dask workers with --dask "
                        "local (default 2); the result is the same for every N and backend")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--dask", choices=("local",),
                       help="run the parallel stages on a Dask LocalCluster bound to 127.0.0.1")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                       help="run the parallel stages on an existing Dask cluster")


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    over: dict[str, Any] = {"points": args.points, "seed": args.seed,
                            "vertex_states": args.vertex_states, "grid_time_s": args.grid_time,
                            "metric_grid_time_s": args.metric_grid_time,
                            "grid_cells": args.grid_cells,
                            "metric_grid_cells": args.metric_grid_cells,
                            "max_scenario_eps": args.max_scenario_eps,
                            "falsify_steps": args.falsify_steps,
                            "falsify_random": args.falsify_starts,
                            "falsify_corners": args.falsify_corners,
                            "falsify_rounds": args.falsify_rounds,
                            "worst_case_cells": args.worst_case_cells,
                            "worst_case_margin": args.worst_case_margin,
                            "worst_case_time_s": args.worst_case_time,
                            "worst_case_stall_cells": args.worst_case_stall}
    if args.lam is not None:
        if args.lam == "auto":
            over["lambda_mode"] = "auto"
        else:
            try:
                over["lambda_value"], over["lambda_mode"] = float(args.lam), "fixed"
            except ValueError:
                raise ConfigError(f"--lambda: expected 'auto' or a number, "
                                  f"got {args.lam!r}") from None
            if not over["lambda_value"] > 0:
                raise ConfigError(f"--lambda: a fixed rate must be positive, got {args.lam}")
    for flag, key in (("no_vertices", "vertices"), ("no_sdp", "sdp"), ("no_grid", "grid"),
                      ("no_tube", "tube"), ("no_progress", "progress"),
                      ("no_falsify", "falsify"), ("no_worst_case", "worst_case"),
                      ("no_metric_worst_case", "metric_worst_case")):
        if getattr(args, flag):
            over[key] = False
    if args.simulate:
        over["simulate"] = True
    return {k: v for k, v in over.items() if v is not None}


def _strip_class(exc: ConfigError) -> str:
    text = str(exc)
    prefix = f"{CertifyConfig.__name__}: "
    return text[len(prefix):] if text.startswith(prefix) else text


def _config(args: argparse.Namespace) -> CertifyConfig:
    """Defaults < `--config` file < flags; an error names the flag or file key that set it."""
    over = _overrides(args)
    for key, value in over.items():
        problem = field_problem(key, value)
        if problem is not None:
            raise ConfigError(f"{_FLAGS[key]}: {problem}")
    if args.config is None:
        return load_dataclass(CertifyConfig, None, over)
    data = load_toml(args.config)  # its errors name the file
    try:  # the file's own keys, without those the flags replace
        dataclass_from_dict(CertifyConfig, {k: v for k, v in data.items() if k not in over})
        return dataclass_from_dict(CertifyConfig, merge_overrides(data, over))
    except ConfigError as exc:
        raise ConfigError(f"{args.config}: {_strip_class(exc)}") from None


def _domain(path: str, system: Any) -> Any:
    """The `--domain` TOML file as the domain type of `system` (the checkpoint's); a file with
    `kind = "..."` for another system's domain type is refused naming both."""
    data = load_toml(path)  # its errors name the file
    try:
        return domain_of_system(data, system, where="")
    except ConfigError as exc:
        raise ConfigError(f"--domain {path}: {exc}") from None


def default_out(checkpoint: str, now: datetime.datetime | None = None) -> Path:
    """`certify-out/<checkpoint stem>-<UTC time, e.g. 20260101T120000Z>`."""
    now = now or datetime.datetime.now(datetime.timezone.utc)
    return DEFAULT_OUT_ROOT / f"{Path(checkpoint).stem}-{now.strftime('%Y%m%dT%H%M%SZ')}"


def _prepare_out(out: Path, force: bool) -> bool:
    """Create `out` and probe it for writing; True if this call created it."""
    if (out / _CERTIFICATE).exists() and not force:
        raise UserError(f"--out {out}: the folder already holds a {_CERTIFICATE}; pass --force "
                        "to overwrite it or choose another --out")
    existed = out.is_dir()
    probe = out / f".write-probe-{os.getpid()}"
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"--out {out}: cannot create or write the folder "
                        f"({exc.strerror or exc})") from None
    return not existed


WORKERS_ENV = "RCCM_VERIFY_WORKERS"  # the default worker count, when set (the tests set 1)


def default_workers() -> int:
    """Workers when `--workers` is not given: `$RCCM_VERIFY_WORKERS` if set, else the cores this
    process may run on."""
    text = os.environ.get(WORKERS_ENV)
    if text is None:
        return max(len(os.sched_getaffinity(0)), 1) if hasattr(os, "sched_getaffinity") \
            else max(os.cpu_count() or 1, 1)
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(f"{WORKERS_ENV}: expected a positive integer, got {text!r}")
    return value


def executor_spec(args: argparse.Namespace) -> ExecutorSpec:
    """Where the parallel stages run: `--workers N` local processes (default: every core, see
    `default_workers`; one means this process), `--dask local`, or `--scheduler ADDR`. Every
    backend gives the same result."""
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers: expected a positive integer, got {args.workers}")
    if args.scheduler is not None:
        return ExecutorSpec("dask", scheduler=args.scheduler)
    if args.dask == "local":
        return ExecutorSpec("dask-local", workers=args.workers or 2)
    workers = args.workers if args.workers is not None else default_workers()
    if workers > 1:
        return ExecutorSpec("processes", workers=workers)
    return ExecutorSpec()


def _check_frontiers(out: Path, config: CertifyConfig) -> None:
    """`--resume`: the frontier files in `out` of the stages this run has on, each read and
    checked (its digest and kind) before any work; `UserError` when there is none."""
    from certify.frontier_file import read_arrays
    from certify.gridding.frontier import FORMAT as GRID_FORMAT
    from certify.worst_case.frontier import read_frontier

    stages = (["c1_grid", "metric_grid"] if config.grid else []) + \
        (["worst_case"] if config.worst_case else [])
    present = [s for s in stages if (out / FRONTIER_FILES[s]).is_file()]
    if not present:
        names = ", ".join(FRONTIER_FILES[s] for s in stages) or "none: no resumable stage is on"
        raise UserError(f"--resume: {out} holds no frontier file of this run's stages ({names}) "
                        "(nothing to resume)")
    for stage in present:
        path = out / FRONTIER_FILES[stage]
        if stage == "worst_case":
            read_frontier(path)
        else:
            read_arrays(path, GRID_FORMAT)


def main(args: argparse.Namespace) -> int:
    """Certify `args.checkpoint`, write the certificate and its report, print the summary.

    Returns the verdict's exit code (0 certified on samples, 1 violated, 3 incomplete)."""
    from certify.report.certificate import write_certificate
    from certify.pipeline import certify_checkpoint

    config = _config(args)
    if args.resume and not args.out:
        raise UserError("--resume needs --out: the folder of the run to go on with")
    ckpt = load_checkpoint(args.checkpoint, dtype=torch.float64)
    domain = _domain(args.domain, ckpt.system) if args.domain else None
    out = Path(args.out) if args.out else default_out(args.checkpoint)
    if args.resume:
        _check_frontiers(out, config)  # a missing or damaged file is refused before any work
    created = _prepare_out(out, args.force or args.resume)
    command = " ".join(shlex.quote(a) for a in ["python", "-m", "certify", *sys.argv[1:]])
    spec = executor_spec(args)
    t0 = time.perf_counter()
    try:
        with make_executor(spec) as executor:
            result = certify_checkpoint(ckpt, config, domain, ccm_path=args.ccm,
                                        executor=executor, frontier_dir=out,
                                        resume=args.resume)
    except BaseException:
        if created and not any(out.iterdir()):
            out.rmdir()  # leave no empty folder behind a failed or interrupted run
        raise
    cert = write_certificate(result, out, command)
    from certify.report.render import render_report
    from certify.report.summary import format_summary

    render_report(out)
    print(format_summary(cert))
    print(f"report: {out / 'certificate.html'} (and certificate.md, certificate.json); "
          f"{time.perf_counter() - t0:.0f} s")
    return result.verdict.exit_code

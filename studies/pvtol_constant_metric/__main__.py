"""`python -m studies.pvtol_constant_metric --lam 0.25 --scales 0.01,0.2,0.5,0.75,1
--phi-points 13 --out FILE.json`: the constant-metric study, written atomically as JSON, with
one line per scale on stdout. Bad input: one line `error: ...`, exit status 2."""

from __future__ import annotations

import argparse
import json
import sys

from rccm_verify.cli_help import (
    INTERNAL_ERROR_EXIT, internal_error_line, os_error_line, wants_traceback)
from rccm_verify.errors import UserError
from rccm_verify.io.atomic import write_text_atomic
from studies.pvtol_constant_metric.run import run_study, study_json
from studies.pvtol_constant_metric.study import StudyConfig

_DEFAULT = StudyConfig()


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse prints usage too)
        raise UserError(message)


def _scales(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"scales must be comma-separated numbers, got {text!r}")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m studies.pvtol_constant_metric",
                description="A constant metric with a linear gain on the pvtol domain.")
    p.add_argument("--lam", type=float, default=_DEFAULT.lam, help="rate (our 2 lam M convention)")
    p.add_argument("--scales", type=_scales, default=_DEFAULT.scales,
                   help="comma-separated scales r in [0, 1] of the state box about hover")
    p.add_argument("--phi-points", type=int, default=_DEFAULT.phi_points,
                   help="angles of the design grid")
    p.add_argument("--check-factor", type=int, default=_DEFAULT.check_factor,
                   help="the check grid has this many times the angles")
    p.add_argument("--bisection-tol", type=float, default=_DEFAULT.bisection_tol,
                   help="width of the threshold's bracket in r")
    p.add_argument("--max-condition", type=float, default=_DEFAULT.max_condition,
                   help="bound on the metric's condition number")
    p.add_argument("--out", required=True, help="JSON file to write")
    return p


def main(argv: list[str] | None = None) -> int:
    """Parse, run, write; 0 on success, 2 on bad input or an unwritable file, 4 on a defect
    (one line; `RCCM_VERIFY_TRACEBACK=1` shows the traceback)."""
    try:
        args = _parser().parse_args(argv)
        config = StudyConfig(args.lam, args.scales, args.phi_points, args.check_factor,
                             args.bisection_tol, args.max_condition)
        result = run_study(config)
        write_text_atomic(args.out, json.dumps(study_json(result), indent=2) + "\n")
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(os_error_line(exc), file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - a defect: one line, its own exit code
        if wants_traceback():
            raise
        print(internal_error_line(exc), file=sys.stderr)
        return INTERNAL_ERROR_EXIT
    for res in result.scales:
        alpha = f"{res.solution.alpha:.4g}" if res.outcome == "feasible" else "-"
        print(f"r = {res.scale:g}: {res.outcome}, alpha {alpha}")
    if result.threshold is not None:
        t = result.threshold
        band = "none" if t.undecided is None else "%.4g to %.4g" % t.undecided
        proved = "none" if t.proved_scale is None else f"{t.proved_scale:.4g}"
        print(f"threshold: feasible at {t.feasible_scale:.4g}, undecided {band}, "
              f"proved infeasible from {proved}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

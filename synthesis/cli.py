"""Command line: `python -m synthesis train --config FILE --out DIR [--seed S] [--epochs E]
[--device cpu|cuda] [--resume] [--no-progress]`.

Only parses arguments and calls `synthesis.train.train`. Precedence: command line > config file >
defaults; with `--resume` the run's own `config.json` is used (or `--config`, which must match
it except for `--epochs` and `--device`). A `UserError` or an `OSError` prints `error: <message>`
on one line and exits 2; Ctrl-C saves a resumable state and exits 130; any other exception is a
defect: one line and exit 4 (`RCCM_VERIFY_TRACEBACK=1` shows the traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rccm_verify.cli_help import (
    INTERNAL_ERROR_EXIT, HelpFormatter, internal_error_line, os_error_line, package_version,
    wants_traceback)
from rccm_verify.errors import ConfigError, UserError

__all__ = ["build_parser", "main"]

_DESCRIPTION = (
    "Train a neural robust control contraction metric (RCCM) or plain CCM and its controller "
    "for the quadrotor on SO(3), with exact-eigenvalue hinge losses, into a run folder that "
    "holds the resolved config, the metrics of every epoch, the best and the last model, and a "
    "resumable state."
)
_TRAIN_DESCRIPTION = (
    "Train one model into --out. Settings come from the command line, then the --config file, "
    "then the defaults; with --resume the run continues where it stopped, from the folder's "
    "own config.json."
)
_EXITS = """exit codes:
  0    done
  2    bad input (unreadable config, unknown key, bad value, a run already in --out, an
       unwritable --out)
  4    internal error (a defect of the software: one line; RCCM_VERIFY_TRACEBACK=1 shows it)
  130  interrupted (Ctrl-C; a resumable state is saved)"""


def build_parser() -> argparse.ArgumentParser:
    """The `python -m synthesis` parser with its one subcommand, `train`."""
    from synthesis.config import TrainConfig

    d = TrainConfig()
    parser = argparse.ArgumentParser(prog="python -m synthesis", description=_DESCRIPTION,
                                     epilog=_EXITS, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser("train", help="train a model into a run folder", epilog=_EXITS,
                        description=_TRAIN_DESCRIPTION, formatter_class=HelpFormatter)
    tr.add_argument("--config", type=Path, metavar="FILE",
                    help="TOML config (default: the run's config.json with --resume)")
    tr.add_argument("--out", type=Path, required=True, metavar="DIR",
                    help="run folder, e.g. runs/NAME; the best model is saved as DIR/NAME.pt")
    tr.add_argument("--seed", type=int, metavar="S",
                    help=f"override the config's seed (default {d.seed})")
    tr.add_argument("--epochs", type=int, metavar="E", help="override optim.epochs, which may "
                    f"grow on --resume (default {d.optim.epochs})")
    tr.add_argument("--device", choices=("cpu", "cuda"),
                    help=f"override runtime.device (default {d.runtime.device})")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar or epoch lines")
    return parser


def _load_config(args: argparse.Namespace):
    from synthesis.config import TrainConfig, load_train_config
    from rccm_verify.config import merge_overrides

    overrides = {"seed": args.seed, "optim.epochs": args.epochs, "runtime.device": args.device}
    if args.config is not None:
        return load_train_config(args.config, overrides)
    if not args.resume:
        raise ConfigError("--config is required (except with --resume)")
    saved = args.out / "config.json"
    try:
        data = json.loads(saved.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"nothing to resume: {saved} not found") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read {saved}: {exc}") from None
    return TrainConfig.from_dict(merge_overrides(data, overrides))


def main(argv: list[str] | None = None) -> int:
    """Train one model (`argv` default: `sys.argv[1:]`) and return the exit code.

    0 when done; a `UserError` or an `OSError` prints one `error: ...` line and returns 2;
    Ctrl-C returns 130 (a resumable state is saved by the training loop); any other exception
    prints one line and returns `INTERNAL_ERROR_EXIT`."""
    args = build_parser().parse_args(argv)
    try:
        cfg = _load_config(args)
        from synthesis.train import train

        result = train(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an unwritable run folder, a full disk, ...
        print(os_error_line(exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = ""
        if (args.out / "state.pt").is_file():
            hint = f"; state saved, continue with --out {args.out} --resume"
        print(f"interrupted{hint}", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a defect: one line, its own exit code
        if wants_traceback():
            raise
        print(internal_error_line(exc), file=sys.stderr)
        return INTERNAL_ERROR_EXIT
    print(f"done: best epoch {result.best_epoch} -> {result.paths.best} "
          f"({result.elapsed_s:.1f} s)")
    return 0

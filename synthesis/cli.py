"""Command line: `python -m synthesis train --config FILE --out DIR [--seed S] [--epochs E]
[--device cpu|cuda] [--resume] [--no-progress]`.

Only parses arguments and calls `synthesis.train.train`. Precedence: command line > config file >
defaults; with `--resume` the run's own `config.json` is used (or `--config`, which must match
it except for `--epochs` and `--device`). A `UserError` prints `error: <message>` on one line
and exits 2; Ctrl-C saves a resumable state and exits 130.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rccm_verify.errors import ConfigError, UserError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m synthesis",
                                     description="Train neural RCCMs / CCMs and their controllers.")
    sub = parser.add_subparsers(dest="command", required=True)
    tr = sub.add_parser("train", help="train a model into a run folder")
    tr.add_argument("--config", type=Path, help="TOML config (default: the run's config with --resume)")
    tr.add_argument("--out", type=Path, required=True, help="run folder, e.g. runs/NAME")
    tr.add_argument("--seed", type=int, help="override the config's seed")
    tr.add_argument("--epochs", type=int, help="override optim.epochs (may grow on --resume)")
    tr.add_argument("--device", choices=("cpu", "cuda"), help="override runtime.device")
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
    args = build_parser().parse_args(argv)
    try:
        cfg = _load_config(args)
        from synthesis.train import train

        result = train(cfg, args.out, resume=args.resume, progress=not args.no_progress)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = ""
        if (args.out / "state.pt").is_file():
            hint = f"; state saved, continue with --out {args.out} --resume"
        print(f"interrupted{hint}", file=sys.stderr)
        return 130
    print(f"done: best epoch {result.best_epoch} -> {result.paths.best} "
          f"({result.elapsed_s:.1f} s)")
    return 0

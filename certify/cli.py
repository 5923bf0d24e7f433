"""Command-line front end of `certify`: parses arguments and dispatches to one module per command.

Each command module `certify.cli_<name>` defines `add_arguments(parser)` and `main(args) -> int`.
User errors (`rccm_verify.errors.UserError`) print one line and exit 2; Ctrl-C exits 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rccm_verify.errors import UserError

__all__ = ["main"]

_COMMANDS = {
    "run": ("cli_run", "certify a checkpoint: gain, scenario bound, gridding, tube, report"),
    "points": ("cli_points", "evaluate the conditions at user-given points"),
    "tube": ("cli_tube", "geodesic energy and tracking tube for one initial condition"),
    "simulate": ("cli_simulate", "closed-loop simulation of the case study"),
    "import-reference": ("cli_import", "convert a checkpoint of the public reference code"),
    "report": ("cli_report", "re-render the Markdown/HTML report from DIR/certificate.json"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m certify", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in _COMMANDS.items():
        command = sub.add_parser(name, help=help_text, description=help_text)
        module = importlib.import_module(f"certify.{module_name}")
        module.add_arguments(command)
        command.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return int(args._module.main(args))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unwritable output folder, full disk, ...
        target = f" {exc.filename}" if exc.filename else ""
        print(f"error: cannot write or read{target}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130

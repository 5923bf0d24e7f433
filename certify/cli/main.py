"""Command-line front end of `certify`: parses arguments and dispatches to one module per command.

Each command module `certify.cli_<name>` defines `add_arguments(parser)` and `main(args) -> int`,
and may define `DESCRIPTION` (the paragraph its `--help` shows; default: its one-line help).
User errors (`rccm_verify.errors.UserError`) print one line and exit 2; Ctrl-C exits 130; any
other exception is a defect of the software: one line and exit 4 (`INTERNAL_ERROR_EXIT`), never
1, which `run` reserves for VIOLATED; `RCCM_VERIFY_TRACEBACK=1` in the environment re-raises it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from rccm_verify.cli_help import (
    INTERNAL_ERROR_EXIT, TRACEBACK_ENV, HelpFormatter, internal_error_line, os_error_line,
    package_version, wants_traceback)
from certify.plugins import commands as plugin_commands
from rccm_verify.errors import UserError

__all__ = ["main", "INTERNAL_ERROR_EXIT", "TRACEBACK_ENV"]

_COMMANDS = {
    "run": ("run", "certify a checkpoint: gain, scenario bound, gridding, tube, report"),
    "points": ("points", "evaluate the conditions at user-given points"),
    "tube": ("tube", "geodesic energy and tracking tube for one initial condition"),
    "import": ("import_checkpoint", "convert a checkpoint of another format (see --help)"),
    "import-reference": ("import_reference", "convert a checkpoint of the public reference code"),
    "report": ("report", "re-render the Markdown/HTML report from DIR/certificate.json"),
    "verify": ("verify", "check a certificate against its checkpoint, recomputing points"),
}


_DESCRIPTION = (
    "Certify a trained neural robust control contraction metric (RCCM) or plain CCM checkpoint "
    "of the quadrotor on SO(3): sample its domain, check every condition in float64, compute "
    "the certified L-infinity gain, grid the conditions over the state box and write an HTML, "
    "Markdown and JSON report. The other commands evaluate given points, compute one tracking "
    "tube, convert checkpoints of other formats and re-render a report. Case studies add "
    "their own commands (the quadrotor spiral study: simulate)."
)
# `run` exits with the verdict; `verify` with agreement; the verbs that read a certificate
# refuse (1) one that fails its checks or is VIOLATED.
_JUDGING = ("run",)
_VERDICT_EXITS = """exit codes:
  0    CERTIFIED (worst case over every cell) or CERTIFIED_ON_SAMPLES
  1    VIOLATED (a counterexample to a claim was found)
  2    bad input (unreadable or corrupt file, wrong shapes, bad flags)
  3    INCOMPLETE (no counterexample, but a check was skipped or ran below default strength)
  4    internal error (a defect of the software: one line; RCCM_VERIFY_TRACEBACK=1 shows it)
  130  interrupted (Ctrl-C)"""
_VERIFY_EXITS = """exit codes:
  0    the certificate agrees with itself and its checkpoint (whatever its verdict)
  1    it does not: the first disagreement is printed
  2    bad input (unreadable or corrupt file, bad flags)
  4    internal error (a defect of the software: one line; RCCM_VERIFY_TRACEBACK=1 shows it)
  130  interrupted (Ctrl-C)"""
_READER_EXITS = """exit codes:
  0    done
  1    refused: the certificate fails its digests or consistency, names another checkpoint,
       or is VIOLATED
  2    bad input (unreadable or corrupt file, wrong shapes, bad flags)
  4    internal error (a defect of the software: one line; RCCM_VERIFY_TRACEBACK=1 shows it)
  130  interrupted (Ctrl-C)"""
_READERS = ("report", "tube", "points", "simulate")
_PLAIN_EXITS = """exit codes:
  0    done
  2    bad input (unreadable or corrupt file, wrong shapes, bad flags)
  4    internal error (a defect of the software: one line; RCCM_VERIFY_TRACEBACK=1 shows it)
  130  interrupted (Ctrl-C)"""


def _epilog(name: str) -> str:
    """The exit codes of command `name`."""
    if name in _JUDGING:
        return _VERDICT_EXITS
    if name == "verify":
        return _VERIFY_EXITS
    return _READER_EXITS if name in _READERS else _PLAIN_EXITS


def build_parser() -> argparse.ArgumentParser:
    """The `python -m certify` parser: one subcommand per entry of the command table, each with
    its module's arguments and exit-code epilog; the chosen module is stored as `args._module`."""
    judging = ", ".join(name for name in _JUDGING if name in _COMMANDS)
    epilog = (_VERDICT_EXITS.replace("exit codes:", f"exit codes of {judging}:")
              + "\nverify exits 0 when the certificate agrees with its checkpoint, 1 when not; "
              "the other commands exit 0 when done, 1 when they refuse a certificate, 2 on bad "
              "input, 130 when interrupted")
    parser = argparse.ArgumentParser(prog="python -m certify", description=_DESCRIPTION,
                                     epilog=epilog, formatter_class=HelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {name: (importlib.import_module(f"certify.cli.{module_name}"), help_text)
               for name, (module_name, help_text) in _COMMANDS.items()}
    for name, module in plugin_commands().items():
        if name not in modules:
            modules[name] = (module, getattr(module, "HELP", name))
    for name, (module, help_text) in modules.items():
        command = sub.add_parser(
            name, help=help_text, description=getattr(module, "DESCRIPTION", help_text),
            epilog=_epilog(name),
            formatter_class=HelpFormatter)
        module.add_arguments(command)
        command.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one `certify` command (`argv` default: `sys.argv[1:]`) and return its exit code.

    A `UserError` or an `OSError` prints one `error: ...` line and returns 2; Ctrl-C returns 130;
    any other exception prints one line and returns `INTERNAL_ERROR_EXIT`."""
    try:
        args = build_parser().parse_args(argv)
        return int(args._module.main(args))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # unwritable output folder, full disk, ...
        print(os_error_line(exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - a defect: one line, its own exit code
        if wants_traceback():
            raise
        print(internal_error_line(exc), file=sys.stderr)
        return INTERNAL_ERROR_EXIT

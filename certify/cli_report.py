"""`python -m certify report DIR`: re-render `DIR/certificate.md`, `DIR/certificate.html` and
`DIR/figures/*.png` from `DIR/certificate.json` and `DIR/certificate_data.npz` (written by
`certify run`), e.g. after a template change; the certificate itself is not recomputed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from certify.report import render_report
from rccm_verify.errors import InputError

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", help="output folder of `certify run` (holds certificate.json)")


def main(args: argparse.Namespace) -> int:
    out_dir = Path(args.directory)
    if not out_dir.is_dir():
        raise InputError(f"{out_dir} is not a directory")
    paths = render_report(out_dir)
    print(f"{paths.verdict.value}: wrote {paths.markdown}, {paths.html} and "
          f"{len(paths.figures)} figures")
    for name, note in paths.notes.items():
        print(f"  figure {name} not drawn: {note}")
    return 0

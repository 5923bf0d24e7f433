"""`python -m certify report DIR`: re-render `DIR/certificate.md`, `DIR/certificate.html` and
`DIR/figures/*.png` from `DIR/certificate.json` and `DIR/certificate_data.npz` (written by
`certify run`), e.g. after a template change; the certificate itself is not recomputed.

A certificate that fails its schema, its digests or its internal consistency
(`certify.verification.verify.integrity_problem`) is refused with one line and exit 1: a report is never
drawn from numbers that do not follow from each other. The recomputation from the checkpoint is
`certify verify`'s.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from certify.report.render import load_certificate, render_report
from certify.verification.verify import integrity_problem, read_certificate
from rccm_verify.errors import InputError

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `report` argument: the output folder of `certify run`."""
    parser.add_argument("directory", help="output folder of `certify run` (holds certificate.json)")


def main(args: argparse.Namespace) -> int:
    """Re-render the report of `args.directory` from its certificate files; return 0, or 1 when the
    certificate fails its integrity check. Raises `InputError` when the folder does not exist."""
    out_dir = Path(args.directory)
    if not out_dir.is_dir():
        raise InputError(f"{out_dir} is not a directory")
    load_certificate(out_dir)  # the report's own reading errors first (bad JSON, version)
    failed = integrity_problem(read_certificate(out_dir))
    if failed is not None:
        print(f"error: {out_dir / 'certificate.json'} refused ({failed[0]}): {failed[1]}",
              file=sys.stderr)
        return 1
    paths = render_report(out_dir)
    print(f"{paths.verdict.value}: wrote {paths.markdown}, {paths.html} and "
          f"{len(paths.figures)} figures")
    for name, note in paths.notes.items():
        print(f"  figure {name} not drawn: {note}")
    return 0

"""`python -m certify import-reference FILE --out CKPT.pt [--kind rccm|ccm]`: the importer of
the public reference implementation's files (formats `cdc2026-rccm` and `cdc2026-ccm` of
`certify import`) with the kind read from the file when `--kind` is not given.

A `--kind rccm` for a plain CCM file is refused, a `--kind ccm` for a robust file only warned
about (the importer, registered through `certify.plugins`, decides).
"""

from __future__ import annotations

import argparse
import sys

from certify.plugins import importer_for

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `import-reference` arguments: `file`, `--out` and `--kind`."""
    parser.add_argument("file", help="checkpoint of the public reference implementation")
    parser.add_argument("--out", required=True, help="where to write our checkpoint (.pt)")
    parser.add_argument("--kind", choices=("rccm", "ccm"),
                        help="robust model (rccm) or plain CCM baseline (ccm); default: read "
                        "from the file (alpha and mu trained, per its optimizer state, or not)")


def main(args: argparse.Namespace) -> int:
    """Convert the reference checkpoint `args.file` into our format at `args.out`; return 0."""
    fmt = "cdc2026-ccm" if args.kind == "ccm" else "cdc2026-rccm"
    importer = importer_for(fmt)
    prov = importer.run_inferring(args.file, args.out) if args.kind is None else \
        importer.run(args.file, args.out)
    inferred = prov["kind_inferred"]
    if args.kind is not None and inferred not in (None, args.kind):
        print(f"warning: {args.file} is a robust model (its alpha and mu were trained); "
              f"imported as a plain CCM as --kind {args.kind} asks", file=sys.stderr)
    how = "from --kind" if args.kind is not None else "read from the file"
    print(f"wrote {args.out} ({prov['kind']}, {how}; epoch {prov['epoch']}, "
          f"source sha256 {prov['source_sha256'][:12]}...)")
    return 0

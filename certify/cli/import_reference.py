"""`python -m certify import-reference FILE --out CKPT.pt [--kind rccm|ccm]`.

Without `--kind` the kind is read from the file (`certify.reference_import.infer_kind`); a
`--kind rccm` for a plain CCM file is refused, a `--kind ccm` for a robust file only warned about.
"""

from __future__ import annotations

import argparse
import sys

from certify.reference_import import import_reference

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
    prov = import_reference(args.file, args.out, kind=args.kind)
    inferred = prov["kind_inferred"]
    if args.kind is not None and inferred not in (None, args.kind):
        print(f"warning: {args.file} is a robust model (its alpha and mu were trained); "
              f"imported as a plain CCM as --kind {args.kind} asks", file=sys.stderr)
    how = "from --kind" if args.kind is not None else "read from the file"
    print(f"wrote {args.out} ({prov['kind']}, {how}; epoch {prov['epoch']}, "
          f"source sha256 {prov['source_sha256'][:12]}...)")
    return 0

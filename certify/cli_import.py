"""`python -m certify import-reference FILE --out CKPT.pt [--kind rccm|ccm]`."""

from __future__ import annotations

import argparse

from certify.reference_import import import_reference

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `import-reference` arguments: `file`, `--out` and `--kind`."""
    parser.add_argument("file", help="checkpoint of the public reference implementation")
    parser.add_argument("--out", required=True, help="where to write our checkpoint (.pt)")
    parser.add_argument("--kind", choices=("rccm", "ccm"), default="rccm",
                        help="robust model (rccm, default) or plain CCM baseline (ccm)")


def main(args: argparse.Namespace) -> int:
    """Convert the reference checkpoint `args.file` into our format at `args.out`; return 0."""
    prov = import_reference(args.file, args.out, kind=args.kind)
    print(f"wrote {args.out} ({args.kind}, epoch {prov['epoch']}, "
          f"source sha256 {prov['source_sha256'][:12]}...)")
    return 0

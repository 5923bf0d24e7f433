"""`python -m certify import FORMAT FILE --out CKPT.pt [--output NAME]`: convert a checkpoint of
another format into ours with the importer registered for FORMAT (`certify.plugins`, group
`rccm_verify.importers`). `--output` picks one of the file's outputs where it has several.
"""

from __future__ import annotations

import argparse

from certify.plugins import importer_for, importer_formats

__all__ = ["add_arguments", "main"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `import` arguments: `format`, `file`, `--out` and `--output`."""
    formats = ", ".join(importer_formats()) or "none registered"
    parser.add_argument("format", help=f"the file's format ({formats})")
    parser.add_argument("file", help="the checkpoint to convert")
    parser.add_argument("--out", required=True, help="where to write our checkpoint (.pt)")
    parser.add_argument("--output", help="which of the model's outputs to certify, for formats "
                        "that hold several (default: the importer's)")


def main(args: argparse.Namespace) -> int:
    """Convert `args.file` with the importer of `args.format`; print one line; return 0."""
    importer = importer_for(args.format)
    prov = importer.run(args.file, args.out, output=args.output)
    sha = str(prov.get("source_sha256", ""))[:12]
    print(f"wrote {args.out} ({args.format}: {importer.description}; source sha256 {sha}...)")
    return 0

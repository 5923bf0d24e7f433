"""Pieces both command-line front ends share (`python -m certify`, `python -m synthesis`): the
help formatter and the package version for `--version`."""

from __future__ import annotations

import argparse
import importlib.metadata

__all__ = ["HelpFormatter", "package_version"]


class HelpFormatter(argparse.HelpFormatter):
    """Wraps a one-paragraph description; keeps multi-line text (the exit codes) as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text:
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


def package_version() -> str:
    """The installed version of rccm-verify, or a note when run from a bare source tree."""
    try:
        return importlib.metadata.version("rccm-verify")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"

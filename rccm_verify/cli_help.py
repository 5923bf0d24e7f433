"""Pieces both command-line front ends share (`python -m certify`, `python -m synthesis`): the
help formatter, the package version for `--version`, and the one-line messages for an
`OSError` (exit 2) and for any other unexpected exception (a defect: exit `INTERNAL_ERROR_EXIT`,
never a traceback unless `RCCM_VERIFY_TRACEBACK=1` asks for one)."""

from __future__ import annotations

import argparse
import importlib.metadata
import os

__all__ = ["HelpFormatter", "INTERNAL_ERROR_EXIT", "TRACEBACK_ENV", "internal_error_line",
           "os_error_line", "package_version", "wants_traceback"]

INTERNAL_ERROR_EXIT = 4
TRACEBACK_ENV = "RCCM_VERIFY_TRACEBACK"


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


def wants_traceback() -> bool:
    """Whether `RCCM_VERIFY_TRACEBACK=1` asks to re-raise an internal error."""
    return os.environ.get(TRACEBACK_ENV) == "1"


def os_error_line(exc: OSError) -> str:
    """`error: cannot write or read FILE: REASON` (an unwritable folder, a full disk, ...)."""
    target = f" {exc.filename}" if exc.filename else ""
    return f"error: cannot write or read{target}: {exc.strerror or exc}"


def internal_error_line(exc: BaseException) -> str:
    """One line naming the exception, where it was raised (file:line) and how to see more."""
    where = exc.__traceback__
    while where is not None and where.tb_next is not None:
        where = where.tb_next
    at = (f" at {os.path.basename(where.tb_frame.f_code.co_filename)}:{where.tb_lineno}"
          if where is not None else "")
    return (f"error: internal error {type(exc).__name__}{at}: {exc} (a defect of rccm-verify, "
            f"not of the input; {TRACEBACK_ENV}=1 shows the traceback)")

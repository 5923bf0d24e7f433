"""`python -m studies.quadrotor_spiral simulate ...`: the study's command, the same as
`python -m certify simulate ...` (which finds it through the plug-in table)."""

from __future__ import annotations

import sys

from certify.cli.main import main as certify_main


def main(argv: list[str] | None = None) -> int:
    """Run `simulate` with `argv` (default `sys.argv[1:]`; a leading `simulate` is optional)."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["simulate"]:
        args = args[1:]
    return certify_main(["simulate", *args])


if __name__ == "__main__":
    sys.exit(main())

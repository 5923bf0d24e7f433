"""The tracked tree speaks about the software, never about its development.

Every tracked text file (`git ls-files`) is scanned for phrases that tell how the work went
instead of what the code is: a work session, an issue or pull request number, a work round, an
earlier model, something left out of the repository, probe folders under `runs/`, and commit
hashes. Skipped: binaries (a NUL byte or not UTF-8; `*.pt`, `*.npz`, `*.png`), training logs
(`*.jsonl`) and the generated certificates `reports/*/certificate.*`, which record the commit
they were built from by design.

Commit hashes: a token of 7-12 or exactly 40 lowercase hex characters with at least one digit
and one letter, standing alone (not part of a longer hex run such as a SHA-256, not after `#`
as a CSS colour or `0x`). In Python and TOML files the contents of string literals are data
(test fixtures hold fake commits) and are not searched for hashes; comments and docstrings are.

The patterns and the planted examples are assembled from pieces, so that this file is scanned
like any other without matching itself.
"""

from __future__ import annotations

import fnmatch
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SKIP_SUFFIXES = (".pt", ".npz", ".png", ".jsonl")
SKIP_GLOBS = ("reports/*/certificate.*",)
DATA_LITERAL_SUFFIXES = (".py", ".toml")

_SESSION, _ISSUE, _ROUND = "sess" + "ion", "iss" + "ue", "rou" + "nd"
HISTORY = (
    (re.compile(rf"\b{_SESSION}[\s_-]*\d", re.I), "a work session"),
    (re.compile(rf"\b{_ISSUE}s?[\s_-]*#?\s*\d", re.I), "an issue number"),
    (re.compile(r"\b(?:pr|pull request)\s*#\s*\d", re.I), "a pull request number"),
    (re.compile(rf"\b{_ROUND}\s+\d", re.I), "a work round"),
    (re.compile(r"\bprevious(?:ly)?\s+(?:shipped\s+)?model", re.I), "an earlier model"),
    (re.compile(r"\bnot\s+" + "ship" + r"ped\b", re.I), "something left out"),
    (re.compile(r"\bruns/s\d", re.I), "a probe folder"),
    (re.compile(r"\bruns/`?\s+" + "pro" + r"bes?\b", re.I), "a probe folder"),
)
_HEX = re.compile(r"(?<![0-9A-Za-z_#])(?<!0x)([0-9a-f]{7,12}|[0-9a-f]{40})(?![0-9A-Za-z_])")
_LITERAL = re.compile(r"\"[^\"\n]*\"|(?<![A-Za-z0-9])'[^'\n]*'")


# Hex-looking words that are names: the import format of the public reference implementation of
# the CDC 2026 paper (`certify import cdc2026-rccm`).
NAMES = frozenset({"cdc" + "2026"})


def _commit_like(token: str) -> bool:
    return (token not in NAMES and any(c.isdigit() for c in token)
            and any(c in "abcdef" for c in token))


def history_hits(line: str, suffix: str = ".md") -> list[str]:
    """What in `line` (from a file ending in `suffix`) tells development history; [] if nothing."""
    hits = [f"{why}: {m.group(0)!r}" for pattern, why in HISTORY for m in pattern.finditer(line)]
    prose = line
    if suffix in DATA_LITERAL_SUFFIXES:
        prose = _LITERAL.sub('""', line.replace('"""', " ").replace("'''", " "))
    hits += [f"a commit hash: {m.group(1)!r}" for m in _HEX.finditer(prose)
             if _commit_like(m.group(1))]
    return hits


def _tracked_files() -> list[str]:
    try:
        proc = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True,
                              timeout=60, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"git is not available: {exc}")
    if proc.returncode != 0:
        pytest.skip("not a git checkout: " + proc.stderr.decode(errors="replace").strip())
    return [name for name in proc.stdout.decode().split("\0") if name]


def _scanned(name: str) -> bool:
    return not (name.endswith(SKIP_SUFFIXES)
                or any(fnmatch.fnmatch(name, glob) for glob in SKIP_GLOBS))


def _text(path: Path) -> str | None:
    """The file's text, or None for a binary (NUL byte or not UTF-8) or a missing file."""
    try:
        data = path.read_bytes()
    except OSError:
        return None  # tracked but deleted in the working tree
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def test_no_development_history_in_tracked_files() -> None:
    names = [name for name in _tracked_files() if _scanned(name)]
    assert any(name.endswith("README.md") for name in names), "the scan found no README"
    found = []
    for name in names:
        text = _text(ROOT / name)
        if text is None:
            continue
        for number, line in enumerate(text.splitlines(), start=1):
            found += [f"{name}:{number}: {hit}" for hit in history_hits(line, Path(name).suffix)]
    assert not found, "development history in the tree:\n" + "\n".join(found)


@pytest.mark.parametrize("line", [
    "Retrained in " + _SESSION.capitalize() + " 5 on the narrow domain.",
    "the " + _SESSION + "-2 boxes are wider",
    "see " + _ISSUE + " 9 for the target",
    "as " + _ISSUE + " #6 asks",
    "measured in " + _ROUND + " 3 of the review",
    "the previous" + " shipped model had 2.52",
    "a probe, not " + "shipped",
    "see runs" + "/s6_probe/out.json",
    "(`runs" + "/` probe)",
    "at commit " + "684d" + "055 the gain was",
    "the core files as of " + "59b2" + "8c7",
    "full hash " + "299a91da945606ba15816033d4f59e116970ca80" + " here",
])
def test_matcher_flags_planted_history(line: str) -> None:
    assert history_hits(line), line


@pytest.mark.parametrize(("line", "suffix"), [
    ("sha256 " + "0375bca2086727a5821be4b0c62abf56e8527d300f4c5dfdb693030baad1794a", ".md"),
    ("seed: int = 20261212  # sampling seed", ".py"),
    ("color: #1f77b4aa; margin: 0", ".j2"),
    ("mask = 0x" + "1f2e3d4c", ".py"),
    ("\"provenance\": {\"git_commit\": \"" + "0123" + "abc\"},", ".py"),
    ("low = [-1.0, -1.0, -3.141592653589793]   # lower corner", ".toml"),
    ("a 'deadbeef' or decade facade accede", ".md"),
    ("the cutting-plane loop adds violators each " + _ROUND, ".md"),
    ("python -m synthesis train --config quick.toml --out runs/quick", ".md"),
    ("the shipped model's session of training", ".md"),
    ("python -m certify import " + "cdc" + "2026-rccm FILE --out CKPT", ".md"),
])
def test_matcher_passes_ordinary_text(line: str, suffix: str) -> None:
    assert history_hits(line, suffix) == []


def test_string_literals_of_code_are_data_but_docstrings_are_prose() -> None:
    token = "684d" + "055"
    assert history_hits(f'x = "{token}"', ".py") == []
    assert history_hits(f'"""Measured at {token}."""', ".py")
    assert history_hits(f"# measured at {token}", ".py")
    assert history_hits(f'in "{token}" quotes', ".md")  # Markdown: quotes are prose

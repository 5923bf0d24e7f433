"""Plug-ins found through Python entry points, so that case studies and importers of other
people's files live outside the certifier and certify never imports them by name.

Groups (declared in a package's `pyproject.toml`, `[project.entry-points."GROUP"]`):
- `rccm_verify.case_studies`: name = a registered system; value = an object with
  `run(result, ccm_path) -> (summary dict, arrays dict)`, the closed-loop study that
  `certify run --simulate` adds to the certificate of a checkpoint of that system.
- `rccm_verify.importers`: name = a file format; value = an object with `description: str` and
  `run(source, out, output=None) -> dict` (provenance) that converts a foreign checkpoint to ours.
- `rccm_verify.commands`: name = a `python -m certify` verb; value = a module with
  `add_arguments(parser)`, `main(args) -> int` and `HELP` (one line).
A plug-in that fails to load is an `InputError` naming it (a broken install, not a traceback).
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points
from typing import Any

from rccm_verify.errors import InputError

__all__ = ["CASE_STUDY_GROUP", "IMPORTER_GROUP", "COMMAND_GROUP", "case_study_for",
           "importer_for", "importer_formats", "commands"]

CASE_STUDY_GROUP = "rccm_verify.case_studies"
IMPORTER_GROUP = "rccm_verify.importers"
COMMAND_GROUP = "rccm_verify.commands"


def _entries(group: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in sorted(entry_points(group=group), key=lambda e: e.name)}


def _load(ep: EntryPoint, group: str) -> Any:
    try:
        return ep.load()
    except Exception as exc:  # an import error inside the plug-in: name it, one line
        raise InputError(f"plug-in {ep.name!r} of {group} ({ep.value}) failed to load: "
                         f"{type(exc).__name__}: {exc}") from None


def case_study_for(system: str) -> Any | None:
    """The case study registered for system `system`, or None when there is none."""
    ep = _entries(CASE_STUDY_GROUP).get(system)
    return None if ep is None else _load(ep, CASE_STUDY_GROUP)


def importer_formats() -> tuple[str, ...]:
    """The registered import formats, sorted."""
    return tuple(_entries(IMPORTER_GROUP))


def importer_for(fmt: str) -> Any:
    """The importer of format `fmt`; `InputError` listing the registered formats otherwise."""
    ep = _entries(IMPORTER_GROUP).get(fmt)
    if ep is None:
        known = ", ".join(importer_formats()) or "none (is the package installed?)"
        raise InputError(f"unknown import format {fmt!r}; registered formats: {known}")
    return _load(ep, IMPORTER_GROUP)


def commands() -> dict[str, Any]:
    """`{verb: module}` of the plug-in commands, loaded, by name."""
    return {name: _load(ep, COMMAND_GROUP) for name, ep in _entries(COMMAND_GROUP).items()}

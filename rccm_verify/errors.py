"""Exceptions that carry a one-line message meant for the user.

Command-line entry points catch `UserError` (and its subclasses), print `error: <message>` on one
line and exit with status 2; anything else is an internal failure.
"""

from __future__ import annotations

__all__ = ["UserError", "CheckpointError", "ConfigError", "InputError"]


class UserError(Exception):
    """Bad input from the user: a one-line, human-readable message."""


class CheckpointError(UserError):
    """A checkpoint is missing, truncated, foreign, of an unknown version or inconsistent."""


class ConfigError(UserError):
    """A TOML configuration has unknown keys, wrong types or invalid values."""


class InputError(UserError):
    """User-supplied data (states, points, options) has the wrong shape or invalid values."""

"""The version of certificate.json's schema (docs/certificate.md), in one place for writers and
readers; readers refuse any other version with a one-line error."""

from __future__ import annotations

__all__ = ["SCHEMA_VERSION"]

SCHEMA_VERSION = 2

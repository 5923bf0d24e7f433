"""Content digests of a certificate: any edit of `certificate.json` or its `.npz` shows.

`content_sha256` is the SHA-256 of the certificate's canonical JSON (keys sorted, no spaces,
`allow_nan=False`) with the key `content_sha256` itself removed; `data_sha256` is the SHA-256 of
the bytes of `certificate_data.npz`. Both are written by `certify.report.certificate.write_certificate`
and checked by `certify verify`. They make accidental or casual edits evident; they are not a
signature (anyone can recompute them), which is why `certify verify` also recomputes the numbers.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

__all__ = ["DIGEST_KEY", "canonical_json", "content_digest", "file_digest"]

DIGEST_KEY = "content_sha256"


def canonical_json(cert: dict[str, Any]) -> bytes:
    """UTF-8 bytes of `cert` without `DIGEST_KEY`: sorted keys, compact separators."""
    body = {k: v for k, v in cert.items() if k != DIGEST_KEY}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=True).encode("utf-8")


def content_digest(cert: dict[str, Any]) -> str:
    """Hex SHA-256 of `canonical_json(cert)`."""
    return hashlib.sha256(canonical_json(cert)).hexdigest()


def file_digest(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()

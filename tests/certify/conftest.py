"""Certificates written by real short runs, shared by the tests of `verify` and of the verbs
that read a certificate (module scope: each test module runs the two short certifications once).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.certify.certificate_fixtures import gain_certificate, violated_certificate


@pytest.fixture(scope="module")
def gain_run(tmp_path_factory) -> tuple[Path, Path]:
    """INCOMPLETE certificate of the shipped RCCM on 600 points, and the checkpoint's path."""
    return gain_certificate(tmp_path_factory.mktemp("cert") / "gain")


@pytest.fixture(scope="module")
def violated_run(tmp_path_factory) -> tuple[Path, Path]:
    """VIOLATED certificate of the small random checkpoint, and the checkpoint's path."""
    return violated_certificate(tmp_path_factory.mktemp("cert") / "violated")

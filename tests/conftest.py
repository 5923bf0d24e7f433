"""Test-wide settings: float64 by default, one torch thread, fixed seeds, `certify run` in
the test's own process unless a test asks for workers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_default_dtype(torch.float64)
torch.set_num_threads(1)
# `certify run` defaults to one worker process per core; the suite runs in this process unless a
# test asks for workers (starting them costs seconds per run; every backend gives the same bits).
os.environ.setdefault("RCCM_VERIFY_WORKERS", "1")

REPO_ROOT = Path(__file__).resolve().parents[1]
REFERENCE_FIXTURES = REPO_ROOT.parent / "shared" / "fixtures" / "reference_cdc2026"


@pytest.fixture(autouse=True)
def _seed_everything() -> None:
    torch.manual_seed(0)
    np.random.seed(0)


@pytest.fixture
def reference_fixtures() -> Path:
    """Folder of the published reference checkpoints; skips when `../shared` is absent."""
    if not REFERENCE_FIXTURES.is_dir():
        pytest.skip(f"reference fixtures not found at {REFERENCE_FIXTURES}")
    return REFERENCE_FIXTURES

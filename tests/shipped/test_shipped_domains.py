"""The shipped checkpoints (written before domains carried a kind) load, untouched, with the
domain their committed certificates describe."""

from __future__ import annotations

import json

import pytest
import torch

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.quadrotor.domain import QuadrotorDomain
from rccm_verify.io.provenance import sha256_file
from tests.conftest import REPO_ROOT

SHIPPED = ["quadrotor_rccm", "quadrotor_ccm", "quadrotor_rccm_paper"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoint_domain_is_the_certified_one(name: str) -> None:
    path = REPO_ROOT / "checkpoints" / f"{name}.pt"
    cert = json.loads((REPO_ROOT / "reports" / name / "certificate.json").read_text("utf-8"))
    stored = torch.load(path, weights_only=True, map_location="cpu")["domain"]
    assert "kind" not in stored  # read through the system's registered type
    ckpt = load_checkpoint(path)
    assert isinstance(ckpt.domain, QuadrotorDomain)
    assert ckpt.domain.to_dict() == cert["domain"]
    assert ckpt.sha256 == sha256_file(path) == cert["checkpoint_sha256"]

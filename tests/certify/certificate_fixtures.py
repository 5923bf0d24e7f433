"""Real certificates from short runs of `certify.pipeline.certify_checkpoint`, for the tests of
`certify verify` and of the verbs that use a certificate.

`gain_certificate(dir)`: the shipped RCCM checkpoint on 600 points (no counterexample, but below
the default strength: INCOMPLETE, with a `certified_gain`); `violated_certificate(dir)`: the small
random checkpoint of `small_checkpoint` (Ccm fails everywhere: VIOLATED, no gain). Both are
written by `certify.report.certificate.write_certificate`; each returns `(folder, checkpoint path)`.
`reseal(folder, edit)` applies `edit(cert, arrays)` and writes both files again with fresh
digests, as a forger who knows `certify.report.digest` would.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import torch

from certify.report.certificate import write_certificate
from certify.report.digest import content_digest, file_digest
from certify.pipeline import certify_checkpoint
from certify.run_config import CertifyConfig
from rccm_verify.io.checkpoint import load_checkpoint
from tests.certify.small_checkpoint import small_checkpoint

__all__ = ["FAST", "SHIPPED_RCCM", "gain_certificate", "violated_certificate", "read", "reseal"]

SHIPPED_RCCM = Path(__file__).resolve().parents[2] / "checkpoints" / "quadrotor_rccm.pt"
FAST = dict(points=600, vertex_states=20, lambda_design_points=600,
            lambda_design_vertex_states=20, grid=False, tube=False, progress=False,
            metric_correction=False, falsify=False)  # INCOMPLETE by design: no search


def _certify(ckpt_path: Path, out: Path) -> tuple[Path, Path]:
    res = certify_checkpoint(load_checkpoint(ckpt_path, dtype=torch.float64),
                             CertifyConfig(**FAST))
    write_certificate(res, out, "test")
    return out, ckpt_path


def gain_certificate(out: Path) -> tuple[Path, Path]:
    """INCOMPLETE certificate of the shipped RCCM (skips the test when the file is absent)."""
    if not SHIPPED_RCCM.is_file():
        pytest.skip(f"needs the shipped checkpoint {SHIPPED_RCCM}")
    return _certify(SHIPPED_RCCM, out)


def violated_certificate(out: Path) -> tuple[Path, Path]:
    """VIOLATED certificate of the small random checkpoint."""
    return _certify(small_checkpoint(out.parent / f"{out.name}_small.pt"), out)


def read(folder: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """`(certificate.json dict, npz arrays)` of `folder`."""
    cert = json.loads((folder / "certificate.json").read_text(encoding="utf-8"))
    with np.load(folder / "certificate_data.npz") as data:
        return cert, {k: data[k] for k in data.files}


def reseal(folder: Path, edit: Callable[[dict[str, Any], dict[str, np.ndarray]], None]) -> None:
    """Apply `edit` to the certificate of `folder`, then rewrite both files with fresh digests."""
    cert, arrays = read(folder)
    edit(cert, arrays)
    np.savez_compressed(folder / "certificate_data.npz", **arrays)
    cert["data_sha256"] = file_digest(folder / "certificate_data.npz")
    cert["content_sha256"] = content_digest(cert)
    (folder / "certificate.json").write_text(json.dumps(cert, indent=2) + "\n", encoding="utf-8")

"""The study's plug-ins (entry points in pyproject.toml, read by `certify.plugins`): importers of
the NNRCCM planar-quadrotor checkpoints, formats `nnrccm-pvtol` (the robust models; `--output
state` or `position`) and `nnrccm-pvtol-ccm` (the C3M baseline, a plain CCM)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["NNRCCMImporter", "IMPORT_NNRCCM_PVTOL", "IMPORT_NNRCCM_PVTOL_CCM"]


@dataclass(frozen=True)
class NNRCCMImporter:
    """Converts an NNRCCM PVTOL model file (robust, or the plain-CCM baseline)."""

    robust: bool
    description: str

    def run(self, source: str | Path, out: str | Path, output: str | None = None
            ) -> dict[str, Any]:
        """Write our checkpoint at `out`; returns its provenance. `output`: "state" or
        "position" (robust models; default: the output whose gain the file holds)."""
        from studies.pvtol_nnrccm.importer import import_nnrccm

        return import_nnrccm(source, out, robust=self.robust, output=output)


IMPORT_NNRCCM_PVTOL = NNRCCMImporter(
    True, "robust NN-RCCM of the NNRCCM public code, planar quadrotor (Sharma, Zhao, Hovakimyan)")
IMPORT_NNRCCM_PVTOL_CCM = NNRCCMImporter(
    False, "NN-CCM baseline (C3M) of the NNRCCM public code, planar quadrotor")

"""The study's plug-ins (entry points in pyproject.toml, read by `certify.plugins`): the case
study `certify run --simulate` adds for quadrotor checkpoints, and the importers of the public
reference implementation's checkpoints."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from certify.tube.bound import disturbance_bound
from rccm_verify.errors import InputError

__all__ = ["CaseStudyPlugin", "ReferenceImporter", "CASE_STUDY", "IMPORT_CDC2026_RCCM",
           "IMPORT_CDC2026_CCM"]


@dataclass(frozen=True)
class CaseStudyPlugin:
    """The four-case spiral study as `certify run --simulate` runs it."""

    name: str = "quadrotor spiral (RCCM, RCCM + UDE, geometric, CCM)"

    def run(self, result: Any, ccm_path: str | None) -> tuple[dict[str, Any],
                                                                dict[str, np.ndarray]]:
        """`(summary, arrays)` for the certificate: the study's summary and the deviations of
        every case (`sim_<case>_dev`), with `sim_t`, `sim_radius` and `sim_bound`."""
        from studies.quadrotor_spiral.case_study import run_case_study

        beta = None if result.tube is None else result.tube["default"]["beta"]
        study = run_case_study(result.ckpt, ccm_path, alpha_star=result.gain.closed.alpha_star,
                               alpha_source="certificate (closed form)", beta=beta,
                               wbar=disturbance_bound(result.domain))
        arrays: dict[str, np.ndarray] = {"sim_t": study.t,
                                         "sim_radius": np.float64(study.radius)}
        if study.bound is not None:
            arrays["sim_bound"] = study.bound
        for name, run in study.cases.items():
            arrays[f"sim_{name}_dev"] = run.z_err_norm[0].cpu().numpy()
            if run.in_domain is not None:
                arrays[f"sim_{name}_in_domain"] = run.in_domain[0].cpu().numpy()
        return study.summary_dict(), arrays


@dataclass(frozen=True)
class ReferenceImporter:
    """Converts a checkpoint of the public reference implementation (robust or plain CCM)."""

    kind: str
    description: str

    def run(self, source: str | Path, out: str | Path, output: str | None = None
            ) -> dict[str, Any]:
        """Write our checkpoint at `out`; returns its provenance. `output` must be None (the
        reference models have one output)."""
        if output is not None:
            raise InputError(f"--output {output!r}: the reference implementation's models have "
                             "one output (z = the tracking error of the full state)")
        from studies.quadrotor_spiral.reference_import import import_reference

        return import_reference(source, out, kind=self.kind)

    def run_inferring(self, source: str | Path, out: str | Path) -> dict[str, Any]:
        """As `run`, with the kind (robust or plain CCM) read from the file."""
        from studies.quadrotor_spiral.reference_import import import_reference

        return import_reference(source, out, kind=None)


CASE_STUDY = CaseStudyPlugin()
IMPORT_CDC2026_RCCM = ReferenceImporter(
    "rccm", "robust RCCM of the public reference implementation (Lo, Qian, Liu; CDC 2026)")
IMPORT_CDC2026_CCM = ReferenceImporter(
    "ccm", "plain CCM baseline of the public reference implementation (CDC 2026)")

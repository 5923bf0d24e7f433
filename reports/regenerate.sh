#!/usr/bin/env bash
# Regenerate every shipped certificate under reports/ (run from the repository root, with the
# package installed as the README says). Each `certify run` uses default settings; --force
# lets it replace the shipped report in place.
set -euo pipefail
cd "$(dirname "$0")/.."

# Exit codes 1 (VIOLATED) and 3 (INCOMPLETE) still write a report; 2 (bad input) or anything
# else stops.
certify_run() { python -m certify run --force "$@" || { rc=$?; [ $rc -eq 1 ] || [ $rc -eq 3 ]; }; }

certify_run checkpoints/quadrotor_rccm.pt --out reports/quadrotor_rccm --simulate \
    --ccm checkpoints/quadrotor_ccm.pt
certify_run checkpoints/quadrotor_ccm.pt --out reports/quadrotor_ccm
certify_run checkpoints/quadrotor_rccm_paper.pt --out reports/quadrotor_rccm_paper

# Ours for the planar quadrotor (the peer's domain and output), with its tracking manoeuvre.
certify_run checkpoints/pvtol_rccm.pt --out reports/pvtol_rccm --simulate \
    --ccm checkpoints/pvtol_ccm.pt
certify_run checkpoints/pvtol_ccm.pt --out reports/pvtol_ccm

# The published reference model (needs ../shared/fixtures/reference_cdc2026).
mkdir -p runs
python -m certify import-reference ../shared/fixtures/reference_cdc2026/rccm_model_best.pth.tar \
    --kind rccm --out runs/reference_cdc2026_rccm.pt
certify_run runs/reference_cdc2026_rccm.pt --out reports/reference_cdc2026_rccm

# The NNRCCM planar-quadrotor models (needs ../shared/fixtures/reference_nnrccm): the robust
# model for the state output and for the position output, and the C3M baseline (a plain CCM).
python -m certify import nnrccm-pvtol ../shared/fixtures/reference_nnrccm/model_best.pth.tar \
    --out runs/reference_nnrccm_pvtol.pt
certify_run runs/reference_nnrccm_pvtol.pt --out reports/reference_nnrccm_pvtol
python -m certify import nnrccm-pvtol ../shared/fixtures/reference_nnrccm/model_best_ref.pth.tar \
    --output position --out runs/reference_nnrccm_pvtol_position.pt
certify_run runs/reference_nnrccm_pvtol_position.pt --out reports/reference_nnrccm_pvtol_position
python -m certify import nnrccm-pvtol-ccm ../shared/fixtures/reference_nnrccm/model_best_CCM.pth.tar \
    --out runs/reference_nnrccm_pvtol_ccm.pt
certify_run runs/reference_nnrccm_pvtol_ccm.pt --out reports/reference_nnrccm_pvtol_ccm

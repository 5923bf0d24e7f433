"""The shipped certificates match the shipped checkpoints, so they never drift apart.

Each report under `reports/` names the checkpoint it certified; when that checkpoint is shipped
under `checkpoints/`, its SHA-256 must equal the one recorded in the certificate, and the
rendered files must be there. The reference model's report certifies a checkpoint converted from
`../shared` (outside the tree); its recorded source hash must match the fixture when present.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.io.provenance import sha256_file
from tests.conftest import REFERENCE_FIXTURES, REPO_ROOT

REPORTS = REPO_ROOT / "reports"
SHIPPED = {
    "quadrotor_rccm": "checkpoints/quadrotor_rccm.pt",
    "quadrotor_ccm": "checkpoints/quadrotor_ccm.pt",
    "pvtol_rccm": "checkpoints/pvtol_rccm.pt",
    "pvtol_ccm": "checkpoints/pvtol_ccm.pt",
}


def _certificate(name: str) -> dict:
    path = REPORTS / name / "certificate.json"
    assert path.is_file(), f"shipped report {path} is missing"
    return json.loads(path.read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_report_matches_shipped_checkpoint(name):
    cert = _certificate(name)
    ckpt = REPO_ROOT / SHIPPED[name]
    assert ckpt.is_file(), f"{ckpt} is missing"
    assert cert["checkpoint_sha256"] == sha256_file(ckpt)
    for rendered in ("certificate.md", "certificate.html"):
        assert (REPORTS / name / rendered).is_file()
    for fig in (REPORTS / name / "figures").glob("*.png"):
        assert fig.stat().st_size > 0


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_checkpoint_loads_safely(name):
    ckpt = load_checkpoint(REPO_ROOT / SHIPPED[name])
    assert ckpt.domain is not None and ckpt.metrics_history


def test_reference_report_records_the_fixture_it_came_from():
    cert = _certificate("reference_cdc2026_rccm")
    prov = cert["checkpoint"]["provenance"]
    fixture = REFERENCE_FIXTURES / "rccm_model_best.pth.tar"
    if fixture.is_file():
        assert prov["source_sha256"] == sha256_file(fixture)
    # The published model fails Ccm < 0 at sampled points and box vertices of its own domain.
    assert cert["verdict"] == "VIOLATED" and cert["certified_gain"] is None
    assert {v["claim"] for v in cert["violations"]} >= {"Ccm"}


def _readme_shipped_table() -> dict[str, dict[str, str]]:
    """The README's "Shipped models" table: `{report name: {verdict, alpha, lambda}}`."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Shipped models", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 6 and cells[0].startswith("`checkpoints/"):
            name = cells[0].strip("`").removeprefix("checkpoints/").removesuffix(".pt")
            rows[name] = {"verdict": cells[3], "alpha": cells[4], "lambda": cells[5]}
    return rows


@pytest.mark.parametrize("name", ["quadrotor_rccm", "quadrotor_ccm", "quadrotor_rccm_paper",
                                  "pvtol_rccm", "pvtol_ccm"])
def test_shipped_reports_say_what_the_readme_says(name):
    """Each shipped report ran every check at default strength (never INCOMPLETE), its claims
    agree with its violations, and the README's table quotes its verdict, alpha* and lambda*."""
    cert = _certificate(name)
    assert cert["incomplete"] == [], cert["incomplete"]
    refuted = {v["claim"] for v in cert["violations"]}
    assert all((c["status"] == "violated") == (c["name"] in refuted) for c in cert["claims"])
    if cert["verdict"] in ("CERTIFIED", "CERTIFIED_ON_SAMPLES"):
        assert all(c["status"] == "held" for c in cert["claims"])
    else:
        assert cert["verdict"] == "VIOLATED" and cert["certified_gain"] is None
    row = _readme_shipped_table()[name]
    assert row["verdict"] == cert["verdict"], (name, row, cert["verdict"])
    alpha = cert["gain"].get("alpha_star")
    if row["alpha"].replace(".", "", 1).isdigit():
        assert alpha is not None and row["alpha"] == f"{alpha:.3f}", (row["alpha"], alpha)
    assert row["lambda"] == f"{cert['gain']['lambda']:.3g}", (row["lambda"], cert["gain"])


@pytest.mark.slow
def test_closed_form_equals_sdp_on_the_shipped_checkpoint():
    from certify.pipeline import certify_checkpoint
    from certify.run_config import CertifyConfig

    ckpt = load_checkpoint(REPO_ROOT / SHIPPED["quadrotor_rccm"])
    cfg = CertifyConfig(points=500, vertex_states=20, grid=False, tube=False, progress=False,
                        metric_correction=False, lambda_design_points=500,
                        lambda_design_vertex_states=20, falsify=False)
    res = certify_checkpoint(ckpt, cfg)
    assert res.gain.sdp is not None and res.gain.sdp.verified
    assert res.gain.methods_agree is True, res.gain.rel_diff


@pytest.mark.parametrize("name", ["quadrotor_rccm", "quadrotor_rccm_paper"])
def test_shipped_gains_respect_the_hover_floor(name):
    """No certificate can beat the floor at hover (certify.gain.floor), recomputed here from the
    report's own rate and domain: a shipped alpha* below it would be a certifier defect."""
    from certify.gain.floor import floor_summary
    from rccm_verify.systems.quadrotor.domain import QuadrotorDomain
    from rccm_verify.systems.quadrotor.dynamics import Quadrotor

    cert = _certificate(name)
    gain = cert["gain"]
    if gain["alpha_star"] is None:  # no rate certifies: nothing to hold against the floor
        assert cert["verdict"] == "VIOLATED" and cert["certified_gain"] is None
        assert any(v["stage"] == "lambda_search" for v in cert["violations"])
        return
    floor = floor_summary(Quadrotor(), QuadrotorDomain.from_dict(cert["domain"]), gain["lambda"],
                          gain["alpha_star"])
    assert floor["applicable"] and floor["consistent"] is True
    assert gain["alpha_star"] >= floor["alpha_floor"]
    certified = cert["certified_gain"]
    if cert["verdict"] == "VIOLATED":
        assert certified is None  # a counterexample somewhere: no gain is quoted
    else:
        assert certified is not None and certified["alpha"] == gain["alpha_star"]


@pytest.mark.parametrize("name, config", [
    ("quadrotor_rccm", "quadrotor_rccm_certify"), ("quadrotor_ccm", "quadrotor_ccm_certify"),
])
def test_shipped_checkpoints_were_trained_with_the_shipped_configs(name, config):
    """The config stored in each shipped checkpoint is its TOML under synthesis/configs. A model
    trained before `select_on = "last"` existed may have selected on val_loss with its final
    epoch (last.pt) shipped, which is what a TOML's "last" selects as the best model; that case is
    accepted when the checkpoint is the final epoch."""
    import dataclasses

    from synthesis.config import TrainConfig, load_train_config

    ckpt = load_checkpoint(REPO_ROOT / SHIPPED[name])
    stored = TrainConfig.from_dict(ckpt.config)
    shipped = load_train_config(REPO_ROOT / "synthesis" / "configs" / f"{config}.toml")
    if shipped.runtime.select_on == "last" and ckpt.provenance.get("selected_on") != "last":
        assert ckpt.provenance["epoch"] == shipped.optim.epochs
        stored = dataclasses.replace(stored, runtime=shipped.runtime)
    assert stored == shipped


@pytest.mark.slow
def test_shipped_rccm_stays_in_its_domain_in_the_benchmark():
    """In the spiral benchmark both RCCM cases, with and without the UDE,
    spend no time outside the checkpoint's domain, judged on (x, x*, u*) and on the residual
    disturbance w - w* (with the UDE, f_d - f_hat dips below zero while the estimate lags);
    where the shipped report holds a simulation (only with a certified gain), it records the
    same."""
    from studies.quadrotor_spiral.case_study import run_case_study

    res = run_case_study(load_checkpoint(REPO_ROOT / SHIPPED["quadrotor_rccm"]))
    simulation = _certificate("quadrotor_rccm")["simulation"]
    for case in ("rccm", "rccm_ude"):
        assert res.summaries[case].time_outside_domain_s == 0.0, case
        if simulation is not None:
            assert simulation["cases"][case]["time_outside_domain_s"] == 0.0, case


@pytest.mark.slow
@pytest.mark.parametrize("name, ckpt", [
    ("quadrotor_rccm", "checkpoints/quadrotor_rccm.pt"),
    ("quadrotor_ccm", "checkpoints/quadrotor_ccm.pt"),
    ("quadrotor_rccm_paper", "checkpoints/quadrotor_rccm_paper.pt"),
    ("pvtol_rccm", "checkpoints/pvtol_rccm.pt"),
    ("pvtol_ccm", "checkpoints/pvtol_ccm.pt"),
])
def test_shipped_certificates_verify_against_their_checkpoints(name, ckpt):
    """Digests, checkpoint hash, consistency, a recomputation of 500 re-drawn points (plus
    every worst point) from the checkpoint, and every claim at 1000 fresh points, as
    `certify verify` does."""
    from certify.verification.verify import verify_certificate

    res = verify_certificate(REPORTS / name, REPO_ROOT / ckpt, sample=500, progress=False)
    assert res.ok, (res.step, res.problem)


@pytest.mark.parametrize("path", [("gain", "alpha_star"), ("points", "worst_ccm_eig"),
                                  ("timings", "sampling"), ("settings", "points")])
def test_editing_a_number_of_a_shipped_certificate_is_refused(tmp_path, capsys, path):
    """Any edit shows: `certify report` refuses the folder and `certify verify` exits 1."""
    import shutil

    from certify.cli.main import main

    folder = Path(shutil.copytree(REPORTS / "quadrotor_rccm", tmp_path / "edited"))
    cert = json.loads((folder / "certificate.json").read_text(encoding="utf-8"))
    cert[path[0]][path[1]] = cert[path[0]][path[1]] * 0.9 + 1  # a different number
    (folder / "certificate.json").write_text(json.dumps(cert, indent=2), encoding="utf-8")
    assert main(["report", str(folder)]) == 1
    assert main(["verify", str(folder), "--checkpoint", str(REPO_ROOT / SHIPPED["quadrotor_rccm"]),
                 "--no-progress"]) == 1
    out = capsys.readouterr()
    assert "content_sha256 does not match" in out.out + out.err

"""The verbs that use a certificate's gain (`tube`, `points`, `simulate`) and `report`: they check
the certificate (digests, consistency, checkpoint hash), refuse VIOLATED ones, warn on INCOMPLETE,
use `certified_gain`, and say so when the values are NOT certified."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from certify.cli.main import main
from certify.gain.closed_form import check_gain
from certify.gain.problem import GainProblem
from studies.quadrotor_spiral.case_study import run_case_study
from certify.tube.bound import disturbance_bound
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.conditions.lmi import assemble
from tests.certify.certificate_fixtures import read, reseal


def _csv(values) -> str:
    return ",".join(repr(float(v)) for v in values)


def _run(capsys, argv: list[str]) -> tuple[int, str, str]:
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def _refused(capsys, argv: list[str], text: str) -> None:
    rc, _, err = _run(capsys, argv)
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 1 and lines[0].startswith("error: ") and text in lines[0], err


def _tube_args(folder: Path, ckpt: Path) -> list[str]:
    row = read(folder)[0]["worst_points"][0]
    return ["tube", str(ckpt), "--x0", _csv(row["x"]), "--x0star", _csv(row["x_star"]),
            "--degree", "4", "--t-points", "11"]


# --- tube ---------------------------------------------------------------------------------------

def test_tube_uses_the_certified_gain_and_warns_on_incomplete(capsys, gain_run, tmp_path) -> None:
    folder, ckpt = gain_run
    cg = read(folder)[0]["certified_gain"]
    out = tmp_path / "tube.json"
    rc, stdout, err = _run(capsys, _tube_args(folder, ckpt) + [
        "--certificate", str(folder / "certificate.json"), "--json", str(out)])
    assert rc == 0 and "warning:" in err and "INCOMPLETE" in err
    data = json.loads(out.read_text())
    assert (data["alpha"], data["lambda"], data["scale_c"]) == (cg["alpha"], cg["lambda"], cg["c"])
    assert data["metric"] == "c M" and data["gain_source"] == "certificate (INCOMPLETE)"
    assert data["certified"] is False  # INCOMPLETE: a gain to use, but nothing certified yet
    assert data["tube"]["wbar"] == cg["wbar"]
    assert data["tube"]["radius_inf"] == pytest.approx(cg["radius"], rel=1e-15)
    assert data["beta"] == pytest.approx(2 * cg["alpha"] * cg["lambda"]
                                         * max(data["energy"], data["energy_fine"]), rel=1e-12)
    assert "NOT certified" not in stdout


def test_tube_without_certificate_says_not_certified(capsys, gain_run, tmp_path) -> None:
    folder, ckpt = gain_run
    out = tmp_path / "tube.json"
    rc, stdout, _ = _run(capsys, _tube_args(folder, ckpt) + ["--json", str(out)])
    assert rc == 0 and "NOT certified" in stdout
    data = json.loads(out.read_text())
    ck = load_checkpoint(ckpt)
    assert data["certified"] is False and "NOT certified" in data["gain_source"]
    assert (data["alpha"], data["lambda"], data["scale_c"]) == (ck.alpha, ck.lam, 1.0)
    assert data["tube"]["wbar"] == disturbance_bound(ck.domain)


def test_tube_refuses_a_violated_certificate(capsys, violated_run) -> None:
    folder, ckpt = violated_run
    _refused(capsys, _tube_args(folder, ckpt) + ["--certificate", str(folder)], "VIOLATED")


def test_tube_refuses_a_certificate_without_or_with_another_hash(capsys, gain_run,
                                                                 tmp_path) -> None:
    folder, ckpt = gain_run
    missing = Path(shutil.copytree(folder, tmp_path / "missing"))
    reseal(missing, lambda cert, arrays: cert.pop("checkpoint_sha256"))
    _refused(capsys, _tube_args(folder, ckpt) + ["--certificate", str(missing)],
             "checkpoint_sha256 is missing")
    other = Path(shutil.copytree(folder, tmp_path / "other"))
    reseal(other, lambda cert, arrays: cert.update(checkpoint_sha256="1" * 64))
    _refused(capsys, _tube_args(folder, ckpt) + ["--certificate", str(other)],
             "another checkpoint")
    edited = Path(shutil.copytree(folder, tmp_path / "edited"))
    cert = json.loads((edited / "certificate.json").read_text())
    cert["certified_gain"]["alpha"] *= 0.5
    (edited / "certificate.json").write_text(json.dumps(cert))
    _refused(capsys, _tube_args(folder, ckpt) + ["--certificate", str(edited)], "content_sha256")


# --- points -------------------------------------------------------------------------------------

def _points_input(folder: Path, path: Path, far: bool = True) -> dict[str, np.ndarray]:
    """The certificate's worst points (rows of its sample); the last one moved 50 m away."""
    rows = read(folder)[0]["worst_points"]
    arrays = {"x": np.array([r["x"] for r in rows]), "xstar": np.array([r["x_star"] for r in rows]),
              "ustar": np.array([r["u_star"] for r in rows]), "w": np.array([r["w"] for r in rows])}
    if far:
        arrays["x"][-1, 0] += 50.0
    np.savez(path, **arrays)
    return arrays


def test_points_flags_a_state_far_outside_the_domain(capsys, gain_run, tmp_path) -> None:
    folder, ckpt = gain_run
    _points_input(folder, tmp_path / "pts.npz")
    out = tmp_path / "out.npz"
    rc, stdout, _ = _run(capsys, ["points", str(ckpt), "--input", str(tmp_path / "pts.npz"),
                                  "--output", str(out)])
    assert rc == 0 and "NOT certified" in stdout and "1 outside the domain" in stdout
    with np.load(out) as r:
        assert r["in_domain"].dtype == np.bool_
        assert r["in_domain"].tolist() == [True] * 9 + [False]
        assert bool(r["certified"]) is False
        ck = load_checkpoint(ckpt)
        assert (float(r["lambda"]), float(r["alpha"]), float(r["mu"]), float(r["c"])) == (
            ck.lam, ck.alpha, ck.mu, 1.0)
        assert "r1_max_eig" not in r.files


def test_points_at_the_certified_gain_match_the_certificate(capsys, gain_run, tmp_path) -> None:
    """R1/R2 at (lambda, alpha, mu, c) of the certificate, at its own worst points, against the
    certificate's npz and against check_gain on blocks assembled here."""
    folder, ckpt = gain_run
    cert, data = read(folder)
    cg = cert["certified_gain"]
    pts = _points_input(folder, tmp_path / "pts.npz", far=False)
    out = tmp_path / "out.npz"
    rc, stdout, err = _run(capsys, ["points", str(ckpt), "--input", str(tmp_path / "pts.npz"),
                                    "--output", str(out), "--certificate", str(folder)])
    assert rc == 0 and "INCOMPLETE" in err and "NOT certified" not in stdout
    idx = [row["index"] for row in cert["worst_points"]]
    with np.load(out) as r:
        assert bool(r["certified"]) and r["in_domain"].all()
        assert (float(r["lambda"]), float(r["alpha"]), float(r["mu"]), float(r["c"])) == (
            cg["lambda"], cg["alpha"], cg["mu"], cg["c"])
        for name in ("r1_max_eig", "r2_min_eig"):
            assert np.allclose(r[name], data[name][idx], rtol=1e-9, atol=1e-9)
        assert np.allclose(r["maxeig_ccm"], data["ccm_max_eig"][idx], rtol=1e-9, atol=1e-9)
        ck = load_checkpoint(ckpt)
        t = {k: torch.as_tensor(v) for k, v in pts.items()}
        b = assemble(ck.system, ck.metric, ck.controller, t["x"], t["xstar"], t["ustar"], t["w"],
                     cg["lambda"], 1.0, 1.0, robust=True)
        chk = check_gain(GainProblem(b.Ccm.detach(), b.M.detach(), b.E_w.detach(),
                                     b.Ccal.detach(), cg["lambda"]), cg["c"], cg["mu"], cg["alpha"])
        assert np.allclose(r["r1_max_eig"], chk.max_eig_r1.numpy(), rtol=1e-12, atol=1e-12)
        assert r["r1_ok"].all() and r["r2_ok"].all()


def test_points_refuses_violated_and_mixed_flags(capsys, gain_run, violated_run,
                                                 tmp_path) -> None:
    folder, ckpt = violated_run
    _points_input(folder, tmp_path / "pts.npz")
    argv = ["points", str(ckpt), "--input", str(tmp_path / "pts.npz"), "--output",
            str(tmp_path / "o.npz")]
    _refused(capsys, argv + ["--certificate", str(folder)], "VIOLATED")
    assert not (tmp_path / "o.npz").exists()
    rc, _, err = _run(capsys, argv + ["--certificate", str(folder), "--alpha", "1"])
    assert rc == 2 and "not both" in err


# --- simulate -----------------------------------------------------------------------------------

def test_simulate_draws_the_tube_with_the_certified_alpha_and_wbar(capsys, gain_run,
                                                                   tmp_path) -> None:
    folder, ckpt = gain_run
    cg = read(folder)[0]["certified_gain"]
    out = tmp_path / "sim"
    rc, stdout, err = _run(capsys, ["simulate", str(ckpt), "--out", str(out), "--t-final", "0.1",
                                    "--certificate", str(folder), "--no-figures"])
    assert rc == 0 and "INCOMPLETE" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["alpha_star"] == cg["alpha"] and summary["wbar"] == cg["wbar"]
    assert summary["alpha_source"] == "certificate (INCOMPLETE)"
    signal = summary["provenance"]["disturbance"]
    assert signal["inside_w_box"] is True and signal["signal_max_norm"] <= cg["wbar"]
    assert "injected max ||w(t_k)||" in stdout


def test_simulate_refuses_violated_and_foreign_certificates(capsys, gain_run, violated_run,
                                                            tmp_path) -> None:
    base = ["--out", str(tmp_path / "o"), "--t-final", "0.1", "--no-figures"]
    _refused(capsys, ["simulate", str(violated_run[1]), "--certificate", str(violated_run[0]),
                      *base], "VIOLATED")
    _refused(capsys, ["simulate", str(violated_run[1]), "--certificate", str(gain_run[0]),
                      *base], "another checkpoint")
    assert not (tmp_path / "o").exists()


def test_case_study_wbar_defaults_to_the_domain_and_flags_a_signal_outside_it(
        violated_run) -> None:
    """The case study's disturbance (|f_d/m| up to 0.56, |omega_d| up to 0.2) leaves the default
    domain's w box (0.5, 0.1): recorded, and the tube still uses the domain's bound."""
    ck = load_checkpoint(violated_run[1])
    res = run_case_study(ck, None, t_final=0.1, alpha_star=1.0)
    assert res.wbar == disturbance_bound(ck.domain)
    signal = res.provenance["disturbance"]
    w = res.cases["rccm"].w[0]
    assert signal["signal_max_norm"] == pytest.approx(float(w.norm(dim=-1).max()), rel=1e-15)
    assert signal["inside_w_box"] is False
    assert run_case_study(ck, None, t_final=0.1, alpha_star=1.0, wbar=0.25).wbar == 0.25


# --- report -------------------------------------------------------------------------------------

def test_report_refuses_an_inconsistent_certificate(capsys, gain_run, tmp_path) -> None:
    folder = Path(shutil.copytree(gain_run[0], tmp_path / "report"))
    rc, stdout, _ = _run(capsys, ["report", str(folder)])
    assert rc == 0 and stdout.startswith("INCOMPLETE")
    reseal(folder, lambda cert, arrays: cert["points"].update(ccm_fraction_ok=0.5))
    _refused(capsys, ["report", str(folder)], "(consistency)")
    cert = json.loads((folder / "certificate.json").read_text())
    cert["points"]["n"] = 7
    (folder / "certificate.json").write_text(json.dumps(cert))
    _refused(capsys, ["report", str(folder)], "content_sha256")

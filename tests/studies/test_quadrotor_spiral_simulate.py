"""`certify simulate`: artifacts and schema, summaries recomputed from sim.npz, bad input, and the
cross-check against the public reference implementation's published runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from certify.cli.main import main as cli_main
from studies.quadrotor_spiral.figures import FIGURES
from rccm_verify.systems.quadrotor.benchmark import REFERENCE_X0
from studies.quadrotor_spiral.case_study import CASES, ERROR_BOX, SHIPPED_CCM, initial_state, run_case_study
from rccm_verify.errors import InputError
from rccm_verify.systems.quadrotor.planner import Hover, Spiral, plan
from rccm_verify.lie.so3 import is_rotation, to_euler
from tests.certify.small_checkpoint import small_checkpoint

T_FINAL = 3.5  # long enough for a non-empty "after 3 s" window, short enough for a quick test
DT = 0.01
SUMMARY_KEYS = {"max_dev", "max_dev_after_3s", "max_dev_after_7s", "time_in_tube_s",
                "time_outside_domain_s"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> tuple[Path, Path, str]:
    """One CLI run of all four cases on small random checkpoints, alpha* from the command line."""
    base = tmp_path_factory.mktemp("simulate")
    torch.manual_seed(0)
    rccm = small_checkpoint(base / "rccm.pt", seed=1, weight_scale=0.1)
    ccm = small_checkpoint(base / "ccm.pt", seed=2, weight_scale=0.1)
    out = base / "out"
    argv = ["simulate", str(rccm), "--ccm", str(ccm), "--out", str(out), "--t-final", str(T_FINAL),
            "--alpha", "0.75", "--beta", "0.3"]
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli_main(argv)
    assert rc == 0
    return out, rccm, buf.getvalue()


def test_summary_json_has_exactly_the_issue_schema(run_dir) -> None:
    out, _, _ = run_dir
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"alpha_star", "alpha_source", "wbar", "cases", "provenance"}
    assert summary["alpha_star"] == 0.75
    assert summary["alpha_source"] == "command line (NOT certified)"
    assert set(summary["cases"]) == set(CASES)
    for case in summary["cases"].values():
        assert set(case) == SUMMARY_KEYS
        assert case["max_dev_after_7s"] is None  # the run ends at 3.5 s
    assert summary["provenance"]["checkpoint_sha256"]


def test_npz_records_and_figures(run_dir) -> None:
    out, _, stdout = run_dir
    steps = round(T_FINAL / DT)
    with np.load(out / "sim.npz") as data:
        assert data["t"].shape == (steps,)
        for case in CASES:
            assert data[f"{case}_x"].shape == (steps, 15)
            assert data[f"{case}_u"].shape == (steps, 4)
            assert data[f"{case}_z_err_norm"].shape == (steps,)
            assert data[f"{case}_in_domain"].shape == (steps,)
            assert data[f"{case}_in_domain"].dtype == np.bool_
        assert data["rccm_ude_f_err"].shape == (steps, 3)
        assert data["bound"].shape == (steps,)
    for name in FIGURES:
        for fmt in ("png", "svg"):
            assert (out / "figures" / f"{name}.{fmt}").stat().st_size > 1000
    for case in CASES:
        assert any(line.startswith(case + " ") for line in stdout.splitlines())


def test_summary_recomputed_from_the_records(run_dir) -> None:
    """Every summary number from sim.npz by an independent numpy computation, and the output
    deviation itself from x and u with z = [p, diag(0.1, 0.5, 0.5, 0.5) u]."""
    out, _, _ = run_dir
    summary = json.loads((out / "summary.json").read_text())
    rw = np.array([0.1, 0.5, 0.5, 0.5])
    with np.load(out / "sim.npz") as d:
        t = d["t"]
        # the tube's wbar is the domain's bound; the injected signal's maximum is recorded
        signal = np.linalg.norm(d["rccm_w"] - d["rccm_w_star"], axis=1).max()
        disturbance = summary["provenance"]["disturbance"]
        assert np.isclose(disturbance["signal_max_norm"], signal, rtol=1e-15)
        wbar = float(np.linalg.norm([0.5, 0.5, 0.5, 0.1, 0.1, 0.1]))  # default domain's w box
        assert np.isclose(summary["wbar"], wbar, rtol=1e-15)
        assert disturbance["inside_w_box"] is False  # the case study's |w| exceeds that box
        radius = 0.75 * wbar
        assert np.allclose(d["bound"], np.sqrt(radius**2 + 0.3 * np.exp(-2 * 0.5 * t)), rtol=1e-14)
        for name in CASES:
            z = np.concatenate((d[f"{name}_x"][:, :3] - d[f"{name}_x_star"][:, :3],
                                rw * (d[f"{name}_u"] - d[f"{name}_u_star"])), axis=1)
            dev = np.linalg.norm(z, axis=1)
            assert np.allclose(dev, d[f"{name}_z_err_norm"], rtol=1e-12, atol=1e-15)
            s = summary["cases"][name]
            assert s["max_dev"] == pytest.approx(dev.max(), rel=1e-12)
            assert s["max_dev_after_3s"] == pytest.approx(dev[300:].max(), rel=1e-12)
            assert s["time_in_tube_s"] == pytest.approx(DT * np.sum(dev <= radius), abs=1e-12)
            outside = DT * np.sum(~d[f"{name}_in_domain"])
            assert s["time_outside_domain_s"] == pytest.approx(outside, abs=1e-12)
        # the UDE case re-plans with w* = [f_hat / m, 0]
        assert np.allclose(d["rccm_ude_w_star"][:, :3], d["rccm_ude_f_hat"], atol=1e-15)
        assert np.all(d["rccm_w_star"] == 0)
        # every case starts from the reference implementation's x0
        for name in CASES:
            assert np.allclose(d[f"{name}_x"][0, :6], REFERENCE_X0[:6], atol=1e-15)


def test_alpha_defaults_to_the_checkpoint_and_cli_override(tmp_path, capsys) -> None:
    ckpt = small_checkpoint(tmp_path / "rccm.pt", weight_scale=0.1)
    result = run_case_study(ckpt, None, t_final=0.2)
    assert result.alpha_source == "checkpoint" and result.alpha_star == 1.0
    assert ("ccm" in result.cases) == SHIPPED_CCM.is_file()
    rc = cli_main(["simulate", str(ckpt), "--out", str(tmp_path / "o"), "--t-final", "0.2",
                   "--alpha", "2.5", "--no-figures"])
    assert rc == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["alpha_star"] == 2.5
    assert summary["alpha_source"] == "command line (NOT certified)"
    assert not (tmp_path / "o" / "figures").exists()


def test_seeded_initial_error_lies_in_the_box_and_is_reproducible() -> None:
    x_star0 = plan(Spiral()(torch.zeros(1, dtype=torch.float64))).x_star[0]
    a, b = initial_state(x_star0, seed=7), initial_state(x_star0, seed=7)
    assert torch.equal(a, b) and not torch.equal(a, initial_state(x_star0, seed=8))
    assert (a[:3] - x_star0[:3]).abs().max() <= ERROR_BOX["pos"]
    assert (a[3:6] - x_star0[3:6]).abs().max() <= ERROR_BOX["vel"]
    R_e = x_star0[6:].reshape(3, 3).T @ a[6:].reshape(3, 3)
    assert to_euler(R_e).abs().max() <= ERROR_BOX["rpy"] + 1e-12
    with pytest.raises(InputError):
        initial_state(x_star0, x0=REFERENCE_X0, seed=1)


def test_reference_x0_is_a_rotation() -> None:
    R = torch.tensor(REFERENCE_X0[6:], dtype=torch.float64).reshape(3, 3)
    assert bool(is_rotation(R, tol=1e-9))


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--x0", "1,2,3"], "--x0"),
        (["--x0", ",".join(["1"] * 15)], "rotation"),
        (["--certificate", "MISSING.json"], "certificate not found"),
        (["--certificate", "EMPTY.json"], "certificate_data.npz not found"),
        (["--alpha", "-1"], "alpha"),
        (["--t-final", "0.105"], "whole number"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, extra, message) -> None:
    ckpt = small_checkpoint(tmp_path / "rccm.pt", weight_scale=0.1)
    (tmp_path / "EMPTY.json").write_text("{}")
    extra = [str(tmp_path / e) if e.endswith(".json") else e for e in extra]
    rc = cli_main(["simulate", str(ckpt), "--out", str(tmp_path / "o"), "--t-final", "0.1", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("error:") and message in err
    assert not (tmp_path / "o").exists()


def test_missing_checkpoint_exits_2(tmp_path, capsys) -> None:
    assert cli_main(["simulate", str(tmp_path / "nope.pt")]) == 2
    assert capsys.readouterr().err.startswith("error: checkpoint not found")


# Published maxima of ||z - z*|| over all t / t >= 3 s / t >= 7 s (reference code).
PUBLISHED = {
    "rccm": (0.8852, 0.7944, 0.6158),
    "rccm_ude": (0.9788, 0.3342, 0.1380),
    "geometric": (2.0848, 2.0848, 2.0848),
    "ccm": (2.2006, 0.9184, 0.8160),
}


@pytest.fixture(scope="module")
def published_study(tmp_path_factory):
    """The four cases on the imported published checkpoints (needs ../shared and the importer).

    The reference implementation's plant ignores the body-rate disturbance (its attitude is
    integrated from the commanded rates only): with omega_d acting, the geometric case differs by
    0.047 and RCCM/CCM by up to 2e-3; without it all three agree to < 1e-3. The UDE case uses
    the emulation of the reference's estimator and re-planned rates (`studies.quadrotor_spiral.reference_emulation`);
    the cases without UDE do not depend on it."""
    from tests.conftest import REFERENCE_FIXTURES

    if not REFERENCE_FIXTURES.is_dir():
        pytest.skip(f"needs the published checkpoints in {REFERENCE_FIXTURES}")
    importer = pytest.importorskip("studies.quadrotor_spiral.reference_import", reason="needs the importer")
    base = tmp_path_factory.mktemp("published")
    rccm, ccm = base / "rccm.pt", base / "ccm.pt"
    importer.import_reference(REFERENCE_FIXTURES / "rccm_model_best.pth.tar", rccm, kind="rccm")
    importer.import_reference(REFERENCE_FIXTURES / "ccm_model_best.pth.tar", ccm, kind="ccm")
    return run_case_study(rccm, ccm, rate_disturbance=False, ude_variant="reference")


@pytest.mark.slow
@pytest.mark.parametrize("case", ["rccm", "geometric", "ccm"])
def test_cross_check_against_the_published_runs(published_study, case: str) -> None:
    s = published_study.summaries[case]
    ours = (s.max_dev, s.max_dev_after_3s, s.max_dev_after_7s)
    assert np.allclose(ours, PUBLISHED[case], atol=1e-3, rtol=0), (case, ours)


@pytest.mark.slow
def test_cross_check_ude_against_the_published_run(published_study) -> None:
    """With the reference's sampled estimator (integral from zero, forward Euler, applied one
    sample late) and its re-planned rates (pitch rate -x_B* . j, yaw rate 0), the RCCM + UDE run
    agrees to 1e-3 like the other cases (published values are rounded to 1e-4; the rest is the
    plant integrator: the reference's quaternion RK4 against our Lie-group RK4). With our
    principled estimator and planner the maxima are 0.885 / 0.387 / 0.060 instead (see the
    table in `studies.quadrotor_spiral.reference_emulation`)."""
    s = published_study.summaries["rccm_ude"]
    ours = (s.max_dev, s.max_dev_after_3s, s.max_dev_after_7s)
    assert np.allclose(ours, PUBLISHED["rccm_ude"], atol=1e-3, rtol=0), ours
    assert published_study.provenance["settings"]["ude_variant"] == "reference"


@pytest.mark.parametrize("kwargs, message", [({"ude_variant": "euler"}, "ude_variant"),
                                             ({"ude_variant": "reference",
                                               "trajectory": Hover()}, "Spiral")])
def test_bad_ude_variant_raises(tmp_path, kwargs, message) -> None:
    ckpt = small_checkpoint(tmp_path / "rccm.pt", weight_scale=0.1)
    with pytest.raises(InputError, match=message):
        run_case_study(ckpt, None, t_final=0.1, **kwargs)

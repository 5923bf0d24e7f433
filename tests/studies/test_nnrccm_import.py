"""Importer of the NNRCCM planar-quadrotor checkpoints (formats `nnrccm-pvtol`,
`nnrccm-pvtol-ccm`), against the independent evaluation of `tests/studies/nnrccm_peer.py`.

Tolerances: both sides evaluate the same float32 weights in float64. W and u agree to round-off
(1e-10 relative to their largest entry; the angle passes through exp and atan2, ~1e-16). The
conditions: ours by forward-mode jvp and analytic pullbacks on the embedded state, the peer's by
autograd Jacobians in its chart; the inverse of W (cond(W) <= ~1e4 on these models) amplifies
round-off to ~1e-12 of the largest entry, so 1e-8 relative to each matrix's largest entry is
a safe bound that still catches any wrong term (the smallest terms checked, the disturbance's,
are ~1e-2 of the largest).
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from certify.cli.main import main
from rccm_verify.conditions.lmi import assemble
from rccm_verify.errors import CheckpointError
from rccm_verify.io.checkpoint import load_checkpoint
from studies.pvtol_nnrccm.importer import PEER_TO_OURS, import_nnrccm
from studies.pvtol_nnrccm.loader import load_nnrccm_file
from tests.studies.nnrccm_peer import PeerConditions, W_numpy, sample, u_numpy, weights

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "reference_nnrccm"
REL_NETS = 1e-10
REL_CONDITIONS = 1e-8
PERM = list(PEER_TO_OURS)


@pytest.fixture
def fixtures() -> Path:
    """Folder of the published NNRCCM checkpoints; skips when `../shared` is absent."""
    if not FIXTURES.is_dir():
        pytest.skip(f"NNRCCM fixtures not found at {FIXTURES}")
    return FIXTURES


def _close(ours: np.ndarray, peer: np.ndarray, rel: float) -> None:
    scale = max(float(np.abs(peer).max()), 1e-300)
    assert np.isfinite(ours).all()
    assert float(np.abs(ours - peer).max()) <= rel * scale, float(np.abs(ours - peer).max()) / scale


def _peer_view(block: np.ndarray) -> np.ndarray:
    """Our intrinsic `(q, q)` matrix in the peer's coordinate order."""
    return block[np.ix_(PERM, PERM)]


def _states(ckpt, x: np.ndarray) -> torch.Tensor:
    return ckpt.system.chart_to_state(torch.tensor(x, dtype=torch.float64))


def test_metric_and_controller_equal_the_numpy_rebuild(fixtures: Path, tmp_path: Path) -> None:
    import_nnrccm(fixtures / "model_best.pth.tar", tmp_path / "m.pt")
    ckpt = load_checkpoint(tmp_path / "m.pt")
    wt = weights(load_nnrccm_file(fixtures / "model_best.pth.tar"))
    x, xref, uref, _ = sample(64, np.random.default_rng(3))
    with torch.no_grad():
        W = ckpt.metric(_states(ckpt, x)).numpy()
        u = ckpt.controller(_states(ckpt, x), _states(ckpt, xref),
                            torch.tensor(uref)).numpy()
    for i in range(len(x)):
        _close(_peer_view(W[i]), W_numpy(wt, x[i]), REL_NETS)
        _close(u[i], u_numpy(wt, x[i], xref[i], uref[i]), REL_NETS)


@pytest.mark.parametrize("name, output", [("model_best.pth.tar", "state"),
                                          ("model_best_ref.pth.tar", "position")])
def test_robust_conditions_equal_the_peers_at_its_rate(fixtures: Path, tmp_path: Path,
                                                       name: str, output: str) -> None:
    prov = import_nnrccm(fixtures / name, tmp_path / "m.pt")
    ckpt = load_checkpoint(tmp_path / "m.pt")
    data = load_nnrccm_file(fixtures / name)
    lam_peer = data["args"]._lambda
    assert prov["output"] == output and ckpt.system.params.output == output
    assert ckpt.lam == lam_peer / 2 and ckpt.robust  # our 2 lam M is the peer's lambda M
    key = "alpha" if output == "state" else "alpha_ref"
    assert ckpt.alpha == data[key] and prov["stored_scalars"][key] == data[key]
    C = np.eye(6) if output == "state" else np.eye(6)[:2]
    peer = PeerConditions(weights(data))
    x, xref, uref, w = sample(6, np.random.default_rng(5))
    with torch.no_grad():
        b = assemble(ckpt.system, ckpt.metric, ckpt.controller, _states(ckpt, x),
                     _states(ckpt, xref), torch.tensor(uref), torch.tensor(w), ckpt.lam,
                     ckpt.alpha, ckpt.mu)
    q = 6
    for i in range(len(x)):
        ref = peer.at(x[i], xref[i], uref[i], w[i], lam_peer, ckpt.alpha, ckpt.mu, C)
        ccm = b.R1[i, :q, :q].numpy()
        mew = b.R1[i, :q, q:].numpy()
        cond1 = ccm + mew @ mew.T / ckpt.mu  # the Schur complement of R1's -mu I block
        _close(_peer_view(b.Ccm[i].numpy()), ref["Contraction"], REL_CONDITIONS)
        _close(_peer_view(cond1), ref["Cond1"], REL_CONDITIONS)
        _close(mew[PERM], ref["MBw"], REL_CONDITIONS)
        _close(_peer_view(b.R2[i, :q, :q].numpy()), ref["Cond2"], REL_CONDITIONS)
        _close(b.K[i].numpy() @ ckpt.system.S(_states(ckpt, x[i:i + 1]))[0].numpy()[:, PERM],
               ref["K"], REL_CONDITIONS)
        assert float(b.R2[i, q, q]) == pytest.approx(ckpt.alpha - ckpt.mu, rel=1e-15)


def test_ccm_baseline_is_a_plain_ccm_at_the_c3m_rate(fixtures: Path, tmp_path: Path) -> None:
    prov = import_nnrccm(fixtures / "model_best_CCM.pth.tar", tmp_path / "c.pt", robust=False)
    ckpt = load_checkpoint(tmp_path / "c.pt")
    data = load_nnrccm_file(fixtures / "model_best_CCM.pth.tar")
    assert not ckpt.robust and ckpt.lam == data["args"]._lambda  # C3M's 2 lambda M is ours
    assert ckpt.m_low == pytest.approx(1.0 / data["args"].w_ub) and prov["kind"] == "ccm"
    assert prov["precs"] == [float(v) for v in data["precs"]]
    peer = PeerConditions(weights(data))
    x, xref, uref, _ = sample(4, np.random.default_rng(7))
    zero = np.zeros((len(x), 1))
    with torch.no_grad():
        b = assemble(ckpt.system, ckpt.metric, ckpt.controller, _states(ckpt, x),
                     _states(ckpt, xref), torch.tensor(uref), torch.tensor(zero), ckpt.lam,
                     ckpt.alpha, ckpt.mu, robust=False)
    for i in range(len(x)):
        ref = peer.at(x[i], xref[i], uref[i], zero[i], 2 * ckpt.lam, 1.0, 1.0, np.eye(6))
        _close(_peer_view(b.Ccm[i].numpy()), ref["Contraction"], REL_CONDITIONS)


def test_analytic_derivatives_equal_the_generic_path(fixtures: Path, tmp_path: Path) -> None:
    """The chart networks' `forward_and_jvp` against `assemble`'s jvp/vjp of plain callables."""
    import_nnrccm(fixtures / "model_best.pth.tar", tmp_path / "m.pt")
    ckpt = load_checkpoint(tmp_path / "m.pt")
    x, xref, uref, w = sample(5, np.random.default_rng(11))
    args = (_states(ckpt, x), _states(ckpt, xref), torch.tensor(uref), torch.tensor(w),
            ckpt.lam, ckpt.alpha, ckpt.mu)
    with torch.no_grad():
        fast = assemble(ckpt.system, ckpt.metric, ckpt.controller, *args)
        slow = assemble(ckpt.system, lambda y: ckpt.metric(y),
                        lambda y, ys, us: ckpt.controller(y, ys, us), *args)
    for name in ("W", "Wdot", "K", "Ccm", "R1", "R2", "C1"):
        _close(getattr(fast, name).numpy(), getattr(slow, name).numpy(), 1e-12)


def test_provenance_records_the_source(fixtures: Path, tmp_path: Path) -> None:
    prov = import_nnrccm(fixtures / "model_best.pth.tar", tmp_path / "m.pt")
    ckpt = load_checkpoint(tmp_path / "m.pt")
    assert prov["source_sha256"].startswith("90ae1d8cf17b") and ckpt.provenance == prov
    assert prov["args"]["_lambda"] == 0.5 and prov["lambda_peer"] == 0.5
    assert prov["precs"] == [2.3870204240083694, 0.22284135199151933, 0.09744395292364061]
    assert "lam = lambda / 2" in prov["rate_convention"]
    assert ckpt.metric.spec.to_dict()["inputs"] == "chart"
    W = ckpt.metric(_states(ckpt, sample(256, np.random.default_rng(1))[0]))
    assert float(torch.linalg.eigvalsh(W)[:, -1].max()) <= 1.0 / ckpt.m_low  # global bound


def test_cli_import_and_wrong_output(fixtures: Path, tmp_path: Path, capsys) -> None:
    src = str(fixtures / "model_best_ref.pth.tar")
    assert main(["import", "nnrccm-pvtol", src, "--out", str(tmp_path / "p.pt")]) == 0
    assert load_checkpoint(tmp_path / "p.pt").system.params.output == "position"
    capsys.readouterr()
    assert main(["import", "nnrccm-pvtol", src, "--out", str(tmp_path / "q.pt"),
                 "--output", "velocity"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --output 'velocity'") and err.count("\n") == 1
    assert main(["import", "nnrccm-pvtol", src, "--out", str(tmp_path / "q.pt"),
                 "--output", "state"]) == 2
    assert "model_best.pth.tar" in capsys.readouterr().err
    assert not (tmp_path / "q.pt").exists()


def _torch_zip(pickled: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as archive:
        archive.writestr("archive/data.pkl", pickled)
        archive.writestr("archive/version", "3\n")
    return buf.getvalue()


def test_malicious_pickle_is_refused_in_one_line(tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    payload = f"cposix\nsystem\n(S'touch {marker}'\ntR.".encode()
    (tmp_path / "evil.pth.tar").write_bytes(_torch_zip(payload))
    with pytest.raises(CheckpointError) as info:
        load_nnrccm_file(tmp_path / "evil.pth.tar")
    message = str(info.value)
    assert "refused for safety" in message and "os.system" in message and "\n" not in message
    assert not marker.exists()


def test_pickled_module_is_refused(tmp_path: Path) -> None:
    payload = pickle.dumps(Path("x"), protocol=2)  # any class outside the allowed globals
    (tmp_path / "c.pth.tar").write_bytes(_torch_zip(payload))
    with pytest.raises(CheckpointError, match=r"refused for safety: .*pathlib"):
        load_nnrccm_file(tmp_path / "c.pth.tar")


def test_controller_file_is_refused(fixtures: Path) -> None:
    with pytest.raises(CheckpointError, match=r"model_PVTOL\.U_FUNC"):
        load_nnrccm_file(fixtures / "controller_best.pth.tar")


def test_points_in_the_peers_chart(fixtures: Path, tmp_path: Path) -> None:
    """`certify points --chart` reads (p_x, p_z, phi, v_x, v_z, phi_dot), the peer's order."""
    import_nnrccm(fixtures / "model_best.pth.tar", tmp_path / "m.pt")
    wt = weights(load_nnrccm_file(fixtures / "model_best.pth.tar"))
    x, xref, uref, w = sample(8, np.random.default_rng(13))
    np.savez(tmp_path / "p.npz", x=x, xstar=xref, ustar=uref, w=w)
    assert main(["points", str(tmp_path / "m.pt"), "--input", str(tmp_path / "p.npz"),
                 "--output", str(tmp_path / "o.npz"), "--lambda", "0.25", "--chart"]) == 0
    with np.load(tmp_path / "o.npz") as out:
        assert bool(out["in_domain"].all()) and float(out["lambda"]) == 0.25
        for i in range(len(x)):
            _close(_peer_view(out["W"][i]), W_numpy(wt, x[i]), REL_NETS)
            _close(out["u"][i], u_numpy(wt, x[i], xref[i], uref[i]), REL_NETS)


@pytest.mark.parametrize("report, source, output", [
    ("reference_nnrccm_pvtol", "model_best.pth.tar", "state"),
    ("reference_nnrccm_pvtol_position", "model_best_ref.pth.tar", "position"),
    ("reference_nnrccm_pvtol_ccm", "model_best_CCM.pth.tar", "state"),
])
def test_shipped_reports_record_the_fixture_they_came_from(report: str, source: str,
                                                           output: str) -> None:
    import json

    from rccm_verify.io.provenance import sha256_file

    path = Path(__file__).resolve().parents[2] / "reports" / report / "certificate.json"
    cert = json.loads(path.read_text(encoding="utf-8"))
    prov = cert["checkpoint"]["provenance"]
    assert prov["source_file"] == source and prov["output"] == output
    if (FIXTURES / source).is_file():
        assert prov["source_sha256"] == sha256_file(FIXTURES / source)
    # Every published model fails Ccm < 0 at points of its own domain at its own rate.
    assert cert["verdict"] == "VIOLATED" and cert["certified_gain"] is None
    assert {v["claim"] for v in cert["violations"]} >= {"Ccm"}

"""Importer of the public reference implementation's checkpoints.

The converted model is compared with an independent numpy evaluation written from the format's
description, not with our torch modules: W, u, and K = du/dx (by central differences
of the numpy controller). Tolerances: both sides evaluate the same float32 weights in float64,
so W and u agree to round-off (1e-10 relative to their size); K by central differences with
step 1e-6 has truncation error O(h^2 * |u'''|) ~ 1e-10 and round-off ~ 1e-16 / 1e-6 = 1e-10,
so 1e-6 absolute is a safe bound.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from certify.cli.main import main
from studies.quadrotor_spiral.reference_import import import_reference, infer_kind, load_reference_file
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.errors import CheckpointError
from rccm_verify.conditions.lmi import assemble

RCCM = "rccm_model_best.pth.tar"
CCM = "ccm_model_best.pth.tar"


def _np_reference(data: dict) -> tuple:
    """Independent numpy evaluation of the reference formulas."""
    f64 = lambda t: t.detach().cpu().numpy().astype(np.float64)  # noqa: E731
    w = {k: f64(v) for k, v in data["model_W"].items()}

    def sn(sd: dict, layer: str) -> np.ndarray:
        W = f64(sd[f"{layer}.weight_orig"])
        sigma = f64(sd[f"{layer}.weight_u"]) @ W @ f64(sd[f"{layer}.weight_v"])
        return W / sigma

    def mlp_sn(sd: dict, z: np.ndarray) -> np.ndarray:
        h = np.tanh(sn(sd, "0") @ z + f64(sd["0.bias"]))
        return sn(sd, "2") @ h + f64(sd["2.bias"])

    def W_of(x: np.ndarray) -> np.ndarray:
        out = w["2.weight"] @ np.tanh(w["0.weight"] @ x[3:15] + w["0.bias"])
        theta = out.reshape(9, 9)
        return theta.T @ theta + 0.1 * np.eye(9)

    def vee(S: np.ndarray) -> np.ndarray:
        return np.array([S[2, 1], S[0, 2], S[1, 0]])

    def u_of(x: np.ndarray, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        q = np.concatenate([x[3:15], xs[3:15]])
        A1 = mlp_sn(data["model_u_w1"], q).reshape(45, 9)
        A2 = mlp_sn(data["model_u_w2"], q).reshape(4, 45)
        R, Rs = x[6:15].reshape(3, 3), xs[6:15].reshape(3, 3)
        xe = np.concatenate([x[0:3] - xs[0:3], x[3:6] - xs[3:6], vee(0.5 * (Rs.T @ R - R.T @ Rs))])
        return A2 @ np.tanh(A1 @ xe) + us

    return W_of, u_of


@pytest.fixture
def converted(reference_fixtures, tmp_path):
    out = tmp_path / "ref_rccm.pt"
    import_reference(reference_fixtures / RCCM, out, kind="rccm")
    return out, load_reference_file(reference_fixtures / RCCM)


def _points(ckpt, n: int = 8):
    gen = torch.Generator().manual_seed(3)
    return ckpt.domain.sample(n, gen, torch.float64)


def test_converted_model_matches_independent_numpy_evaluation(converted):
    path, data = converted
    ckpt = load_checkpoint(path)
    W_np, u_np = _np_reference(data)
    s = _points(ckpt)
    with torch.no_grad():
        W = ckpt.metric(s.x).numpy()
        u = ckpt.controller(s.x, s.x_star, s.u_star).numpy()
    for i in range(s.x.shape[0]):
        x, xs, us = s.x[i].numpy(), s.x_star[i].numpy(), s.u_star[i].numpy()
        Wi = W_np(x)
        np.testing.assert_allclose(W[i], Wi, rtol=1e-10, atol=1e-10 * np.abs(Wi).max())
        np.testing.assert_allclose(u[i], u_np(x, xs, us), rtol=1e-10, atol=1e-10)


def test_converted_gain_K_matches_numpy_finite_differences(converted):
    path, data = converted
    ckpt = load_checkpoint(path)
    _, u_np = _np_reference(data)
    s = _points(ckpt, 3)
    blocks = assemble(ckpt.system, ckpt.metric, ckpt.controller, s.x, s.x_star, s.u_star, s.w,
                      ckpt.lam, ckpt.alpha, ckpt.mu)
    h = 1e-6
    for i in range(3):
        x, xs, us = s.x[i].numpy(), s.x_star[i].numpy(), s.u_star[i].numpy()
        K_fd = np.stack([(u_np(x + h * e, xs, us) - u_np(x - h * e, xs, us)) / (2 * h)
                         for e in np.eye(15)], axis=1)
        np.testing.assert_allclose(blocks.K[i].numpy(), K_fd, atol=1e-6)


def test_scalars_domain_and_provenance_are_recorded(converted):
    path, data = converted
    ckpt = load_checkpoint(path)
    assert ckpt.alpha == pytest.approx(data["alpha"], rel=0, abs=0)
    assert ckpt.mu == pytest.approx(data["miu"], rel=0, abs=0)
    assert ckpt.lam == pytest.approx(data["lambda"], rel=0, abs=0)
    assert ckpt.robust is True
    assert ckpt.system.params.tangent_scale == "unit"
    assert ckpt.domain.u_star.low[0] == pytest.approx(6.81)
    assert ckpt.domain.ref_rpy.high[2] == pytest.approx(np.pi + 0.1)
    assert len(ckpt.provenance["source_sha256"]) == 64
    assert ckpt.provenance["epoch"] == data["epoch"]
    assert ckpt.provenance["precs"][0] == pytest.approx(float(data["precs"][0]))


def test_converted_checkpoint_round_trips_bit_exactly(converted, tmp_path):
    path, _ = converted
    a = load_checkpoint(path)
    copy = tmp_path / "copy.pt"
    shutil.copy(path, copy)
    b = load_checkpoint(copy)
    s = _points(a, 4)
    with torch.no_grad():
        assert torch.equal(a.metric(s.x), b.metric(s.x))
        assert torch.equal(a.controller(s.x, s.x_star, s.u_star),
                           b.controller(s.x, s.x_star, s.u_star))


def test_ccm_kind_is_not_robust(reference_fixtures, tmp_path):
    out = tmp_path / "ref_ccm.pt"
    import_reference(reference_fixtures / CCM, out, kind="ccm")
    assert load_checkpoint(out).robust is False


def test_truncated_file_is_refused_in_one_line(reference_fixtures, tmp_path):
    bad = tmp_path / "truncated.pth.tar"
    bad.write_bytes((reference_fixtures / RCCM).read_bytes()[:5000])
    with pytest.raises(CheckpointError) as info:
        import_reference(bad, tmp_path / "out.pt")
    assert "\n" not in str(info.value)
    assert not (tmp_path / "out.pt").exists()


def test_foreign_pickle_objects_are_refused(tmp_path):
    import fractions

    bad = tmp_path / "foreign.pt"
    torch.save({"model_W": {}, "alpha": fractions.Fraction(1, 3)}, bad)
    with pytest.raises(CheckpointError, match="refused") as info:
        load_reference_file(bad)
    assert "\n" not in str(info.value)


def test_unexpected_key_and_shape_are_named(reference_fixtures, tmp_path):
    data = load_reference_file(reference_fixtures / RCCM)
    data.pop("optimizer")
    extra = dict(data, surprise=1.0)
    torch.save(extra, tmp_path / "extra.pt")
    with pytest.raises(CheckpointError, match="surprise"):
        import_reference(tmp_path / "extra.pt", tmp_path / "out.pt")
    wrong = dict(data)
    wrong["model_W"] = dict(data["model_W"], **{"0.weight": torch.zeros(128, 11)})
    torch.save(wrong, tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match=r"model_W\.0\.weight"):
        import_reference(tmp_path / "shape.pt", tmp_path / "out.pt")


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no such file"):
        import_reference(tmp_path / "absent.pth.tar", tmp_path / "out.pt")


def _moments(*shapes) -> dict:
    """An Adam optimizer state with one moment of each shape (0-d: alpha or mu)."""
    state = {i: {"step": torch.tensor(1.0), "exp_avg": torch.zeros(s), "exp_avg_sq": torch.zeros(s)}
             for i, s in enumerate(shapes)}
    return {"state": state, "param_groups": [{"lr": 1e-3, "params": list(state)}]}


def test_kind_is_read_from_which_parameters_were_trained():
    assert infer_kind({"optimizer": _moments((), (), (128, 12))}) == "rccm"
    assert infer_kind({"optimizer": _moments((128, 12), (128,))}) == "ccm"
    assert infer_kind({"optimizer": {"state": {}, "param_groups": []}}) is None
    assert infer_kind({}) is None


def test_reference_files_import_as_their_kind_without_kind_flag(reference_fixtures, tmp_path):
    for name, robust in ((RCCM, True), (CCM, False)):
        data = load_reference_file(reference_fixtures / name)
        assert infer_kind(data) == ("rccm" if robust else "ccm")
        prov = import_reference(reference_fixtures / name, tmp_path / "out.pt")
        assert prov["kind"] == ("rccm" if robust else "ccm")
        assert load_checkpoint(tmp_path / "out.pt").robust is robust


def test_ccm_file_is_not_turned_into_a_robust_checkpoint(reference_fixtures, tmp_path, capsys):
    out = tmp_path / "out.pt"
    with pytest.raises(CheckpointError, match="plain CCM.*never trained.*pass --kind ccm") as info:
        import_reference(reference_fixtures / CCM, out, kind="rccm")
    assert "\n" not in str(info.value) and not out.exists()
    assert main(["import-reference", str(reference_fixtures / CCM), "--out", str(out),
                 "--kind", "rccm"]) == 2
    assert not out.exists()
    # the other way round claims less: allowed, with a warning
    assert main(["import-reference", str(reference_fixtures / RCCM), "--out", str(out),
                 "--kind", "ccm"]) == 0
    assert "warning:" in capsys.readouterr().err and load_checkpoint(out).robust is False


def test_file_without_optimizer_state_needs_kind(reference_fixtures, tmp_path):
    data = load_reference_file(reference_fixtures / RCCM)
    data.pop("optimizer")
    torch.save(data, tmp_path / "bare.pt")
    with pytest.raises(CheckpointError, match="pass --kind rccm or --kind ccm"):
        import_reference(tmp_path / "bare.pt", tmp_path / "out.pt")
    kind = import_reference(tmp_path / "bare.pt", tmp_path / "out.pt", kind="rccm")["kind"]
    assert kind == "rccm"

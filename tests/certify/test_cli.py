"""Command-line behaviour of `python -m certify`: exit codes and one-line errors on bad input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from certify.cli.main import main
from tests.certify.small_checkpoint import small_checkpoint


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory):
    return small_checkpoint(tmp_path_factory.mktemp("cli") / "small.pt")


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: "), err
    assert "\n" not in err, err
    assert "Traceback" not in err
    return err


def _points_file(path, ckpt_path, n=5, seed=0):
    from rccm_verify.io.checkpoint import load_checkpoint

    ck = load_checkpoint(ckpt_path)
    s = ck.domain.sample(n, torch.Generator().manual_seed(seed), torch.float64)
    arrays = {"x": s.x.numpy(), "xstar": s.x_star.numpy(), "ustar": s.u_star.numpy(),
              "w": s.w.numpy()}
    np.savez(path, **arrays)
    return arrays


def test_missing_checkpoint_exits_2_with_one_line(tmp_path, capsys):
    assert main(["run", str(tmp_path / "absent.pt"), "--out", str(tmp_path / "o")]) == 2
    assert "absent.pt" in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_nan_weights_exit_2(tmp_path, capsys, ckpt_path):
    data = torch.load(ckpt_path, weights_only=True)
    data["metric"]["state_dict"]["layers.0.weight"][0, 0] = float("nan")
    bad = tmp_path / "nan.pt"
    torch.save(data, bad)
    assert main(["points", str(bad), "--input", "x.npz", "--output", "y.npz"]) == 2
    _one_line_error(capsys)


def test_points_writes_every_array_with_its_shape(tmp_path, capsys, ckpt_path):
    _points_file(tmp_path / "pts.npz", ckpt_path, n=5)
    out = tmp_path / "out.npz"
    assert main(["points", str(ckpt_path), "--input", str(tmp_path / "pts.npz"),
                 "--output", str(out)]) == 0
    with np.load(out) as r:
        assert r["W"].shape == (5, 9, 9) and r["u"].shape == (5, 4) and r["K"].shape == (5, 4, 15)
        for key in ("maxeig_ccm", "maxeig_r1_dual", "maxeig_c1", "mineig_r2", "mu0", "alpha0"):
            assert r[key].shape == (5,)
        # mu0 is NaN exactly where Ccm is not negative definite.
        assert np.array_equal(np.isnan(r["mu0"]), r["maxeig_ccm"] >= 0)


def test_off_manifold_rows_are_listed(tmp_path, capsys, ckpt_path):
    arrays = _points_file(tmp_path / "pts.npz", ckpt_path, n=6)
    arrays["x"][[1, 4], 6] += 1e-3
    np.savez(tmp_path / "bad.npz", **arrays)
    assert main(["points", str(ckpt_path), "--input", str(tmp_path / "bad.npz"),
                 "--output", str(tmp_path / "o.npz")]) == 2
    err = _one_line_error(capsys)
    assert "rows 1, 4" in err
    assert not (tmp_path / "o.npz").exists()


def test_wrong_shapes_and_nan_points_exit_2(tmp_path, capsys, ckpt_path):
    arrays = _points_file(tmp_path / "pts.npz", ckpt_path, n=4)
    np.savez(tmp_path / "shape.npz", **dict(arrays, ustar=arrays["ustar"][:, :3]))
    assert main(["points", str(ckpt_path), "--input", str(tmp_path / "shape.npz"),
                 "--output", str(tmp_path / "o.npz")]) == 2
    assert "ustar" in _one_line_error(capsys)
    w = arrays["w"].copy()
    w[0, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **dict(arrays, w=w))
    assert main(["points", str(ckpt_path), "--input", str(tmp_path / "nan.npz"),
                 "--output", str(tmp_path / "o.npz")]) == 2
    assert "NaN" in _one_line_error(capsys)


def test_empty_domain_file_exits_2(tmp_path, capsys, ckpt_path):
    from rccm_verify.systems.quadrotor.domain import default_domain

    boxes = default_domain().to_dict()
    boxes["err_vel"] = {"low": [0.5, -0.5, -0.5], "high": [-0.5, 0.5, 0.5]}
    text = "".join(f"[{name}]\nlow = {box['low']}\nhigh = {box['high']}\n"
                   for name, box in boxes.items())
    (tmp_path / "dom.toml").write_text(text, encoding="utf-8")
    assert main(["run", str(ckpt_path), "--domain", str(tmp_path / "dom.toml"),
                 "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert "empty box" in err and "err_vel" in err


def test_bad_lambda_flag_exits_2(tmp_path, capsys, ckpt_path):
    assert main(["run", str(ckpt_path), "--lambda", "fast", "--out", str(tmp_path / "o")]) == 2
    assert "--lambda" in _one_line_error(capsys)


def test_real_process_exit_code_and_single_stderr_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "certify", "run", str(tmp_path / "none.pt")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")


def test_unwritable_output_exits_2_with_one_line(tmp_path, capsys, ckpt_path):
    _points_file(tmp_path / "pts.npz", ckpt_path, n=2)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = blocker / "out.npz"  # parent is a regular file: the write fails with an OSError
    assert main(["points", str(ckpt_path), "--input", str(tmp_path / "pts.npz"),
                 "--output", str(out)]) == 2
    assert "cannot write" in _one_line_error(capsys)


def _planted_defect(monkeypatch) -> None:
    """Make `certify run`'s pipeline raise an exception no input can cause (a defect)."""
    import certify.pipeline

    def broken(*args, **kwargs):
        raise ZeroDivisionError("planted defect")

    monkeypatch.setattr(certify.pipeline, "certify_checkpoint", broken)


def test_a_defect_exits_4_with_one_line_never_1(tmp_path, capsys, ckpt_path, monkeypatch):
    """An exception that is not bad input is an internal error: exit 4, one line naming it, and
    never 1, which `run` reserves for VIOLATED."""
    from certify.cli.main import INTERNAL_ERROR_EXIT, TRACEBACK_ENV

    _planted_defect(monkeypatch)
    monkeypatch.delenv(TRACEBACK_ENV, raising=False)
    code = main(["run", str(ckpt_path), "--out", str(tmp_path / "o"), "--no-progress"])
    assert code == INTERNAL_ERROR_EXIT == 4
    err = _one_line_error(capsys)
    assert "internal error ZeroDivisionError" in err and "planted defect" in err
    assert not (tmp_path / "o" / "certificate.json").exists()


def test_the_traceback_variable_re_raises_the_defect(tmp_path, ckpt_path, monkeypatch):
    from certify.cli.main import TRACEBACK_ENV

    _planted_defect(monkeypatch)
    monkeypatch.setenv(TRACEBACK_ENV, "1")
    with pytest.raises(ZeroDivisionError, match="planted defect"):
        main(["run", str(ckpt_path), "--out", str(tmp_path / "o"), "--no-progress"])

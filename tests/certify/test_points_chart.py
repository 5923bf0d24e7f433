"""`python -m certify points --chart`: `x`, `xstar` given in the plant's chart coordinates give
the same values as the same points given as states (the quadrotor's `(p, v, roll, pitch,
yaw)`; the pvtol's peer-order chart is tested against the NNRCCM rebuild in
tests/studies/test_nnrccm_import.py). Tolerance 1e-9 relative: the two inputs differ by the
round trip `from_euler(to_euler(R))`, ~1e-15, and the conditions amplify it by cond(W) at most."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from certify.cli.main import main
from certify.sampling.points import read_points
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.lie.so3 import to_euler

CKPT = Path(__file__).resolve().parents[2] / "checkpoints" / "quadrotor_rccm.pt"


def _points(n: int = 6) -> dict[str, np.ndarray]:
    ckpt = load_checkpoint(CKPT)
    s = ckpt.domain.sample(n, torch.Generator().manual_seed(4), torch.float64)
    return {"x": s.x.numpy(), "xstar": s.x_star.numpy(), "ustar": s.u_star.numpy(),
            "w": s.w.numpy()}


def _chart(x: np.ndarray) -> np.ndarray:
    rpy = to_euler(torch.tensor(x[:, 6:15]).reshape(-1, 3, 3)).numpy()
    return np.concatenate([x[:, :6], rpy], axis=1)


def test_chart_points_equal_state_points(tmp_path: Path) -> None:
    states = _points()
    chart = dict(states, x=_chart(states["x"]), xstar=_chart(states["xstar"]))
    np.savez(tmp_path / "s.npz", **states)
    np.savez(tmp_path / "c.npz", **chart)
    for name, extra in (("s", []), ("c", ["--chart"])):
        assert main(["points", str(CKPT), "--input", str(tmp_path / f"{name}.npz"), "--output",
                     str(tmp_path / f"{name}_out.npz"), "--lambda", "0.8", *extra]) == 0
    with np.load(tmp_path / "s_out.npz") as a, np.load(tmp_path / "c_out.npz") as b:
        for key in ("W", "u", "maxeig_ccm", "mineig_r2", "maxeig_c1"):
            scale = max(float(np.abs(a[key]).max()), 1e-300)
            assert float(np.abs(a[key] - b[key]).max()) <= 1e-9 * scale, key
        assert bool(a["in_domain"].all()) and bool(b["in_domain"].all())


def test_chart_points_of_the_wrong_width_are_one_line(tmp_path: Path, capsys) -> None:
    np.savez(tmp_path / "s.npz", **_points())  # states (N, 15), not chart values (N, 9)
    assert main(["points", str(CKPT), "--input", str(tmp_path / "s.npz"), "--output",
                 str(tmp_path / "o.npz"), "--chart"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: x: expected shape (N, 9)") and err.count("\n") == 1


def test_chart_needs_a_system(tmp_path: Path) -> None:
    np.savez(tmp_path / "s.npz", **_points())
    with pytest.raises(InputError, match="chart coordinates need"):
        read_points(tmp_path / "s.npz", chart=True)

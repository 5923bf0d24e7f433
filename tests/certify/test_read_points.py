"""`certify.sampling.points.read_points`: a state whose attitude block is not a rotation is refused with
what is wrong (a reflection, or how far R^T R is from I) and how to project it onto SO(3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from certify.sampling.points import read_points
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.errors import InputError


def _arrays(n: int = 4) -> dict[str, np.ndarray]:
    s = default_domain().sample(n, torch.Generator().manual_seed(1), torch.float64)
    return {"x": s.x.numpy().copy(), "xstar": s.x_star.numpy().copy(),
            "ustar": s.u_star.numpy(), "w": s.w.numpy()}


def test_reflection_attitude_is_explained_not_just_tolerance(tmp_path) -> None:
    arrays = _arrays()
    arrays["x"][2, 12:15] *= -1.0  # flip the last row of R: det R = -1, still orthogonal
    np.savez(tmp_path / "p.npz", **arrays)
    with pytest.raises(InputError) as info:
        read_points(tmp_path / "p.npz")
    message = str(info.value)
    assert "x[:, 6:15] is not a rotation" in message and "rows 2" in message
    assert "det R = -1 (a reflection)" in message
    assert "project_to_rotation" in message and "\n" not in message


def test_non_orthogonal_attitude_reports_the_distance(tmp_path) -> None:
    arrays = _arrays()
    arrays["xstar"][1, 6] += 0.3
    np.savez(tmp_path / "p.npz", **arrays)
    with pytest.raises(InputError, match=r"xstar: .*row 1: .*\|R\^T R - I\| = 0\.\d+ > 1e-06"):
        read_points(tmp_path / "p.npz")

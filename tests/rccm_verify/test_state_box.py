"""Box points to quadrotor states (`rccm_verify.systems.quadrotor.state_box`); the box-from-domain cover itself is
tested with the gridding (tests/certify/test_gridding.py)."""

from __future__ import annotations

import pytest
import torch

from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.errors import InputError
from rccm_verify.lie.so3 import to_euler
from rccm_verify.systems.quadrotor.state_box import StateBox, box_from_domain, box_states, sample_box_states

# Euler angles recovered by to_euler away from gimbal lock (|pitch| <= 0.66 here): atan2/asin
# of float64 entries, a few ulp of pi.
TOL_ANGLE = 1e-12


def test_box_states_are_rotations_with_the_box_angles() -> None:
    box = box_from_domain(default_domain())
    x = sample_box_states(box, 500, torch.Generator().manual_seed(0))
    lo, hi = box.tensors()
    R = x[:, 6:15].reshape(-1, 3, 3)
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert float((R.transpose(1, 2) @ R - eye).abs().max()) < 1e-14
    assert float((torch.linalg.det(R) - 1).abs().max()) < 1e-14
    xi = torch.cat([x[:, 3:6], to_euler(R)], dim=1)
    assert bool((xi >= lo - TOL_ANGLE).all() and (xi <= hi + TOL_ANGLE).all())
    assert float(x[:, :3].abs().max()) == 0.0
    # the draws cover the box, not a corner of it: every coordinate spans most of its range
    span = (xi.amax(0) - xi.amin(0)) / torch.where(hi > lo, hi - lo, torch.ones_like(hi))
    assert bool((span > 0.9).all())


def test_same_seed_same_states_in_every_dtype() -> None:
    box = StateBox((0, 0, -1, -0.2, -0.2, -0.2), (1, 1, 1, 0.2, 0.2, 0.2))
    a = sample_box_states(box, 64, torch.Generator().manual_seed(5), dtype=torch.float32)
    b = sample_box_states(box, 64, torch.Generator().manual_seed(5), dtype=torch.float64)
    assert a.dtype == torch.float32 and torch.allclose(a.double(), b, atol=1e-6, rtol=0)
    c = sample_box_states(box, 64, torch.Generator().manual_seed(6))
    assert not torch.equal(b, c)


def test_bad_inputs_raise_input_error() -> None:
    box = box_from_domain(default_domain())
    with pytest.raises(InputError, match="positive integer"):
        sample_box_states(box, 0, torch.Generator())
    with pytest.raises(InputError, match=r"\(B, 6\)"):
        box_states(torch.zeros(3, 5, dtype=torch.float64))

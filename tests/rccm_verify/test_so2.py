"""Property tests of rccm_verify.lie.so2 against closed forms computed here independently
(`math.cos`/`math.sin`, `math.remainder` for the wrapped angle, scipy's polar decomposition).

Every closeness check also asserts that nothing is NaN (`torch.testing.assert_close` fails on
NaN against a number).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import polar

from rccm_verify.errors import UserError
from rccm_verify.lie import so2

# float64 round-off of cos/sin/atan2 of O(1) arguments is a few eps = 2.2e-16; 1e-12 leaves
# headroom for the handful of operations without hiding a formula error (those are >= 1e-8).
TOL64 = 1e-12
ANGLES = st.floats(-math.pi, math.pi, allow_nan=False, exclude_min=True)
ANY_ANGLE = st.floats(-50.0, 50.0, allow_nan=False)
f64 = torch.float64


def _wrap(a: float) -> float:
    """`a` wrapped to `(-pi, pi]`, independently of so2 (IEEE remainder, then -pi -> pi)."""
    r = math.remainder(a, 2.0 * math.pi)
    return math.pi if r <= -math.pi else r


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def test_hat_vee_and_exp_of_hat_generator() -> None:
    a = torch.linspace(-3.0, 3.0, 13, dtype=f64)
    K = so2.hat(a)
    torch.testing.assert_close(so2.vee(K), a, rtol=0, atol=0)
    torch.testing.assert_close(K, -K.transpose(-1, -2), rtol=0, atol=0)
    v = torch.tensor([1.0, 2.0], dtype=f64)  # hat(a) v = a (-v_y, v_x)
    torch.testing.assert_close(K @ v, a[:, None] * torch.tensor([-2.0, 1.0], dtype=f64))
    # d/dt exp(t a) at 0 is hat(a): central difference, O(h^2) = 1e-12 truncation
    h = 1e-6
    fd = (so2.exp(h * a) - so2.exp(-h * a)) / (2 * h)
    torch.testing.assert_close(fd, K, rtol=0, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(ANY_ANGLE)
def test_exp_matches_cos_sin_and_is_a_rotation(a: float) -> None:
    R = so2.exp(torch.tensor(a, dtype=f64))
    np.testing.assert_allclose(R.numpy(), _rot(a), rtol=0, atol=TOL64)
    torch.testing.assert_close(R.T @ R, torch.eye(2, dtype=f64), rtol=0, atol=TOL64)
    assert abs(float(torch.linalg.det(R)) - 1.0) <= TOL64
    assert bool(so2.is_rotation(R))


@settings(max_examples=100, deadline=None)
@given(ANGLES)
def test_log_inverts_exp_on_the_principal_branch(a: float) -> None:
    got = float(so2.log(so2.exp(torch.tensor(a, dtype=f64))))
    assert -math.pi < got <= math.pi
    # exp(log R) = R exactly up to round-off; log(exp a) = a except where a is within
    # round-off of -pi, which is the same rotation as pi
    assert abs(_wrap(got - a)) <= 1e-12


@settings(max_examples=100, deadline=None)
@given(ANY_ANGLE)
def test_log_wraps_any_angle(a: float) -> None:
    got = float(so2.log(so2.exp(torch.tensor(a, dtype=f64))))
    assert -math.pi < got <= math.pi
    assert abs(_wrap(got - _wrap(a))) <= 1e-12


@settings(max_examples=100, deadline=None)
@given(ANY_ANGLE, ANY_ANGLE)
def test_distance_is_symmetric_and_the_wrapped_difference(a: float, b: float) -> None:
    Ra, Rb = so2.exp(torch.tensor([a, b], dtype=f64)).unbind(0)
    d_ab, d_ba = float(so2.distance(Ra, Rb)), float(so2.distance(Rb, Ra))
    assert d_ab == pytest.approx(d_ba, abs=1e-12)
    assert 0.0 <= d_ab <= math.pi
    assert d_ab == pytest.approx(abs(_wrap(b - a)), abs=1e-12)


def test_batched_shapes_and_edges() -> None:
    a = torch.tensor([[0.0, 1e-9, -1e-9], [math.pi, -math.pi, 3.0]], dtype=f64)
    R = so2.exp(a)
    assert R.shape == (2, 3, 2, 2)
    got = so2.log(R)
    assert got.shape == (2, 3)
    assert float(got.min()) > -math.pi and float(got.max()) <= math.pi
    torch.testing.assert_close(got[0], a[0], rtol=0, atol=1e-15)  # tiny angles, no NaN
    torch.testing.assert_close(got[1], torch.tensor([math.pi, math.pi, 3.0], dtype=f64),
                               rtol=0, atol=TOL64)
    assert so2.is_rotation(R).all()
    assert so2.distance(R, R).abs().max() <= TOL64


def test_log_gradient_is_finite_and_is_the_angle_rate() -> None:
    a = torch.tensor([0.0, 0.5, -2.0, 3.1], dtype=f64, requires_grad=True)
    (grad,) = torch.autograd.grad(so2.log(so2.exp(a)).sum(), a)
    torch.testing.assert_close(grad, torch.ones_like(grad), rtol=0, atol=TOL64)


def test_is_rotation_rejects_reflections_scalings_and_nan() -> None:
    good = so2.exp(torch.tensor(0.3, dtype=f64))
    bad = torch.stack([good, torch.diag(torch.tensor([1.0, -1.0], dtype=f64)), 1.01 * good,
                       torch.full((2, 2), float("nan"), dtype=f64)])
    assert so2.is_rotation(bad).tolist() == [True, False, False, False]
    with pytest.raises(UserError, match=r"R is not a rotation .* at batch index 1, 2, 3"):
        so2.check_rotation(bad)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2, 2\)"):
        so2.is_rotation(torch.eye(3, dtype=f64))


def test_project_to_rotation_matches_polar_decomposition() -> None:
    gen = torch.Generator().manual_seed(7)
    base = so2.exp(torch.rand(20, generator=gen, dtype=f64) * 6.0 - 3.0)
    M = base + 0.05 * torch.randn(20, 2, 2, generator=gen, dtype=f64)
    got = so2.project_to_rotation(M)
    want = np.stack([polar(m)[0] for m in M.numpy()])  # nearest orthogonal (det > 0 here)
    np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=1e-12)

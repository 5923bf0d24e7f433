"""Property tests of rccm_verify.lie.so3 against scipy, finite differences and closed forms.

Samples: seeded random rotation vectors, near-identity (|phi| ~ 1e-7), across the series
threshold (|phi| ~ 0.1), and near pi (pi - 1e-4 ... pi exactly). Every closeness check also
asserts that nothing is NaN (`torch.testing.assert_close` fails on NaN vs a number).
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import polar
from scipy.spatial.transform import Rotation

from rccm_verify.lie import so3
from rccm_verify.errors import UserError

# float64 round-off of O(1) matrix products is a few eps = 2.2e-16; 1e-12 leaves headroom
# for the ~10 operations involved without hiding any formula error (those are >= 1e-8).
TOL64 = 1e-12


def _unit(n: int, gen: torch.Generator) -> torch.Tensor:
    return torch.nn.functional.normalize(torch.randn(n, 3, generator=gen), dim=-1)


def _samples(gen: torch.Generator) -> torch.Tensor:
    """Rotation vectors with |phi| < pi: random, tiny, around the series threshold, near pi."""
    n = _unit(200, gen)
    radii = torch.cat(
        (
            torch.rand(100, generator=gen) * (math.pi - 1e-3),
            torch.full((20,), 1e-7),
            torch.full((20,), 1e-12),
            0.1 + 0.02 * (torch.rand(40, generator=gen) - 0.5),
            math.pi - torch.logspace(-4, -2, 20),
        )
    )
    return n * radii[:, None]


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(1234)


def test_hat_vee_cross(gen: torch.Generator) -> None:
    v, w = torch.randn(2, 50, 3, generator=gen)
    K = so3.hat(v)
    torch.testing.assert_close(so3.vee(K), v, rtol=0, atol=0)
    torch.testing.assert_close(K @ w[..., None], torch.cross(v, w, dim=-1)[..., None])
    torch.testing.assert_close(K, -K.transpose(-1, -2), rtol=0, atol=0)


def test_exp_matches_scipy_and_is_orthonormal(gen: torch.Generator) -> None:
    phi = _samples(gen)
    R = so3.exp(phi)
    ref = torch.from_numpy(Rotation.from_rotvec(phi.numpy()).as_matrix())
    torch.testing.assert_close(R, ref, rtol=0, atol=TOL64)
    eye = torch.eye(3).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, rtol=0, atol=TOL64)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(len(R)), rtol=0, atol=TOL64)


def test_log_matches_scipy(gen: torch.Generator) -> None:
    R = torch.from_numpy(Rotation.random(300, random_state=7).as_matrix())
    ref = torch.from_numpy(Rotation.from_matrix(R.numpy()).as_rotvec())
    torch.testing.assert_close(so3.log(R), ref, rtol=0, atol=1e-10)


def test_log_exp_roundtrip(gen: torch.Generator) -> None:
    phi = _samples(gen)
    # log is conditioned like 1/(pi - |phi|) only in the axis sign; at pi - 1e-4 rounding of
    # R (~1e-16) moves phi by <= 1e-12, well under this bound.
    torch.testing.assert_close(so3.log(so3.exp(phi)), phi, rtol=0, atol=1e-10)


def test_exp_log_roundtrip_including_pi(gen: torch.Generator) -> None:
    R = torch.from_numpy(Rotation.random(200, random_state=3).as_matrix())
    n = _unit(60, gen)
    eps = torch.tensor([0.0, 1e-15, 1e-10, 1e-7, 1e-4, -1e-7])
    near_pi = so3.exp((n[:, None] * (math.pi - eps)[None, :, None]).reshape(-1, 3))
    near_id = so3.exp(n * 1e-7)
    for Rs in (R, near_pi, near_id):
        phi = so3.log(Rs)
        assert bool((phi.norm(dim=-1) <= math.pi + 1e-12).all())
        torch.testing.assert_close(so3.exp(phi), Rs, rtol=0, atol=TOL64)


def test_log_at_pi_gives_axis_up_to_sign() -> None:
    axes = torch.eye(3)
    phi = so3.log(so3.exp(math.pi * axes))
    torch.testing.assert_close(phi.abs(), math.pi * axes, rtol=0, atol=TOL64)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1.8, 1.8, allow_nan=False), min_size=3, max_size=3))
def test_log_exp_hypothesis(v: list[float]) -> None:
    phi = torch.tensor(v, dtype=torch.float64)
    torch.testing.assert_close(so3.log(so3.exp(phi)), phi, rtol=0, atol=1e-10)


def test_right_jacobian_matches_finite_difference(gen: torch.Generator) -> None:
    phi = _samples(gen)[::3]
    h = 1e-5
    R_inv = so3.exp(phi).transpose(-1, -2)
    cols = []
    for j in range(3):
        d = torch.zeros(3)
        d[j] = h
        plus = so3.log(R_inv @ so3.exp(phi + d))
        minus = so3.log(R_inv @ so3.exp(phi - d))
        cols.append((plus - minus) / (2 * h))
    fd = torch.stack(cols, -1)
    # central difference: O(h^2) = 1e-10 truncation plus eps/h ~ 1e-11 rounding.
    torch.testing.assert_close(so3.right_jacobian(phi), fd, rtol=0, atol=1e-8)


def test_right_jacobian_inv_matches_log_derivative(gen: torch.Generator) -> None:
    # d/d delta log(exp(phi) exp(delta)) at 0 equals Jr(phi)^-1, an independent characterisation.
    phi = _samples(gen)[:140:2]  # stay away from pi, where Jr^-1 blows up like 1/(pi-|phi|)
    h = 1e-5
    R = so3.exp(phi)
    cols = []
    for j in range(3):
        d = torch.zeros(3)
        d[j] = h
        cols.append((so3.log(R @ so3.exp(d)) - so3.log(R @ so3.exp(-d))) / (2 * h))
    fd = torch.stack(cols, -1)
    torch.testing.assert_close(so3.right_jacobian_inv(phi), fd, rtol=0, atol=1e-8)
    eye = torch.eye(3).expand(len(phi), 3, 3)
    torch.testing.assert_close(so3.right_jacobian_inv(phi) @ so3.right_jacobian(phi), eye)


def _mp_coefficients(phi: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    """Coefficients of (K, K^2) in exp, Jr, Jr^-1 from 40-digit closed forms (mpmath)."""
    with mpmath.workdps(40):
        t = mpmath.sqrt(sum(mpmath.mpf(float(c)) ** 2 for c in phi))
        exp_c = [mpmath.sin(t) / t, (1 - mpmath.cos(t)) / t**2]
        jr_c = [-(1 - mpmath.cos(t)) / t**2, (t - mpmath.sin(t)) / t**3]
        jri_c = [mpmath.mpf(1) / 2, 1 / t**2 - (1 + mpmath.cos(t)) / (2 * t * mpmath.sin(t))]
        exp_f, jr_f, jri_f = ([float(c) for c in cs] for cs in (exp_c, jr_c, jri_c))
        return exp_f, jr_f, jri_f


def test_series_and_closed_forms_against_high_precision(gen: torch.Generator) -> None:
    # Radii from 1e-8 to 3, dense around the series threshold |phi| = 0.1; the reference is
    # independent of every branch choice in so3, so float64 rounding (~1e-16) is all we allow.
    radii = torch.cat((torch.logspace(-8, 0.5, 40), 0.1 * (1 + torch.linspace(-1e-3, 1e-3, 9))))
    phi = _unit(len(radii), gen) * radii[:, None]
    K = so3.hat(phi)
    K2 = K @ K
    refs = [[], [], []]
    for p in phi.numpy():
        for ref, c in zip(refs, _mp_coefficients(p)):
            ref.append(c)
    eye = torch.eye(3).expand_as(K)
    for fn, ref in zip((so3.exp, so3.right_jacobian, so3.right_jacobian_inv), refs):
        c1, c2 = torch.tensor(ref).T[..., None, None]
        torch.testing.assert_close(fn(phi), eye + c1 * K + c2 * K2, rtol=0, atol=2e-15)


def test_log_against_high_precision(gen: torch.Generator) -> None:
    radii = torch.cat((torch.logspace(-8, 0.49, 30), 0.1 * (1 + torch.linspace(-1e-3, 1e-3, 5))))
    R = so3.exp(_unit(len(radii), gen) * radii[:, None])
    ref = []
    with mpmath.workdps(40):
        for Ri in R.numpy():
            M = mpmath.matrix(Ri.tolist())
            s = [(M[2, 1] - M[1, 2]) / 2, (M[0, 2] - M[2, 0]) / 2, (M[1, 0] - M[0, 1]) / 2]
            sn = mpmath.sqrt(sum(x**2 for x in s))
            theta = mpmath.atan2(sn, (M[0, 0] + M[1, 1] + M[2, 2] - 1) / 2)
            ref.append([float(theta / sn * x) for x in s])
    torch.testing.assert_close(so3.log(R), torch.tensor(ref), rtol=0, atol=2e-15)


@pytest.mark.parametrize("fn", ["exp", "right_jacobian", "right_jacobian_inv"])
def test_gradients_match_finite_differences(fn: str, gen: torch.Generator) -> None:
    phi = torch.cat((_samples(gen)[:160:8], torch.tensor([[1e-7, -2e-7, 3e-8], [0.1, 0.0, 0.0]])))
    phi.requires_grad_(True)
    assert torch.autograd.gradcheck(getattr(so3, fn), (phi,), eps=1e-6, atol=1e-7)


def test_log_gradient_matches_finite_difference(gen: torch.Generator) -> None:
    phi = torch.cat((_samples(gen)[:100:10], torch.tensor([[1e-7, 2e-7, 0.0], [2.9, 0.1, 0.0]])))
    R = so3.exp(phi).requires_grad_(True)
    # perturbations of R leave SO(3), so this checks log as a function on 3x3 matrices.
    assert torch.autograd.gradcheck(so3.log, (R,), eps=1e-7, atol=1e-6)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("angle", [0.0, 1e-7, math.pi])
def test_values_and_gradients_finite_at_zero_and_pi(dtype: torch.dtype, angle: float) -> None:
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -0.5, 0.8], dtype=dtype), dim=0)
    phi = (angle * axis).clone().requires_grad_(True)
    R_star = so3.exp(torch.tensor([0.1, 0.2, -0.3], dtype=dtype))
    outputs = {
        "exp": lambda p: so3.exp(p),
        "log_exp": lambda p: so3.log(so3.exp(p)),
        "jr": so3.right_jacobian,
        "jr_inv": so3.right_jacobian_inv,
        "euler": lambda p: so3.to_euler(so3.exp(p)),
        "att": lambda p: so3.attitude_error(so3.exp(p), R_star),
    }
    for name, fn in outputs.items():
        out = fn(phi)
        assert out.dtype == dtype, name
        assert bool(torch.isfinite(out).all()), name
        (grad,) = torch.autograd.grad(out.sum(), phi)
        assert bool(torch.isfinite(grad).all()), name
    R = so3.exp(phi.detach()).requires_grad_(True)
    (grad,) = torch.autograd.grad(so3.log(R).sum(), R)
    assert bool(torch.isfinite(grad).all())


def test_from_euler_matches_scipy_and_roundtrips(gen: torch.Generator) -> None:
    lo = torch.tensor([-math.pi, -math.pi / 2 + 1e-3, -math.pi])
    rpy = lo + torch.rand(200, 3, generator=gen) * (-2 * lo)
    R = so3.from_euler(rpy)
    # scipy extrinsic "xyz" applies roll, then pitch, then yaw about fixed axes: Rz Ry Rx.
    ref = torch.from_numpy(Rotation.from_euler("xyz", rpy.numpy()).as_matrix())
    torch.testing.assert_close(R, ref, rtol=0, atol=TOL64)
    # near |pitch| = pi/2 - 1e-3 roll/yaw are conditioned like 1/cos(pitch) ~ 1e3.
    torch.testing.assert_close(so3.to_euler(R), rpy, rtol=0, atol=1e-9)


def test_to_euler_at_gimbal_lock() -> None:
    rpy = torch.tensor([[0.4, math.pi / 2, 1.0], [0.3, -math.pi / 2, -0.5]])
    R = so3.from_euler(rpy)
    back = so3.to_euler(R)
    assert bool(torch.isfinite(back).all())
    torch.testing.assert_close(so3.from_euler(back), R, rtol=0, atol=1e-7)


def test_project_to_rotation(gen: torch.Generator) -> None:
    R = torch.from_numpy(Rotation.random(50, random_state=5).as_matrix())
    torch.testing.assert_close(so3.project_to_rotation(R), R, rtol=0, atol=TOL64)
    M = R + 0.2 * torch.randn(50, 3, 3, generator=gen)
    P = so3.project_to_rotation(M)
    assert bool(so3.is_rotation(P, tol=1e-10).all())
    for i in range(len(M)):
        U, _ = polar(M[i].numpy())  # scipy polar factor: nearest orthogonal matrix
        if np.linalg.det(U) > 0:
            torch.testing.assert_close(P[i], torch.from_numpy(U), rtol=0, atol=1e-10)
    # local optimality of tr(M^T P) over SO(3), which also covers det(M) < 0 inputs
    M_neg = M * torch.tensor([1.0, 1.0, -1.0])
    P_neg = so3.project_to_rotation(M_neg)
    assert bool(so3.is_rotation(P_neg, tol=1e-10).all())
    best = (M_neg * P_neg).sum((-2, -1))
    for _ in range(5):
        Q = P_neg @ so3.exp(1e-2 * torch.randn(50, 3, generator=gen))
        assert bool(((M_neg * Q).sum((-2, -1)) <= best + 1e-12).all())


def test_is_and_check_rotation() -> None:
    R = so3.exp(torch.tensor([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    bad = R.clone()
    bad[1] = bad[1] * 1.01
    bad[2, 0, 0] = float("nan")
    assert so3.is_rotation(R).tolist() == [True, True, True]
    assert so3.is_rotation(bad).tolist() == [True, False, False]
    assert not bool(so3.is_rotation(-torch.eye(3)))  # det = -1
    so3.check_rotation(R)
    with pytest.raises(ValueError, match=r"R_ref is not a rotation .* index 1, 2$") as info:
        so3.check_rotation(bad, name="R_ref")
    assert isinstance(info.value, UserError)
    with pytest.raises(ValueError, match="shape"):
        so3.check_rotation(torch.eye(4))


def test_attitude_error_closed_form(gen: torch.Generator) -> None:
    R_star = torch.from_numpy(Rotation.random(40, random_state=9).as_matrix())
    phi = _samples(gen)[:40]
    e = so3.attitude_error(R_star @ so3.exp(phi), R_star)
    # R*^T R = exp(phi), whose antisymmetric part is sin|phi| hat(phi/|phi|).
    t = phi.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(e, torch.sin(t) * phi / t, rtol=0, atol=TOL64)
    zero = so3.attitude_error(R_star, R_star)
    torch.testing.assert_close(zero, torch.zeros(40, 3), rtol=0, atol=TOL64)


def test_arbitrary_batch_shape_and_dtype(gen: torch.Generator) -> None:
    phi = torch.randn(2, 3, 4, 3, generator=gen, dtype=torch.float32)
    R = so3.exp(phi)
    assert R.shape == (2, 3, 4, 3, 3) and R.dtype == torch.float32
    assert so3.log(R).shape == phi.shape
    assert so3.right_jacobian(phi).shape == R.shape
    assert so3.is_rotation(R, tol=1e-5).shape == (2, 3, 4)
    assert so3.to_euler(R).shape == phi.shape
    flat = so3.exp(phi.reshape(-1, 3)).reshape(R.shape)
    torch.testing.assert_close(R, flat)


def test_projection_is_the_closest_rotation_against_random_rotations(gen: torch.Generator) -> None:
    """||M - P||_F <= ||M - Q||_F for P = project_to_rotation(M) and 2000 random rotations Q,
    for matrices near SO(3), far from it and with det M < 0; a rotation is left unchanged."""
    Q = torch.from_numpy(Rotation.random(2000, random_state=11).as_matrix())
    R = torch.from_numpy(Rotation.random(20, random_state=12).as_matrix())
    torch.testing.assert_close(so3.project_to_rotation(R), R, rtol=0, atol=TOL64)
    M = torch.cat((R + 0.05 * torch.randn(20, 3, 3, generator=gen, dtype=R.dtype),
                   3.0 * torch.randn(20, 3, 3, generator=gen, dtype=R.dtype),
                   -R))  # det -1: the nearest rotation is not the polar factor
    P = so3.project_to_rotation(M)
    assert bool(so3.is_rotation(P, tol=1e-10).all())
    dist_p = torch.linalg.matrix_norm(M - P)  # (60,)
    dist_q = torch.linalg.matrix_norm(M[:, None] - Q[None])  # (60, 2000)
    assert bool((dist_p[:, None] <= dist_q + TOL64).all())


@pytest.mark.parametrize("matrix, words", [
    (torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)), "det R = -1 (a reflection)"),
    (torch.eye(3, dtype=torch.float64) + 0.3 * torch.triu(torch.ones(3, 3, dtype=torch.float64), 1),
     "|R^T R - I| = 0.3"),
    (torch.full((3, 3), float("nan"), dtype=torch.float64), "NaN or inf"),
])
def test_non_rotation_is_explained_with_a_fix(matrix: torch.Tensor, words: str) -> None:
    text = so3.rotation_defect(matrix)
    assert words in text and "\n" not in text
    if "NaN" not in words:
        assert "project_to_rotation" in text and "det(U V^T)" in text
    assert so3.rotation_defect(so3.exp(torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64))) == ""

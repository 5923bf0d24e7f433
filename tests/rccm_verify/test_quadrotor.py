"""Physics and structure tests of the quadrotor on R^6 x SO(3), in both tangent conventions.

Independent references: finite differences of `R exp(t omega)` for the attitude kinematics,
central finite differences for every Jacobian, closed forms of S^T S and P_S, forward-mode
derivatives of the constraint h along each vector field.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from torch.func import jacfwd, jvp, vmap

from rccm_verify.lie import so3
from rccm_verify.errors import ConfigError, UserError
from rccm_verify.systems.quadrotor.dynamics import (
    POS,
    ROT,
    VEL,
    Quadrotor,
    QuadrotorParams,
    split_state,
    state_from,
)
from rccm_verify.systems.base import ControlAffineSystem, make_system

# Products of O(1) entries in float64: a few eps = 2.2e-16 of rounding (e.g. sqrt(2)/sqrt(2)).
EXACT64 = 1e-15
# Identities that rely on R^T R = I: R from so3.exp is orthonormal to ~5 eps, Gram products of
# its columns add a few eps more.
ORTHO64 = 1e-14
SCALES = ["unit", "paper"]


@pytest.fixture(params=SCALES)
def quad(request: pytest.FixtureRequest) -> Quadrotor:
    return Quadrotor(QuadrotorParams(tangent_scale=request.param, gravity=9.7, Q=(1.0, 2.0, 3.0)))


def _states(n: int = 16, seed: int = 0, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    phi = torch.randn(n, 3, generator=gen, dtype=dtype) * 1.5
    p, v = torch.randn(2, n, 3, generator=gen, dtype=dtype)
    return state_from(p, v, so3.exp(phi))


def _fields(sys: Quadrotor, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """f, b_i, b_w,j evaluated at x, each (B, n)."""
    out = {"f": sys.f(x)}
    out.update({f"b{i}": sys.B(x)[..., i] for i in range(sys.m)})
    out.update({f"bw{j}": sys.B_w(x)[..., j] for j in range(sys.p)})
    return out


def test_shapes_and_dtype(quad: Quadrotor) -> None:
    for dtype in (torch.float32, torch.float64):
        x = _states(4, dtype=dtype)
        u = torch.zeros(4, 4, dtype=dtype)
        shapes = {
            "f": (quad.f(x), (4, 15)), "B": (quad.B(x), (4, 15, 4)),
            "B_w": (quad.B_w(x), (4, 15, 6)), "g": (quad.g(x, u), (4, 7)),
            "C": (quad.C(x, u), (4, 7, 15)), "D": (quad.D(x, u), (4, 7, 4)),
            "S": (quad.S(x), (4, 15, 9)), "P_S": (quad.P_S(x), (4, 15, 9)),
            "E": (quad.E(x), (4, 9, 4)), "E_w": (quad.E_w(x), (4, 9, 6)),
            "E_perp": (quad.E_perp(x), (4, 9, 5)), "h": (quad.h(x), (4, 6)),
            "eps": (quad.eps(x, x), (4, 9)), "project": (quad.project(x), (4, 15)),
        }
        for name, (value, shape) in shapes.items():
            assert value.shape == shape, name
            assert value.dtype == dtype, name


def test_state_roundtrip_and_slices() -> None:
    x = _states(5)
    p, v, R = split_state(x)
    torch.testing.assert_close(state_from(p, v, R), x, rtol=0, atol=0)
    torch.testing.assert_close(R.reshape(5, 9), x[:, ROT], rtol=0, atol=0)  # row-major vec
    torch.testing.assert_close(p, x[:, POS], rtol=0, atol=0)
    torch.testing.assert_close(v, x[:, VEL], rtol=0, atol=0)


def test_B_equals_S_E_and_B_w_equals_S_E_w(quad: Quadrotor) -> None:
    x = _states()
    S = quad.S(x)
    torch.testing.assert_close(S @ quad.E(x), quad.B(x), rtol=0, atol=EXACT64)
    torch.testing.assert_close(S @ quad.E_w(x), quad.B_w(x), rtol=0, atol=EXACT64)


def test_E_perp_annihilates_E_and_has_full_rank(quad: Quadrotor) -> None:
    x = _states()
    E, Ep = quad.E(x), quad.E_perp(x)
    torch.testing.assert_close(Ep.mT @ E, torch.zeros(16, 5, 4), rtol=0, atol=ORTHO64)
    torch.testing.assert_close(Ep.mT @ Ep, torch.eye(5).expand(16, 5, 5), rtol=0, atol=ORTHO64)
    assert bool((torch.linalg.matrix_rank(Ep) == quad.q - quad.m).all())
    # together with E they span the whole tangent space
    assert bool((torch.linalg.matrix_rank(torch.cat((E, Ep), -1)) == quad.q).all())


def test_tangent_basis_gram_and_left_inverse(quad: Quadrotor) -> None:
    x = _states()
    S, P = quad.S(x), quad.P_S(x)
    rot_gram = 1.0 if quad.params.tangent_scale == "unit" else 2.0
    gram = torch.diag(torch.tensor([1.0] * 6 + [rot_gram] * 3)).expand(16, 9, 9)
    torch.testing.assert_close(S.mT @ S, gram, rtol=0, atol=ORTHO64)
    torch.testing.assert_close(P.mT @ S, torch.eye(9).expand(16, 9, 9), rtol=0, atol=ORTHO64)
    # closed form P_S = S gram^-1 (independent of the generic solve)
    torch.testing.assert_close(P, S @ torch.linalg.inv(gram), rtol=0, atol=ORTHO64)


def test_closed_form_P_S_and_xdot_equal_the_generic_defaults(quad: Quadrotor) -> None:
    """The overrides against the base class: Cholesky solve for P_S, f + B u + B_w w for xdot."""
    x = _states()
    gen = torch.Generator().manual_seed(5)
    u, w = torch.randn(16, 4, generator=gen), torch.randn(16, 6, generator=gen)
    # O(1) entries, a 9 x 9 Cholesky solve and sums of 4-6 products: a few eps.
    torch.testing.assert_close(quad.P_S(x), ControlAffineSystem.P_S(quad, x), rtol=0, atol=ORTHO64)
    if quad.params.tangent_scale == "unit":
        assert torch.equal(quad.P_S(x), quad.S(x))  # S^T S = I: P_S is S itself
    for dist in (w, None):
        torch.testing.assert_close(quad.xdot(x, u, dist), ControlAffineSystem.xdot(quad, x, u, dist),
                                   rtol=0, atol=ORTHO64)


def test_conventions_related_by_known_rescaling() -> None:
    x = _states()
    unit, paper = (Quadrotor(QuadrotorParams(tangent_scale=s)) for s in SCALES)
    Dm = torch.diag(torch.tensor([1.0] * 6 + [math.sqrt(2.0)] * 3)).expand(16, 9, 9)
    torch.testing.assert_close(unit.S(x) @ Dm, paper.S(x), rtol=0, atol=EXACT64)
    torch.testing.assert_close(Dm @ paper.E(x), unit.E(x), rtol=0, atol=EXACT64)
    torch.testing.assert_close(Dm @ paper.E_w(x), unit.E_w(x), rtol=0, atol=EXACT64)
    torch.testing.assert_close(unit.B(x), paper.B(x), rtol=0, atol=0)
    torch.testing.assert_close(unit.E_perp(x), paper.E_perp(x), rtol=0, atol=0)


def test_vector_fields_are_tangent(quad: Quadrotor) -> None:
    x = _states()
    for name, field in _fields(quad, x).items():
        _, dh = jvp(quad.h, (x,), (field,))
        torch.testing.assert_close(dh, torch.zeros_like(dh), rtol=0, atol=1e-14, msg=name)
    for k in range(quad.q):
        _, dh = jvp(quad.h, (x,), (quad.S(x)[..., k],))
        torch.testing.assert_close(dh, torch.zeros_like(dh), rtol=0, atol=1e-14, msg=f"S{k}")
    # control: the radial direction vec(R) leaves SO(3), so this check can fail
    radial = torch.cat((torch.zeros(16, 6), x[:, ROT]), -1)
    _, dh = jvp(quad.h, (x,), (radial,))
    assert float(dh.abs().amax()) > 1.0


def test_h_vanishes_exactly_on_rotations(quad: Quadrotor) -> None:
    x = _states()
    torch.testing.assert_close(quad.h(x), torch.zeros(16, 6), rtol=0, atol=1e-14)
    R = torch.diag(torch.tensor([1.1, 1.0, 1.0]))
    R[0, 1] = 0.2
    h = quad.h(state_from(torch.zeros(1, 3), torch.zeros(1, 3), R[None]))
    # R^T R - I = [[0.21, 0.22, 0], [0.22, 0.04, 0], [0, 0, 0]]
    torch.testing.assert_close(h[0], torch.tensor([0.21, 0.22, 0.0, 0.04, 0.0, 0.0]))


def test_dynamics_match_kinematics(quad: Quadrotor) -> None:
    x = _states()
    gen = torch.Generator().manual_seed(3)
    u, w = torch.randn(16, 4, generator=gen), torch.randn(16, 6, generator=gen)
    xd = quad.xdot(x, u, w)
    p, v, R = split_state(x)
    torch.testing.assert_close(xd[:, POS], v, rtol=0, atol=0)
    g_I = torch.tensor([0.0, 0.0, -9.7])
    torch.testing.assert_close(xd[:, VEL], g_I + u[:, :1] * R[..., :, 2] + w[:, :3])
    # Rdot = R hat(omega + omega_d), against a central difference of t -> R exp(t omega)
    omega, h = u[:, 1:] + w[:, 3:], 1e-5
    fd = (R @ so3.exp(h * omega) - R @ so3.exp(-h * omega)) / (2 * h)
    # O(h^2 |omega|^3) truncation ~ 1e-9 for |omega| ~ 3, plus eps/h ~ 1e-11 rounding
    torch.testing.assert_close(xd[:, ROT], fd.reshape(16, 9), rtol=0, atol=1e-8)


def test_hover_is_a_fixed_point(quad: Quadrotor) -> None:
    x = state_from(torch.tensor([[1.0, -2.0, 3.0]]), torch.zeros(1, 3), torch.eye(3)[None])
    u = torch.tensor([[9.7, 0.0, 0.0, 0.0]])  # thrust/m = gravity of the fixture
    xd = quad.xdot(x, u, torch.zeros(1, 6))
    torch.testing.assert_close(xd, torch.zeros(1, 15), rtol=0, atol=0)
    u_off = u + torch.tensor([[0.1, 0.0, 0.0, 0.0]])
    assert float(quad.xdot(x, u_off, torch.zeros(1, 6)).abs().amax()) > 0.05


def _fd_jacobian(fn, x: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    """Central finite-difference Jacobian `(B, *out, n)` of a batched fn of `x (B, n)`."""
    cols = []
    for k in range(x.shape[-1]):
        e = torch.zeros_like(x)
        e[:, k] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return torch.stack(cols, -1)


def _ad_jacobian(fn, x: torch.Tensor) -> torch.Tensor:
    return vmap(jacfwd(lambda xi: fn(xi[None])[0]))(x)


def test_field_jacobians_match_finite_differences(quad: Quadrotor) -> None:
    x = _states(6)
    fns = {"f": quad.f, "B": quad.B, "B_w": quad.B_w, "S": quad.S, "E": quad.E,
           "E_perp": quad.E_perp, "P_S": quad.P_S, "h": quad.h}
    for name, fn in fns.items():
        # polynomial fields (and the smooth P_S): central FD error O(h^2) + eps/h ~ 1e-10
        ad, fd = _ad_jacobian(fn, x), _fd_jacobian(fn, x)
        torch.testing.assert_close(ad, fd, rtol=0, atol=1e-8, msg=name)


def test_P_S_jacobian_finite_at_identity_rotation(quad: Quadrotor) -> None:
    # regression: vmap(jacfwd(.)) through torch.linalg.solve gave NaN where S^T S == I exactly
    x = state_from(torch.randn(3, 3), torch.randn(3, 3), torch.eye(3).expand(3, 3, 3))
    ad = _ad_jacobian(quad.P_S, x)
    assert bool(torch.isfinite(ad).all())
    torch.testing.assert_close(ad, _fd_jacobian(quad.P_S, x), rtol=0, atol=1e-8)


def test_output_jacobians(quad: Quadrotor) -> None:
    x = _states(6)
    u = torch.randn(6, 4)
    Q = torch.tensor(quad.params.Q)
    torch.testing.assert_close(quad.g(x, u)[:, :3], Q * x[:, POS], rtol=0, atol=0)
    C_fd = _fd_jacobian(lambda xx: quad.g(xx, u), x)
    D_fd = _fd_jacobian(lambda uu: quad.g(x, uu), u)
    torch.testing.assert_close(quad.C(x, u), C_fd, rtol=0, atol=1e-9)
    torch.testing.assert_close(quad.D(x, u), D_fd, rtol=0, atol=1e-9)


def test_eps(quad: Quadrotor) -> None:
    x_star = _states(8, seed=1)
    torch.testing.assert_close(quad.eps(x_star, x_star), torch.zeros(8, 9), rtol=0, atol=1e-15)
    p_s, v_s, R_s = split_state(x_star)
    dp, dv = torch.randn(2, 8, 3)
    phi = 0.3 * torch.nn.functional.normalize(torch.randn(8, 3), dim=-1)
    x = state_from(p_s + dp, v_s + dv, R_s @ so3.exp(phi))
    e = quad.eps(x, x_star)
    torch.testing.assert_close(e[:, :6], torch.cat((dp, dv), -1))
    torch.testing.assert_close(e[:, 6:], math.sin(0.3) * phi / 0.3)  # sin|phi| * axis


def test_project(quad: Quadrotor) -> None:
    x = _states()
    torch.testing.assert_close(quad.project(x), x, rtol=0, atol=1e-14)
    noisy = x + torch.cat((torch.zeros(16, 6), 0.05 * torch.randn(16, 9)), -1)
    proj = quad.project(noisy)
    quad.check_state(proj, tol=1e-12)
    torch.testing.assert_close(proj[:, :6], noisy[:, :6], rtol=0, atol=0)


def test_check_state_names_bad_rows(quad: Quadrotor) -> None:
    x = _states(6)
    quad.check_state(x)
    bad = x.clone()
    bad[1, 7] = float("nan")
    bad[3, ROT] = bad[3, ROT] * 1.1
    bad[4, ROT] = -bad[4, ROT]  # det = -1: orthogonal but no rotation
    expected = r"non-finite entries in rows 1; R not a rotation .* rows 3, 4$"
    with pytest.raises(ValueError, match=expected) as info:
        quad.check_state(bad)
    assert isinstance(info.value, UserError)
    with pytest.raises(ValueError, match=r"shape \(B, 15\)"):
        quad.check_state(x[:, :9])


def test_jvp_under_vmap_over_tangents(quad: Quadrotor) -> None:
    # the way RCCM assembly takes directional derivatives: one vmap over several fields
    x = _states(4)
    tangents = torch.stack(list(_fields(quad, x).values()))  # (F, B, n)
    dS = vmap(lambda t: jvp(quad.S, (x,), (t,))[1])(tangents)
    ref = torch.stack([jvp(quad.S, (x,), (t,))[1] for t in tangents])
    torch.testing.assert_close(dS, ref, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass", 0.0), ("mass", -1.0), ("mass", float("nan")), ("mass", True),
        ("gravity", float("inf")), ("gravity", "9.81"), ("Q", (1.0, 1.0)), ("Q", (1.0, -1.0, 1.0)),
        ("Rw", (0.1, 0.5, 0.5, math.inf)), ("Rw", "abcd"), ("tangent_scale", "Unit"),
    ],
)
def test_bad_params_raise(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"QuadrotorParams\.{field}") as info:
        QuadrotorParams(**{field: value})
    assert isinstance(info.value, ConfigError)


def test_params_frozen_and_registry_roundtrip() -> None:
    params = QuadrotorParams(mass=2.0, Q=[1, 2, 3], tangent_scale="paper")
    assert params.Q == (1.0, 2.0, 3.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.mass = 3.0  # type: ignore[misc]
    sys = Quadrotor(params)
    again = make_system("quadrotor", sys.params_dict())
    assert isinstance(again, Quadrotor) and again.params == params
    assert make_system("quadrotor", {}).params == QuadrotorParams()
    with pytest.raises(ValueError, match="unknown quadrotor parameter 'masss'"):
        make_system("quadrotor", {"masss": 1.0})

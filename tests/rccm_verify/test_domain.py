"""Tests of rccm_verify.systems.quadrotor.domain: box validation, uniform sampling, membership by inversion."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from rccm_verify.config import load_toml
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain, default_domain
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.lie.so3 import from_euler

# Inversion via scipy (an independent Euler implementation) agrees with the sampled angles to
# float64 round-off amplified by atan2 near the boxes' interiors: 1e-9 is far above that (~1e-15)
# and far below any box width.
ANGLE_TOL = 1e-9


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _in_box(values: np.ndarray, box: Box, tol: float = ANGLE_TOL) -> bool:
    return bool(np.all(values >= np.array(box.low) - tol) and np.all(values <= np.array(box.high) + tol))


def _scipy_rpy(R: torch.Tensor) -> np.ndarray:
    """(B, 3) roll, pitch, yaw from scipy's intrinsic ZYX convention (yaw, pitch, roll)."""
    return Rotation.from_matrix(R.numpy()).as_euler("ZYX")[:, ::-1]


def _state(p, v, rpy) -> torch.Tensor:
    rpy = torch.as_tensor(rpy, dtype=torch.float64).reshape(1, 3)
    R = from_euler(rpy).reshape(1, 9)
    return torch.cat([torch.as_tensor(p, dtype=torch.float64).reshape(1, 3),
                      torch.as_tensor(v, dtype=torch.float64).reshape(1, 3), R], dim=1)


def test_box_validation() -> None:
    with pytest.raises(ConfigError, match="empty box: low\\[1\\]"):
        Box((0.0, 2.0), (1.0, 1.0))
    with pytest.raises(ConfigError, match="finite"):
        Box((0.0,), (math.inf,))
    with pytest.raises(ConfigError, match="entries"):
        Box((0.0, 1.0), (1.0,))
    with pytest.raises(ConfigError, match="numbers"):
        Box((True,), (1.0,))
    with pytest.raises(ConfigError, match="non-empty"):
        Box((), ())
    assert Box([0, 1], [0, 2]).low == (0.0, 1.0)  # lists and ints normalised; low == high allowed


def test_default_domain_is_the_issue_default() -> None:
    d = default_domain()
    assert d.ref_pos == Box((-5.0,) * 3, (5.0,) * 3)
    assert d.ref_vel == Box((-2.0,) * 3, (2.0,) * 3)
    assert d.ref_rpy == Box((-1.0, -1.0, -math.pi), (1.0, 1.0, math.pi))
    assert d.err_pos == Box((-1.0,) * 3, (1.0,) * 3)
    assert d.err_vel == Box((-0.5,) * 3, (0.5,) * 3)
    assert d.err_rpy == Box((-0.3,) * 3, (0.3,) * 3)
    assert d.u_star.low == pytest.approx((6.81, -0.3, -0.3, -0.3), abs=1e-12)
    assert d.u_star.high == pytest.approx((12.81, 0.3, 0.3, 0.3), abs=1e-12)
    assert d.w == Box((-0.5,) * 3 + (-0.1,) * 3, (0.5,) * 3 + (0.1,) * 3)


def test_domain_validation_names_the_field() -> None:
    data = default_domain().to_dict()
    data["u_star"] = {"low": [0.0] * 3, "high": [1.0] * 3}
    with pytest.raises(ConfigError, match="u_star: expected 4 entries"):
        QuadrotorDomain.from_dict(data)
    data = default_domain().to_dict()
    data["w"]["low"][2] = 9.0
    with pytest.raises(ConfigError, match="w: .*empty box: low\\[2\\]"):
        QuadrotorDomain.from_dict(data)
    data = default_domain().to_dict()
    data["ref_yaw"] = data.pop("ref_rpy")
    with pytest.raises(ConfigError, match="'ref_yaw'"):
        QuadrotorDomain.from_dict(data)
    data = default_domain().to_dict()
    data["err_pos"]["hi"] = data["err_pos"].pop("high")
    with pytest.raises(ConfigError, match="'err_pos.hi'"):
        QuadrotorDomain.from_dict(data)


def test_round_trip_dict_and_toml(tmp_path) -> None:
    d = dataclasses.replace(default_domain(), w=Box((0.0,) * 6, (0.0,) * 6))
    assert QuadrotorDomain.from_dict(d.to_dict()) == d
    lines = []
    for name, box in d.to_dict().items():
        lines += [f"[{name}]  # comment", f"low = {box['low']!r}", f"high = {box['high']!r}"]
    path = tmp_path / "domain.toml"
    path.write_text("\n".join(lines) + "\n")
    assert QuadrotorDomain.from_dict(load_toml(path)) == d


def test_samples_shapes_seed_and_dtype() -> None:
    d = default_domain()
    a = d.sample(64, _gen(3), torch.float64)
    b = d.sample(64, _gen(3), torch.float64)
    c = d.sample(64, _gen(3), torch.float32)
    assert [t.shape for t in a] == [(64, 15), (64, 15), (64, 4), (64, 6)]
    assert all(torch.equal(s, t) for s, t in zip(a, b))
    assert all(t.dtype == torch.float32 for t in c)
    # same points up to float32 rounding of values of magnitude <= 13: 13 * 2^-24 ~ 1e-6
    assert all(torch.allclose(s.float(), t, atol=2e-6, rtol=0) for s, t in zip(a, c))
    with pytest.raises(InputError):
        d.sample(0, _gen())


def test_samples_respect_every_box_by_independent_inversion() -> None:
    d = default_domain()
    n = 20000
    x, xs, us, w = d.sample(n, _gen(1))
    R = x[:, 6:].reshape(n, 3, 3)
    Rs = xs[:, 6:].reshape(n, 3, 3)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(R.mT @ R, eye, atol=1e-12) and torch.allclose(Rs.mT @ Rs, eye, atol=1e-12)
    assert _in_box(xs[:, :3].numpy(), d.ref_pos) and _in_box(xs[:, 3:6].numpy(), d.ref_vel)
    assert _in_box((x[:, :3] - xs[:, :3]).numpy(), d.err_pos)
    assert _in_box((x[:, 3:6] - xs[:, 3:6]).numpy(), d.err_vel)
    assert _in_box(_scipy_rpy(Rs), d.ref_rpy)
    assert _in_box(_scipy_rpy(Rs.mT @ R), d.err_rpy)
    assert _in_box(us.numpy(), d.u_star) and _in_box(w.numpy(), d.w)
    # uniform, not degenerate: mean of U[-5, 5] over 20000 draws has std 0.041 (5 sigma = 0.2);
    # extremes come within 0.01 of the bounds with probability 1 - (1 - 0.001)^20000 ~ 1
    assert torch.all(xs[:, :3].mean(0).abs() < 0.2)
    assert torch.all(xs[:, :3].amax(0) > 4.99) and torch.all(xs[:, :3].amin(0) < -4.99)
    yaw = _scipy_rpy(Rs)[:, 2]
    assert yaw.max() > math.pi - 0.01 and yaw.min() < -math.pi + 0.01


def test_samples_are_contained() -> None:
    d = default_domain()
    assert d.contains(*d.sample(4096, _gen(2))).all()
    f32 = d.sample(4096, _gen(2), torch.float32)
    # float32 rounding of R (~1e-7) shifts the recovered angles by ~1e-7; allow 1e-5
    assert d.contains(*f32, tol=1e-5).all()


def _hover_point():
    x_star = _state([1.0, -2.0, 3.0], [0.5, 0.0, -0.5], [0.2, -0.3, 2.0])
    x = _state([1.5, -2.0, 3.2], [0.3, 0.1, -0.5], [0.0, 0.0, 0.0])
    x[:, 6:] = (x_star[:, 6:].reshape(3, 3) @ from_euler(torch.tensor([0.1, -0.2, 0.25]))).reshape(1, 9)
    return x, x_star, torch.tensor([[9.0, 0.1, -0.2, 0.0]]), torch.tensor([[0.2, 0, 0, 0, 0.05, 0]])


def test_points_outside_are_rejected() -> None:
    d = default_domain()
    x, xs, us, w = _hover_point()
    assert d.contains(x, xs, us, w).item()

    def moved(rows):
        out = [t.clone() for t in (x, xs, us, w)]
        for k, col, val in rows:
            out[k][0, col] = val
        return d.contains(*out).item()

    assert not moved([(1, 0, 5.01), (0, 0, 5.51)])   # reference position
    assert not moved([(1, 4, -2.01), (0, 4, -1.9)])  # reference velocity
    assert not moved([(0, 1, -3.01)])                # position error -1.01
    assert not moved([(0, 5, 0.01)])                 # velocity error +0.51
    assert not moved([(2, 0, 12.82)]) and not moved([(2, 3, -0.31)])
    assert not moved([(3, 2, 0.5001)]) and not moved([(3, 5, -0.11)])
    # rotations: reference roll 1.05 > 1; attitude error roll 0.31 > 0.3
    xs_roll = _state(xs[0, :3], xs[0, 3:6], [1.05, -0.3, 2.0])
    x_roll = x.clone()
    x_roll[:, 6:] = (xs_roll[:, 6:].reshape(3, 3) @ from_euler(torch.tensor([0.1, -0.2, 0.25]))).reshape(1, 9)
    assert not d.contains(x_roll, xs_roll, us, w).item()
    x_err = x.clone()
    x_err[:, 6:] = (xs[:, 6:].reshape(3, 3) @ from_euler(torch.tensor([0.0, 0.31, 0.0]))).reshape(1, 9)
    assert not d.contains(x_err, xs, us, w).item()
    # not a rotation
    x_bad = x.clone()
    x_bad[:, 6:] *= 1.001
    assert not d.contains(x_bad, xs, us, w).item()


def test_tolerance_at_the_boundary() -> None:
    d = default_domain()
    x, xs, us, w = _hover_point()
    us_edge = us.clone()
    us_edge[0, 0] = 12.81 + 1e-12
    assert d.contains(x, xs, us_edge, w).item()
    us_edge[0, 0] = 12.81 + 1e-6
    assert not d.contains(x, xs, us_edge, w).item()
    assert d.contains(x, xs, us_edge, w, tol=1e-5).item()


def test_yaw_boxes_covering_the_circle_accept_every_yaw() -> None:
    yaws = torch.linspace(-math.pi, math.pi, 101, dtype=torch.float64)
    for box in (Box((-1.0, -1.0, -math.pi), (1.0, 1.0, math.pi)),
                Box((-1.0, -1.0, -math.pi - 0.1), (1.0, 1.0, math.pi + 0.1))):
        d = dataclasses.replace(default_domain(), ref_rpy=box)
        rpy = torch.stack([torch.full_like(yaws, 0.3), torch.full_like(yaws, -0.2), yaws], -1)
        xs = torch.cat([torch.zeros(101, 6), from_euler(rpy).reshape(101, 9)], 1)
        assert d.contains(xs, xs, torch.tensor([[9.81, 0, 0, 0]]).expand(101, 4),
                          torch.zeros(101, 6)).all()
    narrow = dataclasses.replace(default_domain(), ref_rpy=Box((-1.0, -1.0, 0.0), (1.0, 1.0, 1.0)))
    inside = (yaws >= -1e-12) & (yaws <= 1.0)
    got = narrow.contains(xs, xs, torch.tensor([[9.81, 0, 0, 0]]).expand(101, 4), torch.zeros(101, 6))
    assert torch.equal(got, inside)


@pytest.mark.parametrize(
    ("box", "outside_rpy"),
    [
        (Box((2.5, -0.5, -0.5), (3.5, 0.5, 0.5)), (2.4, 0.0, 0.0)),   # roll box across pi
        (Box((-0.5, 1.7, -0.5), (0.5, 2.0, 0.5)), (0.0, 1.6, 0.0)),   # pitch beyond pi/2
        (Box((-0.2, -0.2, 3.0), (0.2, 0.2, 4.0)), (0.0, 0.0, 2.9)),   # yaw box past pi
    ],
)
def test_boxes_beyond_principal_euler_ranges(box: Box, outside_rpy) -> None:
    both = dataclasses.replace(default_domain(), ref_rpy=box, err_rpy=box)
    assert both.contains(*both.sample(2048, _gen(4))).all()
    d = dataclasses.replace(default_domain(), ref_rpy=box)
    assert d.contains(*d.sample(2048, _gen(5))).all()
    xs = _state([0, 0, 0], [0, 0, 0], outside_rpy)
    us, w = torch.tensor([[9.81, 0, 0, 0]]), torch.zeros(1, 6)
    assert not d.contains(xs, xs, us, w).item()


def test_contains_shape_errors() -> None:
    d = default_domain()
    x, xs, us, w = _hover_point()
    with pytest.raises(InputError, match="u_star"):
        d.contains(x, xs, us[:, :3], w)
    with pytest.raises(InputError, match="x_star"):
        d.contains(x, xs.expand(2, 15), us, w)
    with pytest.raises(InputError, match="x must"):
        d.contains(x[0], xs, us, w)

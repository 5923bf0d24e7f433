"""The planar quadrotor's domain (`rccm_verify.systems.pvtol.domain`): the published peer's boxes
expressed exactly, its sampler (uniforms scaled and clipped) and its membership rule rebuilt here
in the peer's chart `(p_x, p_z, phi, v_x, v_z, phi_dot)` with numpy, the Domain protocol, the
TOML round trip and the chart.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rccm_verify.config import load_toml
from rccm_verify.errors import ConfigError, InputError
from rccm_verify.systems.domain import Domain, domain_from_dict, domain_to_dict, domain_type
from rccm_verify.systems.pvtol.domain import (
    PVTOLDomain,
    chart_coordinates,
    default_domain,
    states_from_chart,
)
from rccm_verify.systems.quadrotor.domain import Box

f64 = torch.float64
PEER_OF_CHART = [0, 1, 3, 4, 2, 5]  # chart entry k is the peer's entry PEER_OF_CHART[k]
# The peer's configuration, copied from its description (peer order).
X_MIN = np.array([-35.0, -2.0, -math.pi / 3, -2.0, -1.0, -math.pi / 3])
X_MAX = np.array([0.0, 2.0, math.pi / 3, 2.0, 1.0, math.pi / 3])
UREF = (0.486 * 9.81 / 2 - 1.0, 0.486 * 9.81 / 2 + 1.0)


def _peer_member(xref: np.ndarray, x: np.ndarray, uref: np.ndarray, w: np.ndarray,
                 tol: float = 1e-9) -> np.ndarray:
    """The peer's domain in its chart: x_ref and x in the X box, x - x_ref in [-1, 1]^6, u_ref
    in its box and |w| <= sigma = 1 (angles here stay inside (-pi, pi))."""
    inside = lambda v, lo, hi: ((v >= lo - tol) & (v <= hi + tol)).all(-1)  # noqa: E731
    return (inside(xref, X_MIN, X_MAX) & inside(x, X_MIN, X_MAX)
            & inside(x - xref, -1.0, 1.0) & inside(uref, *UREF) & inside(w, -1.0, 1.0))


def _to_peer(chart: np.ndarray) -> np.ndarray:
    out = np.empty_like(chart)
    out[..., PEER_OF_CHART] = chart
    return out


def test_default_domain_is_the_peers_boxes() -> None:
    d = default_domain()
    assert PVTOLDomain.default() == d and domain_type("pvtol") is PVTOLDomain
    np.testing.assert_array_equal(_to_peer(np.array(d.ref.low)), X_MIN)
    np.testing.assert_array_equal(_to_peer(np.array(d.ref.high)), X_MAX)
    assert d.state == d.ref
    assert d.err == Box((-1.0,) * 6, (1.0,) * 6)
    np.testing.assert_allclose(d.u_star.low, [UREF[0]] * 2, rtol=0, atol=1e-15)
    np.testing.assert_allclose(d.u_star.high, [UREF[1]] * 2, rtol=0, atol=1e-15)
    assert d.u_star.low[0] == pytest.approx(1.38383, abs=1e-5)
    assert d.w == Box((-1.0,), (1.0,))
    assert isinstance(d, Domain) and d.input_boxes() == (d.u_star, d.w)
    assert set(d.units()) == {"ref", "err", "state", "u_star", "w"}


def test_sampler_is_the_peers_clipped_draw() -> None:
    d = default_domain()
    n = 4000
    s = d.sample(n, torch.Generator().manual_seed(11))
    unit = torch.rand(n, 15, generator=torch.Generator().manual_seed(11), dtype=f64).numpy()
    lo, hi = np.array(d.ref.low), np.array(d.ref.high)
    ref = lo + (hi - lo) * unit[:, :6]
    tracked = np.clip(ref + (-1.0 + 2.0 * unit[:, 6:12]), lo, hi)  # x = clip(x_ref + x_e, X)
    np.testing.assert_allclose(chart_coordinates(s.x_star).numpy(), ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(chart_coordinates(s.x).numpy(), tracked, rtol=0, atol=1e-14)
    np.testing.assert_allclose(s.u_star.numpy(), UREF[0] + 2.0 * unit[:, 12:14], atol=1e-14)
    np.testing.assert_allclose(s.w.numpy(), -1.0 + 2.0 * unit[:, 14:], atol=1e-14)
    assert bool(d.contains(*s).all())
    s32 = d.sample(n, torch.Generator().manual_seed(11), dtype=torch.float32)
    assert s32.x.dtype == torch.float32
    torch.testing.assert_close(s32.x.double(), s.x, rtol=0, atol=1e-5)


def test_contains_agrees_with_the_peers_membership() -> None:
    gen = np.random.default_rng(5)
    n = 6000
    # points of the peer's set, then one of the 15 numbers of each row pushed by up to a
    # quarter of its box's width either way, so both answers occur often
    xref = X_MIN + (X_MAX - X_MIN) * gen.random((n, 6))
    x = np.clip(xref + gen.uniform(-1.0, 1.0, (n, 6)), X_MIN, X_MAX)
    uref = gen.uniform(*UREF, (n, 2))
    w = gen.uniform(-1.0, 1.0, (n, 1))
    row = np.concatenate((xref, x, uref, w), 1)
    width = np.concatenate((X_MAX - X_MIN, X_MAX - X_MIN, [2.0, 2.0, 2.0]))
    k = gen.integers(0, 15, n)
    row[np.arange(n), k] += gen.uniform(-0.25, 0.25, n) * width[k]
    xref, x, uref, w = row[:, :6], row[:, 6:12], row[:, 12:14], row[:, 14:]
    want = _peer_member(xref, x, uref, w)
    chart = lambda s: torch.from_numpy(s[:, PEER_OF_CHART])  # noqa: E731
    got = default_domain().contains(states_from_chart(chart(x)), states_from_chart(chart(xref)),
                                    torch.from_numpy(uref), torch.from_numpy(w)).numpy()
    assert 0.05 < want.mean() < 0.95
    np.testing.assert_array_equal(got, want)


def test_contains_reads_angles_modulo_two_pi_and_rejects_non_rotations() -> None:
    d = default_domain()
    ref = torch.zeros(3, 6, dtype=f64)
    ref[:, 0] = -1.0
    err = torch.zeros(3, 6, dtype=f64)
    err[0, 4] = 0.5 + 2 * math.pi  # the same rotation as 0.5
    err[1, 4] = 1.2  # outside the error box and the state box
    x, xs = states_from_chart(ref + err), states_from_chart(ref)
    x[2, 4:8] = torch.tensor([1.0, 0.0, 0.0, -1.0], dtype=f64)  # a reflection
    u = torch.full((3, 2), 2.4, dtype=f64)
    assert d.contains(x, xs, u, torch.zeros(3, 1, dtype=f64)).tolist() == [True, False, False]
    with pytest.raises(InputError, match=r"x must have shape \(3, 9\), got \(3, 8\)"):
        d.contains(x[:, :8], xs, u, torch.zeros(3, 1, dtype=f64))


def test_to_dict_round_trips_through_toml_and_the_registry(tmp_path) -> None:
    d = default_domain()
    table = domain_to_dict(d)
    assert table["kind"] == "pvtol" and set(table) == {"kind", "ref", "err", "u_star", "w",
                                                       "state"}
    lines = []
    for name, box in d.to_dict().items():
        lines += [f"[{name}]", f"low = {box['low']!r}", f"high = {box['high']!r}"]
    path = tmp_path / "domain.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert domain_from_dict(load_toml(path), system="pvtol") == d
    no_state = PVTOLDomain(ref=d.ref, err=d.err, u_star=d.u_star, w=d.w)
    assert "state" not in no_state.to_dict()
    assert PVTOLDomain.from_dict(no_state.to_dict()) == no_state
    with pytest.raises(ConfigError, match="err: expected 6 entries"):
        PVTOLDomain.from_dict({**d.to_dict(), "err": {"low": [-1.0], "high": [1.0]}})
    with pytest.raises(ConfigError, match="does not fit system 'pvtol'"):
        domain_from_dict({**d.to_dict(), "kind": "box"}, system="pvtol")


def test_chart_reproduces_samples_and_maps_into_the_domain() -> None:
    d = default_domain()
    chart = d.chart()
    assert chart.dim == 12 and chart.names[4] == "phi*" and chart.names[10] == "e_phi"
    unit = torch.rand(500, 15, generator=torch.Generator().manual_seed(2), dtype=f64)
    s = d.sample(500, torch.Generator().manual_seed(2))
    x, xs = chart.to_states(chart.from_unit(unit[:, :12]))
    assert torch.equal(x, s.x) and torch.equal(xs, s.x_star)
    corners = torch.where(torch.rand(64, 12, generator=torch.Generator().manual_seed(3)) < 0.5,
                          chart.lower, chart.upper)
    x, xs = chart.to_states(corners)
    u = torch.full((64, 2), 2.4, dtype=f64)
    assert bool(d.contains(x, xs, u, torch.zeros(64, 1, dtype=f64)).all())
    # a right inverse: clipped samples get other error coordinates, but the same states
    torch.testing.assert_close(torch.cat(chart.to_states(chart.from_states(s.x, s.x_star))),
                               torch.cat((s.x, s.x_star)), rtol=0, atol=1e-12)
    shifted = PVTOLDomain(**{**d.boxes(), "ref": Box(d.ref.low[:4] + (2.0, -1.0),
                                                     d.ref.high[:4] + (4.0, 1.0))})
    s2 = shifted.sample(200, torch.Generator().manual_seed(4))  # phi* beyond pi: log wraps it
    back = shifted.chart().from_states(s2.x, s2.x_star)
    assert float(back[:, 4].min()) >= 2.0 and float(back[:, 4].max()) <= 4.0
    torch.testing.assert_close(torch.cat(shifted.chart().to_states(back)),
                               torch.cat((s2.x, s2.x_star)), rtol=0, atol=1e-12)
    theta = chart.from_unit(unit[:8, :12]).requires_grad_(True)
    (grad,) = torch.autograd.grad(chart.to_states(theta)[0].sum(), theta)
    assert bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0

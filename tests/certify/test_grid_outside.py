"""Tests of certify.gridding.outside: cells proved free of a domain's states.

Independent references: the domain's own sampler (`QuadrotorDomain.sample`, states built as
`R* R_e`) for soundness, closed-form geodesic distances of pure rotations about one axis for
the test's threshold, and sampled points of the Euler box for the grid's covering radius.
"""

from __future__ import annotations

import math

import pytest
import torch

from certify.gridding.outside import OutsideTest, euler_grid
from certify.gridding.run import (  # the refinement's private steps, driven by a stand-in
    CellStatus,
    _refine,
    _Tally,
    box_from_domain,
    error_angle_bound,
)
from certify.gridding.units import GridContext, evaluate_batch
from rccm_verify.systems.quadrotor.domain import Box, QuadrotorDomain
from rccm_verify.errors import InputError
from rccm_verify.lie.so3 import from_euler, to_euler

DT = torch.float64


def _batch(cond, c, h, known_out, tally, gen, outside):
    """One batch by hand, its probes drawn from `gen`, recorded in `tally`: `(c, h, out)` of
    the cells to refine further (`certify.gridding.units.evaluate_batch`)."""
    ctx = GridContext(cond, outside, tally.active, tally.h_full)
    batch = evaluate_batch(ctx, c, h, known_out, torch.rand(c.shape, generator=gen, dtype=DT))
    tally.record(batch)
    return batch.refine


def _sym(*r: float) -> Box:
    return Box(tuple(-v for v in r), tuple(r))


def _domain(ref_rpy: Box, err_rpy: Box, ref_vel: Box | None = None) -> QuadrotorDomain:
    return QuadrotorDomain(
        ref_pos=_sym(1.0, 1.0, 1.0), ref_vel=ref_vel or _sym(0.5, 0.5, 0.5), ref_rpy=ref_rpy,
        err_pos=_sym(0.1, 0.1, 0.1), err_vel=_sym(0.1, 0.1, 0.1), err_rpy=err_rpy,
        u_star=_sym(1.0, 1.0, 1.0, 1.0), w=_sym(0, 0, 0, 0, 0, 0))


# The shipped model's attitude boxes (synthesis/configs/quadrotor_rccm_certify.toml) and two
# others: asymmetric, and a yaw range near the full circle.
DOMAINS = [
    _domain(_sym(0.6, 0.3, 0.3), _sym(0.2, 0.2, 0.2)),
    _domain(Box((-0.1, -0.5, 0.2), (0.7, 0.1, 0.9)), Box((-0.3, -0.05, -0.1), (0.1, 0.25, 0.4))),
    _domain(_sym(0.2, 0.2, 3.0), _sym(0.1, 0.1, 0.1)),
]


def _domain_xi(domain: QuadrotorDomain, n: int, seed: int) -> torch.Tensor:
    """`(n, 6)` box coordinates `(v, rpy)` of states drawn by the domain's own sampler."""
    x = domain.sample(n, torch.Generator().manual_seed(seed), dtype=DT).x
    return torch.cat([x[:, 3:6], to_euler(x[:, 6:15].reshape(-1, 3, 3))], dim=1)


def _geodesic(P: torch.Tensor, Q: torch.Tensor) -> torch.Tensor:
    trace = (P.transpose(-1, -2) @ Q).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.arccos(((trace - 1) / 2).clamp(-1, 1))


def test_euler_grid_covers_the_box_within_rho() -> None:
    low, high = torch.tensor([-0.6, -0.3, 0.1], dtype=DT), torch.tensor([0.6, 0.3, 0.2], dtype=DT)
    for max_points in (1, 7, 500, 4096):
        centres, rho = euler_grid(low, high, max_points)
        assert 1 <= len(centres) <= max_points
        pts = low + (high - low) * torch.rand(3000, 3, generator=torch.Generator().manual_seed(1),
                                              dtype=DT)
        nearest = torch.cdist(pts, centres, p=1).amin(dim=1)
        assert float(nearest.max()) <= rho + 1e-12
    one, rho = euler_grid(low, low, 100)
    assert rho == 0.0 and torch.equal(one, low[None])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_euler_distance_is_below_the_l1_angle_change(seed: int) -> None:
    # The step d(R(a), R(b)) <= |a - b|_1 of the proof, on random pairs up to a full turn apart.
    gen = torch.Generator().manual_seed(seed)
    a = (2 * torch.rand(5000, 3, generator=gen, dtype=DT) - 1) * math.pi
    b = a + (2 * torch.rand(5000, 3, generator=gen, dtype=DT) - 1) * torch.rand(
        5000, 1, generator=gen, dtype=DT) * 2.0
    dist = _geodesic(from_euler(a), from_euler(b))
    assert torch.all(dist <= (a - b).abs().sum(dim=1) + 1e-12)


@pytest.mark.parametrize("domain", DOMAINS)
def test_cells_around_domain_states_are_never_outside(domain: QuadrotorDomain) -> None:
    # Soundness: a cell of any size holding a sampled domain state (anywhere in it) is kept.
    test = OutsideTest.from_domain(domain)
    xi = _domain_xi(domain, 40000, seed=3)
    gen = torch.Generator().manual_seed(4)
    h = torch.rand(len(xi), 1, generator=gen, dtype=DT) ** 3 * torch.rand(
        len(xi), 6, generator=gen, dtype=DT)
    centre = xi + h * (2 * torch.rand(xi.shape, generator=gen, dtype=DT) - 1)
    assert not bool(test(centre, h).any())
    assert not bool(test(xi, torch.zeros_like(xi)).any())  # the states themselves


def test_threshold_matches_closed_form_for_a_single_reference() -> None:
    # Reference attitude fixed at the identity: grid = one point, rho_A = 0. A cell centred at
    # a pure roll r is at distance exactly r, so it is outside iff r > sum h_rpy + theta.
    domain = _domain(_sym(0.0, 0.0, 0.0), _sym(0.15, 0.1, 0.05))
    test = OutsideTest.from_domain(domain)
    theta = error_angle_bound(domain.err_rpy.low, domain.err_rpy.high)
    assert test.slack == pytest.approx(theta, abs=1e-15)
    h = torch.tensor([[0.0, 0.0, 0.0, 0.01, 0.02, 0.005]], dtype=DT)
    reach = float(h[0, 3:].sum()) + theta
    for offset, expected in ((1e-6, True), (-1e-6, False)):
        c = torch.tensor([[0.0, 0.0, 0.0, reach + offset, 0.0, 0.0]], dtype=DT)
        assert test(c, h).tolist() == [expected]


def test_velocity_outside_the_domain_box() -> None:
    domain = DOMAINS[0]  # v = v* + e_v in [-0.6, 0.6]^3
    test = OutsideTest.from_domain(domain)
    c = torch.tensor([[0.0, 0.0, 0.7, 0.0, 0.0, 0.0], [0.0, 0.0, 0.65, 0.0, 0.0, 0.0]], dtype=DT)
    h = torch.tensor([[0.0, 0.0, 0.05, 0.1, 0.1, 0.1], [0.0, 0.0, 0.06, 0.1, 0.1, 0.1]], dtype=DT)
    assert test(c, h).tolist() == [True, False]


def test_far_corner_of_the_cover_box_is_outside() -> None:
    # The shipped domain: the cover box's (roll, pitch, yaw) corner is 0.4 rad past the test's
    # reach (measured: 0.43 at 4096 grid points), while the box centre is a domain state.
    domain = DOMAINS[0]
    test, box = OutsideTest.from_domain(domain), box_from_domain(domain)
    high = torch.tensor(box.high, dtype=DT)
    h = torch.full((1, 6), 0.01, dtype=DT)
    corner = torch.cat([torch.zeros(3, dtype=DT), high[3:] - 0.01])[None]
    assert test(corner, h).tolist() == [True]
    assert test(torch.zeros(1, 6, dtype=DT), h).tolist() == [False]


def test_bad_input_is_an_input_error() -> None:
    test = OutsideTest.from_domain(DOMAINS[0])
    with pytest.raises(InputError, match="cells must be"):
        test(torch.zeros(3, 5, dtype=DT), torch.zeros(3, 5, dtype=DT))
    with pytest.raises(InputError, match="max_points"):
        OutsideTest.from_domain(DOMAINS[0], max_points=0)
    with pytest.raises(InputError, match="QuadrotorDomain"):
        OutsideTest.from_domain(object())


class _Undecided:
    """Stand-in condition for the refinement: it reads only the angles, no cell ever certifies
    (value -1, bound 2), and a point violates iff each angle exceeds `corner (3,)` in modulus."""

    name, threshold, lipschitz, active = "undecided", 0.0, 1.0, (False,) * 3 + (True,) * 3

    def __init__(self, corner: tuple[float, float, float]) -> None:
        self.corner = torch.tensor(corner, dtype=DT)

    def limits(self) -> tuple[float, float]:
        return 0.0, 0.0

    def evaluate(self, c: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, ...]:
        value = torch.full((len(c),), -1.0, dtype=DT)
        return value, torch.zeros_like(value), value + 3.0, torch.zeros(len(c), dtype=bool), c

    def values(self, xi: torch.Tensor) -> tuple[torch.Tensor, ...]:
        value = torch.full((len(xi),), -1.0, dtype=DT)
        return value, torch.zeros_like(value), xi

    def violated(self, xi: torch.Tensor, *_: object) -> torch.Tensor:
        return (xi[:, 3:6].abs() > self.corner).all(dim=1)


def test_refinement_marks_only_cells_without_domain_states() -> None:
    domain = DOMAINS[0]
    box = box_from_domain(domain)
    # The cover box reaches roll 1.05, pitch 0.66, yaw 0.75; violations only in its far corners.
    cond = _Undecided(corner=(1.0, 0.62, 0.7))
    kept = _refine(cond, box, 60.0, 20000, 0, 2048, False, domain)
    plain = _refine(cond, box, 60.0, 20000, 0, 2048, False, domain, outside_test=False)
    assert plain.n_outside == 0 and plain.outside_slack is None
    assert not bool((plain.status == CellStatus.OUTSIDE_DOMAIN).any())
    out = kept.status == CellStatus.OUTSIDE_DOMAIN
    assert kept.n_outside == int(out.sum()) > 0 and kept.outside_slack is not None
    lo, hi = box.tensors()
    share = torch.prod(2 * kept.half_widths / (hi - lo), dim=1)
    assert float(share.sum()) == pytest.approx(1.0, abs=1e-12)  # the leaves partition the box
    assert float(share[out].sum()) == pytest.approx(kept.outside_volume_fraction, abs=1e-12)
    assert kept.outside_volume_fraction > 0.01
    # Soundness: no state drawn by the domain's own sampler lies in an outside leaf.
    xi = _domain_xi(domain, 20000, seed=5)
    lo_out = kept.centres[out] - kept.half_widths[out]
    hi_out = kept.centres[out] + kept.half_widths[out]
    held = torch.zeros(len(xi), dtype=torch.bool)
    for start in range(0, len(lo_out), 512):
        a, b = lo_out[start:start + 512], hi_out[start:start + 512]
        held |= ((xi[:, None] >= a[None]) & (xi[:, None] <= b[None])).all(dim=2).any(dim=1)
    assert not bool(held.any())
    # The far-corner violations that plain refinement reports are not in the domain.
    assert plain.n_counterexample > 0 and kept.n_counterexample == 0
    summary = kept.summary()
    assert summary["n_outside"] == kept.n_outside
    assert summary["outside_volume_fraction"] == kept.outside_volume_fraction


def test_violation_in_a_cell_outside_the_domain_is_counted_not_reported() -> None:
    domain = DOMAINS[0]
    box = box_from_domain(domain)
    cond = _Undecided(corner=(1.0, 0.62, 0.7))
    lo, hi = box.tensors()
    h0 = (hi - lo) / 2
    tally = _Tally(h0, torch.tensor(cond.active))
    corner = torch.cat([torch.zeros(3, dtype=DT), hi[3:] - 0.01])  # violating, far outside
    c = torch.stack([corner, torch.zeros(6, dtype=DT)])
    h = torch.tensor([[0.0] * 3 + [0.01] * 3] * 2, dtype=DT)
    known = torch.zeros(2, dtype=torch.bool)
    rest_c, _, rest_out = _batch(cond, c, h, known, tally, torch.Generator().manual_seed(0),
                                 OutsideTest.from_domain(domain))
    assert tally.outside_violated == 1
    assert sum(len(v) for _, v in tally.cex) == 0  # no counterexample recorded
    status = tally.leaves[0][2]
    assert status.tolist() == [int(CellStatus.OUTSIDE_DOMAIN)]  # the centre cell is split
    assert torch.equal(rest_c, torch.zeros(1, 6, dtype=DT)) and rest_out.tolist() == [False]
    # Known to be outside (the parent was): not asked again, violation counted the same way.
    tally = _Tally(h0, torch.tensor(cond.active))
    _batch(cond, c[:1], h[:1], torch.ones(1, dtype=torch.bool), tally,
           torch.Generator().manual_seed(0), None)
    assert tally.outside_violated == 1 and sum(len(v) for _, v in tally.cex) == 0


def test_violation_at_a_point_outside_the_domain_splits_its_cell() -> None:
    # A cell reaching into the domain whose centre (far corner) violates: the point is provably
    # free of domain states, so the cell is refined instead of becoming a counterexample.
    domain = DOMAINS[0]
    box = box_from_domain(domain)
    cond = _Undecided(corner=(1.0, 0.62, 0.7))
    lo, hi = box.tensors()
    tally = _Tally((hi - lo) / 2, torch.tensor(cond.active))
    c = torch.cat([torch.zeros(3, dtype=DT), hi[3:] - 0.01])[None]
    h = torch.tensor([[0.0, 0.0, 0.0, 0.5, 0.3, 0.35]], dtype=DT)
    test = OutsideTest.from_domain(domain)
    assert test(c, tally.extent(h)).tolist() == [False]  # the cell itself may hold domain states
    split_c, _, split_out = _batch(cond, c, h, torch.zeros(1, dtype=torch.bool), tally,
                                   torch.Generator().manual_seed(0), test)
    assert torch.equal(split_c, c) and split_out.tolist() == [False]
    assert tally.outside_violated == 1 and sum(len(v) for _, v in tally.cex) == 0
    # Without the test the same cell is a counterexample.
    tally = _Tally((hi - lo) / 2, torch.tensor(cond.active))
    split_c, _, _ = _batch(cond, c, h, torch.zeros(1, dtype=torch.bool), tally,
                           torch.Generator().manual_seed(0), None)
    assert len(split_c) == 0 and tally.leaves[0][2].tolist() == [int(CellStatus.COUNTEREXAMPLE)]

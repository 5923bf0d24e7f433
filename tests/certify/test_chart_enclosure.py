"""State enclosures of cells of chart coordinates (`certify.gridding.chart_enclosure`).

Soundness: random points of random cells of each shipped plant's default domain chart, mapped by
the chart's own torch map, lie in the enclosure. A point cell gives a box around the point whose
width is the budget of its rounding (below). Tightness: halving a small cell about its centre
halves the width (first-order terms halve, second-order ones quarter, so the ratio lies in
[1/4, 1/2] up to O(cell width) and rounding; the exact range of cos or sin over a cell holding an
extremum has a ratio of at most 1/2 too when the halving is centred). Independent check: mpmath's interval arithmetic (120-bit, outward rounded), on the
whole cell where every angle occurs once in an entry (then its enclosure is the exact range),
and at cell vertices and random points otherwise: ours contains each of mpmath's intervals.
"""

from __future__ import annotations

import dataclasses
import itertools
from fractions import Fraction

import pytest
import torch
from mpmath import iv

from certify.gridding.chart_enclosure import enclose_states
from certify.gridding.interval.rounding import ELEMENTARY_ULPS, ULP_ONE
from rccm_verify.errors import InputError
from tests.certify.system_examples import EXAMPLES

DT = torch.float64
PLANTS = tuple(EXAMPLES)


def _chart(name: str):
    domain = EXAMPLES[name].domain() if EXAMPLES[name].domain else None
    assert domain is not None, f"{name}: the examples name a default domain"
    chart = domain.chart()
    assert chart.structure is not None, f"{name}: its chart has no structure"
    return chart


def _cells(chart, k: int, rel: float, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """`k` cells inside the chart box, each of width `rel` times the box's."""
    width = (chart.upper - chart.lower) * rel
    lo = chart.lower + (chart.upper - chart.lower - width) * torch.rand(k, chart.dim,
                                                                         generator=gen, dtype=DT)
    return lo, lo + width


def _inside(lo: torch.Tensor, hi: torch.Tensor, y: torch.Tensor) -> bool:
    return bool(((y >= lo) & (y <= hi)).all())


@pytest.mark.parametrize("name", PLANTS)
@pytest.mark.parametrize("rel", [0.3, 0.02])
def test_random_points_of_a_cell_map_into_its_enclosure(name: str, rel: float) -> None:
    chart, gen, k, m = _chart(name), torch.Generator().manual_seed(5), 20, 1000
    lo, hi = _cells(chart, k, rel, gen)
    x_lo, x_hi, xs_lo, xs_hi = enclose_states(chart.structure, lo, hi)
    u = torch.rand(k, m, chart.dim, generator=gen, dtype=DT)
    u[:, :2] = torch.stack([torch.zeros(k, chart.dim, dtype=DT),
                            torch.ones(k, chart.dim, dtype=DT)], 1)  # two opposite corners
    theta = torch.minimum(lo[:, None] + (hi - lo)[:, None] * u, hi[:, None])  # in the cell
    x, x_star = chart.to_states(theta.reshape(k * m, -1))
    n = chart.structure.n
    assert _inside(x_lo[:, None], x_hi[:, None], x.reshape(k, m, n))
    assert _inside(xs_lo[:, None], xs_hi[:, None], x_star.reshape(k, m, n))


def _budget_ulps(name: str) -> torch.Tensor:
    """Allowed width `(n,)` of a point cell's enclosure, in ulps of `max(1, |x|)`. Sums:
    TwoSum-exact bounds, at most 1 ulp. Rotations: every sin/cos value is assumed within
    `ELEMENTARY_ULPS` ulps (`certify.gridding.interval.rounding`), each side, plus 8 ulps of
    product and bracket roundings: an entry of `exp(a)` holds 1 value, one of `from_euler` at
    most 5, one of `R* from_euler(err)` 3 * (5 + 5) = 30."""
    per_value = lambda count: 2 * (count * ELEMENTARY_ULPS + 8)  # noqa: E731
    budget = {"linear": [1.0] * 2, "pvtol": [1.0] * 4 + [per_value(1)] * 4 + [1.0],
              "quadrotor": [1.0] * 6 + [per_value(30)] * 9}
    return torch.tensor(budget[name], dtype=DT)


@pytest.mark.parametrize("name", PLANTS)
def test_a_point_cell_gives_a_box_of_rounding_width_around_the_point(name: str) -> None:
    chart = _chart(name)
    theta = chart.from_unit(torch.rand(500, chart.dim, generator=torch.Generator().manual_seed(2),
                                       dtype=DT))
    x_lo, x_hi, xs_lo, xs_hi = enclose_states(chart.structure, theta, theta)
    x, x_star = chart.to_states(theta)
    assert _inside(x_lo, x_hi, x) and _inside(xs_lo, xs_hi, x_star)
    budget = _budget_ulps(name) * ULP_ONE
    for lo, hi, y in ((x_lo, x_hi, x), (xs_lo, xs_hi, x_star)):
        assert bool(((hi - lo) <= budget * torch.clamp(y.abs(), min=1.0)).all())


def _unclipped(name: str):
    """The chart without clipping (pvtol: no `state` box), where widths are smooth in the cell."""
    domain = EXAMPLES[name].domain()
    if getattr(domain, "state", None) is not None:
        domain = dataclasses.replace(domain, state=None)
    return domain.chart()


@pytest.mark.parametrize("name", PLANTS)
def test_halving_a_small_cell_halves_the_enclosure_width(name: str) -> None:
    chart = _unclipped(name)
    lo, hi = _cells(chart, 40, 2e-3, torch.Generator().manual_seed(8))
    wide = enclose_states(chart.structure, lo, hi)
    quarter = 0.25 * (hi - lo)
    narrow = enclose_states(chart.structure, lo + quarter, hi - quarter)  # about the centre
    for i in (0, 2):  # x, then x*
        w_wide, w_narrow = wide[i + 1] - wide[i], narrow[i + 1] - narrow[i]
        moving = w_wide > 1e-9  # entries that depend on the cell (x* of an angle-free part: 0)
        ratio = w_narrow[moving] / w_wide[moving]
        assert bool((ratio <= 0.505).all()) and bool((ratio >= 0.25).all())


def _mp_cos_sin(a):
    return iv.cos(a), iv.sin(a)


def _mp_euler(rpy):
    """mpmath `from_euler` (the formula of `rccm_verify.lie.so3.from_euler`)."""
    (cr, sr), (cp, sp), (cy, sy) = (_mp_cos_sin(a) for a in rpy)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


def _mp_product(a, b):
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
            for i in range(3)]


def _contains(lo: float, hi: float, value) -> bool:
    """Our float bounds contain mpmath's interval `value` (a definite comparison)."""
    return bool(iv.mpf(lo) <= value.a) and bool(value.b <= iv.mpf(hi))


SINGLE_OCCURRENCE = (0, 3, 6, 7, 8)  # entries of from_euler where each angle occurs once
ANGLES = [6, 7, 8, 15, 16, 17]  # the quadrotor chart's ref_rpy and err_rpy


def test_quadrotor_rotations_contain_mpmaths_enclosures() -> None:
    iv.prec = 120
    chart = _chart("quadrotor")
    lo, hi = _cells(chart, 3, 1e-2, torch.Generator().manual_seed(4))
    x_lo, x_hi, xs_lo, xs_hi = enclose_states(chart.structure, lo, hi)
    gen = torch.Generator().manual_seed(6)
    for c in range(3):
        ref = [iv.mpf([float(lo[c, j]), float(hi[c, j])]) for j in (6, 7, 8)]
        whole = sum(_mp_euler(ref), [])
        assert all(_contains(float(xs_lo[c, 6 + e]), float(xs_hi[c, 6 + e]), whole[e])
                   for e in SINGLE_OCCURRENCE)
        corners = [torch.tensor(v, dtype=DT) for v in itertools.product((0.0, 1.0), repeat=6)]
        randoms = list(torch.rand(20, 6, generator=gen, dtype=DT))
        for u in corners + randoms:
            a, b = lo[c, ANGLES], hi[c, ANGLES]
            point = [iv.mpf(float(t)) for t in torch.minimum(a + (b - a) * u, b)]
            r_star = _mp_euler(point[:3])
            rot = sum(_mp_product(r_star, _mp_euler(point[3:])), [])
            assert all(_contains(float(x_lo[c, 6 + e]), float(x_hi[c, 6 + e]), rot[e])
                       for e in range(9))
            assert all(_contains(float(xs_lo[c, 6 + e]), float(xs_hi[c, 6 + e]), v)
                       for e, v in enumerate(sum(r_star, [])))


def test_pvtol_rotation_contains_mpmaths_range() -> None:
    iv.prec = 120
    chart = _unclipped("pvtol")
    lo, hi = _cells(chart, 5, 5e-2, torch.Generator().manual_seed(9))
    x_lo, x_hi, xs_lo, xs_hi = enclose_states(chart.structure, lo, hi)
    for c in range(5):
        ref = iv.mpf([float(lo[c, 4]), float(hi[c, 4])])
        err = iv.mpf([float(lo[c, 10]), float(hi[c, 10])])
        for bounds, angle in (((xs_lo, xs_hi), ref), ((x_lo, x_hi), ref + err)):
            cos, sin = _mp_cos_sin(angle)  # one occurrence: the exact range, outward rounded
            for e, value in enumerate((cos, -sin, sin, cos)):
                assert _contains(float(bounds[0][c, 4 + e]), float(bounds[1][c, 4 + e]), value)


def test_bad_cells_are_refused_with_one_line() -> None:
    structure = _chart("linear").structure
    box = torch.zeros(2, 4, dtype=DT)
    with pytest.raises(InputError, match="lower <= upper"):
        enclose_states(structure, box + 1.0, box)
    with pytest.raises(InputError, match="d >= 4"):
        enclose_states(structure, box[:, :3], box[:, :3])
    with pytest.raises(InputError, match="float64"):
        enclose_states(structure, box.float(), box.float())
    with pytest.raises(InputError, match="finite"):
        enclose_states(structure, box, box + float("inf"))
    empty = enclose_states(structure, box[:0], box[:0])
    assert all(t.shape == (0, 2) for t in empty)


def test_sums_are_bounded_in_exact_rational_arithmetic() -> None:
    """The bounds of `x = x* + err` hold for the exact sums of the cell corners (a rounded sum
    alone would pass the float check above); a float-exact sum costs no width."""
    structure = _chart("linear").structure
    gen = torch.Generator().manual_seed(12)
    lo = torch.randn(200, 4, generator=gen, dtype=DT) * torch.tensor([1.0, 1e3, 1e-3, 1.0], dtype=DT)
    hi = lo + torch.rand(200, 4, generator=gen, dtype=DT) * 1e-3
    x_lo, x_hi, xs_lo, xs_hi = enclose_states(structure, lo, hi)
    for c in range(200):
        for i in range(2):
            low = Fraction(float(lo[c, i])) + Fraction(float(lo[c, 2 + i]))
            high = Fraction(float(hi[c, i])) + Fraction(float(hi[c, 2 + i]))
            assert Fraction(float(x_lo[c, i])) <= low and high <= Fraction(float(x_hi[c, i]))
            assert float(x_lo[c, i]) == float(low) or float(low) != low  # tight when exact
            assert (float(xs_lo[c, i]), float(xs_hi[c, i])) == (float(lo[c, i]), float(hi[c, i]))

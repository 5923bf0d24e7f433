"""Chart structures (`rccm_verify.systems.chart_structure`): the generic map of each shipped
chart's structure equals the chart's own map bit for bit (the same torch operations in the same
order, so no tolerance), the structure is validated where it is made, and the hook reader
`chart_structure_of` finds it."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from rccm_verify.errors import ConfigError, InputError
from rccm_verify.systems.chart import DomainChart
from rccm_verify.systems.chart_structure import (
    ChartStructure,
    EuclideanPart,
    RotationPart,
    structured_state_map,
)
from rccm_verify.systems.hooks import chart_structure_of
from tests.certify.system_examples import EXAMPLES


def _domains() -> dict:
    out = {name: ex.domain() for name, ex in EXAMPLES.items()}
    out["pvtol_unclipped"] = dataclasses.replace(out["pvtol"], state=None)
    return out


DOMAINS = _domains()


@pytest.mark.parametrize("name", DOMAINS)
def test_structured_map_equals_the_charts_own_map_bit_for_bit(name: str) -> None:
    chart = DOMAINS[name].chart()
    assert chart.structure is not None and chart.structure.min_dim == chart.dim
    gen = torch.Generator().manual_seed(3)
    # a bit beyond the box too, so that clipping (pvtol) acts on some rows
    unit = torch.rand(4000, chart.dim, generator=gen, dtype=torch.float64) * 1.4 - 0.2
    theta = chart.from_unit(unit)
    x, x_star = chart.to_states(theta)
    y, y_star = structured_state_map(chart.structure)(theta)
    assert x.shape == (4000, chart.structure.n)
    assert torch.equal(x, y) and torch.equal(x_star, y_star)


def test_structured_map_is_differentiable() -> None:
    chart = DOMAINS["quadrotor"].chart()
    theta = chart.from_unit(torch.rand(3, chart.dim, generator=torch.Generator().manual_seed(0),
                                       dtype=torch.float64)).requires_grad_(True)
    x, x_star = structured_state_map(chart.structure)(theta)
    (x.square().sum() + x_star.sum()).backward()
    assert theta.grad is not None and bool(torch.isfinite(theta.grad).all())
    assert float(theta.grad[:, 15:].abs().sum()) > 0.0  # the error angles reach R


def test_pvtol_clip_is_the_state_box() -> None:
    domain = DOMAINS["pvtol"]
    rot = next(p for p in domain.chart().structure.parts if isinstance(p, RotationPart))
    assert rot.group == "SO2" and rot.clip == ((domain.state.low[4],), (domain.state.high[4],))
    assert all(p.clip is None for p in DOMAINS["pvtol_unclipped"].chart().structure.parts)


@pytest.mark.parametrize("parts, n", [
    ((EuclideanPart((0, 1), (0, 1), (2, 3)),), 3),
    ((EuclideanPart((0,), (0,), (1,)), EuclideanPart((0,), (1,), None)), 1),
])
def test_parts_that_do_not_partition_the_state_are_refused(parts: tuple, n: int) -> None:
    with pytest.raises(ConfigError, match="partition"):
        ChartStructure(n, parts)


def test_bad_parts_are_refused() -> None:
    with pytest.raises(ConfigError, match="expected 2 indices"):
        EuclideanPart((0, 1), (0,), None)
    with pytest.raises(ConfigError, match="expected 9 indices"):
        RotationPart("SO3", tuple(range(4)), (0, 1, 2))
    with pytest.raises(ConfigError, match="rotation group"):
        RotationPart("SE3", tuple(range(9)), (0, 1, 2))
    with pytest.raises(ConfigError, match="SO2 angles only"):
        RotationPart("SO3", tuple(range(9)), (0, 1, 2), (3, 4, 5), ((0.0,) * 3, (1.0,) * 3))
    with pytest.raises(ConfigError, match="needs an err part"):
        EuclideanPart((0,), (0,), None, ((0.0,), (1.0,)))
    with pytest.raises(ConfigError, match="empty interval"):
        EuclideanPart((0,), (0,), (1,), ((1.0,), (0.0,)))


def test_a_chart_whose_structure_reads_too_many_coordinates_is_refused() -> None:
    structure = ChartStructure(1, (EuclideanPart((0,), (0,), (5,)),))
    box = torch.zeros(2, dtype=torch.float64)
    with pytest.raises(InputError, match="reads coordinate 5"):
        DomainChart(("a", "b"), box, box + 1.0, structured_state_map(structure),
                    structure=structure)


def test_chart_structure_of_reads_the_domains_chart() -> None:
    for domain in DOMAINS.values():
        assert chart_structure_of(domain) == domain.chart().structure
    assert chart_structure_of(object()) is None

    class NoStructure:
        def chart(self) -> DomainChart:
            box = torch.zeros(1, dtype=torch.float64)
            return DomainChart(("a",), box, box + 1.0, lambda t: (t, t))

    assert chart_structure_of(NoStructure()) is None

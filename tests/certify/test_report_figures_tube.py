"""The tube figure is called certified only under a worst-case verdict, and its caption says
what it rests on otherwise."""

from __future__ import annotations

import pytest

from certify.report.figures import make_figures
from certify.report.trajectory_figures import tube_basis, tube_title


@pytest.mark.parametrize("verdict", ["CERTIFIED_ON_SAMPLES", "INCOMPLETE", "VIOLATED"])
def test_a_sampled_certificate_draws_a_tracking_tube(verdict):
    data = {"verdict": verdict}
    assert tube_title(data) == "Tracking tube"
    assert "not a worst-case guarantee" in tube_basis(data)
    (fig,) = [f for f in make_figures(data, None) if f.name == "tube"]
    assert fig.title == "Tracking tube" and "not a worst-case guarantee" in fig.caption


def test_only_a_worst_case_verdict_certifies_the_tube():
    assert tube_title({"verdict": "CERTIFIED"}) == "Certified tube"
    assert "every trajectory" in tube_basis({"verdict": "CERTIFIED"})

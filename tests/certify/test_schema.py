"""Readers rebuild a certificate's domain through the registry of its system, and judge the
worst points' widths by that domain, so a certificate of any registered plant can be read."""

from __future__ import annotations

import pytest

from certify.report.schema import certificate_domain, sample_widths
from rccm_verify.systems.box_domain import BoxDomain
from rccm_verify.systems.quadrotor.domain import QuadrotorDomain, default_domain
from rccm_verify.errors import UserError

BOX = {"x_star": {"low": [-1.0, -1.0], "high": [1.0, 1.0]},
       "err": {"low": [-0.5, -0.5], "high": [0.5, 0.5]},
       "u_star": {"low": [0.0], "high": [0.0]}, "w": {"low": [-0.1], "high": [0.1]}}


def _cert(system: str, domain: dict) -> dict:
    return {"checkpoint": {"system": system}, "domain": domain}


def test_the_domain_is_read_as_the_certified_systems_type():
    quad = certificate_domain(_cert("quadrotor", default_domain().to_dict()))
    assert isinstance(quad, QuadrotorDomain) and quad == default_domain()
    box = certificate_domain(_cert("linear", BOX))
    assert isinstance(box, BoxDomain)
    assert sample_widths(box) == {"x": 2, "x_star": 2, "u_star": 1, "w": 1}
    assert sample_widths(quad) == {"x": 15, "x_star": 15, "u_star": 4, "w": 6}


def test_a_domain_of_another_plant_is_refused_naming_both():
    with pytest.raises(UserError, match="'box' domain does not fit system 'quadrotor'"):
        certificate_domain(_cert("quadrotor", {"kind": "box", **BOX}))

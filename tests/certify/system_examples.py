"""One small example per registered system, for the tests that run every system generically.

A registered system needs an entry here when `make_system(name, {})` refuses (its parameters
have no defaults) or when its domain type has no `default()` classmethod: adding a plant to the
registry then fails `tests/certify/test_every_system.py` until its example is added here.

Each entry may give `params` (passed to `make_system`), `domain` (a factory of a small domain of
the system's registered type) and `specs` (the three nets for a hidden width; the default feeds
every state entry to each net).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

from rccm_verify.systems.box_domain import BoxDomain
from rccm_verify.systems.pvtol.domain import default_domain as pvtol_default_domain
from rccm_verify.systems.quadrotor.domain import Box, default_domain
from rccm_verify.networks import MLPSpec, QuadrotorSpecs, default_quadrotor_specs

__all__ = ["SystemExample", "EXAMPLES", "generic_specs"]


class SystemExample(NamedTuple):
    """What a generic test needs beyond the registry: `params` (None: the defaults), a `domain`
    factory (None: the domain type's `default()`) and `specs(hidden)` (None: `generic_specs`)."""

    params: dict[str, Any] | None = None
    domain: Callable[[], Any] | None = None
    specs: Callable[[int, Any], QuadrotorSpecs] | None = None


def generic_specs(hidden: int, system: Any) -> QuadrotorSpecs:
    """Metric `(q, q)` and paired controller nets `K1 (m, 2q)`, `K2 (2q, q)` on every entry of
    `x (n,)`, one hidden layer of width `hidden`."""
    idx, width = tuple(range(system.n)), 2 * system.q
    return QuadrotorSpecs(
        metric=MLPSpec(idx, (hidden,), system.q, system.q),
        k1=MLPSpec(idx, (hidden,), system.m, width, paired=True),
        k2=MLPSpec(idx, (hidden,), width, system.q, paired=True),
    )


def _linear_domain() -> BoxDomain:
    """The box domain of synthesis/configs/linear_rccm.toml (double integrator)."""
    sym = lambda *r: Box(tuple(-v for v in r), tuple(r))  # noqa: E731 - symmetric box
    return BoxDomain(x_star=sym(1.0, 1.0), err=sym(0.5, 0.5), u_star=sym(1.0), w=sym(0.2))


def _pvtol_specs(hidden: int, system: Any) -> QuadrotorSpecs:
    """Metric `(6, 6)` and controller nets `K1 (2, 12)`, `K2 (12, 6)` on `(v_x, R00, R10)`."""
    idx, width = (2, 4, 6), 2 * system.q
    return QuadrotorSpecs(
        metric=MLPSpec(idx, (hidden,), system.q, system.q),
        k1=MLPSpec(idx, (hidden,), system.m, width, paired=True),
        k2=MLPSpec(idx, (hidden,), width, system.q, paired=True),
    )


EXAMPLES: dict[str, SystemExample] = {
    # Double integrator with a force disturbance, output (position, 0.1 u): the shipped config.
    "linear": SystemExample(
        params={"A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]], "Bw": [[0.0], [1.0]],
                "C": [[1.0, 0.0], [0.0, 0.0]], "D": [[0.0], [0.1]]},
        domain=_linear_domain,
    ),
    # Default parameters (the published peer's) and its domain; nets on (v_x, R00, R10), the
    # embedded form of the peer's (v_x, phi) inputs.
    "pvtol": SystemExample(
        domain=pvtol_default_domain,
        specs=_pvtol_specs,
    ),
    # Default parameters; the reference implementation's domain; nets on x[3:15] (translation
    # invariance, as trained).
    "quadrotor": SystemExample(
        domain=default_domain,
        specs=lambda hidden, system: default_quadrotor_specs(hidden=(hidden,)),
    ),
}

"""Every registered system runs through `certify run`'s library path: the next plant is tested by
registering it (and, when it has no defaults, adding its example to `system_examples.py`).

Per system: default parameters (or the example's), a small domain of its registered type, small
random nets (hidden width 12, weights scaled by 0.3) saved and loaded back in float64; then a
short certification with every stage on (grids on a 2 s budget, tube on; no SDP, no metric
correction), the certificate written, verified and rendered. Each stage either ran or says why
it does not apply, and which of the two agrees with the plant's hooks (a tube needs a
certified gain: without one its block is null, as docs/certificate.md says).
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from certify.report.certificate import write_certificate
from certify.pipeline import certify_checkpoint
from certify.report.render import render_report
from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.tube.stage import not_applicable_reason
from certify.verification.verify import verify_certificate
from rccm_verify.io.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from rccm_verify.systems.domain import check_domain_fits, domain_type
from rccm_verify.networks import Controller, DualMetric
from rccm_verify.systems.hooks import has_gridding_chart
from rccm_verify.systems.base import SystemParamsError, make_system, registered_systems
from tests.certify.system_examples import EXAMPLES, generic_specs

SYSTEMS = registered_systems()
HIDDEN = 12  # hidden width of every net (small: seconds per system on one core)
WEIGHT_SCALE = 0.3  # random weights scaled down so the nets stay near their linear regime
SMALL = dict(points=300, vertex_states=5, lambda_design_points=300, lambda_design_vertex_states=5,
             sdp=False, metric_correction=False, grid=True, grid_time_s=2.0,
             metric_grid_time_s=2.0, tube=True, tube_random=2, progress=False,
             falsify_random=4, falsify_corners=4, falsify_worst=2, falsify_steps=5)
# Known defects of the generic path: system name -> reason (the parameter is a strict xfail).
KNOWN_FAILURES: dict[str, str] = {}
_WHERE = "tests/certify/system_examples.py (EXAMPLES)"


def example_system(name: str):
    """`make_system(name, {})`, or with the example's params when the defaults are refused."""
    try:
        return make_system(name, {})
    except SystemParamsError as exc:
        example = EXAMPLES.get(name)
        if example is None or example.params is None:
            pytest.fail(f"system {name!r} has no default parameters ({exc}); add its example "
                        f"params to {_WHERE}")
        return make_system(name, example.params)


def example_domain(name: str, system) -> object:
    """The domain type's `default()`, else the example's domain; checked against `system`."""
    cls = domain_type(name)
    default = getattr(cls, "default", None)
    if callable(default):
        domain = default()
    else:
        example = EXAMPLES.get(name)
        if example is None or example.domain is None:
            pytest.fail(f"system {name!r}: its domain type {cls.__name__} (kind {cls.kind!r}) "
                        f"has no default(); add an example domain to {_WHERE}")
        domain = example.domain()
    assert isinstance(domain, cls), (name, type(domain))
    check_domain_fits(domain, system)
    return domain


def example_checkpoint(name: str, folder: Path, *, seed: int = 0) -> tuple[Path, Checkpoint]:
    """Save a small random robust checkpoint of system `name` into `folder`; `(path, loaded)`."""
    system = example_system(name)
    domain = example_domain(name, system)
    example = EXAMPLES.get(name)
    specs = (example.specs if example is not None and example.specs is not None
             else generic_specs)(HIDDEN, system)
    torch.manual_seed(seed)
    metric = DualMetric(specs.metric, q=system.q, m_up=10.0).double()
    controller = Controller(specs.k1, specs.k2, system).double()
    with torch.no_grad():
        for p in list(metric.parameters()) + list(controller.parameters()):
            p.mul_(WEIGHT_SCALE)
    path = folder / f"{name}.pt"
    save_checkpoint(
        path, system=system, metric=metric, controller=controller,
        scalars={"alpha": 1.0, "mu": 0.5, "lam": 0.5, "m_low": 0.1, "m_up": 10.0},
        domain=domain, config={"test": True}, seed=seed, robust=True,
    )
    return path, load_checkpoint(path, torch.float64)


def _param(name: str):
    reason = KNOWN_FAILURES.get(name)
    marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
    return pytest.param(name, marks=marks, id=name)


def test_every_registered_system_has_an_example_or_defaults() -> None:
    missing = []
    for name in SYSTEMS:
        try:
            make_system(name, {})
        except SystemParamsError:
            if EXAMPLES.get(name) is None or EXAMPLES[name].params is None:
                missing.append(f"{name} (params)")
        if not callable(getattr(domain_type(name), "default", None)) and (
                EXAMPLES.get(name) is None or EXAMPLES[name].domain is None):
            missing.append(f"{name} (domain)")
    assert not missing, f"registered systems without an example in {_WHERE}: {missing}"
    stale = sorted(set(EXAMPLES) - set(SYSTEMS))
    assert not stale, f"examples of unregistered systems in {_WHERE}: {stale}"


def test_a_system_without_defaults_or_example_fails_naming_it(monkeypatch, tmp_path) -> None:
    linear = EXAMPLES["linear"]
    monkeypatch.delitem(EXAMPLES, "linear")  # the linear system's matrices have no defaults
    with pytest.raises(pytest.fail.Exception, match="system 'linear' has no default parameters"):
        example_checkpoint("linear", tmp_path)
    # BoxDomain has no default(): an example without a domain is named
    monkeypatch.setitem(EXAMPLES, "linear", linear._replace(domain=None))
    with pytest.raises(pytest.fail.Exception, match="system 'linear'.*add an example domain"):
        example_checkpoint("linear", tmp_path)


@pytest.mark.parametrize("name", SYSTEMS)
def test_example_checkpoint_round_trips_in_float64(name: str, tmp_path: Path) -> None:
    path, ckpt = example_checkpoint(name, tmp_path)
    assert ckpt.system.name == name and ckpt.robust and ckpt.path == path
    assert ckpt.domain is not None and ckpt.domain.kind == domain_type(name).kind
    assert all(p.dtype == torch.float64 for p in ckpt.metric.parameters())
    assert all(p.dtype == torch.float64 for p in ckpt.controller.parameters())
    widths = {m.out_features for m in ckpt.metric.modules() if isinstance(m, torch.nn.Linear)}
    assert HIDDEN in widths


@pytest.mark.parametrize("name", [_param(n) for n in SYSTEMS])
def test_system_certifies_verifies_and_renders(name: str, tmp_path: Path) -> None:
    path, ckpt = example_checkpoint(name, tmp_path)
    res = certify_checkpoint(ckpt, CertifyConfig(**SMALL))
    assert isinstance(res.verdict, Verdict)
    folder = tmp_path / "cert"
    cert = write_certificate(res, folder, "test")
    assert cert["verdict"] == res.verdict.value
    assert cert["checkpoint"]["system"] == name

    gridded = has_gridding_chart(ckpt.system)
    tubed = not_applicable_reason(ckpt.system, ckpt.domain) is None
    for stage, applies in (("c1_grid", gridded), ("metric_grid", gridded), ("tube", tubed)):
        block = cert[stage]
        if stage == "tube" and applies and cert["certified_gain"] is None:
            # docs/certificate.md: a tube is drawn only when `certified_gain` is not null
            assert block is None, (name, block)
            continue
        assert isinstance(block, dict), (name, stage, block)
        if applies:
            assert block.get("applicable", True) is True, (name, stage, block)
            key = "wbar" if stage == "tube" else "certified_volume_fraction"
            assert key in block, (name, stage, sorted(block))
        else:
            assert block["applicable"] is False, (name, stage, block)
            assert isinstance(block["reason"], str) and block["reason"], (name, stage)

    # The metric's upper bound over cells: for every plant with cell enclosures (not the
    # quadrotor, which grids it), and its proof is what the claim's checks list.
    from certify.worst_case import not_applicable_reason as cells_reason

    mc = cert["metric_worst_case"]
    claim = next(c for c in cert["claims"] if c["name"] == "metric_bounds")
    if cells_reason(ckpt, ckpt.domain) is None:
        assert mc["applicable"] is True and mc["ran"] is True, (name, mc)
        assert 0.0 <= mc["volume_certified"] <= 1.0 and mc["limit"] == 1.0 / ckpt.m_low
        assert "metric_worst_case" in claim["checks"], (name, claim)
    else:
        assert mc["applicable"] is False and mc["reason"], (name, mc)
        assert "metric_worst_case" not in claim["checks"], (name, claim)

    result = verify_certificate(folder, path, sample=100, fresh=0, progress=False)
    assert result.ok, (name, result.step, result.problem)
    paths = render_report(folder)
    assert paths.markdown.is_file() and paths.markdown.stat().st_size > 0

"""The falsification stage of `certify run`: its counterexamples make the verdict VIOLATED and
are recorded in the certificate, `certify verify` recomputes its worst points and refuses a
count edited away, skipping it is INCOMPLETE, and a domain without a chart makes it not
applicable. The slow test runs the stage on the checkpoint whose domain corners violate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from certify.pipeline import certify_checkpoint
from certify.report.certificate import write_certificate
from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.verification.verify import verify_certificate
from rccm_verify.io.checkpoint import load_checkpoint
from tests.certify.certificate_fixtures import read, reseal
from tests.certify.test_every_system import SMALL, example_checkpoint

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
QUICK = {**SMALL, "grid": False, "tube": False}


@pytest.fixture(scope="module")
def violated_linear(tmp_path_factory):
    """The random linear example: its Ccm fails in corners the falsifier reaches."""
    folder = tmp_path_factory.mktemp("falsified")
    path, ckpt = example_checkpoint("linear", folder)
    res = certify_checkpoint(ckpt, CertifyConfig(**QUICK))
    write_certificate(res, folder / "cert", "test")
    return path, folder / "cert", res


def test_counterexamples_are_violations_of_the_claim(violated_linear):
    _, folder, res = violated_linear
    assert res.verdict is Verdict.VIOLATED
    cert, _ = read(folder)
    fz = cert["falsifier"]
    assert fz["applicable"] and fz["counterexamples"] > 0
    assert fz["conditions"]["ccm"]["worst"]["in_domain"] is True
    assert fz["conditions"]["ccm"]["worst"]["value"] > 0
    found = [v for v in cert["violations"] if v["stage"] == "falsification"]
    assert found and found[0]["claim"] == "Ccm"
    ccm = next(c for c in cert["claims"] if c["name"] == "Ccm")
    assert "falsification" in ccm["checks"] and ccm["status"] == "violated"


def test_verify_recomputes_the_worst_points_and_refuses_edits(violated_linear, tmp_path):
    path, folder, _ = violated_linear
    assert verify_certificate(folder, path, sample=50, fresh=0, progress=False).ok
    import shutil
    for name, edit in (
        ("count", lambda c, a: c["falsifier"].update(counterexamples=0)),
        ("value", lambda c, a: c["falsifier"]["conditions"]["ccm"]["worst"].update(value=-1.0)),
    ):
        copy = tmp_path / name
        shutil.copytree(folder, copy)
        reseal(copy, edit)
        result = verify_certificate(copy, path, sample=50, fresh=0, progress=False)
        assert not result.ok and "falsifier" in result.problem, (name, result.problem)


def test_skipping_the_search_is_incomplete(tmp_path):
    _, ckpt = example_checkpoint("linear", tmp_path)
    res = certify_checkpoint(ckpt, CertifyConfig(**{**QUICK, "falsify": False}))
    assert "the search for counterexamples was skipped (--no-falsify)" in res.report.incomplete
    assert res.falsification is None


def test_a_domain_without_chart_has_no_falsifier(tmp_path):
    _, ckpt = example_checkpoint("linear", tmp_path)

    class NoChart:
        """The checkpoint's domain without its chart method."""

        def __init__(self, inner):
            self._inner = inner

        def __getattr__(self, name):
            if name == "chart":
                raise AttributeError(name)
            return getattr(self._inner, name)

    res = certify_checkpoint(ckpt, CertifyConfig(**QUICK), domain=NoChart(ckpt.domain))
    assert "chart" in res.not_applicable["falsification"]
    assert any("no search for counterexamples" in w for w in res.report.warnings)
    assert not any("--no-falsify" in r for r in res.report.incomplete)


@pytest.mark.slow
def test_the_corner_violation_is_found_by_certify_run(tmp_path):
    """The checkpoint whose certificate passed on samples: the stage finds its Ccm corner class
    (lambda_max(Ccm) > 0.3 inside the domain) and the verdict is VIOLATED."""
    ckpt = load_checkpoint(FIXTURES / "quadrotor_rccm_corner_violation.pt")
    known = json.loads((FIXTURES / "quadrotor_rccm_corner_violation.json").read_text())
    defaults = {k: v for k, v in QUICK.items() if not k.startswith("falsify")}  # default search
    cfg = CertifyConfig(**{**defaults, "points": 2000, "vertex_states": 50,
                           "lambda_mode": "fixed", "lambda_value": known["lambda"]})
    res = certify_checkpoint(ckpt, cfg)
    assert res.verdict is Verdict.VIOLATED
    ccm = res.falsification.condition("ccm")
    assert ccm.worst.value > 0.3 and ccm.worst.in_domain
    assert any(v.stage == "falsification" and v.claim == "Ccm" for v in res.report.violations)

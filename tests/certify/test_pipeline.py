"""End-to-end checks of `certify run`'s library function on small point sets.

The published reference RCCM (fixture) is used because it contracts on most of its domain at a
reduced rate; a copy with the controller's sign flipped must never be certified. Stages that are
tested in their own modules (gridding, tube) are switched off to keep this fast.
"""

from __future__ import annotations

import math

import pytest
import torch

from certify.report.certificate import build_certificate
from certify.gain.problem import GainProblem
from certify.gain.closed_form import check_gain
from certify.pipeline import certify_checkpoint
from studies.quadrotor_spiral.reference_import import import_reference
from certify.run_config import CertifyConfig
from certify.status import Verdict
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.errors import ConfigError

FAST = dict(points=600, vertex_states=20, grid=False, tube=False, progress=False,
            metric_correction=False, falsify=False)  # the falsifier: test_falsification_stage


@pytest.fixture(scope="module")
def reference_ckpt(tmp_path_factory):
    from tests.conftest import REFERENCE_FIXTURES

    if not REFERENCE_FIXTURES.is_dir():
        pytest.skip(f"reference fixtures not found at {REFERENCE_FIXTURES}")
    out = tmp_path_factory.mktemp("ref") / "ref_rccm.pt"
    import_reference(REFERENCE_FIXTURES / "rccm_model_best.pth.tar", out)
    return load_checkpoint(out)


def _flipped(ckpt):
    """The same checkpoint with u = -K1 tanh(K2 eps) + u* (a destabilising feedback)."""
    import copy

    bad = copy.deepcopy(ckpt)
    with torch.no_grad():
        last = bad.controller.k1.layers[-1]
        last.weight.neg_()
        last.bias.neg_()
    return bad


@pytest.mark.slow
def test_reference_model_at_reduced_rate_passes_few_samples_but_is_incomplete(reference_ckpt):
    res = certify_checkpoint(reference_ckpt, CertifyConfig(**FAST))
    # No counterexample, but 600 points and 20 vertex states are below the default strength.
    assert res.verdict is Verdict.INCOMPLETE, res.failures
    assert not res.failures and res.report.incomplete
    assert any("--points 600" in r for r in res.report.incomplete)
    g = res.gain
    assert g.lam < reference_ckpt.lam  # the trained rate fails at some points; auto lowers it
    # Independent re-check of the reported optimum by full-matrix eigenvalues on the pool.
    chk = check_gain(g.pool.problem, g.closed.c_star, g.closed.mu_star, g.closed.alpha_star)
    assert chk.all_ok
    assert g.methods_agree is True
    assert g.rel_diff <= 1e-6
    # The trained values do not certify (mu = 1.21 is far below the points' mu0).
    cert = build_certificate(res, "test")
    assert cert["gain"]["trained_values_certify"] is False
    assert cert["verdict"] == "INCOMPLETE"
    assert {c["name"] for c in cert["claims"]} == {"Ccm", "metric_bounds", "R1", "R2",
                                                   "gain_floor"}
    assert all(c["status"] != "violated" for c in cert["claims"])
    assert cert["scope"] == "contraction and L-infinity gain"
    assert cert["certified_gain"]["alpha"] == g.closed.alpha_star
    for key in ("alpha_star", "mu_star", "lambda", "scale_c", "alpha_sdp", "alpha_trained",
                "mu_trained", "trained_values_certify"):
        assert key in cert["gain"]
    assert 0 < cert["scenario"]["eps"] < 1


@pytest.mark.slow
def test_flipped_controller_is_violated_never_certified(reference_ckpt):
    res = certify_checkpoint(_flipped(reference_ckpt), CertifyConfig(**FAST))
    assert res.verdict is Verdict.VIOLATED
    assert res.failures
    cert = build_certificate(res, "test")
    assert cert["verdict"] == "VIOLATED"
    assert cert["certified_gain"] is None
    # No positive rate contracts on the design sample: "no rate certifies", and no alpha* at
    # all (not a passing-subset number that could be read as a gain).
    assert res.gain.search.feasible is False
    assert cert["violations"][0]["stage"] == "lambda_search"
    assert "no rate certifies" in cert["violations"][0]["detail"]
    assert cert["gain"]["alpha_star"] is None and cert["gain"]["mu_star"] is None
    assert cert["tube"] is None
    assert any(v["claim"] == "Ccm" and v["stage"] == "points" for v in cert["violations"])
    assert next(c for c in cert["claims"] if c["name"] == "Ccm")["status"] == "violated"
    assert cert["points"]["ccm_fraction_ok"] < 1.0
    assert len(cert["worst_points"]) == 10
    assert cert["worst_points"][0]["value"] >= cert["worst_points"][-1]["value"]


@pytest.mark.slow
def test_fixed_trained_rate_on_reference_is_violated(reference_ckpt):
    """At its own lambda = 0.5 the published model fails Ccm < 0 at ~18% of its domain."""
    cfg = CertifyConfig(**dict(FAST, lambda_mode="fixed", sdp=False))
    res = certify_checkpoint(reference_ckpt, cfg)
    assert res.verdict is Verdict.VIOLATED
    frac = float((res.checks.ccm_max_eig < 0).double().mean())
    assert 0.7 < frac < 0.95
    assert not math.isfinite(res.gain.closed.alpha_star) or res.gain.closed.status.value == \
        "on_passing_subset"


def test_config_rejects_bad_values():
    with pytest.raises(ConfigError, match="points"):
        CertifyConfig(points=0)
    with pytest.raises(ConfigError, match="lambda_mode"):
        CertifyConfig(lambda_mode="sometimes")
    with pytest.raises(ConfigError, match="confidence"):
        CertifyConfig(confidence=1.0)


@pytest.mark.slow
def test_corrected_metric_is_checked_at_points_and_every_vertex(reference_ckpt):
    from certify.sampling.evaluate import ccm_at_lambda, vertex_signs

    cfg = CertifyConfig(**dict(FAST, points=400, metric_correction=True))
    res = certify_checkpoint(reference_ckpt, cfg)
    cor, g = res.gain.corrected, res.gain
    assert cor is not None and cor.verified and cor.vertex_ok
    assert cor.theta is not None and 0.0 <= cor.theta <= 1.0
    # Never worse than its member c* M (the segment's start).
    assert cor.alpha <= g.closed.alpha_star * (1 + 1e-12)
    pool = g.pool
    # Independent re-check on the pool by full-matrix eigenvalues with the chosen metric.
    chk = check_gain(pool.problem, cor.c, cor.mu, cor.alpha, cor.N)
    assert chk.all_ok
    # ... and at every vertex of the vertex states, each vertex's blocks written out in full.
    vd = res.vertices
    signs = vertex_signs(vd.dCcm.shape[1], torch.float64)
    Ccm0 = ccm_at_lambda(vd.Ccm0, vd.M, vd.lam, g.lam)
    for i in range(vd.n_states):
        Ccm_v = Ccm0[i] + torch.einsum("vk,kij->vij", signs, vd.dCcm[i])
        Acal_v = vd.Acal0[i] + torch.einsum("vk,kij->vij", signs, vd.dAcal[i])
        nv = signs.shape[0]
        rep = lambda t: t[i].expand(nv, *t.shape[1:])  # noqa: E731
        vertices = GainProblem(Ccm_v, rep(vd.M), rep(vd.E_w), rep(vd.Ccal), g.lam, Acal_v)
        chk_v = check_gain(vertices, cor.c, cor.mu, cor.alpha, cor.N)
        assert chk_v.all_ok, i


@pytest.mark.slow
def test_plain_ccm_is_judged_on_ccm_alone_and_never_given_a_gain(tmp_path):
    from tests.conftest import REFERENCE_FIXTURES

    if not REFERENCE_FIXTURES.is_dir():
        pytest.skip(f"reference fixtures not found at {REFERENCE_FIXTURES}")
    out = tmp_path / "ref_ccm.pt"
    import_reference(REFERENCE_FIXTURES / "ccm_model_best.pth.tar", out, kind="ccm")
    ckpt = load_checkpoint(out)
    res = certify_checkpoint(ckpt, CertifyConfig(**dict(FAST, points=300)))
    cert = build_certificate(res, "test")
    assert cert["gain"]["applicable"] is False and cert["gain"]["alpha_star"] is None
    assert cert["scope"] == "contraction only, no gain" and cert["certified_gain"] is None
    assert {c["name"] for c in cert["claims"]} == {"Ccm", "metric_bounds"}
    assert res.gain.lam == ckpt.lam  # judged at its own rate, no search
    # The published CCM contracts on about 10% of its domain: never certified.
    assert res.verdict is Verdict.VIOLATED
    assert 0.02 < cert["points"]["ccm_fraction_ok"] < 0.3


@pytest.mark.slow
def test_design_lambda_keeps_its_margin_below_the_feasible_supremum(reference_ckpt):
    from certify.sampling.evaluate import evaluate_points
    from certify.gain.stage import build_pool, choose_lambda
    from certify.gain.lambda_search import max_feasible_lambda

    s = reference_ckpt.domain.sample(400, torch.Generator().manual_seed(3), torch.float64)
    pd = evaluate_points(reference_ckpt, s, reference_ckpt.lam, progress=False)
    pool = build_pool(pd, None, pd.lam)
    lam_sup = max_feasible_lambda(pool.problem)
    lam, search = choose_lambda(pd, None, margin=0.3)
    assert search.feasible and 0 < lam <= 0.7 * lam_sup * (1 + 1e-12)
    # At the chosen rate every design point keeps Ccm <= -2 (lam_sup - lam) M < 0.
    shifted = pool.problem.Ccm + 2 * (lam - pd.lam) * pool.problem.M
    assert float(torch.linalg.eigvalsh(shifted)[:, -1].max()) < 0


def test_corrected_metric_is_information_only_and_never_the_certified_gain():
    """The metric correction c M + N keeps its own scenario bound (none inside the segment) but
    the certificate's gain is always the closed form on c* M: no `alpha_certified` key."""
    from types import SimpleNamespace

    from certify.report.certificate import _gain

    def fake(alpha_rich, vertex_ok, theta=1.0, verified=True):
        closed = SimpleNamespace(alpha_star=6.0, mu_star=6.0, c_star=1.0, all_ccm_ok=True,
                                 status=SimpleNamespace(value="optimal", hint="h"), U0=1.0,
                                 A0=1.0, argmax_mu0=0, argmax_alpha0=0)
        rich = SimpleNamespace(status=SimpleNamespace(value="optimal"), verified=True,
                               converged=True, alpha=alpha_rich, mu=alpha_rich, c=1.0,
                               N_corr=torch.zeros(9, 9).numpy(), active=[0], iterations=1)
        gain = SimpleNamespace(closed=closed, sdp=None, search=None, lam=0.2, lambda_mode="auto",
                               trained_check=None, trained_vertex_ok=None, timings={},
                               corrected=SimpleNamespace(sdp=rich, vertex_ok=vertex_ok,
                                                         alpha=alpha_rich, mu=alpha_rich,
                                                         theta=theta, c=1.0, verified=verified,
                                                         N=torch.zeros(9, 9).numpy()),
                               rel_diff=None, methods_agree=None)
        res = SimpleNamespace(gain=gain, ckpt=SimpleNamespace(robust=True, alpha=1.0, mu=1.0,
                                                              lam=0.5),
                              config=CertifyConfig(points=1000), gain_floor=None)
        return _gain(res)

    g = fake(2.5, True)
    assert "alpha_certified" not in g and g["alpha_star"] == 6.0
    assert g["metric_correction"]["alpha"] == 2.5
    assert "information only" in g["metric_correction"]["use"]
    assert g["metric_correction"]["scenario_d"] == 48
    assert g["metric_correction"]["scenario_eps"] > 0
    # Inside the segment the metric is not the sampled program's optimum: no scenario bound.
    g = fake(2.5, True, theta=0.4)
    assert g["metric_correction"]["theta"] == 0.4
    assert g["metric_correction"]["scenario_eps"] is None


def test_alpha_below_the_hover_floor_is_a_verdict_failure(reference_ckpt):
    """A certified alpha* is recomputed against the floor: a summary saying alpha* is below it
    turns the verdict to VIOLATED; the real run's floor is consistent and lies below alpha*."""
    from certify.evidence import decide_verdict

    cfg = CertifyConfig(**FAST, lambda_mode="fixed", lambda_value=0.05, seed=5)
    res = certify_checkpoint(reference_ckpt, cfg)
    floor = res.gain_floor
    assert floor["applicable"] and floor["lambda"] == pytest.approx(0.05)
    assert floor["alpha_floor"] <= res.gain.closed.alpha_star and floor["consistent"] is True
    report = decide_verdict(res.gain, res.checks, floor=floor, config=cfg,
                            scenario_eps=res.scenario["eps"])
    assert report.verdict == res.verdict
    bad = dict(floor, consistent=False)
    report = decide_verdict(res.gain, res.checks, floor=bad, config=cfg)
    assert report.verdict == Verdict.VIOLATED and "gain floor" in report.failures[-1]
    assert report.violations[-1].claim == "gain_floor"
    cert = build_certificate(res, "test")
    assert cert["gain"]["floor"]["alpha_floor"] == floor["alpha_floor"]


def test_certificate_records_the_commit_the_run_started_from(reference_ckpt, monkeypatch):
    # The tree can change during a 20-minute run; the certificate names the code that ran.
    import certify.report.certificate
    import certify.pipeline

    monkeypatch.setattr(certify.pipeline, "git_commit", lambda: "commit-at-start")
    res = certify_checkpoint(reference_ckpt, CertifyConfig(**dict(FAST, points=200),
                                                           lambda_mode="fixed", lambda_value=0.05))
    monkeypatch.setattr(certify.report.certificate, "git_commit", lambda: "commit-at-end")
    assert build_certificate(res, "test")["git_commit"] == "commit-at-start"


def test_domain_file_sets_the_vertex_box_not_the_checkpoints(tmp_path):
    """`certify run --domain FILE` checks the (u*, w) vertices of the file's box: the vertex data
    must be centred on the given domain's box, and its U0 must follow that box."""
    import dataclasses

    from rccm_verify.systems.quadrotor.domain import Box
    from tests.certify.small_checkpoint import small_checkpoint

    ckpt = load_checkpoint(small_checkpoint(tmp_path / "small.pt"), dtype=torch.float64)
    stored = ckpt.domain
    narrow = dataclasses.replace(stored, w=Box(tuple(0.1 * v for v in stored.w.low),
                                               tuple(0.1 * v for v in stored.w.high)))
    cfg = CertifyConfig(points=50, vertex_states=5, lambda_mode="fixed", lambda_value=0.05,
                        sdp=False, metric_correction=False, grid=False, tube=False,
                        progress=False, falsify=False)
    res = certify_checkpoint(ckpt, cfg, domain=narrow)
    half = res.vertices.half
    w_half = torch.tensor([(h - lo) / 2 for lo, h in zip(narrow.w.low, narrow.w.high)],
                          dtype=half.dtype)
    assert torch.allclose(half[ckpt.system.m:], w_half, rtol=0, atol=1e-15)
    assert build_certificate(res, "t")["domain"] == narrow.to_dict()


def test_checkpoint_without_a_domain_needs_one_passed():
    import dataclasses

    from rccm_verify.errors import InputError
    from tests.certify.small_checkpoint import small_checkpoint
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        ckpt = load_checkpoint(small_checkpoint(f"{tmp}/s.pt"), dtype=torch.float64)
    bare = dataclasses.replace(ckpt, domain=None)
    cfg = CertifyConfig(points=10, vertex_states=2, lambda_mode="fixed", sdp=False,
                        metric_correction=False, grid=False, tube=False, progress=False)
    with pytest.raises(InputError, match="--domain"):
        certify_checkpoint(bare, cfg)
    s = ckpt.domain.sample(4, torch.Generator().manual_seed(0), torch.float64)
    from certify.sampling.evaluate import evaluate_vertices

    with pytest.raises(InputError, match="--domain"):
        evaluate_vertices(bare, s, torch.arange(2), 0.5, progress=False)


def test_run_sets_no_global_dtype_and_does_not_depend_on_it():
    """Every tensor of a run takes its dtype from the float64 samples and checkpoint: with the
    process default float32 the run leaves the default alone and gives bit-identical numbers
    (lambda search, closed form, SDP, trained check; the corrected metric is left out for
    time, `certify run` on the CLI runs it with the default float32)."""
    from tests.certify.certificate_fixtures import SHIPPED_RCCM

    ckpt = load_checkpoint(SHIPPED_RCCM, dtype=torch.float64)
    cfg = CertifyConfig(points=100, vertex_states=4, lambda_mode="auto", sdp=True,
                        metric_correction=False, grid=False, tube=False, progress=False,
                        falsify=False)
    before = torch.get_default_dtype()
    runs = []
    try:
        for default in (torch.float64, torch.float32):
            torch.set_default_dtype(default)
            runs.append(certify_checkpoint(ckpt, cfg))
            assert torch.get_default_dtype() == default
    finally:
        torch.set_default_dtype(before)
    a, b = (r.gain for r in runs)
    assert math.isfinite(a.closed.alpha_star) and a.sdp is not None and b.sdp is not None
    assert (a.lam, a.closed.alpha_star, a.closed.c_star) == (b.lam, b.closed.alpha_star,
                                                             b.closed.c_star)
    assert a.sdp.alpha == b.sdp.alpha and a.trained_check is not None
    assert torch.equal(a.closed.mu0, b.closed.mu0) and torch.equal(a.check.max_eig_r1,
                                                                   b.check.max_eig_r1)
    assert b.pool.problem.Ccm.dtype == torch.float64 and runs[0].verdict is runs[1].verdict

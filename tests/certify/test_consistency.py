"""The pure consistency checks of `certify.verification.consistency` on real certificates: untouched ones have
no problem, and each single edit that contradicts another recorded number is named."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from certify.verification import consistency as C
from certify.gain.scenario import eps as scenario_eps
from tests.certify.certificate_fixtures import gain_certificate, read, violated_certificate


@pytest.fixture(scope="module")
def gain(tmp_path_factory) -> tuple[dict, dict]:
    return read(gain_certificate(tmp_path_factory.mktemp("consistency") / "gain")[0])


@pytest.fixture(scope="module")
def violated(tmp_path_factory) -> tuple[dict, dict]:
    return read(violated_certificate(tmp_path_factory.mktemp("consistency") / "violated")[0])


def test_untouched_certificates_have_no_problem(gain, violated) -> None:
    for cert, arrays in (gain, violated):
        assert C.consistency_problems(cert) == []
        assert C.data_problems(cert, arrays) == []
    assert gain[0]["verdict"] == "INCOMPLETE" and violated[0]["verdict"] == "VIOLATED"


def _problems(cert: dict, edit, check=C.consistency_problems) -> list[str]:
    forged = copy.deepcopy(cert)
    edit(forged)
    return check(forged)


def _edit(cert: dict, edit) -> dict:
    forged = copy.deepcopy(cert)
    edit(forged)
    return forged


def _has(problems: list[str], text: str) -> bool:
    return any(text in p for p in problems)


@pytest.mark.parametrize("edit, text", [
    (lambda c: c.pop("verdict"), "verdict is missing"),
    (lambda c: c.update(schema_version=1), "schema_version is 1"),
    (lambda c: c["points"].update(n="600"), "points.n is not of type int"),
    (lambda c: c.update(checkpoint_sha256="abc"), "checkpoint_sha256 is not of type hex"),
    (lambda c: c["worst_points"][0].update(x=[0.0] * 14), "worst_points[0].x is not 15"),
    (lambda c: c["domain"].pop("w"), "domain"),
    (lambda c: c.update(verdict="PASSED"), "is not one of"),
])
def test_schema_names_the_missing_or_mistyped_key(gain, edit, text) -> None:
    assert _has(_problems(gain[0], edit), text)


def test_not_an_object_is_a_schema_problem() -> None:
    assert C.consistency_problems([1, 2]) == ["the certificate is not a JSON object"]


@pytest.mark.parametrize("edit, text", [
    (lambda c: c.update(incomplete=[]), "the ladder gives CERTIFIED_ON_SAMPLES"),
    (lambda c: c.update(verdict="VIOLATED"), "the ladder gives INCOMPLETE"),
    (lambda c: c.update(failures=["something"]), "failures are not the details"),
    (lambda c: c.update(certified_gain=None), "certified_gain is null"),
    (lambda c: c["claims"][2].update(status="violated"), "claim R1 has status violated"),
    (lambda c: c.update(scope="contraction only, no gain"), "does not match robust"),
])
def test_ladder_and_claims(gain, edit, text) -> None:
    assert _has(_problems(gain[0], edit), text)


def test_violated_certificate_may_not_quote_a_gain_or_hide_a_violation(gain, violated) -> None:
    cg = gain[0]["certified_gain"]
    assert _has(_problems(violated[0], lambda c: c.update(certified_gain=dict(cg))),
                "certified_gain is given but the verdict is VIOLATED")
    hide = _problems(violated[0], lambda c: c["claims"][0].update(status="held"))
    assert _has(hide, "claim Ccm has status held but a violation names it")
    # dropping the points' Ccm violation contradicts the recorded worst eigenvalue
    drop = _problems(violated[0], lambda c: c.update(
        violations=[v for v in c["violations"] if v["stage"] != "points"],
        failures=[v["detail"] for v in c["violations"] if v["stage"] != "points"]))
    assert _has(drop, "a Ccm violation at the points is not recorded")


def test_certified_verdict_needs_default_strength(gain) -> None:
    probs = _problems(gain[0], lambda c: c.update(verdict="CERTIFIED_ON_SAMPLES", incomplete=[]))
    # the verdict's own rule (certify.verdict.strength_shortfalls) judges the recorded settings
    assert _has(probs, "below default strength: --points 600 is below the default 100000")
    assert _has(probs, "--vertex-states 20 is below the default 5000")
    assert _has(probs, "the metric-bound gridding was skipped (--no-grid)")
    assert _has(probs, "the scenario eps")


def _scale_gain(c: dict, factor: float) -> None:
    g = c["gain"]
    g["alpha_star"] = g["mu_star"] = g["alpha_star"] * factor


def test_closed_form_sdp_and_certified_gain(gain) -> None:
    cert = gain[0]
    g = cert["gain"]
    assert g["methods_agree"] is True
    # alpha* no longer sqrt(U0 A0), no longer the SDP's, no longer certified_gain.alpha
    probs = _problems(cert, lambda c: _scale_gain(c, 1 + 1e-5))
    assert _has(probs, "is not sqrt(U0 A0)") and _has(probs, "methods_agree is True")
    assert _has(probs, "certified_gain.alpha")
    assert _has(_problems(cert, lambda c: c["gain"].update(closed_form_vs_sdp_rel_diff=0.1)),
                "closed_form_vs_sdp_rel_diff")
    assert _has(_problems(cert, lambda c: c["gain"].update(scale_c=g["scale_c"] * 1.01)),
                "c* = ")
    assert _has(_problems(cert, lambda c: c["gain"].update(mu_star=g["alpha_star"] * 1.1)),
                "exceeds alpha*")
    assert _has(_problems(cert, lambda c: c["certified_gain"].update(metric="c M + N")),
                "not 'c M'")
    assert _has(_problems(cert, lambda c: c["certified_gain"].update({"lambda": 2 * g["lambda"]})),
                "certified_gain.lambda")


def test_wbar_is_recomputed_from_the_domain(gain) -> None:
    cert = gain[0]
    w = np.maximum(np.abs(cert["domain"]["w"]["low"]), np.abs(cert["domain"]["w"]["high"]))
    assert cert["certified_gain"]["wbar"] == pytest.approx(float(np.linalg.norm(w)), rel=1e-15)
    probs = _problems(cert, lambda c: c["certified_gain"].update(wbar=0.9))
    assert _has(probs, "is not max ||w||_2 over the domain's w box")
    assert _has(probs, "radius")  # 0.9 alpha is not the recorded radius either
    wider = _problems(cert, lambda c: c["domain"]["w"]["high"].__setitem__(0, 2.0))
    assert _has(wider, "certified_gain.wbar")


def test_alpha_below_the_floor_is_named(gain) -> None:
    """A gain below the hover floor, with U0, A0, the SDP and certified_gain forged to match."""
    def forge(c: dict) -> None:
        g = c["gain"]
        a = 0.9 * g["floor"]["alpha_floor"]
        factor = a / g["alpha_star"]
        g["alpha_star"] = g["mu_star"] = a
        g["U0"] *= factor
        g["A0"] *= factor
        g["alpha_sdp"] = a
        g["closed_form_vs_sdp_rel_diff"] = 0.0
        c["certified_gain"].update(alpha=a, mu=a, radius=a * c["certified_gain"]["wbar"])

    probs = _problems(gain[0], forge, C.gain_problems)
    assert probs == [f"alpha* = {0.9 * gain[0]['gain']['floor']['alpha_floor']!r} is below the "
                     f"gain floor {gain[0]['gain']['floor']['alpha_floor']!r} at hover, yet the "
                     "floor is marked consistent"]


@pytest.mark.parametrize("edit, text", [
    (lambda c: c["points"].update(ccm_fraction_ok=0.5), "contradicts worst_ccm_eig"),
    (lambda c: c["points"].update(ccm_fraction_ok=1 / 3 + 1e-4), "is not a count out of 600"),
    (lambda c: c["points"].update(worst_ccm_eig=0.5), "contradicts worst_ccm_eig = 0.5"),
    (lambda c: c["points"].update(r1_fraction_ok=599 / 600), "no R1 violation is recorded"),
    (lambda c: c["points"].update(r2_fraction_ok=None), "r2_fraction_ok = None in a INCOMPLETE"),
    (lambda c: c["points"]["metric_bounds"].update(fraction_ok=0.5), "metric_bounds"),
    (lambda c: c["points"]["metric_bounds"].update(max_eig_W=11.0), "contradicts the extreme"),
    (lambda c: c["vertices"].update(worst_ccm_eig=0.1), "vertices.ccm_fraction_ok"),
])
def test_fractions_against_counts(gain, edit, text) -> None:
    assert _has(_problems(gain[0], edit), text)


def test_scenario_eps_is_recomputed(gain) -> None:
    sc = gain[0]["scenario"]
    assert sc["eps"] == pytest.approx(scenario_eps(600, 3, sc["confidence"], 1), rel=1e-12)
    assert _has(_problems(gain[0], lambda c: c["scenario"].update(eps=sc["eps"] * (1 + 1e-8))),
                "scenario.eps")
    assert C.scenario_problems(_with(gain[0], "scenario", eps=sc["eps"] * (1 + 1e-10))) == []
    assert _has(_problems(gain[0], lambda c: c["scenario"].update(N=100000)), "scenario.N")
    assert _has(_problems(gain[0], lambda c: c["points"].update(seed=1)), "points.seed")
    assert _has(_problems(gain[0], lambda c: c["scenario"].update(confidence=0.9)),
                "scenario.confidence")


def _with(cert: dict, section: str, **values) -> dict:
    out = copy.deepcopy(cert)
    out[section].update(values)
    return out


def test_no_rate_certifies_means_no_gain_and_violated(violated) -> None:
    cert = violated[0]
    assert cert["gain"]["lambda_search"]["feasible"] is False
    assert C.gain_problems(cert) == []
    probs = _problems(cert, lambda c: c["gain"].update(alpha_star=1.0), C.gain_problems)
    assert _has(probs, "no rate certifies")


@pytest.mark.parametrize("edit, text", [
    (lambda c, a: a["ccm_max_eig"].__setitem__(5, 1e3), "points.worst_ccm_eig"),
    (lambda c, a: a.pop("r1_max_eig"), "r1_max_eig missing"),
    (lambda c, a: a.__setitem__("w_min_eig", a["w_min_eig"][:10]), "w_min_eig missing"),
    (lambda c, a: c["gain"].update(U0=c["gain"]["U0"] * 0.5), "gain.U0"),
    (lambda c, a: c["worst_points"][3].update(value=c["worst_points"][3]["value"] - 1e-3),
     "worst_points[3]"),
    (lambda c, a: c["points"].update(worst_ccm_index=0), "worst_ccm_index"),
])
def test_data_against_the_summary_numbers(gain, edit, text) -> None:
    cert, arrays = copy.deepcopy(gain[0]), {k: v.copy() for k, v in gain[1].items()}
    edit(cert, arrays)
    assert _has(C.data_problems(cert, arrays), text)


def test_a0_is_checked_over_the_points_where_ccm_holds_only(gain) -> None:
    """A point where Ccm fails (mu0 NaN) takes no part in A0, however large its alpha0."""
    cert, arrays = copy.deepcopy(gain[0]), {k: v.copy() for k, v in gain[1].items()}
    i = int(np.argmin(arrays["ccm_max_eig"]))
    arrays["mu0"][i] = np.nan
    arrays["alpha0"][i] = 10.0 * cert["gain"]["A0"]
    assert not _has(C.data_problems(cert, arrays), "gain.A0")
    arrays["mu0"][i] = 0.0  # the same point counted as passing: its alpha0 is then above A0
    assert _has(C.data_problems(cert, arrays), "gain.A0")


def test_worst_points_are_the_largest_eigenvalues(gain) -> None:
    cert, arrays = gain
    values = [row["value"] for row in cert["worst_points"]]
    assert values == sorted(arrays["ccm_max_eig"], reverse=True)[: len(values)]
    assert all(math.isfinite(v) for v in values)


def test_file_digests_are_not_part_of_the_pure_checks(gain) -> None:
    """The pure checks read the dict only: the digests are checked by certify.verification.verify."""
    forged = copy.deepcopy(gain[0])
    forged["content_sha256"] = "0" * 64
    assert C.consistency_problems(forged) == []


def test_a_metric_grid_not_applicable_to_the_plant_is_not_a_shortfall(gain) -> None:
    """A plant without a gridding chart has no metric grid to run: verify must not call the
    certificate weak for it (the verdict's rule does the same), even with --no-grid."""
    def chartless(c):
        c.update(verdict="CERTIFIED_ON_SAMPLES", incomplete=[])
        c["metric_grid"] = {"applicable": False, "reason": "the plant has no gridding chart"}
        c["settings"]["grid"] = False

    probs = C.strength_problems(_edit(gain[0], chartless))
    assert not _has(probs, "metric-bound gridding")
    assert _has(probs, "--points 600 is below the default")  # the other shortfalls remain

"""The gain over the samples and the search's states (`certify.falsification.refine`).

The scenario bound of a refined certificate rests on one fact: every point that fails the
grown pool's closed-form gain also fails the samples-only gain. It is tested here with the
brute-force sign test of the full R1 and R2 (`tests.certify.gain_problems`), which knows nothing
of `mu0`, `alpha0` or `U0`, `A0`. The loop itself runs on a trained linear model whose
samples-only gain the search beats, and `certify verify` refuses its record edited.
"""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from certify.gain.closed_form import closed_form_gain
from certify.gain.problem import GainProblem
from certify.pipeline import certify_checkpoint
from certify.report.certificate import write_certificate
from certify.run_config import CertifyConfig
from certify.status import Verdict
from certify.verification.verify import verify_certificate
from rccm_verify.io.checkpoint import load_checkpoint
from synthesis.cli import main as train_main
from tests.certify.certificate_fixtures import read, reseal
from tests.certify.gain_problems import Problem, full_r1_r2_ok_per_point, random_problem

CONFIG = Path(__file__).resolve().parents[2] / "synthesis" / "configs" / "linear_rccm.toml"


def _gain_problem(pr: Problem) -> GainProblem:
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    return GainProblem(t(pr.Ccm), t(pr.M), t(pr.E_w), t(pr.Ccal), pr.lam, t(pr.Acal))


def _join(a: Problem, b: Problem) -> Problem:
    return replace(a, **{k: np.concatenate([getattr(a, k), getattr(b, k)])
                         for k in ("Ccm", "M", "E_w", "Ccal", "Acal")})


@pytest.mark.parametrize("seed", range(5))
def test_the_grown_pool_gain_fails_only_where_the_samples_only_gain_fails(seed: int) -> None:
    samples = random_problem(seed, n=30)
    found = random_problem(100 + seed, n=5)
    found = replace(found, E_w=2.0 * found.E_w, Ccal=2.0 * found.Ccal)  # worse than samples
    fresh = random_problem(200 + seed, n=4000)
    fresh = replace(fresh, E_w=1.5 * fresh.E_w, Ccal=1.5 * fresh.Ccal)  # some fail either
    only = closed_form_gain(_gain_problem(samples))
    grown = closed_form_gain(_gain_problem(_join(samples, found)))
    assert grown.alpha_star > only.alpha_star
    ok_only = full_r1_r2_ok_per_point(fresh, only.c_star, only.mu_star, only.alpha_star)
    ok_grown = full_r1_r2_ok_per_point(fresh, grown.c_star, grown.mu_star, grown.alpha_star)
    assert (~ok_only).sum() > (~ok_grown).sum() > 0  # the test can tell the two apart
    assert not bool((~ok_grown & ok_only).any())  # fails the grown gain => fails the other


QUICK = dict(points=4000, vertex_states=500, lambda_design_points=4000,
             lambda_design_vertex_states=500, grid=False, tube=False, progress=False)


@pytest.fixture(scope="module")
def refined(tmp_path_factory: pytest.TempPathFactory):
    """`(checkpoint path, certificate folder, result)` of the linear model at QUICK settings."""
    root = tmp_path_factory.mktemp("refine")
    assert train_main(["train", "--config", str(CONFIG), "--out", str(root / "lin"),
                       "--no-progress"]) == 0
    path = root / "lin" / "lin.pt"
    res = certify_checkpoint(load_checkpoint(path, dtype=torch.float64),
                             CertifyConfig(**QUICK))
    write_certificate(res, root / "cert", "test")
    return path, root / "cert", res


def test_the_loop_adds_the_search_states_until_the_search_finds_nothing(refined) -> None:
    _, _, res = refined
    ref = res.refinement
    assert ref.stopped_by == "clean" and ref.n_states > 0
    assert res.verdict is Verdict.INCOMPLETE and not res.report.violations  # QUICK < default
    assert res.gain.pool.n_search == ref.n_states
    assert ref.rounds[-1].alpha == res.gain.closed.alpha_star > ref.rounds[0].alpha
    assert sum(r.added for r in ref.rounds) == ref.n_states
    # the search at the samples-only gain found what the final gain now covers
    assert sum(ref.rounds[0].counterexamples.get(c, 0) for c in ("r1", "r2")) > 0
    assert not res.falsification.violated
    assert res.scenario["search_states"] == ref.n_states
    assert any("samples-only optimum" in a for a in res.scenario["assumptions"])


def test_without_rounds_the_rate_and_gain_of_the_samples_are_violated(refined) -> None:
    """No rounds: the rate from the design sample alone and the samples-only gain; the search
    beats them (here Ccm at that rate, and R1/R2 at that gain)."""
    path, _, _ = refined
    res = certify_checkpoint(load_checkpoint(path, dtype=torch.float64),
                             CertifyConfig(**QUICK, falsify_rounds=0))
    assert res.refinement.n_states == 0 and res.refinement.stopped_by in ("ccm", "rounds")
    assert res.rate_refinement.rounds == ()
    assert res.verdict is Verdict.VIOLATED
    assert {v.stage for v in res.report.violations} == {"falsification"}


def test_verify_recomputes_the_search_states_and_refuses_edits(refined, tmp_path) -> None:
    path, folder, _ = refined
    assert verify_certificate(folder, path, sample=50, fresh=0, progress=False).ok
    edits = {
        "mu0": lambda c, a: c["gain"]["search_states"]["states"][0].update(mu0=1e-3),
        "state": lambda c, a: c["gain"]["search_states"]["states"][0]["x"].__setitem__(0, 0.0),
        "count": lambda c, a: c["gain"]["search_states"].update(n=0),
    }
    for name, edit in edits.items():
        copy = tmp_path / name
        shutil.copytree(folder, copy)
        reseal(copy, edit)
        result = verify_certificate(copy, path, sample=50, fresh=0, progress=False)
        assert not result.ok, name
        assert "search_states" in result.problem, (name, result.problem)


def test_the_certificate_records_the_rounds_and_the_states(refined) -> None:
    _, folder, res = refined
    cert, _ = read(folder)
    block = cert["gain"]["search_states"]
    assert block["n"] == len(block["states"]) == res.refinement.n_states
    assert block["stopped_by"] == "clean"
    assert max(s["mu0"] for s in block["states"]) <= cert["gain"]["U0"]
    assert max(s["alpha0"] for s in block["states"]) <= cert["gain"]["A0"]
    rate = cert["gain"]["lambda_search"]["search_states"]
    assert rate["max_rounds"] == CertifyConfig().falsify_rounds and rate["rounds"]


def test_the_report_says_the_gain_rests_on_the_search_states_too(refined) -> None:
    from certify.cli.main import main as certify_main

    _, folder, res = refined
    assert certify_main(["report", str(folder)]) == 0
    md = (folder / "certificate.md").read_text()
    n = res.refinement.n_states
    assert f"joined the gain's points ({n} states" in md
    assert "the loop ended: clean" in md
    html = (folder / "certificate.html").read_text()
    assert f"joined the gain's points ({n} states" in html

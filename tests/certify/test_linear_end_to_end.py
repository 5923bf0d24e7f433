"""The 2-state linear system trains and certifies end to end (synthesis/configs/linear_rccm.toml).

Train with the shipped config, `certify run` with default settings (the search for
counterexamples on, its states added to the gain's pool), then check the verdict, the stages that
do not apply to a plant without a gridding chart, `certify verify`, and alpha* against an SDP
solved here with cvxpy.
"""

from __future__ import annotations

import json
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import torch

from certify.cli.main import main as certify_main
from certify.sampling.evaluate import evaluate_points, evaluate_vertices
from certify.gain.stage import build_pool
from certify.run_config import CertifyConfig
from certify.verification.verify import verify_certificate
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.domain import Samples
from synthesis.cli import main as train_main

pytestmark = pytest.mark.slow  # about a minute on one core: training, certify run, the SDP

CONFIG = Path(__file__).resolve().parents[2] / "synthesis" / "configs" / "linear_rccm.toml"
# Clarabel meets its LMIs to ~1e-8 relative; a point counts as violated by the SDP's solution
# when an LMI's extreme eigenvalue has the wrong sign by more than 1e-8 of the block's scale.
FEASIBILITY_RTOL = 1e-8
AGREEMENT_RTOL = 1e-6  # closed form vs the independent SDP (the pipeline's own METHODS_RTOL)


@pytest.fixture(scope="module")
def certified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict]:
    """`(checkpoint, certificate folder, certificate.json)` of one training and one default
    `certify run` (the search for counterexamples on)."""
    root = tmp_path_factory.mktemp("linear")
    assert train_main(["train", "--config", str(CONFIG), "--out", str(root / "lin"),
                       "--no-progress"]) == 0
    ckpt = root / "lin" / "lin.pt"
    out = root / "cert"
    code = certify_main(["run", str(ckpt), "--out", str(out), "--force", "--no-progress"])
    assert code == 0  # CERTIFIED
    return ckpt, out, json.loads((out / "certificate.json").read_text())


def test_linear_system_is_certified_in_the_worst_case(certified) -> None:
    """Default settings: every check holds, the search finds nothing, and the branch and bound
    proves Ccm, R1 and R2 on every cell at the closed form raised by the default margin."""
    _, _, cert = certified
    assert cert["verdict"] == "CERTIFIED"
    assert cert["incomplete"] == [] and cert["violations"] == []
    assert cert["checkpoint"]["system"] == "linear"
    assert {c["name"]: c["status"] for c in cert["claims"]} == {
        "Ccm": "held", "metric_bounds": "held", "R1": "held", "R2": "held", "gain_floor": "held"}
    # No chart to grid, but the metric's own cells prove its upper bound on the whole domain,
    # which CERTIFIED needs: no warning that it rests on the points.
    metric_claim = next(c for c in cert["claims"] if c["name"] == "metric_bounds")
    assert metric_claim["checks"] == ["points", "metric_worst_case"]
    mc = cert["metric_worst_case"]
    assert mc["ran"] and mc["certified_everywhere"] and mc["stopped_by"] == "complete"
    assert mc["counterexamples"] == 0 and mc["certified_bound"] <= mc["limit"]
    assert not any("metric" in w for w in cert["warnings"]), cert["warnings"]
    for key in ("c1_grid", "metric_grid"):
        assert cert[key]["applicable"] is False and cert[key]["reason"], key
    assert cert["tube"]["wbar"] > 0  # R^2 and its benchmark start: the tube applies
    assert cert["gain"]["floor"]["applicable"] is True  # the origin is in the domain
    assert cert["gain"]["floor"]["consistent"] is True
    assert cert["falsifier"]["counterexamples"] == 0
    wc = cert["worst_case"]
    assert wc["ran"] and wc["certified_everywhere"] and wc["stopped_by"] == "complete"
    assert wc["counterexamples"] == 0 and wc["volume_certified"]["overall"] == 1.0
    margin = CertifyConfig().worst_case_margin
    assert cert["certified_gain"]["alpha"] == wc["alpha"] == pytest.approx(
        cert["gain"]["alpha_star"] * (1 + margin), rel=1e-15)
    assert cert["certified_gain"]["basis"].startswith("worst case")
    assert cert["tube"]["alpha"] == wc["alpha"]  # the tube uses the proved gain
    for name in ("Ccm", "R1", "R2"):
        claim = next(c for c in cert["claims"] if c["name"] == name)
        assert "worst_case" in claim["checks"], claim


def test_the_search_beats_the_sampled_gain_and_its_states_raise_it(certified) -> None:
    """The samples-only optimum alpha* is beaten at corners of the domain that no sample
    reaches: the first search round finds R1/R2 counterexamples there; their states join the
    pool, which raises the gain, until a search at the gain finds nothing."""
    _, _, cert = certified
    block = cert["gain"]["search_states"]
    rounds = block["rounds"]
    assert block["stopped_by"] == "clean" and block["n"] > 0 and len(rounds) >= 2
    first, last = rounds[0], rounds[-1]
    assert first["counterexamples"]["r1"] + first["counterexamples"]["r2"] > 0
    assert first["alpha"] < last["alpha"] == pytest.approx(cert["gain"]["alpha_star"], rel=0)
    assert all(v == 0 for v in last["counterexamples"].values())
    alphas = [r["alpha"] for r in rounds]
    assert alphas == sorted(alphas)  # U0 and A0 only grow with the pool
    assert cert["scenario"]["search_states"] == block["n"]


def test_report_renders_the_stages_that_do_not_apply(certified) -> None:
    _, out, _ = certified
    assert certify_main(["report", str(out)]) == 0
    md = (out / "certificate.md").read_text()
    assert md.count("not applicable: the system has no gridding chart") == 2


def test_certify_verify_passes_on_the_linear_certificate(certified) -> None:
    ckpt, out, _ = certified
    result = verify_certificate(out, ckpt, progress=False)
    assert result.ok, (result.step, result.problem)


def _lmis(P, c, mu, alpha):
    """R1 (`<= 0`) and R2 (`>= 0`, Schur form) of docs/certificate.md at every pool point for
    the metric `c M`, as numpy arrays `(P, q + p, q + p)` and `(P, q + l, q + l)`."""
    ME = P.M @ P.E_w
    p, l = P.E_w.shape[2], P.Ccal.shape[1]  # noqa: E741
    r1 = np.block([[c * P.Ccm, c * ME], [c * np.swapaxes(ME, 1, 2),
                                         np.broadcast_to(-mu * np.eye(p), (len(ME), p, p))]])
    r2 = np.block([[2 * P.lam * c * P.M, np.swapaxes(P.Ccal, 1, 2)],
                   [P.Ccal, np.broadcast_to(alpha * np.eye(l), (len(ME), l, l))]])
    return r1, r2


class _Blocks:
    """The pool's blocks as float64 numpy arrays (`Ccm, M (P, q, q)`, `E_w`, `Ccal`, `lam`)."""

    def __init__(self, problem) -> None:
        for name in ("Ccm", "M", "E_w", "Ccal"):
            setattr(self, name, getattr(problem, name).numpy())
        self.lam = float(problem.lam)


def _solve(P: _Blocks, idx: np.ndarray) -> tuple[float, float, float]:
    """min alpha over (c >= 0, mu, alpha) s.t. R1 <= 0, R2 >= 0 at the points `idx`, alpha >= mu;
    each LMI divided by the Frobenius norm of its data (a positive scalar: same feasible set)."""
    c, mu, alpha = cp.Variable(nonneg=True), cp.Variable(), cp.Variable()
    cons = [alpha >= mu]
    p, l = P.E_w.shape[2], P.Ccal.shape[1]  # noqa: E741
    for i in idx:
        ME = P.M[i] @ P.E_w[i]
        s1 = 1.0 / (np.linalg.norm(P.Ccm[i]) + np.linalg.norm(ME))
        r1 = cp.bmat([[c * P.Ccm[i], c * ME], [c * ME.T, -mu * np.eye(p)]])
        s2 = 1.0 / (np.linalg.norm(2 * P.lam * P.M[i]) + np.linalg.norm(P.Ccal[i]))
        r2 = cp.bmat([[2 * P.lam * c * P.M[i], P.Ccal[i].T], [P.Ccal[i], alpha * np.eye(l)]])
        cons += [s1 * (r1 + r1.T) / 2 << 0, s2 * (r2 + r2.T) / 2 >> 0]
    prob = cp.Problem(cp.Minimize(alpha), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL, prob.status
    return float(c.value), float(mu.value), float(alpha.value)


def _violators(P: _Blocks, c: float, mu: float, alpha: float) -> np.ndarray:
    r1, r2 = _lmis(P, c, mu, alpha)
    scale1 = np.linalg.norm(r1, axis=(1, 2))
    scale2 = np.linalg.norm(r2, axis=(1, 2))
    bad1 = np.linalg.eigvalsh(r1)[:, -1] / scale1
    bad2 = -np.linalg.eigvalsh(r2)[:, 0] / scale2
    worst = np.maximum(bad1, bad2)
    return np.flatnonzero(worst > FEASIBILITY_RTOL)[np.argsort(-worst[worst > FEASIBILITY_RTOL])]


def test_alpha_star_matches_an_independent_sdp_over_every_pool_block(certified) -> None:
    """alpha* (closed form `sqrt(U0 A0)`, `certify.gain.closed_form`) against an SDP over (c, mu, alpha).

    Independent of the closed form: no mu0, alpha0, Schur complement or generalized eigenvalue
    is computed here; the LMIs R1 <= 0 and R2 >= 0 are written from their definition (R2 in
    its Schur form with alpha I, not the pipeline's reduced block) and handed to cvxpy +
    Clarabel, with its own scaling (not `certify.gain.sdp`'s congruence) and its own active set. The
    blocks are the pipeline's assembly at the certificate's rate, rebuilt from the checkpoint
    and the default seed: the random points and the worst vertex of each vertex state and of
    each state the search added (recorded in the certificate). One SDP
    is solved on a growing set of points until its solution satisfies every pool block
    (eigenvalues of both LMIs at all points, `FEASIBILITY_RTOL`); the SDP over every block then
    has the same optimum, since its feasible set lies in the subset's and holds that solution.
    """
    ckpt_path, _, cert = certified
    ckpt = load_checkpoint(ckpt_path, dtype=torch.float64)
    cfg = CertifyConfig()
    lam = cert["certified_gain"]["lambda"]
    samples = ckpt.domain.sample(cfg.points, torch.Generator().manual_seed(cfg.seed),
                                 torch.float64)
    pd = evaluate_points(ckpt, samples, ckpt.lam, chunk=cfg.chunk, progress=False)
    vd = evaluate_vertices(ckpt, samples, torch.arange(min(cfg.vertex_states, cfg.points)),
                           ckpt.lam, progress=False, domain=ckpt.domain)
    rows = cert["gain"]["search_states"]["states"]
    found = Samples(*(torch.tensor([r[k] for r in rows], dtype=torch.float64)
                      for k in ("x", "x_star", "u_star", "w")))
    search = evaluate_vertices(ckpt, found, torch.arange(len(rows)), ckpt.lam, progress=False,
                               domain=ckpt.domain)
    pool = build_pool(pd, vd, lam, search=search)
    assert pool.n == cfg.points + cfg.vertex_states + len(rows) and len(rows) > 0
    P = _Blocks(pool.problem)
    idx = np.random.default_rng(0).choice(pool.n, 64, replace=False)
    for _ in range(20):
        c, mu, alpha = _solve(P, idx)
        bad = _violators(P, c, mu, alpha)
        bad = bad[~np.isin(bad, idx)]
        if bad.size == 0:
            break
        idx = np.concatenate([idx, bad[:64]])
    else:
        pytest.fail("the active set did not converge in 20 rounds")
    assert alpha == pytest.approx(cert["gain"]["alpha_star"], rel=AGREEMENT_RTOL)
    # alpha(c) = max(c U0, A0 / c) has a kink at c*, so c is pinned down about as well as alpha
    assert c == pytest.approx(cert["gain"]["scale_c"], rel=1e-4)


def _worst_case_numbers(cert: dict) -> dict:
    """The worst-case block without how it ran (time, backend, cells read back)."""
    return {k: v for k, v in cert["worst_case"].items()
            if k not in ("seconds", "backend", "resumed_cells")}


def test_a_run_stopped_by_its_time_cap_resumes_to_the_unstopped_certificate(
        certified, tmp_path) -> None:
    """`--worst-case-time` stops the branch and bound after a few of its ~40 rounds (it takes
    about 30 s here) and leaves its frontier; `--resume` on two local processes goes on from it
    and reaches the same cells, bounds and CERTIFIED verdict as the run never stopped."""
    from certify.cli.run import FRONTIER_NAME

    ckpt, _, full = certified
    out = tmp_path / "stopped"
    common = ["run", str(ckpt), "--out", str(out), "--no-progress"]
    assert certify_main([*common, "--worst-case-time", "3"]) == 0
    stopped = json.loads((out / "certificate.json").read_text())
    assert stopped["verdict"] == "CERTIFIED_ON_SAMPLES"
    assert stopped["worst_case"]["stopped_by"] == "time"
    assert (out / FRONTIER_NAME).is_file()
    assert certify_main([*common, "--resume", "--workers", "2"]) == 0
    resumed = json.loads((out / "certificate.json").read_text())
    assert resumed["verdict"] == "CERTIFIED" and not (out / FRONTIER_NAME).exists()
    assert resumed["worst_case"]["backend"] == "processes"
    assert 1 < resumed["worst_case"]["resumed_cells"] < full["worst_case"]["cells"]["evaluated"]
    assert _worst_case_numbers(resumed) == _worst_case_numbers(full)
    assert resumed["certified_gain"] == full["certified_gain"]

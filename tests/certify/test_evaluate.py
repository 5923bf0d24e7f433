"""Point and vertex evaluation of `certify run`.

The vertex-exact check rests on two claims, each tested against direct assembly (rccm_verify.conditions.lmi
at the actual inputs, not the affine formula): (1) Ccm is affine in (u*, w), so the affine
reconstruction from the centre and the 2(m+p) axis points reproduces Ccm at random inputs;
(2) lambda_max(Ccm) and mu0 are convex in (u*, w), so no interior input does worse than the
worst vertex. Tolerances: Ccm entries are O(100) in float64 and the affine reconstruction sums
11 such terms, so 1e-10 absolute is ~1e4 ulps of slack; eigenvalues and mu0 inherit that.
"""

from __future__ import annotations

import pytest
import torch

from certify.sampling.evaluate import evaluate_points, evaluate_vertices, vertex_signs, vertex_worst
from certify.gain.closed_form import mu0
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.conditions.lmi import assemble
from tests.certify.small_checkpoint import small_checkpoint


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return load_checkpoint(small_checkpoint(tmp_path_factory.mktemp("ck") / "small.pt"))


def _samples(ckpt, n, seed=5):
    return ckpt.domain.sample(n, torch.Generator().manual_seed(seed), torch.float64)


def test_vertex_signs_enumerate_every_vertex_once():
    s = vertex_signs(4)
    assert s.shape == (16, 4)
    assert len({tuple(r.tolist()) for r in s}) == 16
    assert set(s.unique().tolist()) == {-1.0, 1.0}


def test_point_data_matches_direct_assembly(ckpt):
    s = _samples(ckpt, 7)
    pd = evaluate_points(ckpt, s, 0.3, chunk=3, progress=False)
    b = assemble(ckpt.system, ckpt.metric, ckpt.controller, s.x, s.x_star, s.u_star, s.w,
                 0.3, 1.0, 1.0)
    torch.testing.assert_close(pd.Ccm, b.Ccm, rtol=0, atol=1e-12)
    torch.testing.assert_close(pd.C1, b.C1, rtol=0, atol=1e-12)
    torch.testing.assert_close(pd.W_eig, torch.linalg.eigvalsh(b.W), rtol=0, atol=1e-12)
    # C1 at another rate moves by 2 dlam E_perp^T W E_perp: compare with assembly at 0.7.
    b7 = assemble(ckpt.system, ckpt.metric, ckpt.controller, s.x, s.x_star, s.u_star, s.w,
                  0.7, 1.0, 1.0)
    torch.testing.assert_close(pd.C1 + 2 * 0.4 * pd.C1_W, b7.C1, rtol=0, atol=1e-10)


def test_affine_reconstruction_matches_assembly_at_random_inputs(ckpt):
    s = _samples(ckpt, 6)
    vd = evaluate_vertices(ckpt, s, torch.arange(6), 0.5, chunk=4, progress=False)
    gen = torch.Generator().manual_seed(9)
    sgn = torch.rand(6, vd.centre.numel(), generator=gen, dtype=torch.float64) * 2 - 1
    inp = vd.centre + sgn * vd.half
    m = ckpt.system.m
    b = assemble(ckpt.system, ckpt.metric, ckpt.controller, s.x, s.x_star, inp[:, :m],
                 inp[:, m:], 0.5, 1.0, 1.0)
    torch.testing.assert_close(vd.Ccm0 + torch.einsum("bk,bkij->bij", sgn, vd.dCcm), b.Ccm,
                               rtol=0, atol=1e-10)
    torch.testing.assert_close(vd.Acal0 + torch.einsum("bk,bkij->bij", sgn, vd.dAcal), b.Acal,
                               rtol=0, atol=1e-10)


def test_interior_inputs_never_beat_the_worst_vertex(ckpt):
    s = _samples(ckpt, 4, seed=11)
    # The random network does not contract at a positive rate; a strongly negative "rate" makes
    # Ccm < 0 (convexity in (u*, w) does not depend on lambda), so mu0 is defined everywhere.
    lam = -60.0
    vd = evaluate_vertices(ckpt, s, torch.arange(4), lam, progress=False)
    vw = vertex_worst(vd.Ccm0, vd.dCcm, vd.M, vd.E_w)
    assert not bool(torch.isnan(vw.mu0).any())
    gen = torch.Generator().manual_seed(2)
    m, k = ckpt.system.m, 64
    for i in range(4):
        sgn = torch.rand(k, vd.centre.numel(), generator=gen, dtype=torch.float64) * 2 - 1
        inp = vd.centre + sgn * vd.half
        rep = lambda t: t[i : i + 1].repeat(k, 1)  # noqa: E731
        b = assemble(ckpt.system, ckpt.metric, ckpt.controller, rep(s.x), rep(s.x_star),
                     inp[:, :m], inp[:, m:], lam, 1.0, 1.0)
        eig = torch.linalg.eigvalsh(b.Ccm)[:, -1]
        assert float(eig.max()) <= float(vw.max_eig[i]) + 1e-10
        interior = mu0(b.Ccm, b.M, b.E_w)
        assert float(interior.max()) <= float(vw.mu0[i]) * (1 + 1e-9)


def test_vertex_worst_equals_brute_force_over_vertices(ckpt):
    s = _samples(ckpt, 3, seed=4)
    vd = evaluate_vertices(ckpt, s, torch.arange(3), 0.05, progress=False)
    vw = vertex_worst(vd.Ccm0, vd.dCcm, vd.M, vd.E_w, chunk=2)
    signs = vertex_signs(vd.centre.numel())
    m = ckpt.system.m
    for i in range(3):
        inp = vd.centre + signs * vd.half
        rep = lambda t: t[i : i + 1].repeat(signs.shape[0], 1)  # noqa: E731
        b = assemble(ckpt.system, ckpt.metric, ckpt.controller, rep(s.x), rep(s.x_star),
                     inp[:, :m], inp[:, m:], 0.05, 1.0, 1.0)
        eig = torch.linalg.eigvalsh(b.Ccm)[:, -1]
        assert float(vw.max_eig[i]) == pytest.approx(float(eig.max()), abs=1e-10)
        assert int(vw.argmax_eig[i]) == int(eig.argmax())


def test_vertex_mu0_equals_the_gain_module_mu0(ckpt):
    """The fast per-vertex mu0 (M E_w shared per state) against certify.gain.closed_form.mu0 vertex by
    vertex (same formula, independent code path); a negative rate makes Ccm < 0 everywhere."""
    from certify.sampling.evaluate import _mu0_fast

    s = _samples(ckpt, 2, seed=7)
    vd = evaluate_vertices(ckpt, s, torch.arange(2), -60.0, progress=False)
    signs = vertex_signs(vd.centre.numel())
    Cv = vd.Ccm0[0] + torch.einsum("vk,kij->vij", signs, vd.dCcm[0])
    Cv = 0.5 * (Cv + Cv.transpose(-1, -2))
    k = signs.shape[0]
    ref = mu0(Cv, vd.M[0].expand(k, 9, 9), vd.E_w[0].expand(k, 9, 6))
    fast = _mu0_fast(Cv, (vd.M[0] @ vd.E_w[0]).expand(k, 9, 6))
    torch.testing.assert_close(fast, ref, rtol=1e-12, atol=0)

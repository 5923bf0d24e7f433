"""Tests of synthesis.losses and synthesis.validation on hand-built matrices (float64)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from synthesis.losses import (
    ccm_loss, frobenius_sum, gershgorin_lower, lpd_exact, lpd_random, random_unit_vectors,
    rccm_loss,
)
from synthesis.validation import condition_fractions, condition_holds

Q, M_IN, P = 9, 4, 6  # quadrotor dimensions: q, m, p
M_LOW, M_UP, ALPHA_LOW, MARGIN = 0.1, 10.0, 0.7, 0.05


def _rotated(eigs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Symmetric matrices `Q diag(eigs) Q^T` with random orthogonal Q; eigs `(B, d)`."""
    B, d = eigs.shape
    Qm, _ = torch.linalg.qr(torch.randn(B, d, d, generator=gen))
    return Qm @ torch.diag_embed(eigs) @ Qm.transpose(-1, -2)


def _good_blocks(B: int = 8, seed: int = 0) -> SimpleNamespace:
    """Blocks meeting every condition with slack larger than MARGIN."""
    g = torch.Generator().manual_seed(seed)
    u = lambda d, lo, hi: lo + (hi - lo) * torch.rand(B, d, generator=g)  # noqa: E731
    return SimpleNamespace(
        Ccm=_rotated(-u(Q, 0.2, 5.0), g),
        R1=_rotated(-u(Q + P, 0.2, 5.0), g),
        R2=_rotated(u(Q + P, 0.2, 5.0), g),
        C1=_rotated(-u(Q - M_IN, 0.2, 5.0), g),
        C2=torch.zeros(B, M_IN, Q - M_IN, Q - M_IN),
        C3=torch.zeros(B, P, Q - M_IN, Q - M_IN),
        W=_rotated(u(Q, 1.0 / M_UP + 0.01, 1.0 / M_LOW - 1.0), g),
    )


def _rccm(blocks: SimpleNamespace, alpha: float = 0.5, **kw) -> dict[str, float]:
    return rccm_loss(blocks, torch.tensor(alpha), m_low=M_LOW, alpha_low=ALPHA_LOW,
                     margin=MARGIN, **kw).as_floats()


def test_lpd_exact_matches_closed_form_eigenvalues() -> None:
    g = torch.Generator().manual_seed(1)
    eigs = torch.randn(16, 7, generator=g)
    A = _rotated(eigs, g)
    expected = torch.relu(0.3 - eigs).sum(-1)  # closed form from the construction
    # A is built by 3 float64 matmuls: eigenvalues are exact to ~1e-14; 1e-10 is ample.
    torch.testing.assert_close(lpd_exact(A, 0.3), expected, atol=1e-10, rtol=0)


def test_lpd_exact_gradient_matches_finite_difference() -> None:
    g = torch.Generator().manual_seed(2)
    A = _rotated(torch.tensor([[-1.0, -0.3, 0.4, 2.0]]), g).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: lpd_exact(a, 0.1), (A,))


def test_lpd_random_matches_quadrature_in_2d() -> None:
    """Mean of ReLU(margin - v^T A v) over the circle, by quadrature, vs 2e5 random directions."""
    d1, d2, margin = -1.0, 2.0, 0.1
    A = torch.diag(torch.tensor([d1, d2]))[None]
    theta = torch.linspace(0, 2 * math.pi, 200001)[:-1]
    expected = torch.relu(margin - d1 * theta.cos() ** 2 - d2 * theta.sin() ** 2).mean()
    g = torch.Generator().manual_seed(3)
    K = 200_000
    got = lpd_random(A, margin, num_dirs=K, generator=g)[0]
    # Monte-Carlo std error <= max|f| / sqrt(K) = 1.1 / 447 ~ 2.5e-3; allow 4 sigma.
    assert abs(float(got) - float(expected)) < 1e-2


def test_random_unit_vectors_are_unit() -> None:
    v = random_unit_vectors(100, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    torch.testing.assert_close(v.norm(dim=-1), torch.ones(100), atol=1e-12, rtol=0)


def test_exact_and_random_agree_in_sign() -> None:
    """Clearly PD -> both zero; a violation of a sizeable cone -> both positive."""
    g = torch.Generator().manual_seed(4)
    good = _rotated(0.5 + torch.rand(32, 6, generator=g), g)
    bad_eigs = torch.rand(32, 6, generator=g) + 0.5
    bad_eigs[:, 0] = -1.0 - torch.rand(32, generator=g)  # eigenvalue well below zero
    bad = _rotated(bad_eigs, g)
    for A, positive in ((good, False), (bad, True)):
        exact = lpd_exact(A, 0.1)
        rand = lpd_random(A, 0.1, num_dirs=4096, generator=g)
        assert torch.equal(exact > 0, torch.full((32,), positive))
        assert torch.equal(rand > 0, exact > 0)


def test_random_estimator_is_blind_to_a_thin_violation() -> None:
    """A thin violation: eigenvalues +0.2 .. -100 of a contraction block."""
    eigs = torch.cat([torch.tensor([0.2]), -torch.logspace(0, 2, 8)])[None]  # of Ccm
    A = -_rotated(eigs, torch.Generator().manual_seed(5))  # L_PD argument is -Ccm
    assert float(lpd_exact(A)) == pytest.approx(0.2, abs=1e-10)
    assert float(lpd_random(A, num_dirs=1024, generator=torch.Generator().manual_seed(6))) == 0.0


def test_frobenius_sum_matches_explicit_norms() -> None:
    C = torch.randn(3, 4, 5, 5)
    expected = sum(torch.linalg.matrix_norm(C[:, i], ord="fro") for i in range(4))
    torch.testing.assert_close(frobenius_sum(C), expected, atol=1e-12, rtol=0)
    assert frobenius_sum(None) is None


@pytest.mark.parametrize("estimator", ["exact", "random"])
def test_rccm_loss_zero_when_every_condition_holds_with_margin(estimator: str) -> None:
    terms = _rccm(_good_blocks(), estimator=estimator, num_dirs=512,
                  generator=torch.Generator().manual_seed(0))
    assert set(terms) == {"R1", "R2", "C1", "C2", "C3", "W_upper", "alpha", "total"}
    assert all(v == 0.0 for v in terms.values()), terms


def _violate(name: str) -> tuple[SimpleNamespace, float]:
    """Good blocks with exactly one condition broken at sample 0; alpha returned too."""
    b, alpha = _good_blocks(), 0.5
    eye = lambda d: torch.eye(d)  # noqa: E731
    if name == "R1":
        b.R1[0] += 6.0 * eye(Q + P)[0:1].T @ eye(Q + P)[0:1]
    elif name == "R2":
        b.R2[0] -= 6.0 * eye(Q + P)
    elif name == "C1":
        b.C1[0] = -b.C1[0]
    elif name == "C2":
        b.C2[0, 1, 0, 2] = 0.3
    elif name == "C3":
        b.C3[0, 4, 1, 1] = -0.3
    elif name == "W_upper":
        b.W[0] = 2.0 / M_LOW * eye(Q)
    elif name == "alpha":
        alpha = ALPHA_LOW + 0.25
    return b, alpha


@pytest.mark.parametrize("name", ["R1", "R2", "C1", "C2", "C3", "W_upper", "alpha"])
def test_rccm_loss_positive_only_on_the_violated_term(name: str) -> None:
    blocks, alpha = _violate(name)
    terms = _rccm(blocks, alpha)
    assert terms[name] > 0 and terms["total"] == pytest.approx(terms[name])
    assert all(v == 0.0 for k, v in terms.items() if k not in (name, "total")), terms
    if name == "alpha":
        assert terms[name] == pytest.approx(0.25)
    if name == "C2":  # one entry 0.3 in one of 8 samples: mean Frobenius sum 0.3 / 8
        assert terms[name] == pytest.approx(0.3 / 8)


def test_alpha_weight_scales_only_the_alpha_term() -> None:
    """`alpha_weight * ReLU(alpha - alpha_low)`: 4 * 0.25 above alpha_low, 0 below it."""
    blocks, alpha = _violate("alpha")
    assert _rccm(blocks, alpha, alpha_weight=4.0)["alpha"] == pytest.approx(1.0)
    assert _rccm(blocks, ALPHA_LOW - 0.1, alpha_weight=4.0)["alpha"] == 0.0


def test_margin_is_enforced() -> None:
    """A block with eigenvalue -0.01 holds strictly but not with margin 0.05."""
    b = _good_blocks()
    b.C1 = _rotated(torch.full((8, Q - M_IN), -0.01), torch.Generator().manual_seed(7))
    terms = _rccm(b)
    # each of 5 eigenvalues contributes margin - 0.01 = 0.04
    assert terms["C1"] == pytest.approx(5 * 0.04, abs=1e-10)


def test_ccm_loss_terms() -> None:
    b = _good_blocks()
    terms = ccm_loss(b, m_low=M_LOW, margin=MARGIN).as_floats()
    assert set(terms) == {"Ccm", "C1", "C2", "W_upper", "total"}
    assert all(v == 0.0 for v in terms.values())
    b.Ccm[3] = -b.Ccm[3]
    terms = ccm_loss(b, m_low=M_LOW, margin=MARGIN).as_floats()
    assert terms["Ccm"] > 0 and terms["total"] == pytest.approx(terms["Ccm"])


def test_unknown_estimator_raises() -> None:
    with pytest.raises(ValueError, match="estimator"):
        _rccm(_good_blocks(), estimator="sometimes")


def test_condition_fractions_count_violators() -> None:
    b = _good_blocks()
    b.R2[0] -= 6.0 * torch.eye(Q + P)  # breaks R2 at one sample of 8
    b.Ccm[1] = -b.Ccm[1]  # breaks Ccm at another (not part of the robust `all`)
    b.W[2] = 2.0 / M_LOW * torch.eye(Q)
    frac = condition_fractions(b, m_low=M_LOW, m_up=M_UP, robust=True)
    assert frac == {"Ccm": 7 / 8, "C1": 1.0, "W_upper": 7 / 8, "W_lower": 1.0,
                    "R1": 1.0, "R2": 7 / 8, "all": 6 / 8}
    holds = condition_holds(b, m_low=M_LOW, m_up=M_UP, robust=False)
    assert holds["all"].tolist() == [True, False, False] + [True] * 5


def test_metric_lower_bound_by_construction_counts_as_held_in_float32() -> None:
    g = torch.Generator().manual_seed(8)
    theta = torch.randn(64, Q, Q, generator=g).float()
    theta[:, 0] = 0.0  # Theta singular: W has eigenvalue exactly 1/m_up in exact arithmetic
    b = SimpleNamespace(**{k: v.float() for k, v in vars(_good_blocks(B=64)).items()})
    b.W = theta.transpose(-1, -2) @ theta + torch.eye(Q, dtype=torch.float32) / M_UP
    frac = condition_fractions(b, m_low=1e-3, m_up=M_UP, robust=False)
    assert frac["W_lower"] == 1.0
    b.W = b.W - 1e-3 * torch.eye(Q)  # now genuinely below the bound
    assert condition_fractions(b, m_low=1e-3, m_up=M_UP, robust=False)["W_lower"] == 0.0


def test_block_diagonal_r2_shortcut_equals_the_full_spectrum() -> None:
    """rccm_loss splits R2 = blockdiag(top, (alpha - mu) I); compare with the full eigvalsh."""
    b = _good_blocks()
    g = torch.Generator().manual_seed(9)
    top = _rotated(torch.randn(8, Q, generator=g), g)
    corner = torch.diag_embed(torch.randn(8, 1, generator=g).expand(8, P))
    b.R2 = torch.stack([torch.block_diag(top[i], corner[i]) for i in range(8)])
    full = lpd_exact(b.R2, MARGIN).mean()
    # same eigenvalues, different LAPACK calls: agree to float64 rounding
    assert _rccm(b)["R2"] == pytest.approx(float(full), rel=1e-12, abs=1e-12)
    b.R2[:, 0, Q] = b.R2[:, Q, 0] = 0.7  # not block diagonal any more: full spectrum used
    assert _rccm(b)["R2"] == pytest.approx(float(lpd_exact(b.R2, MARGIN).mean()), rel=1e-12)


def test_gershgorin_bound_is_below_the_smallest_eigenvalue() -> None:
    g = torch.Generator().manual_seed(10)
    A = _rotated(torch.randn(64, 6, generator=g), g) + 3.0 * torch.diag_embed(torch.rand(64, 6, generator=g))
    assert bool((gershgorin_lower(A) <= torch.linalg.eigvalsh(A)[:, 0] + 1e-12).all())
    D = torch.diag_embed(torch.rand(64, 6, generator=g))  # diagonal: the bound is exact
    torch.testing.assert_close(gershgorin_lower(D), D.diagonal(dim1=-2, dim2=-1).amin(-1))


def test_gated_lpd_exact_equals_plain_eigvalsh_in_value_and_gradient() -> None:
    """A mix of rows the Gershgorin gate skips (diagonally dominant, PD) and rows it keeps."""
    g = torch.Generator().manual_seed(11)
    easy = torch.diag_embed(1.0 + torch.rand(6, 5, generator=g)) + 0.01 * _rotated(
        torch.randn(6, 5, generator=g), g)
    hard = _rotated(torch.randn(6, 5, generator=g), g)
    A = torch.cat([easy, hard])[torch.randperm(12, generator=g)].requires_grad_(True)
    assert 0 < int((gershgorin_lower(A.detach()) >= 0.1).sum()) < 12  # both kinds present
    plain = torch.relu(0.1 - torch.linalg.eigvalsh(0.5 * (A + A.mT))).sum(-1)
    gated = lpd_exact(A, 0.1)
    torch.testing.assert_close(gated, plain, atol=1e-12, rtol=0)
    weights = torch.rand(12, generator=g)
    (g_plain,) = torch.autograd.grad((plain * weights).sum(), A)
    (g_gated,) = torch.autograd.grad((gated * weights).sum(), A)
    torch.testing.assert_close(g_gated, g_plain, atol=1e-12, rtol=0)


def test_lpd_exact_keeps_the_graph_when_every_row_is_skipped() -> None:
    A = (torch.eye(4) * 2.0).repeat(3, 1, 1).requires_grad_(True)
    out = lpd_exact(A, 0.1)
    assert torch.equal(out, torch.zeros(3)) and out.requires_grad
    (grad,) = torch.autograd.grad(out.sum(), A)
    assert torch.equal(grad, torch.zeros_like(A))


def test_ccm_weight_adds_the_closed_form_contraction_hinge() -> None:
    """`ccm_weight * mean_b sum_i ReLU(margin + lambda_i(Ccm))` from eigenvalues set by hand."""
    g = torch.Generator().manual_seed(7)
    blocks = _good_blocks(B=6, seed=3)
    eigs = -torch.rand(6, Q, generator=g) - 0.2
    eigs[:, 0] = torch.tensor([0.3, -0.01, -0.04, 1.0, -0.2, 0.0])  # some within the margin
    blocks.Ccm = _rotated(eigs, g)
    plain = _rccm(blocks)
    weighted = _rccm(blocks, ccm_weight=2.5)
    expected = 2.5 * float(torch.relu(MARGIN + eigs).sum(-1).mean())
    # float32 eigvalsh of a rotated 9x9: ~1e-6 absolute per eigenvalue at this scale
    assert weighted["Ccm"] == pytest.approx(expected, abs=1e-5)
    assert "Ccm" not in plain
    assert weighted["total"] == pytest.approx(plain["total"] + expected, abs=1e-5)


def test_equality_weight_scales_the_frobenius_norms_of_c2_and_c3() -> None:
    """`e * mean_b sum_i ||C_i||_F` for C2 and C3 filled with known entries (closed form)."""
    blocks = _good_blocks(B=4, seed=5)
    blocks.C2 = torch.full_like(blocks.C2, 0.5)  # each block (d x d): ||.||_F = 0.5 d
    blocks.C3 = torch.full_like(blocks.C3, -2.0)
    d = Q - M_IN
    full = _rccm(blocks)
    scaled = _rccm(blocks, equality_weight=0.1)
    assert full["C2"] == pytest.approx(M_IN * 0.5 * d, rel=1e-6)
    assert scaled["C2"] == pytest.approx(0.1 * M_IN * 0.5 * d, rel=1e-6)
    assert scaled["C3"] == pytest.approx(0.1 * P * 2.0 * d, rel=1e-6)
    assert scaled["total"] == pytest.approx(full["total"] - 0.9 * (full["C2"] + full["C3"]),
                                            rel=1e-6)


def test_c1_box_term_is_the_weighted_hinge_on_its_own_states() -> None:
    """`w * mean_b' sum_i ReLU(margin + lambda_i(C1_box))` over the box states (their own batch
    size), in both losses; absent without states or with weight 0."""
    g = torch.Generator().manual_seed(11)
    blocks = _good_blocks(B=6, seed=4)
    eigs = -torch.rand(10, Q - M_IN, generator=g) - 0.2
    eigs[:, 0] = torch.linspace(-0.1, 0.4, 10)  # some violate, some within the margin
    box = _rotated(eigs, g)
    expected = 0.7 * float(torch.relu(MARGIN + eigs).sum(-1).mean())
    plain = _rccm(blocks)
    boxed = _rccm(blocks, c1_box=box, c1_box_weight=0.7)
    # float32 eigvalsh of a rotated 5x5 at this scale: ~1e-6 absolute per eigenvalue
    assert boxed["C1_box"] == pytest.approx(expected, abs=1e-5)
    assert boxed["total"] == pytest.approx(plain["total"] + expected, abs=1e-5)
    assert "C1_box" not in plain and "C1_box" not in _rccm(blocks, c1_box=box)
    ccm = ccm_loss(blocks, m_low=M_LOW, margin=MARGIN, c1_box=box, c1_box_weight=0.7).as_floats()
    assert ccm["C1_box"] == pytest.approx(expected, abs=1e-5)


def test_c1_weight_scales_the_c1_term_and_zero_leaves_it_out() -> None:
    """`k L_PD(-C1)` with C1 eigenvalues set by hand: k = 0.3 gives 0.3 x the closed-form hinge,
    k = 0 drops the term from both losses and from the total."""
    g = torch.Generator().manual_seed(12)
    blocks = _good_blocks(B=6, seed=6)
    eigs = -torch.rand(6, Q - M_IN, generator=g) - 0.2
    eigs[:, 0] = torch.linspace(-0.1, 0.3, 6)
    blocks.C1 = _rotated(eigs, g)
    hinge = float(torch.relu(MARGIN + eigs).sum(-1).mean())
    full, scaled, none = (_rccm(blocks, c1_weight=k) for k in (1.0, 0.3, 0.0))
    # float32 eigvalsh of a rotated 5x5 at this scale: ~1e-6 absolute per eigenvalue
    assert full["C1"] == pytest.approx(hinge, abs=1e-5)
    assert scaled["C1"] == pytest.approx(0.3 * hinge, abs=1e-5)
    assert "C1" not in none
    assert none["total"] == pytest.approx(full["total"] - hinge, abs=1e-5)
    ccm = ccm_loss(blocks, m_low=M_LOW, margin=MARGIN, c1_weight=0.0).as_floats()
    assert "C1" not in ccm and "Ccm" in ccm

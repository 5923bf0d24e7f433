"""`GainProblem`: validated once, symmetrized, and its rate shift, subsets and joins.

Expected values are written out with numpy from the raw arrays, not from `certify`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from certify.gain.closed_form import closed_form_gain
from certify.gain.problem import GainProblem
from certify.gain.lambda_search import shift_lambda
from rccm_verify.errors import InputError
from tests.certify.gain_problems import random_problem


def _gp(pr, **kw) -> GainProblem:
    return GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal, **kw)


def test_blocks_are_float64_tensors_with_ccm_and_m_symmetrized():
    pr = random_problem(0, n=5)
    skew = np.triu(np.ones((4, 4)), 1)
    g = GainProblem(pr.Ccm + 1e-3 * skew, pr.M - 1e-3 * skew, pr.E_w, pr.Ccal, pr.lam, pr.Acal)
    for t in (g.Ccm, g.M, g.E_w, g.Ccal, g.Acal):
        assert isinstance(t, torch.Tensor) and t.dtype == torch.float64
    np.testing.assert_allclose(g.Ccm.numpy(), pr.Ccm + 0.5e-3 * (skew + skew.T), rtol=1e-15)
    np.testing.assert_allclose(g.M.numpy(), pr.M - 0.5e-3 * (skew + skew.T), rtol=1e-15)
    assert torch.equal(g.Ccm, g.Ccm.transpose(1, 2)) and torch.equal(g.M, g.M.transpose(1, 2))
    assert g.n == 5 and isinstance(g.lam, float) and g.lam == pr.lam
    # An exactly symmetric matrix passes through bit for bit.
    assert torch.equal(GainProblem(g.Ccm, g.M, g.E_w, g.Ccal, g.lam).Ccm, g.Ccm)


@pytest.mark.parametrize("bad, match", [
    (lambda pr: (pr.Ccm.astype(np.float32), pr.M, pr.E_w, pr.Ccal, pr.lam), "Ccm must be float64"),
    (lambda pr: (pr.Ccm, pr.M[0], pr.E_w, pr.Ccal, pr.lam), "M must have 3 dimensions"),
    (lambda pr: (pr.Ccm[:, :3], pr.M, pr.E_w, pr.Ccal, pr.lam), "Ccm and M"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w[:4], pr.Ccal, pr.lam), "E_w"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, pr.Ccal[:, :, :3], pr.lam), "Ccal"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, np.where(np.ones((3, 4)) > 0, np.inf, pr.Ccal), pr.lam),
     r"Ccal has non-finite values at rows \[0, 1"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, pr.Ccal, 0.0), "lambda"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, pr.Ccal, float("nan")), "lambda"),
    (lambda pr: (pr.Ccm[:0], pr.M[:0], pr.E_w[:0], pr.Ccal[:0], pr.lam), "no points"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal[:, :3]), "Acal must be"),
    (lambda pr: (pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam, pr.Acal.astype(np.float32)),
     "Acal must be float64"),
])
def test_bad_blocks_raise_one_input_error_at_construction(bad, match):
    with pytest.raises(InputError, match=match):
        GainProblem(*bad(random_problem(1)))


def test_m_not_positive_definite_is_refused_where_the_closed_form_needs_it():
    pr = random_problem(2)
    g = GainProblem(pr.Ccm, -pr.M, pr.E_w, pr.Ccal, pr.lam)
    with pytest.raises(InputError, match="M is not positive definite at rows"):
        closed_form_gain(g)


def test_at_rate_is_the_exact_shift():
    pr = random_problem(3, n=7)
    g = _gp(pr)
    h = g.at_rate(0.8)
    assert h.lam == 0.8 and h.n == 7
    assert torch.equal(h.Ccm, shift_lambda(g.Ccm, g.M, g.lam, 0.8))
    np.testing.assert_allclose(h.Ccm.numpy(), pr.Ccm + 2 * (0.8 - pr.lam) * pr.M, rtol=1e-14)
    for name in ("M", "E_w", "Ccal", "Acal"):
        assert torch.equal(getattr(h, name), getattr(g, name)), name
    # Shifting back undoes the shift up to one rounding of 2 (lam' - lam) M per entry.
    back = h.at_rate(pr.lam).Ccm
    assert float((back - g.Ccm).abs().max()) <= 1e-14 * float(g.M.abs().max() + g.Ccm.abs().max())


def test_subset_and_cat_pick_and_join_points_in_order():
    pr = random_problem(4, n=9)
    g = _gp(pr)
    mask = torch.tensor([i % 3 == 0 for i in range(9)])
    sub = g.subset(mask)
    assert sub.n == 3 and torch.equal(sub.Acal, torch.as_tensor(pr.Acal[[0, 3, 6]]))
    head, tail = g.subset(slice(0, 4)), g.subset(torch.arange(4, 9))
    joined = head.cat(tail)
    for name in ("Ccm", "M", "E_w", "Ccal", "Acal"):
        assert torch.equal(getattr(joined, name), getattr(g, name)), name
    with pytest.raises(InputError, match="same rate"):
        head.cat(tail.at_rate(0.7))
    with pytest.raises(InputError, match="Acal"):
        head.cat(GainProblem(pr.Ccm, pr.M, pr.E_w, pr.Ccal, pr.lam))


def test_problem_is_frozen():
    g = _gp(random_problem(5))
    with pytest.raises(AttributeError):
        g.lam = 1.0  # type: ignore[misc]

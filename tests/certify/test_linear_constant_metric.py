"""alpha* of `certify run` for a linear system with a constant metric and a linear feedback,
against an SDP written here from the plant's matrices alone.

The checkpoint's networks are constant: the metric net outputs a fixed `Theta` (last layer's
weights zero, its bias `Theta`), so `W = Theta^T Theta + I/m_up` is constant; the controller
nets output `K1 = 1/s` and `K2 = s K` (H = 1), so `u = u* + K1 tanh(K2 eps)`, whose Jacobian
`K sech^2(s K eps)` equals the linear feedback `K` to a relative `(s |K eps|)^2 <= 1.6e-10`
(s = 1e-5, |K eps| <= 1.25 on the domain). With `A_cl = A + B K`, `M = W^-1` and
`Ccal = C + D K`, the conditions at every point are those of one LTI system:
  R1 = [[c (M A_cl + A_cl^T M + 2 lam M), c M Bw], [c Bw^T M, -mu I]] <= 0,
  R2 = [[2 lam c M, Ccal^T], [Ccal, alpha I]] >= 0,  alpha >= mu,
which cvxpy + Clarabel solve for the least alpha. Nothing of `certify` or of the assembly
(`rccm_verify.conditions.lmi`) is used for it, so the test checks the assembly of Ccm, E_w and
Ccal for the linear plant as well as the gain's closed form.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg
import torch

from certify.pipeline import certify_checkpoint
from certify.run_config import CertifyConfig
from rccm_verify.io.checkpoint import load_checkpoint, save_checkpoint
from rccm_verify.networks import Controller, DualMetric, MLPSpec
from rccm_verify.systems.base import make_system
from tests.certify.system_examples import EXAMPLES

LAM = 0.3
K_LIN = np.array([[-1.0, -1.5]])  # A + B K has poles -0.75 +- 0.66 i: contracts at 0.3
SCALE = 1e-5  # K2 = SCALE K, K1 = 1/SCALE: the feedback is linear to (SCALE |K eps|)^2
M_UP, M_LOW = 1e3, 1e-3
# Clarabel meets the LMIs to ~1e-8 relative and the feedback is linear to 1.6e-10: 1e-6 is the
# pipeline's own agreement threshold between its closed form and its SDP (METHODS_RTOL).
AGREEMENT_RTOL = 1e-6


def _constant(net: torch.nn.Module, value: np.ndarray) -> None:
    """Make the MLP inside `net` output `value` (row-major) for every input."""
    last = net.layers[-1]
    with torch.no_grad():
        for layer in net.layers:
            layer.weight.zero_()
            if layer.bias is not None:
                layer.bias.zero_()
        last.bias.copy_(torch.as_tensor(value.reshape(-1), dtype=last.bias.dtype))


def _plant() -> dict[str, np.ndarray]:
    return {k: np.asarray(v, dtype=float) for k, v in EXAMPLES["linear"].params.items()}


def _metric_M(A_cl: np.ndarray) -> np.ndarray:
    """A metric with Ccm < 0 at LAM: (A_cl + LAM I)^T M + M (A_cl + LAM I) = -I."""
    shifted = A_cl + LAM * np.eye(2)
    return scipy.linalg.solve_continuous_lyapunov(shifted.T, -np.eye(2))


@pytest.fixture(scope="module")
def constant_checkpoint(tmp_path_factory: pytest.TempPathFactory):
    pl = _plant()
    system = make_system("linear", EXAMPLES["linear"].params)
    A_cl = pl["A"] + pl["B"] @ K_LIN
    M = _metric_M(A_cl)
    W = np.linalg.inv(M)
    theta = np.linalg.cholesky(W - np.eye(2) / M_UP).T  # Theta^T Theta = W - I/m_up
    idx = (0, 1)
    metric = DualMetric(MLPSpec(idx, (4,), 2, 2), q=2, m_up=M_UP).double()
    controller = Controller(MLPSpec(idx, (4,), 1, 1, paired=True),
                            MLPSpec(idx, (4,), 1, 2, paired=True), system).double()
    _constant(metric.theta, theta)
    k1, k2 = controller.k1, controller.k2
    _constant(k1, np.array([[1.0 / SCALE]]))
    _constant(k2, SCALE * K_LIN)
    path = tmp_path_factory.mktemp("constant") / "constant.pt"
    save_checkpoint(path, system=system, metric=metric, controller=controller,
                    scalars={"alpha": 1.0, "mu": 0.5, "lam": LAM, "m_low": M_LOW,
                             "m_up": M_UP},
                    domain=EXAMPLES["linear"].domain(), config={"test": True}, seed=0,
                    robust=True)
    return load_checkpoint(path, torch.float64), M, A_cl


def _lti_sdp(M: np.ndarray, A_cl: np.ndarray) -> tuple[float, float, float]:
    pl = _plant()
    Ccal = pl["C"] + pl["D"] @ K_LIN
    Bw = pl["Bw"]
    p, l = Bw.shape[1], Ccal.shape[0]  # noqa: E741
    c, mu, alpha = cp.Variable(nonneg=True), cp.Variable(), cp.Variable()
    ccm = M @ A_cl + A_cl.T @ M + 2 * LAM * M
    r1 = cp.bmat([[c * ccm, c * (M @ Bw)], [c * (Bw.T @ M), -mu * np.eye(p)]])
    r2 = cp.bmat([[2 * LAM * c * M, Ccal.T], [Ccal, alpha * np.eye(l)]])
    cons = [(r1 + r1.T) / 2 << 0, (r2 + r2.T) / 2 >> 0, alpha >= mu]
    prob = cp.Problem(cp.Minimize(alpha), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL, prob.status
    return float(c.value), float(mu.value), float(alpha.value)


def test_the_networks_are_the_constant_metric_and_the_linear_feedback(constant_checkpoint):
    ckpt, M, _ = constant_checkpoint
    x = torch.tensor([[0.3, -0.2], [-0.9, 0.7]], dtype=torch.float64)
    xs = torch.tensor([[0.1, 0.1], [-0.5, 0.4]], dtype=torch.float64)
    us = torch.tensor([[0.2], [-0.1]], dtype=torch.float64)
    W = ckpt.metric(x).detach().numpy()
    assert np.allclose(W, np.linalg.inv(M), rtol=1e-12, atol=0)
    u = ckpt.controller(x, xs, us).detach().numpy()
    linear = us.numpy() + ((x - xs).numpy() @ K_LIN.T)
    assert np.allclose(u, linear, rtol=0, atol=1e-9)  # tanh(z) = z - z^3/3, z ~ 1e-5


def test_alpha_star_is_the_lti_sdp_answer(constant_checkpoint):
    ckpt, M, A_cl = constant_checkpoint
    cfg = CertifyConfig(points=2000, vertex_states=200, lambda_mode="fixed", lambda_value=LAM,
                        tube=False, progress=False)
    res = certify_checkpoint(ckpt, cfg)
    assert not res.report.violations, res.report.failures
    c, mu, alpha = _lti_sdp(M, A_cl)
    assert res.gain.lam == LAM
    assert res.gain.closed.alpha_star == pytest.approx(alpha, rel=AGREEMENT_RTOL)
    assert res.gain.closed.mu_star == pytest.approx(mu, rel=AGREEMENT_RTOL)
    # alpha(c) = max(c U0, A0 / c) has a kink at c*, so c is pinned as well as alpha
    assert res.gain.closed.c_star == pytest.approx(c, rel=1e-4)

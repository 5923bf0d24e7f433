"""The weight-only bound on lambda_max(W) is never below the metric's values and is attained
when every hidden unit saturates in the right direction (one output column, no bias)."""

from __future__ import annotations

import math

import torch

from certify.gridding.metric_bound import metric_saturation_bound
from rccm_verify.networks import DualMetric, MLPSpec


def _metric(hidden=(8,), bias=True, activation="tanh") -> DualMetric:
    torch.manual_seed(1)
    spec = MLPSpec(tuple(range(3, 15)), hidden, 9, 9, out_bias=bias, activation=activation)
    return DualMetric(spec, q=9, m_up=10.0).double()


def test_bound_dominates_values_at_random_and_extreme_states():
    metric = _metric()
    bound = metric_saturation_bound(metric)
    x = torch.randn(4000, 15, dtype=torch.float64) * torch.tensor([1.0] * 6 + [30.0] * 9)
    with torch.no_grad():
        lam_max = torch.linalg.eigvalsh(metric(x))[:, -1]
    assert float(lam_max.max()) <= bound


def test_bound_is_attained_for_a_rank_one_saturated_network():
    metric = _metric(hidden=(1,), bias=False)
    with torch.no_grad():
        metric.theta.layers[0].weight.zero_()
        metric.theta.layers[0].bias.fill_(50.0)  # tanh(50) = 1 to double precision
        metric.theta.layers[1].weight.zero_()
        metric.theta.layers[1].weight[0, 0] = 2.0  # Theta = 2 e1 e1^T -> lambda_max(W) = 4.1
    x = torch.zeros(1, 15, dtype=torch.float64)
    with torch.no_grad():
        value = float(torch.linalg.eigvalsh(metric(x))[:, -1])
    assert math.isclose(value, 4.1, rel_tol=1e-14)
    assert math.isclose(metric_saturation_bound(metric), 4.1, rel_tol=1e-11)


def test_unbounded_activation_gives_no_bound():
    assert metric_saturation_bound(_metric(activation="relu")) == math.inf

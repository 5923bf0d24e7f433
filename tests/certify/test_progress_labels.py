"""Progress bars name their stage: the design sample's bars must not look like the points' bars.

Each function that draws a bar takes `desc`; the defaults name the stage they serve in
`certify run` ("points: assembly", "design sample: vertex eigenvalues", "grid: C1", ...).
"""

from __future__ import annotations

import pytest
import torch

from certify.sampling.evaluate import evaluate_points, evaluate_vertices
from certify.gain.stage import choose_lambda, run_gain_stage
from certify.gridding.run import grid_c1, grid_metric_upper
from rccm_verify.io.checkpoint import load_checkpoint
from tests.certify.small_checkpoint import small_checkpoint


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return load_checkpoint(small_checkpoint(tmp_path_factory.mktemp("ck") / "small.pt"))


@pytest.fixture(scope="module")
def data(ckpt):
    s = ckpt.domain.sample(64, torch.Generator().manual_seed(2), torch.float64)
    pd = evaluate_points(ckpt, s, ckpt.lam, progress=False)
    vd = evaluate_vertices(ckpt, s, torch.arange(8), ckpt.lam, progress=False)
    return s, pd, vd


def _bar_text(capsys) -> str:
    return capsys.readouterr().err


def test_design_sample_and_points_bars_had_the_same_label(ckpt, data, capsys):
    s, _, _ = data
    evaluate_points(ckpt, s, ckpt.lam, progress=True)
    evaluate_vertices(ckpt, s, torch.arange(4), ckpt.lam, progress=True)
    defaults = _bar_text(capsys)
    assert "points: assembly" in defaults and "points: vertex assembly" in defaults
    evaluate_points(ckpt, s, ckpt.lam, progress=True, desc="[2/7] design sample: assembly")
    evaluate_vertices(ckpt, s, torch.arange(4), ckpt.lam, progress=True,
                      desc="[2/7] design sample: vertex assembly")
    design = _bar_text(capsys)
    assert "[2/7] design sample: assembly" in design
    assert "[2/7] design sample: vertex assembly" in design and "points:" not in design


def test_vertex_eigenvalue_bars_name_their_stage(data, capsys):
    _, pd, vd = data
    choose_lambda(pd, vd, progress=True)
    assert "design sample: vertex eigenvalues" in _bar_text(capsys)
    run_gain_stage(pd, vd, lam=pd.lam, alpha_trained=1.0, mu_trained=0.5, lam_trained=pd.lam,
                   sdp=False, progress=True, desc="[4/7] gain: vertex eigenvalues")
    text = _bar_text(capsys)
    assert "[4/7] gain: vertex eigenvalues" in text and "design sample" not in text


def test_grid_bars_name_their_condition_and_stage(ckpt, capsys):
    grid_c1(ckpt.metric, ckpt.system, ckpt.lam, ckpt.domain, time_budget_s=0.2, max_cells=64,
            progress=True, desc="[5/7] grid: C1")
    assert "[5/7] grid: C1" in _bar_text(capsys)
    grid_metric_upper(ckpt.metric, ckpt.m_low, ckpt.domain, time_budget_s=0.2, max_cells=64,
                      progress=True)
    assert "grid: metric bound" in _bar_text(capsys)

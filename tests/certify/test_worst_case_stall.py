"""The branch and bound's stall rule (`worst_case(..., stall_cells=N)`, `stopped_by = "stalled"`).

- On the shipped pvtol model over its full domain, where the enclosures prove no cell (the
  certificate's own finding), the rule stops the search at the end of the first round after
  which `N` cells are evaluated; rounds double (1, 2, 4, ... cells), so the count is the first
  `2^k - 1 >= N`: exact, counted in cells, not in time.
- Where a cell is certified before `N` evaluations the rule never fires: the result is the one
  of a run without it, every number equal.
- A stalled run removes its frontier (resuming at the same settings would add nothing), and the
  stall setting is part of the settings a frontier must match.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from certify.worst_case import worst_case
from rccm_verify.errors import InputError
from rccm_verify.io.checkpoint import load_checkpoint
from tests.certify.test_worst_case_executor import _numbers, models  # noqa: F401 (fixture)
from tests.certify.test_worst_case_executor import _run

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "checkpoints" / "pvtol_rccm.pt"
CERTIFICATE = ROOT / "reports" / "pvtol_rccm" / "certificate.json"


@pytest.fixture(scope="module")
def shipped_gain():
    ckpt = load_checkpoint(SHIPPED, torch.float64)
    g = json.loads(CERTIFICATE.read_text())["certified_gain"]
    return ckpt, (g["lambda"], g["c"], 1.01 * g["mu"], 1.01 * g["alpha"])


def test_a_search_that_certifies_nothing_stops_as_stalled(shipped_gain, tmp_path):
    ckpt, gain = shipped_gain
    frontier = tmp_path / "frontier.npz"
    res = worst_case(ckpt, ckpt.domain, *gain, max_cells=5000, batch=100, stall_cells=300,
                     frontier=frontier)
    assert res.stopped_by == "stalled"
    assert res.cells["evaluated"] == 511  # 1 + 2 + ... + 256: the first round end >= 300
    assert res.volume_certified == 0.0 and not res.certified_everywhere
    assert not frontier.exists()


def test_the_rule_is_off_at_zero(shipped_gain):
    ckpt, gain = shipped_gain
    res = worst_case(ckpt, ckpt.domain, *gain, max_cells=600, batch=100, stall_cells=0)
    assert res.stopped_by == "cells" and res.cells["evaluated"] > 511


def test_a_search_that_certifies_cells_is_not_changed_by_the_rule(models):  # noqa: F811
    base = _run(models)
    assert base.conditions[0].certified > 0  # Ccm certified on some cells (the fixture's doc)
    stalled_off = _numbers(base)
    with_rule = _numbers(_run(models, stall_cells=base.cells["evaluated"] // 2))
    assert with_rule == stalled_off


def test_the_stall_setting_is_part_of_the_frontiers_settings(models, tmp_path):  # noqa: F811
    frontier = tmp_path / "frontier.npz"
    part = _run(models, time_cap_s=1e-9, frontier=frontier, stall_cells=10)
    assert part.stopped_by == "time" and frontier.is_file()
    with pytest.raises(InputError, match="stall_cells"):
        _run(models, frontier=frontier, resume=True, stall_cells=0)
    assert _numbers(_run(models, frontier=frontier, resume=True, stall_cells=10)) \
        == _numbers(_run(models, stall_cells=10))


@pytest.mark.parametrize("bad", [-1, True, 2.5])
def test_a_bad_stall_setting_is_an_input_error(models, bad):  # noqa: F811
    with pytest.raises(InputError, match="stall_cells"):
        _run(models, stall_cells=bad)

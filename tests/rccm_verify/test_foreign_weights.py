"""`checked_state_dict`: each problem of a foreign state dict is one line naming `key.name`."""

from __future__ import annotations

import pytest
import torch

from rccm_verify.errors import CheckpointError
from rccm_verify.io.foreign_weights import checked_state_dict

SHAPES = {"0.weight": (3, 2), "0.bias": (3,)}


def _sd(**over):
    sd = {"0.weight": torch.ones(3, 2, dtype=torch.float32), "0.bias": torch.zeros(3)}
    sd.update(over)
    return sd


def test_a_good_state_dict_comes_back_in_float64():
    out = checked_state_dict(_sd(), "net", SHAPES)
    assert set(out) == set(SHAPES) and all(t.dtype == torch.float64 for t in out.values())
    assert torch.equal(out["0.weight"], torch.ones(3, 2, dtype=torch.float64))


@pytest.mark.parametrize("sd, text", [
    ({"0.weight": torch.ones(3, 2)}, r"^net: missing key net\.0\.bias$"),
    (_sd(extra=torch.ones(1)), r"^net: unexpected key net\.extra$"),
    (_sd(**{"0.bias": torch.zeros(4)}), r"^net\.0\.bias: expected shape \(3,\), got \(4,\)$"),
    (_sd(**{"0.bias": [0.0, 0.0, 0.0]}), r"^net\.0\.bias: expected shape \(3,\), got list$"),
    (_sd(**{"0.bias": torch.tensor([0.0, float("nan"), 0.0])}), r"^net\.0\.bias: contains NaN"),
])
def test_each_problem_is_one_line(sd, text):
    with pytest.raises(CheckpointError, match=text):
        checked_state_dict(sd, "net", SHAPES)

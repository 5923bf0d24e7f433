"""Plain data of a checkpoint (`rccm_verify.io.plain_data`): what a copy keeps, converts and
refuses, and the typed look-up's messages naming the dotted key."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rccm_verify.errors import CheckpointError
from rccm_verify.io.plain_data import need, plain_copy


def test_plain_copy_converts_scalars_and_copies_containers() -> None:
    src = {"a": (1, 2.5, None), "b": {"c": torch.tensor(3.0), "d": np.float32(0.25)}, "e": True}
    out = plain_copy(src, "config")
    assert out == {"a": [1, 2.5, None], "b": {"c": 3.0, "d": 0.25}, "e": True}
    assert type(out["b"]["c"]) is float and type(out["b"]["d"]) is float
    assert out["b"] is not src["b"]


def test_plain_copy_keeps_tensors_only_when_asked() -> None:
    t = torch.ones(2, requires_grad=True)
    kept = plain_copy({"t": t}, "extra", tensors=True)["t"]
    assert torch.equal(kept, t.detach()) and not kept.requires_grad and kept is not t
    with pytest.raises(CheckpointError, match=r"^config\.t: cannot store a Tensor"):
        plain_copy({"t": t}, "config")


@pytest.mark.parametrize("value, message", [
    ({1: "x"}, r"^config: keys must be strings, got 1$"),
    ({"k": [object()]}, r"^config\.k\[0\]: cannot store a object"),
    (np.zeros(2), r"^config: cannot store a ndarray"),
])
def test_plain_copy_refuses_other_data_naming_the_path(value, message) -> None:
    with pytest.raises(CheckpointError, match=message):
        plain_copy(value, "config")


def test_need_checks_presence_and_type_and_names_the_dotted_key() -> None:
    table = {"q": 9, "m_up": 2.0, "flag": True}
    assert need(table, "q", int, "metric") == 9
    assert need(table, "m_up", (int, float), "metric") == 2.0
    with pytest.raises(CheckpointError, match=r"^missing key 'metric\.spec'$"):
        need(table, "spec", dict, "metric")
    with pytest.raises(CheckpointError, match=r"^'metric\.flag' must be int/float, got bool$"):
        need(table, "flag", (int, float), "metric")  # a bool is no number
    with pytest.raises(CheckpointError, match=r"^missing key 'seed'$"):
        need({}, "seed", int)
    with pytest.raises(CheckpointError, match=r"^'controller' must be a table, got list$"):
        need([], "k1", dict, "controller")

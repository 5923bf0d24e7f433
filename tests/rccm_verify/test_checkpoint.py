"""Tests of rccm_verify.io.checkpoint: bit-exact round trip, atomic writes, safe loading and a
one-line CheckpointError for every kind of bad file."""

from __future__ import annotations

import copy
import hashlib
import os
import pickle
import re
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from rccm_verify.io.checkpoint import (
    FORMAT,
    VERSION,
    checkpoint_from_dict,
    checkpoint_to_dict,
    load_checkpoint,
    save_checkpoint,
)
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.errors import CheckpointError
from rccm_verify.networks import Controller, DualMetric, default_quadrotor_specs
from rccm_verify.systems.base import make_system

SCALARS = {"alpha": 1.25, "mu": 1.5, "lam": 0.5, "m_low": 0.1, "m_up": 10.0}


def _models(dtype=torch.float64, seed=0, hidden=(16, 16)):
    system = make_system("quadrotor", {"tangent_scale": "paper"})
    specs = default_quadrotor_specs(hidden)
    metric = DualMetric(specs.metric, system.q, SCALARS["m_up"]).to(dtype)
    controller = Controller(specs.k1, specs.k2, system).to(dtype)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in [*metric.parameters(), *controller.parameters()]:
            p.copy_(0.5 * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return system, metric, controller


def _fields(dtype=torch.float64, **over):
    system, metric, controller = _models(dtype)
    fields = dict(
        system=system, metric=metric, controller=controller, scalars=dict(SCALARS),
        domain=default_domain(), config={"train": {"lr": 1e-3, "hidden": [16, 16]}}, seed=7,
        robust=True, metrics_history=[{"epoch": 0, "loss": torch.tensor(2.5)}, {"epoch": 1, "loss": 1.5}],
        provenance={"note": "test"},
    )
    fields.update(over)
    return fields


def _points(n=32, dtype=torch.float64):
    return default_domain().sample(n, torch.Generator().manual_seed(5), dtype)


def _assert_one_line(info: pytest.ExceptionInfo) -> None:
    message = str(info.value)
    assert message and "\n" not in message and "Traceback" not in message


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_round_trip_is_bit_exact(tmp_path: Path, dtype: torch.dtype) -> None:
    fields = _fields(dtype)
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, **fields)
    ck = load_checkpoint(path, dtype=dtype)
    pts = _points(dtype=dtype)
    assert torch.equal(ck.metric(pts.x), fields["metric"](pts.x))
    assert torch.equal(ck.controller(pts.x, pts.x_star, pts.u_star),
                       fields["controller"](pts.x, pts.x_star, pts.u_star))
    assert ck.system.params_dict() == fields["system"].params_dict()
    assert ck.system.params_dict()["tangent_scale"] == "paper"
    assert (ck.alpha, ck.mu, ck.lam, ck.m_low, ck.m_up) == tuple(SCALARS.values())
    assert ck.robust is True and ck.seed == 7 and ck.domain == default_domain()
    assert ck.config == fields["config"] and ck.provenance == {"note": "test"}
    assert ck.metrics_history == [{"epoch": 0, "loss": 2.5}, {"epoch": 1, "loss": 1.5}]
    assert ck.versions["torch"] == torch.__version__ and isinstance(ck.git_commit, str)
    assert ck.sha256 == hashlib.sha256(path.read_bytes()).hexdigest() and ck.path == path
    assert not ck.metric.training and not any(p.requires_grad for p in ck.controller.parameters())


def test_float64_weights_load_exactly_whatever_the_default_dtype(tmp_path: Path) -> None:
    """Weights stored in float64 are copied into float64 modules, never through the default
    dtype: built in float32 first, they lost ~4e-9 and the certificate described other weights."""
    fields = _fields(torch.float64)
    save_checkpoint(tmp_path / "c.pt", **fields)
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    try:
        ck = load_checkpoint(tmp_path / "c.pt", dtype=torch.float64)
    finally:
        torch.set_default_dtype(before)
    for ours, saved in ((ck.metric, fields["metric"]), (ck.controller, fields["controller"])):
        for key, value in ours.state_dict().items():
            assert value.dtype == torch.float64 and torch.equal(value, saved.state_dict()[key])


def test_float32_weights_load_as_float64(tmp_path: Path) -> None:
    fields = _fields(torch.float32)
    save_checkpoint(tmp_path / "c.pt", **fields)
    ck = load_checkpoint(tmp_path / "c.pt")  # float64 by default
    for ours, saved in ((ck.metric, fields["metric"]), (ck.controller, fields["controller"])):
        for key, value in ours.state_dict().items():
            assert value.dtype == torch.float64
            assert torch.equal(value, saved.state_dict()[key].double())  # exact widening
    trainable = load_checkpoint(tmp_path / "c.pt", trainable=True)
    assert all(p.requires_grad for p in trainable.metric.parameters())


def test_extra_and_dataclass_config_round_trip(tmp_path: Path) -> None:
    @dataclass(frozen=True)
    class Cfg:
        lr: float = 1e-3
        hidden: tuple[int, ...] = (16, 16)

    state = {"theta_alpha": torch.tensor([0.3]), "step": 12, "adam": {"exp_avg": [torch.ones(3)]}}
    save_checkpoint(tmp_path / "c.pt", **_fields(config=Cfg(), extra=state, domain=None))
    ck = load_checkpoint(tmp_path / "c.pt")
    assert ck.config == {"lr": 1e-3, "hidden": [16, 16]} and ck.domain is None
    assert torch.equal(ck.extra["theta_alpha"], state["theta_alpha"]) and ck.extra["step"] == 12
    assert torch.equal(ck.extra["adam"]["exp_avg"][0], torch.ones(3))


def test_save_is_atomic_and_refuses_bad_fields(tmp_path: Path) -> None:
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, **_fields())
    before = path.read_bytes()
    bad_cases = [
        {"scalars": {**SCALARS, "alpha": float("nan")}},
        {"scalars": {k: v for k, v in SCALARS.items() if k != "mu"}},
        {"scalars": {**SCALARS, "beta": 1.0}},
        {"scalars": {**SCALARS, "m_up": 5.0}},  # disagrees with the metric's m_up
        {"config": {"f": object()}},
        {"robust": "yes"},
        {"system": make_system("quadrotor", {"tangent_scale": "unit"})},  # controller's is "paper"
    ]
    for over in bad_cases:
        with pytest.raises(CheckpointError) as info:
            save_checkpoint(path, **_fields(**over))
        _assert_one_line(info)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["ckpt.pt"]  # no temporary files left behind


def _write(tmp_path: Path, data, name="bad.pt") -> Path:
    path = tmp_path / name
    torch.save(data, path)
    return path


def _expect_error(path: Path, needle: str) -> None:
    with pytest.raises(CheckpointError, match=needle) as info:
        load_checkpoint(path)
    _assert_one_line(info)


def test_missing_truncated_and_foreign_files(tmp_path: Path) -> None:
    _expect_error(tmp_path / "nope.pt", "not found")
    _expect_error(tmp_path, "not found")  # a folder is not a checkpoint file
    good = tmp_path / "good.pt"
    save_checkpoint(good, **_fields())
    raw = good.read_bytes()
    for cut in (len(raw) // 2, len(raw) - 50, 10, 0):
        (tmp_path / "cut.pt").write_bytes(raw[:cut])
        _expect_error(tmp_path / "cut.pt", "truncated or corrupted")
    (tmp_path / "random.pt").write_bytes(os.urandom(4096))
    _expect_error(tmp_path / "random.pt", "not a torch checkpoint|truncated or corrupted")
    _expect_error(_write(tmp_path, {"model_W": {}, "alpha": 1.0}), "not an rccm-verify checkpoint")
    _expect_error(_write(tmp_path, [1, 2, 3]), "not an rccm-verify checkpoint")
    _expect_error(_write(tmp_path, torch.zeros(3)), "not an rccm-verify checkpoint")


class _Evil:
    """Unpickling this would create a marker file; weights_only loading must refuse it."""

    marker = ""

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_pickled_code_is_never_executed(tmp_path: Path) -> None:
    evil = _Evil()
    evil.marker = str(tmp_path / "pwned")
    data = checkpoint_to_dict(**_fields())
    data["provenance"] = {"payload": evil}
    path = _write(tmp_path, data)
    _expect_error(path, "refused for safety")
    assert not (tmp_path / "pwned").exists()


class _System:
    """Unpickling this would run `os.system`, which creates a marker file."""

    command = ""

    def __reduce__(self):
        return (os.system, (self.command,))


@pytest.mark.parametrize("writer", ["torch.save", "pickle-2", "pickle-4"])
def test_malicious_pickle_is_refused_for_safety_not_called_foreign(tmp_path: Path,
                                                                   writer: str) -> None:
    marker = tmp_path / "pwned"
    evil = _System()
    evil.command = f"touch {marker}"
    path = tmp_path / "evil.pt"
    if writer == "torch.save":
        torch.save({"metric": evil}, path)
    else:
        path.write_bytes(pickle.dumps({"metric": evil}, protocol=int(writer[-1])))
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    _assert_one_line(info)
    message = str(info.value)
    assert "refused for safety" in message and "(os.system)" in message
    assert "weights_only=True" in message and "not a torch checkpoint" not in message
    assert not marker.exists()


def test_random_bytes_print_no_torch_warning(tmp_path: Path, recwarn, capsys) -> None:
    gen = torch.Generator().manual_seed(3)
    for i in range(5):
        path = tmp_path / f"random{i}.pt"
        path.write_bytes(bytes(torch.randint(0, 256, (4096,), generator=gen, dtype=torch.uint8)))
        _expect_error(path, "not a torch checkpoint|truncated or corrupted")
    path.write_bytes(b"\x80\x04" + bytes(range(256)) * 4)  # a protocol-4 header, then junk
    _expect_error(path, "not a torch checkpoint|truncated or corrupted")
    assert [str(w.message) for w in recwarn] == []
    assert capsys.readouterr().err == ""


def test_truncated_file_message_is_not_cut_mid_word(tmp_path: Path) -> None:
    good = tmp_path / "good.pt"
    save_checkpoint(good, **_fields())
    raw = good.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(raw[: len(raw) - 50])  # the zip's central directory is gone
    with pytest.raises(Exception) as torch_info:
        torch.load(cut, weights_only=True)
    torch_words = set(re.findall(r"[\w-]+", str(torch_info.value)))
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(cut)
    _assert_one_line(info)
    cause = re.fullmatch(r".*truncated or corrupted \((.+)\)", str(info.value)).group(1)
    assert set(re.findall(r"[\w-]+", cause)) <= torch_words  # every word quoted whole


def test_reference_checkpoints_are_refused_with_a_hint(reference_fixtures: Path) -> None:
    for name in ("rccm_model_best.pth.tar", "ccm_model_best.pth.tar"):
        _expect_error(reference_fixtures / name, "refused for safety.*import-reference")


def _mutated(edit) -> dict:
    data = copy.deepcopy(checkpoint_to_dict(**_fields()))
    edit(data)
    return data


def _delete(*keys):
    def edit(data):
        node = data
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]
    return edit


def _set(value, *keys):
    def edit(data):
        node = data
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return edit


def _misfit_k1(data: dict) -> None:
    """K1 with 5 rows and matching weights: consistent on its own, wrong for the quadrotor."""
    k1 = data["controller"]["k1"]
    k1["spec"]["out_rows"] = 5
    k1["state_dict"]["layers.2.weight"] = torch.zeros(5 * 45, 16, dtype=torch.float64)
    k1["state_dict"]["layers.2.bias"] = torch.zeros(5 * 45, dtype=torch.float64)


_W0 = ("metric", "state_dict", "layers.0.weight")
BAD_DICTS = {
    "unknown version": (_set(2, "version"), "unsupported checkpoint version 2"),
    "no version": (_delete("version"), "unsupported checkpoint version None"),
    "wrong format": (_set("something-else", "format"), "not an rccm-verify checkpoint"),
    "unknown top key": (_set(1, "surprise"), "unknown key 'surprise'"),
    "missing system": (_delete("system"), "missing key 'system'"),
    "missing metric state": (_delete("metric", "state_dict"), "missing key 'metric.state_dict'"),
    "missing k2": (_delete("controller", "k2"), "missing key 'controller.k2'"),
    "missing mu": (_delete("scalars", "mu"), "missing key 'scalars.mu'"),
    "missing seed": (_delete("seed"), "missing key 'seed'"),
    "missing history": (_delete("metrics_history"), "missing key 'metrics_history'"),
    "seed type": (_set("7", "seed"), "'seed' must be int"),
    "robust type": (_set(1, "robust"), "'robust' must be bool"),
    "negative lam": (_set(-0.5, "scalars", "lam"), "lam must be positive"),
    "m_low > m_up": (_set(20.0, "scalars", "m_low"), "m_low = 20.0 exceeds m_up"),
    "shape mismatch": (_set(torch.zeros(16, 11, dtype=torch.float64), *_W0),
                       r"metric.state_dict.layers.0.weight: shape \(16, 11\) does not match .*\(16, 12\)"),
    "NaN weight": (lambda d: d["controller"]["k1"]["state_dict"]["layers.1.bias"].__setitem__(3, float("nan")),
                   "controller.k1.state_dict.layers.1.bias: contains NaN or inf"),
    "inf weight": (lambda d: d["metric"]["state_dict"]["layers.2.weight"].__setitem__((0, 0), float("inf")),
                   "metric.state_dict.layers.2.weight: contains NaN or inf"),
    "missing weight": (_delete("controller", "k2", "state_dict", "layers.2.bias"),
                       "controller.k2.state_dict.layers.2.bias: missing"),
    "unexpected weight": (_set(torch.zeros(3), "controller", "k2", "state_dict", "layers.9.weight"),
                          "unexpected key 'layers.9.weight'"),
    "integer weight": (_set(torch.zeros(16, 12, dtype=torch.int64), *_W0), "floating-point tensor"),
    "bad spec": (_set([16, 0], "metric", "spec", "hidden"), "invalid network spec: .*hidden"),
    "spec unknown key": (_set(3, "controller", "k1", "spec", "width"), "'.*k1.spec.width'"),
    "spec misfit": (_misfit_k1, "networks do not fit the system: .*m = 4 rows"),
    "unknown system": (_set("bicycle", "system", "name"), "cannot build system 'bicycle'"),
    "bad system params": (_set("weird", "system", "params", "tangent_scale"), "cannot build system"),
    "metric q": (_set(8, "metric", "q"), "disagree with the system"),
    "bad domain": (_set({"low": [0.0] * 6, "high": [-1.0] * 6}, "domain", "w"), "invalid domain: .*w"),
    "history rows": (_set([1, 2], "metrics_history"), "metrics_history must be a list of tables"),
    "config type": (_set([1], "config"), "'config' must be Mapping"),
    "extra type": (_set(3, "extra"), "'extra' must be a table"),
}


@pytest.mark.parametrize("case", sorted(BAD_DICTS))
def test_bad_checkpoint_contents(tmp_path: Path, case: str) -> None:
    edit, needle = BAD_DICTS[case]
    path = _write(tmp_path, _mutated(edit))
    _expect_error(path, needle)


def test_format_constants_and_in_memory_loading() -> None:
    data = checkpoint_to_dict(**_fields())
    assert data["format"] == FORMAT == "rccm-verify-checkpoint" and data["version"] == VERSION == 1
    ck = checkpoint_from_dict(data)
    assert ck.sha256 is None and ck.path is None
    pts = _points(4)
    assert torch.equal(ck.metric(pts.x), _fields()["metric"](pts.x))

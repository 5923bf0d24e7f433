"""`python -m synthesis train` for every registered system: a one-epoch run from a config that
names only the system, its parameters (where it has no defaults), its nets and, where its domain
type has no `default()`, a [domain] table, writes a checkpoint that loads with the system's
domain and that `certify run` certifies (any verdict: the point is that every stage runs or says
it does not apply, never a crash). A new plant is covered by adding it to the registry and to
tests/certify/system_examples.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from certify.cli.main import main as certify_main
from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.base import make_system, registered_systems
from rccm_verify.systems.domain import domain_type
from synthesis.cli import main as train_main
from tests.certify.system_examples import EXAMPLES, generic_specs


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value) if not isinstance(value, str) else f'"{value}"'


def _config(name: str) -> str:
    example = EXAMPLES[name]
    system = make_system(name, example.params or {})
    specs = (example.specs or generic_specs)(8, system)
    lines = ["seed = 0", "[system]", f'name = "{name}"', "[system.params]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in (example.params or {}).items()]
    lines += ["[model]", f"width = {specs.k1.out_cols}"]
    for net, spec in (("metric", specs.metric), ("k1", specs.k1), ("k2", specs.k2)):
        lines += [f"[model.{net}]", f"in_indices = {_toml_value(list(spec.in_indices))}",
                  "hidden = [8]"]
    lines += ["[data]", "n_train = 256", "n_val = 128", "batch_size = 128",
              "val_batch_size = 128", "[optim]", "epochs = 1", "[runtime]", 'device = "cpu"',
              "threads = 1"]
    if name == "quadrotor":
        lines += ["[loss]", "c1_box_weight = 0.0", "[mine]", "pool = 0"]
    if not callable(getattr(domain_type(name), "default", None)):
        for box, value in example.domain().to_dict().items():
            lines += [f"[domain.{box}]", f"low = {_toml_value(value['low'])}",
                      f"high = {_toml_value(value['high'])}"]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name", registered_systems())
def test_train_then_certify(name: str, tmp_path: Path) -> None:
    if name not in EXAMPLES:
        pytest.fail(f"system {name!r} has no example in tests/certify/system_examples.py")
    config = tmp_path / f"{name}.toml"
    config.write_text(_config(name), encoding="utf-8")
    assert train_main(["train", "--config", str(config), "--out", str(tmp_path / "run")]) == 0
    ckpt = load_checkpoint(tmp_path / "run" / "run.pt")
    assert ckpt.system.name == name and isinstance(ckpt.domain, domain_type(name))
    rc = certify_main(["run", str(tmp_path / "run" / "run.pt"), "--out", str(tmp_path / "cert"),
                       "--points", "300", "--vertex-states", "5", "--no-sdp", "--no-grid",
                       "--no-tube", "--falsify-starts", "2", "--falsify-corners", "2",
                       "--falsify-steps", "2", "--no-progress"])
    assert rc in (1, 3), rc  # a one-epoch net: VIOLATED or INCOMPLETE, never bad input
    assert (tmp_path / "cert" / "certificate.html").is_file()

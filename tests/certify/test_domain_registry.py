"""Checkpoints store their domain with its kind and restore it through the registry; a domain,
system or kind the registry does not know, or another plant's domain file, is one `error:` line
and exit 2 from `certify run`."""

from __future__ import annotations

import pytest
import torch

from certify.cli.main import main
from studies.quadrotor_spiral.reference_import import import_reference, reference_domain
from rccm_verify.io.checkpoint import checkpoint_from_dict, load_checkpoint
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.errors import CheckpointError
from tests.certify.small_checkpoint import small_checkpoint


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory):
    return small_checkpoint(tmp_path_factory.mktemp("ckpt") / "small.pt")


def _raw(path) -> dict:
    return torch.load(path, weights_only=True, map_location="cpu")


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_new_checkpoints_store_the_kind_and_load_the_same_domain(ckpt_path) -> None:
    data = _raw(ckpt_path)
    assert data["domain"] == {"kind": "quadrotor", **default_domain().to_dict()}
    assert load_checkpoint(ckpt_path).domain == default_domain()


def test_a_domain_without_kind_reads_as_the_systems_type(ckpt_path) -> None:
    data = _raw(ckpt_path)
    data["domain"].pop("kind")
    assert checkpoint_from_dict(data).domain == default_domain()


def test_imported_reference_checkpoints_load_with_and_without_kind(reference_fixtures,
                                                                   tmp_path) -> None:
    out = tmp_path / "ref.pt"
    import_reference(reference_fixtures / "rccm_model_best.pth.tar", out, kind="rccm")
    data = _raw(out)
    assert data["domain"]["kind"] == "quadrotor"
    assert load_checkpoint(out).domain == reference_domain()
    data["domain"].pop("kind")  # as imported before domains carried a kind
    assert checkpoint_from_dict(data).domain == reference_domain()


@pytest.mark.parametrize(("edit", "needle"), [
    (lambda d: d["domain"].update(kind="disc"),
     r"unknown domain kind 'disc' \(registered: box, pvtol, quadrotor\)"),
    (lambda d: d["domain"].update(kind="box"),
     "a 'box' domain does not fit system 'quadrotor'"),
    (lambda d: d["system"].update(name="glider"),
     r"unknown system 'glider' \(known: linear, pvtol, quadrotor\)"),
])
def test_bad_checkpoint_domain_or_system_is_one_line(ckpt_path, tmp_path, capsys, edit,
                                                     needle) -> None:
    data = _raw(ckpt_path)
    edit(data)
    with pytest.raises(CheckpointError, match=needle):
        checkpoint_from_dict(data)
    bad = tmp_path / "bad.pt"
    torch.save(data, bad)
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bad.pt" in _one_line_error(capsys)


def _domain_file(path, kind: str | None, **boxes) -> str:
    data = {**default_domain().to_dict(), **boxes}
    head = "" if kind is None else f'kind = "{kind}"\n'
    path.write_text(head + "".join(f"[{name}]\nlow = {b['low']}\nhigh = {b['high']}\n"
                                   for name, b in data.items()), encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("kind", [None, "quadrotor"])
def test_domain_file_with_or_without_kind_is_read_as_the_checkpoints_type(
        ckpt_path, tmp_path, capsys, kind) -> None:
    """The file is parsed as a quadrotor domain (its empty box is found), kind or not."""
    empty = {"low": [0.5, -0.5, -0.5], "high": [-0.5, 0.5, 0.5]}
    path = _domain_file(tmp_path / "dom.toml", kind, err_vel=empty)
    assert main(["run", str(ckpt_path), "--domain", path, "--out", str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert "empty box" in err and "err_vel" in err and "--domain" in err


def test_domain_file_of_another_plant_is_refused_naming_both(ckpt_path, tmp_path,
                                                             capsys) -> None:
    path = tmp_path / "box.toml"
    path.write_text('kind = "box"\n[x_star]\nlow = [-1.0]\nhigh = [1.0]\n', encoding="utf-8")
    assert main(["run", str(ckpt_path), "--domain", str(path), "--out",
                 str(tmp_path / "o")]) == 2
    err = _one_line_error(capsys)
    assert "'box' domain" in err and "'quadrotor'" in err and "box.toml" in err
    assert not (tmp_path / "o").exists()


def test_domain_file_of_unknown_kind_lists_the_registered_kinds(ckpt_path, tmp_path,
                                                                capsys) -> None:
    path = _domain_file(tmp_path / "dom.toml", "disc")
    assert main(["run", str(ckpt_path), "--domain", path, "--out", str(tmp_path / "o")]) == 2
    assert "unknown domain kind 'disc' (registered: box, pvtol, quadrotor)" in _one_line_error(capsys)

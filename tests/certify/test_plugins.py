"""Plug-ins through entry points (`certify.plugins`): the registered importers, case study and
extra verb, `certify import FORMAT` against `certify import-reference`, and what happens without
a plug-in (an unknown format is one line listing the registered ones; a plant without a case
study has its simulation "not applicable")."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from certify.cli.main import main
from certify.pipeline import certify_checkpoint
from certify.plugins import case_study_for, commands, importer_formats
from certify.run_config import CertifyConfig
from rccm_verify.io.checkpoint import load_checkpoint
from tests.certify.test_every_system import SMALL, example_checkpoint


def test_the_shipped_plugins_are_registered():
    assert {"cdc2026-rccm", "cdc2026-ccm"} <= set(importer_formats())
    assert case_study_for("quadrotor") is not None
    assert case_study_for("linear") is None
    assert "simulate" in commands()


def test_simulate_is_a_verb_of_certify(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--help"])
    assert exc.value.code == 0
    assert "--ccm" in capsys.readouterr().out


def test_unknown_format_is_one_line_listing_the_registered(tmp_path, capsys):
    rc = main(["import", "no-such-format", str(tmp_path / "f.pt"), "--out", str(tmp_path / "o.pt")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err
    assert "unknown import format 'no-such-format'" in err and "cdc2026-rccm" in err


def test_import_matches_import_reference(reference_fixtures, tmp_path, capsys):
    source = reference_fixtures / "rccm_model_best.pth.tar"
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    assert main(["import", "cdc2026-rccm", str(source), "--out", str(a)]) == 0
    assert main(["import-reference", str(source), "--out", str(b)]) == 0
    ca, cb = load_checkpoint(a), load_checkpoint(b)
    x = ca.domain.sample(64, torch.Generator().manual_seed(0), torch.float64)
    assert torch.equal(ca.metric(x.x), cb.metric(x.x))
    assert torch.equal(ca.controller(x.x, x.x_star, x.u_star), cb.controller(x.x, x.x_star, x.u_star))
    assert ca.robust and cb.robust


def test_an_output_the_format_does_not_have_is_refused(reference_fixtures, tmp_path, capsys):
    source = reference_fixtures / "rccm_model_best.pth.tar"
    out = tmp_path / "a.pt"
    rc = main(["import", "cdc2026-rccm", str(source), "--out", str(out), "--output", "position"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--output 'position'" in err and "\n" not in err
    assert not out.exists()


def test_a_plant_without_case_study_has_no_simulation(tmp_path: Path):
    _, ckpt = example_checkpoint("linear", tmp_path)
    res = certify_checkpoint(ckpt, CertifyConfig(**{**SMALL, "simulate": True, "grid": False}))
    assert "rccm_verify.case_studies" in res.not_applicable["simulation"]
    assert res.simulation is None

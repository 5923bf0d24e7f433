"""`python -m certify run` as a user meets it: where the report goes (never over a certificate
without --force, checked before any computation), flags named in errors, the new flags reaching
CertifyConfig, and --help / --version."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import re
from pathlib import Path

import pytest

import certify.pipeline
from certify.cli.main import main
from certify.cli.run import DEFAULT_OUT_ROOT, default_out
from certify.run_config import CertifyConfig, field_problem
from rccm_verify.errors import ConfigError, UserError
from tests.certify.small_checkpoint import small_checkpoint


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory):
    return small_checkpoint(tmp_path_factory.mktemp("cli_run") / "small.pt")


class _Stop(UserError):
    """Raised by the stand-in pipeline: the command got as far as the computation."""


@pytest.fixture
def pipeline(monkeypatch):
    """Replace the computation by a recorder that stops the command with exit 2."""
    calls: list[CertifyConfig] = []

    def stand_in(ckpt, config, domain=None, ccm_path=None, executor=None, frontier_dir=None,
                 resume=False):
        calls.append(config)
        raise _Stop("stand-in pipeline reached")

    monkeypatch.setattr(certify.pipeline, "certify_checkpoint", stand_in)
    return calls


def _error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_out_holding_a_certificate_is_not_overwritten_without_force(tmp_path, capsys, ckpt_path,
                                                                    pipeline):
    out = tmp_path / "shipped"
    out.mkdir()
    (out / "certificate.json").write_text('{"verdict": "CERTIFIED_ON_SAMPLES"}')
    assert main(["run", str(ckpt_path), "--out", str(out)]) == 2
    err = _error(capsys)
    assert "--out" in err and "--force" in err and "certificate.json" in err
    assert pipeline == []  # refused before any computation
    assert json.loads((out / "certificate.json").read_text()) == {"verdict": "CERTIFIED_ON_SAMPLES"}
    assert main(["run", str(ckpt_path), "--out", str(out), "--force"]) == 2
    assert "stand-in pipeline reached" in _error(capsys) and len(pipeline) == 1


@pytest.mark.parametrize("case", ["parent_is_a_file", "out_is_a_file"])
def test_unwritable_out_fails_before_the_computation(tmp_path, capsys, ckpt_path, pipeline, case):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = blocker / "report" if case == "parent_is_a_file" else blocker
    assert main(["run", str(ckpt_path), "--out", str(out)]) == 2
    err = _error(capsys)
    assert err.startswith(f"error: --out {out}: cannot create or write") and pipeline == []
    assert blocker.read_text() == "not a folder"


def test_default_out_is_a_fresh_folder_outside_the_shipped_reports(tmp_path, capsys, ckpt_path,
                                                                  pipeline, monkeypatch):
    when = datetime.datetime(2026, 1, 2, 3, 4, 5, tzinfo=datetime.timezone.utc)
    assert default_out("checkpoints/quadrotor_rccm.pt", when) == \
        DEFAULT_OUT_ROOT / "quadrotor_rccm-20260102T030405Z"
    assert DEFAULT_OUT_ROOT.parts[0] != "reports"
    monkeypatch.chdir(tmp_path)
    seen: list[list[Path]] = []

    def stand_in(*args, **kwargs):  # the folder exists (and was probed) when computing starts
        seen.append(sorted((tmp_path / DEFAULT_OUT_ROOT).iterdir()))
        raise _Stop("stand-in pipeline reached")

    monkeypatch.setattr(certify.pipeline, "certify_checkpoint", stand_in)
    assert main(["run", str(ckpt_path)]) == 2
    (made,) = seen[0]
    assert re.fullmatch(r"small-\d{8}T\d{6}Z", made.name)
    assert not made.exists()  # a run that fails leaves no empty folder behind
    assert not (tmp_path / "reports").exists()


@pytest.mark.parametrize("argv, message", [
    (["--grid-time", "-1"], "--grid-time: expected a positive number of seconds, got -1"),
    (["--metric-grid-time", "0"], "--metric-grid-time: expected a positive number of seconds, "
                                  "got 0"),
    (["--max-scenario-eps", "1.5"], "--max-scenario-eps: expected a number in (0, 1), got 1.5"),
    (["--points", "0"], "--points: expected a positive integer, got 0"),
    (["--vertex-states", "-3"], "--vertex-states: expected a non-negative integer, got -3"),
    (["--worst-case-stall", "-1"], "--worst-case-stall: expected a non-negative integer, "
                                   "got -1"),
])
def test_errors_name_the_flag_not_the_config_field(tmp_path, capsys, ckpt_path, pipeline, argv,
                                                   message):
    assert main(["run", str(ckpt_path), "--out", str(tmp_path / "o"), *argv]) == 2
    assert _error(capsys) == f"error: {message}"
    assert pipeline == [] and not (tmp_path / "o").exists()


def test_config_file_errors_name_the_file_and_its_key(tmp_path, capsys, ckpt_path, pipeline):
    cfg = tmp_path / "settings.toml"
    cfg.write_text("grid_time_s = -1\npoints = 0\n")
    assert main(["run", str(ckpt_path), "--config", str(cfg), "--points", "5",
                 "--out", str(tmp_path / "o")]) == 2
    assert _error(capsys) == \
        f"error: {cfg}: grid_time_s: expected a positive number of seconds, got -1"
    # a flag replaces the file's value, so the file's bad points = 0 is not reported
    assert main(["run", str(ckpt_path), "--config", str(cfg), "--points", "5", "--grid-time", "7",
                 "--out", str(tmp_path / "o")]) == 2
    assert "stand-in pipeline reached" in _error(capsys)
    assert (pipeline[0].points, pipeline[0].grid_time_s) == (5, 7.0)


def test_metric_grid_time_and_max_scenario_eps_reach_the_config(tmp_path, capsys, ckpt_path,
                                                                pipeline):
    assert main(["run", str(ckpt_path), "--out", str(tmp_path / "a"), "--grid-time", "7"]) == 2
    assert main(["run", str(ckpt_path), "--out", str(tmp_path / "b"), "--metric-grid-time", "12",
                 "--max-scenario-eps", "0.01"]) == 2
    only_c1, both = pipeline
    assert only_c1.grid_time_s == 7.0
    assert only_c1.metric_grid_time_s == CertifyConfig().metric_grid_time_s  # untouched by it
    assert (both.metric_grid_time_s, both.max_scenario_eps) == (12.0, 0.01)


def test_max_scenario_eps_is_validated_like_the_other_fields():
    assert CertifyConfig().max_scenario_eps == 1e-3
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises(ConfigError, match="max_scenario_eps: expected a number in"):
            CertifyConfig(max_scenario_eps=bad)
    assert field_problem("max_scenario_eps", 0.5) is None
    assert field_problem("grid_time_s", float("inf")) == \
        "expected a positive number of seconds, got inf"


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 0
    return capsys.readouterr().out


def test_run_help_shows_defaults_and_exit_codes(capsys):
    text = " ".join(_help(["run", "--help"], capsys).split())
    d = CertifyConfig()
    for default in (d.points, d.seed, d.vertex_states, f"{d.grid_time_s:g}",
                    f"{d.metric_grid_time_s:g}", f"{d.max_scenario_eps:g}"):
        assert f"(default {default})" in text
    for code in ("0 CERTIFIED (worst case over every cell) or CERTIFIED_ON_SAMPLES",
                 "1 VIOLATED", "2 bad input", "3 INCOMPLETE", "4 internal error",
                 "130 interrupted"):
        assert code in text
    assert "python -m certify run CKPT" not in text  # the module's developer docstring
    top = " ".join(_help(["--help"], capsys).split())
    assert "3 INCOMPLETE" in top and "dispatches" not in top


def test_version_flag_prints_the_package_version(capsys):
    out = _help(["--version"], capsys)
    assert out.strip() == f"python -m certify {importlib.metadata.version('rccm-verify')}"


@pytest.mark.parametrize("case, message", [
    ("no_out", "--resume needs --out"),
    ("no_worst_case", "nothing to resume"),  # the branch and bound's file, its stage off
    ("no_frontier", "nothing to resume"),
    ("truncated", "unreadable"),
    ("not_a_frontier", "missing"),
    ("grid_truncated", "unreadable"),
    ("grid_foreign", "not a frontier of this kind"),
])
def test_resume_refuses_before_any_computation(tmp_path, capsys, ckpt_path, pipeline, case,
                                               message):
    """`--resume` reads its frontier first: a missing or damaged one is one line, exit 2, and
    the certificate in the folder is left as it was."""
    import numpy as np

    from certify.cli.run import FRONTIER_NAME
    from certify.frontier_file import FRONTIER_FILES, write_arrays

    out = tmp_path / "stopped"
    out.mkdir()
    (out / "certificate.json").write_text('{"verdict": "CERTIFIED_ON_SAMPLES"}')
    frontier = out / FRONTIER_NAME
    grid = out / FRONTIER_FILES["c1_grid"]
    if case in ("truncated", "grid_truncated"):
        (grid if case.startswith("grid") else frontier).write_bytes(
            b"PK\x03\x04 not a whole archive")
    elif case == "not_a_frontier":
        with open(frontier, "wb") as fh:
            np.savez(fh, lo=np.zeros((1, 2)))
    elif case == "no_worst_case":
        frontier.write_bytes(b"a branch and bound file that this run does not read")
    elif case == "grid_foreign":  # a valid branch-and-bound frontier under the gridding's name
        write_arrays(grid, {"format": "rccm-verify worst-case frontier 1"},
                     {"lo": np.zeros((1, 2))})
    argv = ["run", str(ckpt_path), "--resume"]
    argv += [] if case == "no_out" else ["--out", str(out)]
    argv += ["--no-worst-case", "--no-grid"] if case == "no_worst_case" else []
    assert main(argv) == 2
    assert message in _error(capsys) and pipeline == []
    assert json.loads((out / "certificate.json").read_text()) == {"verdict": "CERTIFIED_ON_SAMPLES"}

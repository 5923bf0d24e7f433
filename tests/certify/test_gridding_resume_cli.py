"""`certify run --resume` on the gridding: a C1 and metric-bound gridding cut short by their
wall-time caps leave their frontier files in `--out`, and `--resume` goes on from them to the
gridding blocks of a run never stopped (every number but the timings equal), removing the files.
Small settings on the small quadrotor example checkpoint (the plant with a gridding chart)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from certify.cli.main import main as certify_main
from certify.frontier_file import FRONTIER_FILES
from tests.certify.test_every_system import example_checkpoint

SETTINGS = """points = 300
vertex_states = 5
lambda_design_points = 300
lambda_design_vertex_states = 5
sdp = false
metric_correction = false
falsify = false
tube = false
grid_cells = 3000
metric_grid_cells = 3000
"""
TIMING = ("seconds", "cells_per_second", "stopped", "stopped_by")


def _grids(cert: dict) -> dict:
    return {key: {k: v for k, v in (cert[key] or {}).items() if k not in TIMING}
            for key in ("c1_grid", "metric_grid")}


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("grid_resume")
    path, _ = example_checkpoint("quadrotor", root)
    cfg = root / "small.toml"
    cfg.write_text(SETTINGS)
    return path, cfg


def test_a_gridding_stopped_by_its_caps_resumes_to_the_unstopped_blocks(setup, tmp_path):
    path, cfg = setup
    full_out, out = tmp_path / "full", tmp_path / "stopped"
    base = ["run", str(path), "--config", str(cfg), "--no-progress", "--workers", "1"]
    certify_main([*base, "--out", str(full_out)])
    full = json.loads((full_out / "certificate.json").read_text())
    assert full["c1_grid"]["stopped_by"] != "time"

    caps = ["--grid-time", "1e-9", "--metric-grid-time", "1e-9"]
    certify_main([*base, "--out", str(out), *caps])
    stopped = json.loads((out / "certificate.json").read_text())
    assert stopped["c1_grid"]["stopped_by"] == "time"
    kept = [name for name in ("c1_grid", "metric_grid") if (out / FRONTIER_FILES[name]).is_file()]
    assert "c1_grid" in kept
    assert all(stopped[name]["stopped_by"] == "time" for name in kept)

    certify_main([*base, "--out", str(out), "--resume"])
    resumed = json.loads((out / "certificate.json").read_text())
    assert not any((out / FRONTIER_FILES[name]).exists() for name in ("c1_grid", "metric_grid"))
    assert _grids(resumed) == _grids(full)
    assert resumed["verdict"] == full["verdict"]

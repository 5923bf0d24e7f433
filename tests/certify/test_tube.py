"""Tests of the tube (beta, bound curve, asymptote, domain predicate, disturbance bound) and of
the `tube` command end to end on a small saved checkpoint."""

from __future__ import annotations

import argparse
import importlib
import itertools
import json
import math

import numpy as np
import pytest
import torch

from certify.cli import tube as cli_tube
from certify.tube.geodesic import geodesic_energy
from certify.tube.bound import (
    beta_offset, bound_curve, disturbance_bound, domain_predicate, tube_bound,
)
from rccm_verify.io.checkpoint import load_checkpoint, save_checkpoint
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.errors import CheckpointError, InputError
from rccm_verify.networks import Controller, DualMetric, default_quadrotor_specs
from rccm_verify.lie.so3 import from_euler
from rccm_verify.systems.base import make_system

SCALARS = {"alpha": 1.25, "mu": 1.2, "lam": 0.5, "m_low": 0.1, "m_up": 10.0}
TOL_ROUND = 1e-12  # float64 evaluation of the same closed forms by another route


# ---------------------------------------------------------------- formulas
def test_beta_and_bound_special_cases():
    alpha, lam, energy = 1.3, 0.7, 2.5
    beta = beta_offset(alpha, lam, energy)
    assert beta == pytest.approx(2 * 1.3 * 0.7 * 2.5, rel=TOL_ROUND)
    t = np.linspace(0.0, 20.0, 50)
    # no disturbance: the bound is the pure exponential sqrt(beta) e^(-lambda t)
    assert np.abs(bound_curve(t, alpha, lam, beta, 0.0) - math.sqrt(beta) * np.exp(-lam * t)).max() < TOL_ROUND
    # zero energy (x0 = x0*): the bound is the constant radius alpha * wbar
    assert np.abs(bound_curve(t, alpha, lam, 0.0, 0.4) - alpha * 0.4).max() < TOL_ROUND
    curve = bound_curve(t, alpha, lam, beta, 0.4)
    assert curve[0] == pytest.approx(math.hypot(alpha * 0.4, math.sqrt(beta)), rel=TOL_ROUND)
    assert (np.diff(curve) < 0).all() and curve[-1] > alpha * 0.4
    assert curve[-1] == pytest.approx(alpha * 0.4, rel=1e-6)  # e^(-2 * 0.7 * 20) ~ 7e-13


def test_tube_bound_record():
    tube = tube_bound(1.1, 0.5, 3.0, 0.2, points=11)
    assert tube.t[-1] == pytest.approx(10.0) and tube.t.shape == (11,)  # default t_final 5/lambda
    assert tube.beta == pytest.approx(2 * 1.1 * 0.5 * 3.0)
    assert tube.radius_inf == pytest.approx(1.1 * 0.2)
    data = json.loads(json.dumps(tube.to_dict()))
    assert data["bound"] == pytest.approx(bound_curve(tube.t, 1.1, 0.5, tube.beta, 0.2).tolist())


@pytest.mark.parametrize("call", [
    lambda: beta_offset(0.0, 0.5, 1.0),
    lambda: beta_offset(1.0, -0.5, 1.0),
    lambda: beta_offset(1.0, 0.5, float("nan")),
    lambda: beta_offset(1.0, 0.5, -1.0),
    lambda: bound_curve([-1.0], 1.0, 0.5, 1.0, 0.1),
    lambda: bound_curve([0.0], 1.0, 0.5, 1.0, -0.1),
    lambda: tube_bound(1.0, 0.5, 1.0, 0.1, points=1),
    lambda: tube_bound(1.0, 0.5, 1.0, 0.1, t_final=0.0),
])
def test_bad_tube_input(call):
    with pytest.raises(InputError):
        call()


def test_disturbance_bound_is_the_largest_vertex_norm():
    domain = default_domain()
    vertices = itertools.product(*zip(domain.w.low, domain.w.high))
    brute = max(math.sqrt(sum(v * v for v in vertex)) for vertex in vertices)
    assert disturbance_bound(domain) == pytest.approx(brute, rel=TOL_ROUND)


def test_domain_predicate_accepts_small_errors_and_rejects_large_ones():
    domain = default_domain()
    x_star = np.r_[1.0, -2.0, 0.5, 0.3, 0.0, -0.2, from_euler(torch.tensor([0.2, -0.1, 1.0])).reshape(-1).numpy()]
    near = x_star.copy()
    near[0] += 0.5
    far = x_star.copy()
    far[1] += 1.5  # err_pos box is +-1
    tilted = x_star.copy()
    tilted[6:] = (x_star[6:].reshape(3, 3) @ from_euler(torch.tensor([0.5, 0.0, 0.0])).numpy()).reshape(-1)
    inside = domain_predicate(domain, x_star)(np.stack([x_star, near, far, tilted]))
    assert inside.tolist() == [True, True, False, False]


# ---------------------------------------------------------------- the command
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(3)
    system = make_system("quadrotor", {})
    specs = default_quadrotor_specs((16, 16))
    metric = DualMetric(specs.metric, system.q, SCALARS["m_up"]).double()
    controller = Controller(specs.k1, specs.k2, system).double()
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    save_checkpoint(path, system=system, metric=metric, controller=controller,
                    scalars=dict(SCALARS), domain=default_domain(), config={}, seed=1, robust=True)
    return path


X0STAR = np.r_[0.0, 0.0, 1.0, 0.5, 0.0, 0.0, np.eye(3).reshape(-1)]


def _x0() -> np.ndarray:
    R = from_euler(torch.tensor([0.2, -0.1, 0.25])).reshape(-1).numpy()
    return np.r_[0.4, -0.3, 1.2, 0.7, 0.1, -0.2, R]


def _csv(x: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in x)


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    cli_tube.add_arguments(parser)
    return cli_tube.main(parser.parse_args(argv))


def test_tube_command_writes_consistent_json(checkpoint, tmp_path):
    out = tmp_path / "tube.json"
    np.save(tmp_path / "x0.npy", _x0())
    rc = _run([str(checkpoint), "--x0", str(tmp_path / "x0.npy"), "--x0star", _csv(X0STAR),
               "--wbar", "0.3", "--json", str(out), "--t-points", "21"])
    assert rc == 0
    data = json.loads(out.read_text())
    for key in ("energy", "energy_fine", "energy_straight", "beta", "alpha", "lambda", "status",
                "seconds"):
        assert key in data
    assert data["alpha"] == SCALARS["alpha"] and data["lambda"] == SCALARS["lam"]
    bound = max(data["energy"], data["energy_fine"])
    assert data["beta"] == pytest.approx(2 * SCALARS["alpha"] * SCALARS["lam"] * bound, rel=TOL_ROUND)
    assert data["energy_fine"] <= data["energy_straight"]
    assert data["in_domain"] is True and data["status"] == "converged"
    assert data["tube"]["radius_inf"] == pytest.approx(SCALARS["alpha"] * 0.3)
    assert len(data["tube"]["bound"]) == 21
    # the command computes what the library computes for the same inputs
    direct = geodesic_energy(load_checkpoint(checkpoint), _x0(), X0STAR)[0]
    assert data["energy_fine"] == pytest.approx(direct.energy_fine, rel=1e-10)


def test_tube_command_refuses_a_hand_made_certificate(checkpoint, tmp_path, capsys):
    """A certificate not written by `certify run` (no schema 2, no digests) is refused with one
    line and exit 1; tests with real certificates are in test_cli_certificate.py."""
    ckpt = load_checkpoint(checkpoint)
    cert = {"checkpoint_sha256": ckpt.sha256,
            "gain": {"alpha_star": 0.9, "lambda": 0.7, "scale_c": 2.0,
                     "metric_correction": {"N": (0.05 * np.eye(9)).tolist(), "verified": True}}}
    (tmp_path / "certificate.json").write_text(json.dumps(cert))
    np.savez(tmp_path / "certificate_data.npz", ccm_max_eig=np.zeros(3))
    rc = _run([str(checkpoint), "--x0", _csv(_x0()), "--x0star", _csv(X0STAR),
               "--certificate", str(tmp_path / "certificate.json")])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err.startswith("error: ") and "schema_version" in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("x0, message", [
    (",".join(["0"] * 14), "15 numbers"),
    ("1,2,x", "comma-separated"),
    (_csv(np.r_[np.zeros(6), 2 * np.eye(3).reshape(-1)]), "not a rotation"),
    (_csv(np.r_[np.nan, np.zeros(5), np.eye(3).reshape(-1)]), "NaN"),
    ("missing.npy", "cannot read"),
])
def test_tube_command_rejects_bad_states(checkpoint, x0, message):
    with pytest.raises(InputError, match=message):
        _run([str(checkpoint), "--x0", x0, "--x0star", _csv(X0STAR)])


def test_tube_command_exit_code_2_with_one_line(checkpoint, tmp_path, capsys):
    """Through the real dispatcher (`certify.cli.main`), once every command module exists."""
    for name in ("run", "points", "tube", "simulate", "import_reference"):
        try:
            importlib.import_module(f"certify.cli.{name}")
        except ImportError:
            pytest.skip(f"certify.cli.{name} not there yet; the dispatcher cannot be built")
    from certify.cli.main import main

    rc = main(["tube", str(checkpoint), "--x0", "1,2,3", "--x0star", _csv(X0STAR)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1
    assert main(["tube", str(tmp_path / "missing.pt"), "--x0", _csv(_x0()),
                 "--x0star", _csv(X0STAR)]) == 2
    with pytest.raises(CheckpointError):
        _run([str(tmp_path / "missing.pt"), "--x0", _csv(_x0()), "--x0star", _csv(X0STAR)])

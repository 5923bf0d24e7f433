"""The constant-metric study on the pvtol: the common floor SDP against the one-state floor,
duplicated and added states, the hover floor, an independent finite-difference check of the
returned LMIs and of the infeasibility certificate, the grid's affinity claim and the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from certify.gain.floor import FLOOR_RTOL, equilibrium_data, gain_floor
from certify.gain.sdp_floor import solve_common_floor, solve_floor
from rccm_verify.systems.pvtol.domain import PVTOLDomain
from rccm_verify.systems.pvtol.dynamics import PVTOL
from studies.pvtol_constant_metric.__main__ import main
from studies.pvtol_constant_metric.study import (StudyConfig, floor_data, grid_chart, scaled_box,
                                                 solve_scale)

# One state: Clarabel stops at a relative duality gap of ~1e-8, so two solves of the same
# one-state problem agree to well under 1e-6 relative.
SOLVER_RTOL = 1e-6
# A grid with W's condition number bounded by 1e4: W's small eigenvalues are 1e-4 of its large
# ones, and Clarabel's ~1e-8 feasibility then moves alpha by up to ~6e-6 relative between solves
# of the same optimum (measured: repeated rows at r = 0.2; tighter solver tolerances only end
# "inaccurate" at the same spread). A change of the feasible set that matters here moves alpha
# by 1e-3 or more (r = 0.01 -> 0.2: 7 %).
GRID_RTOL = 1e-5
# Central differences with step 1e-5 on these trigonometric fields: truncation ~h^2 |f'''| ~ 1e-9
# and rounding ~eps |f| / h ~ 1e-10, times |W| < 3; with the solver's 1e-8 feasibility, LMIs
# met by the solver hold for the finite-difference Jacobians to within 1e-6 of their scale.
FD_TOL = 1e-6
KAPPA = 1e4  # the study's default bound on W's condition number
G, MASS, J, ARM = 9.81, 0.486, 0.00383, 0.25


@pytest.fixture(scope="module")
def plant() -> tuple[PVTOL, PVTOLDomain]:
    return PVTOL(), PVTOLDomain.default()


def _data(plant, r: float, phi_points: int):
    system, domain = plant
    return floor_data(system, grid_chart(scaled_box(domain, system, r), phi_points), domain.w)


def _chart_field(theta: np.ndarray, w: float) -> np.ndarray:
    """The peer's chart ODE at `u = 0` in our order `(p_x, p_z, v_x, v_z, phi, phi_dot)`,
    written from the equations of motion (`pdot = R v`, `vdot = -hat(omega) v - g R^T e_z +
    w R^T e_x`), independent of the plant's code."""
    _, _, vx, vz, phi, om = theta
    c, s = math.cos(phi), math.sin(phi)
    return np.array([c * vx - s * vz, s * vx + c * vz, om * vz - G * s + w * c,
                     -om * vx - G * c - w * s, om, 0.0])


def _fd_jacobian(theta: np.ndarray, w: float, h: float = 1e-5) -> np.ndarray:
    cols = [(_chart_field(theta + h * e, w) - _chart_field(theta - h * e, w)) / (2 * h)
            for e in np.eye(6)]
    return np.stack(cols, axis=1)


def _independent_rows(chart: np.ndarray, ws: np.ndarray):
    """`A (k, 6, 6)` by finite differences, the constant `E (6, 2)` and `E_w (k, 6, 1)`."""
    A = np.stack([_fd_jacobian(th, float(w[0])) for th, w in zip(chart, ws)])
    E = np.zeros((6, 2))
    E[3], E[5] = [1 / MASS, 1 / MASS], [ARM / J, -ARM / J]
    E_w = np.stack([[0, 0, math.cos(th[4]), -math.sin(th[4]), 0, 0] for th in chart])[..., None]
    return A, E, E_w


# -- (a) the common floor against the one-state floor --------------------------------------

def test_one_state_common_floor_equals_the_floor(plant) -> None:
    system, domain = plant
    eq = equilibrium_data(system, *system.equilibrium(domain))
    one = solve_floor(eq.S0, eq.E, eq.E_w, eq.CS, eq.D, 0.25)
    common = solve_common_floor(eq.S0[None], eq.E[None], eq.E_w[None], eq.CS[None], eq.D[None],
                                0.25)
    assert one.status == common.status == "optimal"
    assert common.alpha == pytest.approx(one.alpha, rel=SOLVER_RTOL)
    reported = gain_floor(eq, 0.25).alpha / (1 - FLOOR_RTOL)  # the floor is reported rounded down
    assert common.alpha == pytest.approx(reported, rel=SOLVER_RTOL)


def test_duplicated_states_give_the_same_optimum(plant) -> None:
    data = _data(plant, 0.2, 3)
    once = solve_common_floor(*data.stacks(), 0.25, max_condition=KAPPA)
    twice = solve_common_floor(*(np.concatenate([a, a[::-1]]) for a in data.stacks()), 0.25,
                               max_condition=KAPPA)
    assert once.status == twice.status == "optimal"
    assert twice.alpha == pytest.approx(once.alpha, rel=GRID_RTOL)


def test_more_states_never_lower_the_gain(plant) -> None:
    small, large = _data(plant, 0.5, 3), _data(plant, 0.5, 5)  # 5 angles hold the 3
    assert np.isin(small.chart[:, 4], large.chart[:, 4]).all()
    sub = solve_common_floor(*small.stacks(), 0.25, max_condition=KAPPA)
    sup = solve_common_floor(*large.stacks(), 0.25, max_condition=KAPPA)
    hover = _data(plant, 0.0, 2)  # the box shrunk onto hover: its grid is hover 16 times
    at_hover = solve_common_floor(*hover.stacks(), 0.25, max_condition=KAPPA)
    assert sub.status == sup.status == at_hover.status == "optimal"
    assert sup.alpha >= sub.alpha * (1 - GRID_RTOL)
    assert sub.alpha >= at_hover.alpha * (1 - GRID_RTOL)


def test_bad_stacks_are_refused() -> None:
    from rccm_verify.errors import InputError

    q = np.zeros((2, 3, 3))
    with pytest.raises(InputError, match="S0 must have shape"):
        solve_common_floor(q, np.zeros((1, 3, 1)), np.zeros((2, 3, 1)), np.zeros((2, 1, 3)),
                           np.zeros((2, 1, 1)), 0.25)
    with pytest.raises(InputError, match="max_condition"):
        solve_common_floor(q, np.zeros((2, 3, 1)), np.zeros((2, 3, 1)), np.zeros((2, 1, 3)),
                           np.zeros((2, 1, 1)), 0.25, max_condition=0.5)


# -- (b) a tiny box: the hover floor -------------------------------------------------------

def test_tiny_box_gain_is_within_two_percent_of_the_hover_floor(plant) -> None:
    system, domain = plant
    floor = gain_floor(equilibrium_data(system, *system.equilibrium(domain)), 0.25)
    res = solve_scale(system, domain, 0.01, StudyConfig(scales=(0.01,)), check=False)
    assert res.outcome == "feasible" and floor.status == "optimal"
    assert res.solution.alpha >= floor.alpha * (1 - GRID_RTOL)
    assert res.solution.alpha <= 1.02 * floor.alpha


# -- (c) the returned W, Y meet the LMIs, by finite differences ----------------------------

def test_solution_meets_the_lmis_with_finite_difference_jacobians(plant) -> None:
    system, domain = plant
    lam = 0.25
    res = solve_scale(system, domain, 0.5, StudyConfig(lam=lam, scales=(0.5,)), check=False)
    assert res.outcome == "feasible"
    sol, data = res.solution, _data(plant, 0.5, 13)
    A, E, E_w = _independent_rows(data.chart, data.w)
    W, Y, mu, alpha = sol.W, sol.Y, sol.mu, sol.alpha
    assert np.linalg.eigvalsh(W)[0] > 0
    X = A @ W + W @ A.transpose(0, 2, 1) + E @ Y + (E @ Y).T + 2 * lam * W
    R1 = np.block([[X, E_w], [E_w.transpose(0, 2, 1), -mu * np.ones((len(A), 1, 1))]])
    R2 = np.block([[2 * lam * W, W], [W, alpha * np.eye(6)]])  # C S = I, D = 0: Z = W
    scale = max(np.abs(R1).max(), np.abs(R2).max())
    assert np.linalg.eigvalsh(R1)[:, -1].max() <= FD_TOL * scale
    assert np.linalg.eigvalsh(R2)[0] >= -FD_TOL * scale
    assert alpha >= mu * (1 - SOLVER_RTOL)


def test_grid_data_match_finite_differences(plant) -> None:
    data = _data(plant, 1.0, 3)
    A, E, E_w = _independent_rows(data.chart, data.w)
    assert np.abs(data.S0 - A).max() <= FD_TOL * np.abs(A).max()
    assert np.array_equal(data.E, np.broadcast_to(E, data.E.shape))
    assert np.abs(data.E_w - E_w).max() <= 1e-15


def test_data_are_affine_in_velocity_and_rate_and_ignore_position(plant) -> None:
    system, domain = plant
    base = np.array([-3.0, 1.0, 0.7, -0.4, 0.9, 0.3])
    rows = [base.copy() for _ in range(4)]
    rows[1][[2, 3, 5]] += [1.1, -0.6, 0.8]
    rows[2] = 0.5 * (rows[0] + rows[1])
    rows[3][:2] = [-30.0, -1.5]
    d = floor_data(system, np.stack(rows), domain.w)  # rows x 2 w vertices
    S0 = d.S0.reshape(4, 2, 6, 6)
    np.testing.assert_allclose(S0[2], 0.5 * (S0[0] + S0[1]), rtol=0, atol=1e-13)
    np.testing.assert_array_equal(S0[3], S0[0])


# -- (d) the full domain is infeasible -----------------------------------------------------

def test_full_domain_is_infeasible_by_a_certificate_checked_with_finite_differences(
        plant) -> None:
    system, domain = plant
    lam = 0.25
    res = solve_scale(system, domain, 1.0, StudyConfig(lam=lam, scales=(1.0,)))
    assert res.outcome == "infeasible" and res.solution.status != "optimal"
    P = res.certificate.P
    data = _data(plant, 1.0, 13)
    A, E, E_w = _independent_rows(data.chart, data.w)
    assert np.linalg.eigvalsh(P)[:, 0].min() >= -1e-12
    assert np.abs(np.einsum("am,kab->mb", E, P)).max() <= 1e-12 * np.abs(E).max()
    PA = np.einsum("kab,kbc->ac", P, A)
    Gm = PA + PA.T + 2 * lam * P.sum(0)
    margin = float(np.einsum("kap,kab,kbp->", E_w, P, E_w))
    assert margin > 0.1  # sum tr P = 1: a margin of 0.1 is far from round-off
    # G >= -g I with g tiny: every W >= 0, mu meeting R1 has mu tr W >= margin / g, so with
    # z = x (alpha >= mu, alpha >= lambda_max(W) / (2 lam)) alpha >= sqrt(margin / (2 lam 6 g))
    g = max(-np.linalg.eigvalsh(Gm)[0], 1e-300)
    assert math.sqrt(margin / (2 * lam * 6 * g)) > 100


# -- (e) the command line ------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["--scales", "0.5,2"], "scales must be"),
    (["--scales", "a,b"], "comma-separated"),
    (["--lam", "-1"], "lam must be positive"),
    (["--phi-points", "1"], "phi_points must be"),
    (["--max-condition", "0.1"], "max_condition"),
    ([], "--out"),
])
def test_cli_bad_input_is_one_error_line(argv, message, tmp_path, capsys) -> None:
    out = [] if not argv else ["--out", str(tmp_path / "x.json")]
    assert main(argv + out) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and message in err
    assert not (tmp_path / "x.json").exists()


def test_cli_writes_the_study(tmp_path, capsys) -> None:
    target = tmp_path / "study.json"
    argv = ["--scales", "0.2,1", "--phi-points", "3", "--bisection-tol", "0.4",
            "--out", str(target)]
    assert main(argv) == 0
    doc = json.loads(target.read_text())
    assert [s["outcome"] for s in doc["scales"]] == ["feasible", "infeasible"]
    assert doc["scales"][0]["alpha"] >= doc["hover_floor"]["alpha"]
    assert doc["scales"][1]["alpha"] is None
    assert doc["settings"]["phi_points"] == 3 and doc["settings"]["check_phi_points"] == 12
    assert doc["threshold"]["proved_scale"] <= 1.0 and "cvxpy" in doc["versions"]
    assert "r = 1: infeasible" in capsys.readouterr().out


def test_cli_defect_is_one_line_and_exit_4(tmp_path, capsys, monkeypatch) -> None:
    import studies.pvtol_constant_metric.__main__ as cli

    def broken(config):
        raise RuntimeError("broken invariant")

    monkeypatch.delenv("RCCM_VERIFY_TRACEBACK", raising=False)
    monkeypatch.setattr(cli, "run_study", broken)
    assert main(["--out", str(tmp_path / "s.json")]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: internal error RuntimeError at ")
    assert not (tmp_path / "s.json").exists()

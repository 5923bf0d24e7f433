"""Ranges of the spiral benchmark of the case study, computed numerically to size the spiral domain.

`python -m synthesis.spiral_domain` prints, over t in [0, 15] s, the ranges of the reference
position, velocity, Euler angles (roll, pitch, yaw of `R = Rz Ry Rx`), thrust/m and body rates,
and of the injected disturbance `w = [f_d/m, omega_d]`, for the nominal reference and for the
reference re-planned with an ideal UDE estimate. For the UDE case it also prints `w_residual =
[f_d/m - f_hat/m, omega_d]`, the disturbance left after the re-planning: the controller sees this
residual, not `w`, and it dips below zero while the estimate lags, so a domain for the UDE case
needs its range too (the estimate covers the force only; omega_d is passed on unchanged).
`synthesis/configs/quadrotor_rccm_spiral.toml` records these numbers with margins.

Independent of `rccm_verify.systems.quadrotor.planner` on purpose (a cross-check, in numpy): `R*` is built by
flatness, `R* = [x_B, y_B, z_B]`, `z_B = a/|a|` with `a = p*'' - g_I - f_hat/m`,
`y_B = z_B x x_C / |.|`, `x_C = (cos psi, sin psi, 0)`, `x_B = y_B x z_B`; thrust/m `= |a|`; the
body rates are NOT taken from a closed form but from `omega = vee(R*^T dR*/dt)` with `dR*/dt` by
second-order central differences on a fine time grid. The ideal UDE estimate (perfect tracking)
is the first-order filter `f_hat' = lambda_d (f_d - f_hat)`, `f_hat(0) = 0`, `lambda_d = 0.5`.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

__all__ = ["spiral_position", "injected_disturbance", "ude_estimate", "ude_residual",
           "spiral_reference", "spiral_ranges", "main"]

GRAVITY = 9.81
T_END = 15.0
_FORCE_DIR = np.array([0.6, 0.7, 0.3])
_RATE_DIR = np.array([0.1, 0.1, 0.2])


def spiral_position(t: np.ndarray, radius: float = 3.0, rate: float = 1.0) -> tuple[np.ndarray, ...]:
    """`p*, v*, a*` `(T, 3)` of `p*(t) = [0.5 t, r cos(w t), r sin(w t)]` (analytic)."""
    c, s = np.cos(rate * t), np.sin(rate * t)
    p = np.stack([0.5 * t, radius * c, radius * s], axis=1)
    v = np.stack([np.full_like(t, 0.5), -radius * rate * s, radius * rate * c], axis=1)
    a = np.stack([np.zeros_like(t), -radius * rate**2 * c, -radius * rate**2 * s], axis=1)
    return p, v, a


def injected_disturbance(t: np.ndarray) -> np.ndarray:
    """`w (T, 6) = [f_d/m, omega_d]`: `(0.8 + 0.2 sin(0.2 pi t)) [0.6, 0.7, 0.3]`,
    `(0.5 + 0.5 sin(2 pi t)) [0.1, 0.1, 0.2]`."""
    force = (0.8 + 0.2 * np.sin(0.2 * np.pi * t))[:, None] * _FORCE_DIR
    rates = (0.5 + 0.5 * np.sin(2 * np.pi * t))[:, None] * _RATE_DIR
    return np.concatenate([force, rates], axis=1)


def ude_estimate(t: np.ndarray, lambda_d: float = 0.5) -> np.ndarray:
    """Ideal UDE force estimate `f_hat/m (T, 3)`: RK4 of `f_hat' = lambda_d (f_d - f_hat)` on `t`.

    `f_d/m = s(t) d` with a fixed direction `d`, so `f_hat = phi(t) d` with the scalar filter
    `phi' = lambda_d (s - phi)`, `phi(0) = 0`, integrated here.
    """
    scale = lambda s_: 0.8 + 0.2 * math.sin(0.2 * math.pi * s_)  # noqa: E731
    rhs = lambda s_, y: lambda_d * (scale(s_) - y)  # noqa: E731
    phi = np.zeros(t.size)
    for k in range(t.size - 1):
        h, y, s = float(t[k + 1] - t[k]), float(phi[k]), float(t[k])
        k1 = rhs(s, y)
        k2 = rhs(s + h / 2, y + h / 2 * k1)
        k3 = rhs(s + h / 2, y + h / 2 * k2)
        k4 = rhs(s + h, y + h * k3)
        phi[k + 1] = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return phi[:, None] * _FORCE_DIR


def ude_residual(w: np.ndarray, f_hat: np.ndarray) -> np.ndarray:
    """`(T, 6)`: `[f_d/m - f_hat/m, omega_d]` from `w (T, 6)` and `f_hat (T, 3)` (per unit mass)."""
    return np.concatenate([w[:, :3] - f_hat, w[:, 3:]], axis=1)


def _euler_zyx(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) `(T, 3)` of `R = Rz(yaw) Ry(pitch) Rx(roll)` `(T, 3, 3)`."""
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack([roll, pitch, yaw], axis=1)


def spiral_reference(t: np.ndarray, f_hat: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Reference along the spiral (psi* = 0) on an evenly spaced grid `t (T,)`.

    Returns `p, v, rpy (T, 3)`, `thrust (T,)` (thrust/m), `omega (T, 3)` (numerical body rates),
    `R (T, 3, 3)`. `f_hat (T, 3)`: disturbance-force estimate per unit mass (re-planning).
    """
    p, v, acc = spiral_position(t)
    a = acc + np.array([0.0, 0.0, GRAVITY])
    if f_hat is not None:
        a = a - f_hat
    thrust = np.linalg.norm(a, axis=1)
    z_b = a / thrust[:, None]
    x_c = np.array([1.0, 0.0, 0.0])
    y_b = np.cross(z_b, x_c)
    y_b /= np.linalg.norm(y_b, axis=1, keepdims=True)
    x_b = np.cross(y_b, z_b)
    R = np.stack([x_b, y_b, z_b], axis=2)  # columns
    R_dot = np.gradient(R, t, axis=0, edge_order=2)
    Om = np.einsum("tji,tjk->tik", R, R_dot)  # R^T R' = hat(omega)
    omega = np.stack([Om[:, 2, 1], Om[:, 0, 2], Om[:, 1, 0]], axis=1)
    return {"p": p, "v": v, "rpy": _euler_zyx(R), "thrust": thrust, "omega": omega, "R": R}


def _range(values: np.ndarray) -> dict[str, list[float]]:
    values = values.reshape(values.shape[0], -1)
    return {"min": values.min(axis=0).round(4).tolist(), "max": values.max(axis=0).round(4).tolist()}


def spiral_ranges(dt: float = 1e-3) -> dict[str, dict[str, dict[str, list[float]]]]:
    """Per case ("nominal", "ude") min/max of p, v, rpy, thrust, omega and w over [0, 15] s,
    and for "ude" also of `w_residual` (`ude_residual` with the ideal estimate)."""
    t = np.linspace(0.0, T_END, int(round(T_END / dt)) + 1)
    w = injected_disturbance(t)
    out = {}
    for case, f_hat in (("nominal", None), ("ude", ude_estimate(t))):
        ref = spiral_reference(t, f_hat)
        out[case] = {k: _range(ref[k]) for k in ("p", "v", "rpy", "thrust", "omega")}
        out[case]["w"] = _range(w)
        if f_hat is not None:
            out[case]["w_residual"] = _range(ude_residual(w, f_hat))
    return out


def main(argv: list[str] | None = None) -> int:
    """Print `spiral_ranges` as JSON, on a time grid of step `--dt` seconds; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=1e-3, help="time grid step in seconds")
    args = parser.parse_args(argv)
    print(json.dumps(spiral_ranges(args.dt), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

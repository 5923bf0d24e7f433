"""An independent evaluation of the NNRCCM PVTOL model (Sharma, Zhao, Hovakimyan), written from
the format's description (the fixtures' README) and the peer's `main.py` conventions, in the
peer's coordinates `x = (p_x, p_z, phi, v_x, v_z, phi_dot)`; it shares no code with our
networks, plant or condition assembly. `W` and `u` in numpy; the conditions in float64 torch
with `torch.autograd.functional.jacobian` on the peer's formulas, one point at a time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

MASS, INERTIA, GRAVITY, ARM = 0.486, 0.00383, 9.81, 0.25
X_MIN = np.array([-35.0, -2.0, -math.pi / 3, -2.0, -1.0, -math.pi / 3])
X_MAX = np.array([0.0, 2.0, math.pi / 3, 2.0, 1.0, math.pi / 3])


def weights(data: dict) -> dict[str, dict[str, np.ndarray]]:
    """The three used state dicts as float64 numpy arrays."""
    return {net: {k: v.detach().numpy().astype(np.float64) for k, v in data[net].items()}
            for net in ("model_W", "model_u_w1", "model_u_w2")}


def W_numpy(wt: dict, x: np.ndarray, w_lb: float = 0.1) -> np.ndarray:
    """`W (6, 6)` at the peer's state `x (6,)`: `R^T R + w_lb I`, `R` from `(phi, v_x)`."""
    net = wt["model_W"]
    o = net["2.weight"] @ np.tanh(net["0.weight"] @ x[2:4] + net["0.bias"])
    R = o.reshape(6, 6)
    return R.T @ R + w_lb * np.eye(6)


def u_numpy(wt: dict, x: np.ndarray, xref: np.ndarray, uref: np.ndarray) -> np.ndarray:
    """`u (2,) = w2 tanh(w1 xe) + uref`, `z = (phi, v_x, phi_ref, v_x_ref)`, `xe = x - xref`."""
    z = np.concatenate([x[2:4], xref[2:4]])

    def mlp(net: dict) -> np.ndarray:
        return net["2.weight"] @ np.tanh(net["0.weight"] @ z + net["0.bias"]) + net["2.bias"]

    w1 = mlp(wt["model_u_w1"]).reshape(18, 6)
    w2 = mlp(wt["model_u_w2"]).reshape(2, 18)
    return w2 @ np.tanh(w1 @ (x - xref)) + uref


def sample(n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """`(x, xref, uref, w)` drawn as main.py draws them (x clipped to the box), `w` in [-1, 1]."""
    xref = rng.uniform(X_MIN, X_MAX, size=(n, 6))
    hover = MASS * GRAVITY / 2
    uref = rng.uniform(hover - 1, hover + 1, size=(n, 2))
    xe = rng.uniform(-1.0, 1.0, size=(n, 6))
    x = np.clip(xref + xe, X_MIN, X_MAX)
    return x, xref, uref, rng.uniform(-1.0, 1.0, size=(n, 1))


class PeerConditions:
    """`Contraction`, `Cond1`, `Cond2` of main.py at one point, in torch float64."""

    def __init__(self, wt: dict, w_lb: float = 0.1) -> None:
        self.t = {net: {k: torch.tensor(v) for k, v in sd.items()} for net, sd in wt.items()}
        self.w_lb = w_lb

    def W(self, x: torch.Tensor) -> torch.Tensor:
        net = self.t["model_W"]
        R = (net["2.weight"] @ torch.tanh(net["0.weight"] @ x[2:4] + net["0.bias"])).reshape(6, 6)
        return R.T @ R + self.w_lb * torch.eye(6, dtype=x.dtype)

    def u(self, x: torch.Tensor, xref: torch.Tensor, uref: torch.Tensor) -> torch.Tensor:
        z = torch.cat([x[2:4], xref[2:4]])

        def mlp(net: dict) -> torch.Tensor:
            return net["2.weight"] @ torch.tanh(net["0.weight"] @ z + net["0.bias"]) + net["2.bias"]

        w1, w2 = mlp(self.t["model_u_w1"]).reshape(18, 6), mlp(self.t["model_u_w2"]).reshape(2, 18)
        return w2 @ torch.tanh(w1 @ (x - xref)) + uref

    @staticmethod
    def f(x: torch.Tensor) -> torch.Tensor:
        _, _, phi, vx, vz, dphi = x
        c, s = torch.cos(phi), torch.sin(phi)
        return torch.stack([vx * c - vz * s, vx * s + vz * c, dphi, vz * dphi - GRAVITY * s,
                            -vx * dphi - GRAVITY * c, torch.zeros_like(phi)])

    @staticmethod
    def B(x: torch.Tensor) -> torch.Tensor:
        B = torch.zeros(6, 2, dtype=x.dtype)
        B[4, 0] = B[4, 1] = 1.0 / MASS
        B[5, 0], B[5, 1] = ARM / INERTIA, -ARM / INERTIA
        return B

    @staticmethod
    def Bw(x: torch.Tensor) -> torch.Tensor:
        z = torch.zeros_like(x[2])
        return torch.stack([z, z, z, torch.cos(x[2]), -torch.sin(x[2]), z]).unsqueeze(1)

    def at(self, x: np.ndarray, xref: np.ndarray, uref: np.ndarray, w: np.ndarray, lam: float,
           alpha: float, mu: float, C: np.ndarray) -> dict[str, Any]:
        """The conditions at one point (`lam` the peer's `lambda`), with `S = C` (D = 0)."""
        jac = torch.autograd.functional.jacobian
        x_, xr, ur, w_ = (torch.tensor(a, dtype=torch.float64) for a in (x, xref, uref, w))
        u = self.u(x_, xr, ur)
        K = jac(lambda y: self.u(y, xr, ur), x_)  # (2, 6), network-input terms included
        A = jac(self.f, x_) + w_[0] * jac(lambda y: self.Bw(y)[:, 0], x_)
        xdot = self.f(x_) + self.B(x_) @ u + self.Bw(x_)[:, 0] * w_[0]
        M = torch.linalg.inv(self.W(x_))
        dM = jac(lambda y: torch.linalg.inv(self.W(y)), x_)  # (6, 6, 6)
        Mdot = dM @ xdot
        Acl = A + self.B(x_) @ K
        contraction = Mdot + Acl.T @ M + M @ Acl + lam * M
        MBw = M @ self.Bw(x_)
        cond1 = contraction + MBw @ MBw.T / mu
        S = torch.tensor(C, dtype=torch.float64)
        cond2 = lam * M - S.T @ S / alpha
        return {"u": u.numpy(), "K": K.numpy(), "M": M.numpy(), "Contraction": contraction.numpy(),
                "Cond1": cond1.numpy(), "Cond2": cond2.numpy(), "MBw": MBw.numpy()}

"""Neural networks of the RCCM method: an MLP described by a plain spec, the dual metric and
the controller.

Conventions: batch first; `x (B, n)` states; an MLP maps `(B, in_features)` to
`(B, out_rows, out_cols)` by a row-major reshape of its last layer (`out[:, i * out_cols + j]`
is entry `(i, j)`). Specs are frozen dataclasses recorded in checkpoints, so other
architectures load without code changes.

- `DualMetric`: `W(x) = Theta(x)^T Theta(x) + (1/m_up) I_q`, `Theta (B, q, q)`, so
  `W >= (1/m_up) I` for every parameter value.
- `Controller`: `u = K1(x, x*) tanh(K2(x, x*) eps(x, x*)) + u*` with `K1 (B, m, H)`,
  `K2 (B, H, q)`; `eps(x, x) = 0` gives `u(x, x, u*) = u*` exactly.

Network inputs (`MLPSpec.inputs`): `"state"` (the default) feeds entries of the state `x`;
`"chart"` feeds entries of the plant's chart coordinates `state_to_chart(x)` (hook of
`rccm_verify.systems.hooks`, e.g. the angle of a planar attitude, which is no state entry), so
that networks of models published in a chart are written exactly. Their derivatives run through
the chart map by forward mode (`torch.func.jvp`).

The checks of specs and their fit live in `rccm_verify.network_validation`, the analytic
derivatives through the hidden layers in `rccm_verify.layer_derivatives`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple, Protocol

import torch
from torch import Tensor, nn
from torch.func import jvp, vmap

from rccm_verify.errors import ConfigError, InputError
from rccm_verify.layer_derivatives import SLOPES, hidden_and_jvp, hidden_and_pullback
from rccm_verify.network_validation import check_controller, check_metric, check_mlp_spec

__all__ = [
    "ACTIVATIONS",
    "MLPSpec",
    "MLP",
    "DualMetric",
    "Controller",
    "QuadrotorSpecs",
    "default_quadrotor_specs",
    "select_inputs",
    "input_tangents",
    "chart_map_for",
    "INPUTS",
]

ChartMap = Callable[[Tensor], Tensor]  # states (B, n) -> chart coordinates (B, k)
INPUTS = ("state", "chart")  # what `MLPSpec.in_indices` index
ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "tanh": torch.tanh,
    "relu": torch.relu,
    "softplus": nn.functional.softplus,
}


@dataclass(frozen=True)
class MLPSpec:
    """Architecture of one MLP.

    `in_indices`: state entries fed to the net (`inputs = "state"`), or entries of the plant's
    chart coordinates (`inputs = "chart"`); `paired=True` feeds
    `cat(x[:, in_indices], x_star[:, in_indices])` (controller nets). `hidden`: widths of the
    hidden layers (`()` is a single affine map). Output `(out_rows, out_cols)`, row-major.
    """

    in_indices: tuple[int, ...]
    hidden: tuple[int, ...]
    out_rows: int
    out_cols: int
    out_bias: bool = True
    activation: str = "tanh"
    paired: bool = False
    inputs: str = "state"

    def __post_init__(self) -> None:
        check_mlp_spec(self, ACTIVATIONS)
        if self.inputs not in INPUTS:
            raise ConfigError(f"inputs: expected one of {', '.join(INPUTS)}, got {self.inputs!r}")

    @property
    def in_features(self) -> int:
        """Width of the network input: `len(in_indices)`, doubled when `paired`."""
        return len(self.in_indices) * (2 if self.paired else 1)

    @property
    def out_features(self) -> int:
        """Width of the last layer, `out_rows * out_cols`."""
        return self.out_rows * self.out_cols

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for tuples), the inverse of `from_dict`."""
        out = dataclasses.asdict(self)
        out["in_indices"] = list(self.in_indices)
        out["hidden"] = list(self.hidden)
        if self.inputs == "state":  # the default: checkpoints of state networks stay as before
            del out["inputs"]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> MLPSpec:
        """Build from a plain dict; `ConfigError` naming the field on any problem."""
        from rccm_verify.config import dataclass_from_dict

        return dataclass_from_dict(cls, data, where=where)


def select_inputs(spec: MLPSpec, x: Tensor, x_star: Tensor | None = None,
                  chart: ChartMap | None = None) -> Tensor:
    """Network input `(B, in_features)` from states `x (B, n)` (and `x_star (B, n)` if paired);
    a chart network (`spec.inputs == "chart"`) reads `chart(x) (B, k)` (and `chart(x_star)`)."""
    if spec.inputs == "chart":
        if chart is None:
            raise InputError("the network reads chart coordinates, but no chart map was given")
        x = chart(x)
        x_star = None if x_star is None else chart(x_star)
    idx = spec.in_indices
    if x.ndim != 2 or max(idx) >= x.shape[1]:
        raise InputError(f"expected states of shape (B, n>{max(idx)}), got {tuple(x.shape)}")
    contiguous = list(idx) == list(range(idx[0], idx[0] + len(idx)))
    pick = (lambda z: z[:, idx[0] : idx[0] + len(idx)]) if contiguous else (lambda z: z[:, list(idx)])
    if not spec.paired:
        return pick(x)
    if x_star is None or x_star.shape != x.shape:
        got = None if x_star is None else tuple(x_star.shape)
        raise InputError(f"paired network needs x_star of shape {tuple(x.shape)}, got {got}")
    return torch.cat([pick(x), pick(x_star)], dim=1)


def input_tangents(spec: MLPSpec, x: Tensor, dirs: Tensor,
                   chart: ChartMap | None = None) -> Tensor:
    """Tangents `(B, r, len(in_indices))` of the unpaired inputs along `dirs (B, r, n)`: the
    direction's entries for a state network, the chart map's forward-mode derivative else."""
    idx = list(spec.in_indices)
    if spec.inputs == "state":
        return dirs[:, :, idx]
    if chart is None:
        raise InputError("the network reads chart coordinates, but no chart map was given")
    d = vmap(lambda v: jvp(chart, (x,), (v,))[1], in_dims=1)(dirs)  # (r, B, k)
    return d.movedim(0, 1)[:, :, idx]


def chart_map_for(specs: tuple[MLPSpec, ...], system: Any) -> ChartMap | None:
    """The plant's `state_to_chart` when one of `specs` reads chart coordinates (None when none
    does); `ConfigError` when the plant has no chart hook."""
    if all(spec.inputs == "state" for spec in specs):
        return None
    from rccm_verify.systems.hooks import state_to_chart_map

    chart = state_to_chart_map(system)
    if chart is None:
        raise ConfigError(f"a network reads chart coordinates, but system "
                          f"{getattr(system, 'name', system)!r} has no chart hook "
                          "(`state_to_chart`)")
    return chart


class MLP(nn.Module):
    """`layers`: `len(hidden) + 1` `nn.Linear`; activation after every layer but the last.

    `forward(z (B, in_features)) -> (B, out_rows, out_cols)` (row-major reshape).
    """

    def __init__(self, spec: MLPSpec) -> None:
        super().__init__()
        self.spec = spec
        widths = (spec.in_features, *spec.hidden, spec.out_features)
        last = len(widths) - 2
        self.layers = nn.ModuleList(
            nn.Linear(widths[i], widths[i + 1], bias=(i < last or spec.out_bias))
            for i in range(last + 1)
        )
        self._act = ACTIVATIONS[spec.activation]
        self._slope = SLOPES[spec.activation]

    def forward(self, z: Tensor) -> Tensor:
        """`(B, out_rows, out_cols)` at `z (B, in_features)`; `InputError` for another shape."""
        if z.ndim != 2 or z.shape[1] != self.spec.in_features:
            raise InputError(
                f"MLP expects input (B, {self.spec.in_features}), got {tuple(z.shape)}"
            )
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            z = layer(z) if i == last else self._act(layer(z))
        return z.reshape(z.shape[0], self.spec.out_rows, self.spec.out_cols)

    def hidden_and_jvp(self, z: Tensor, dz: Tensor) -> tuple[Tensor, Tensor]:
        """Last hidden activation `h (B, H)` and its tangents `dh (B, r, H)` along `dz (B, r, k)`.

        `dz` covers the first `k <= in_features` inputs; the others have zero tangent (a
        paired net differentiated in `x` only). With no hidden layer, `h = z` and `dh` is `dz`
        padded with zeros. Analytic forward mode: `da = dz W^T`, `dh = act'(a) da`.
        """
        return hidden_and_jvp(self.layers[:-1], self._act, self._slope, z, dz)

    def hidden_and_pullback(self, z: Tensor) -> tuple[Tensor, Callable[[Tensor], Tensor]]:
        """Last hidden activation `h (B, H)` and the map `g (B, r, H) -> g dh/dz (B, r, in)`
        (analytic reverse mode through the hidden layers; differentiable, no autograd.grad)."""
        return hidden_and_pullback(self.layers[:-1], self._act, self._slope, z)

    def forward_and_jvp(self, z: Tensor, dz: Tensor) -> tuple[Tensor, Tensor]:
        """`forward(z) (B, rows, cols)` and its tangents `(B, r, rows, cols)` along `dz (B, r, k)`
        (as in `hidden_and_jvp`, `dz` covers the first `k` inputs)."""
        h, dh = self.hidden_and_jvp(z, dz)
        out, last = self.layers[-1](h), self.layers[-1].weight
        shape = (self.spec.out_rows, self.spec.out_cols)
        return out.reshape(z.shape[0], *shape), (dh @ last.T).reshape(*dh.shape[:2], *shape)


class DualMetric(nn.Module):
    """`forward(x (B, n)) -> W (B, q, q) = Theta^T Theta + (1/m_up) I_q`, `Theta = theta(x[:, in])`.

    W is symmetrised explicitly, so it is exactly symmetric in floating point. A chart network
    (`spec.inputs == "chart"`) needs `chart`, the plant's map from states to chart coordinates.
    """

    def __init__(self, spec: MLPSpec, q: int, m_up: float, chart: ChartMap | None = None) -> None:
        super().__init__()
        self.spec, self.q, self.m_up = spec, q, check_metric(spec, q, m_up)
        if spec.inputs == "chart" and chart is None:
            raise ConfigError("metric: the network reads chart coordinates; give the plant's "
                              "chart map")
        self.chart = chart if spec.inputs == "chart" else None
        self.theta = MLP(spec)

    def forward(self, x: Tensor) -> Tensor:
        """`W (B, q, q)` at states `x (B, n)`, exactly symmetric."""
        theta = self.theta(select_inputs(self.spec, x, chart=self.chart))
        gram = theta.transpose(-1, -2) @ theta
        eye = torch.eye(self.q, dtype=gram.dtype, device=gram.device)
        return 0.5 * (gram + gram.transpose(-1, -2)) + eye / self.m_up

    def forward_and_jvp(self, x: Tensor, dirs: Tensor) -> tuple[Tensor, Tensor]:
        """`W (B, q, q)` and `d_dirs W (B, r, q, q)` along `dirs (B, r, n)` in one pass:
        `dW = dTheta^T Theta + Theta^T dTheta` (exactly symmetric)."""
        theta, dtheta = self.theta.forward_and_jvp(
            select_inputs(self.spec, x, chart=self.chart),
            input_tangents(self.spec, x, dirs, self.chart))
        gram = theta.transpose(-1, -2) @ theta
        eye = torch.eye(self.q, dtype=gram.dtype, device=gram.device)
        half = torch.einsum("bji,brjk->brik", theta, dtheta)  # Theta^T dTheta, (B, r, q, q)
        return 0.5 * (gram + gram.transpose(-1, -2)) + eye / self.m_up, half + half.transpose(-1, -2)


class _HasEps(Protocol):
    n: int
    q: int
    m: int

    def eps(self, x: Tensor, x_star: Tensor) -> Tensor: ...


class Controller(nn.Module):
    """`forward(x (B,n), x_star (B,n), u_star (B,m)) -> u (B,m) = K1 tanh(K2 eps) + u*`.

    `k1` outputs `K1 (B, m, H)`, `k2` outputs `K2 (B, H, q)`; `eps = system.eps(x, x_star)`.
    Chart networks read the system's chart coordinates (`chart_map_for`).
    """

    def __init__(self, spec_k1: MLPSpec, spec_k2: MLPSpec, system: _HasEps) -> None:
        super().__init__()
        self.chart = chart_map_for((spec_k1, spec_k2), system)
        width = system.n if self.chart is None else None
        check_controller(spec_k1, spec_k2, width, system.q, system.m)
        self.system = system
        self.k1 = MLP(spec_k1)
        self.k2 = MLP(spec_k2)

    @property
    def hidden_dim(self) -> int:
        """`H`, the inner dimension of `K1 (m, H) K2 (H, q)`."""
        return self.k1.spec.out_cols

    def gains(self, x: Tensor, x_star: Tensor) -> tuple[Tensor, Tensor]:
        """`(K1 (B, m, H), K2 (B, H, q))` at `(x, x_star)`."""
        k1 = self.k1(select_inputs(self.k1.spec, x, x_star, self.chart))
        k2 = self.k2(select_inputs(self.k2.spec, x, x_star, self.chart))
        return k1, k2

    def _check_u_star(self, x: Tensor, u_star: Tensor) -> None:
        if u_star.ndim != 2 or u_star.shape != (x.shape[0], self.system.m):
            raise InputError(
                f"u_star must have shape ({x.shape[0]}, {self.system.m}), got {tuple(u_star.shape)}"
            )

    def forward(self, x: Tensor, x_star: Tensor, u_star: Tensor) -> Tensor:
        """`u = K1 tanh(K2 eps) + u* (B, m)` at `x, x_star (B, n)`, `u_star (B, m)`."""
        self._check_u_star(x, u_star)
        k1, k2 = self.gains(x, x_star)
        err = self.system.eps(x, x_star)
        inner = torch.tanh((k2 @ err.unsqueeze(-1)))
        return (k1 @ inner).squeeze(-1) + u_star

    def forward_and_jvp(self, x: Tensor, x_star: Tensor, u_star: Tensor,
                        dirs: Tensor) -> tuple[Tensor, Tensor]:
        """`u (B, m)` (as `forward`) and `du (B, m, r)` along `dirs (B, r, n)` (`x*`, `u*` fixed).

        With `t = tanh(K2 e)`, `a = K1 diag(1 - t^2)`: `du = a K2 de + a dK2 e + dK1 t`. The
        two net terms are linear in `du/dK`, so each is pulled back through its net once per
        row of `u` (analytic reverse mode, `m` rows, any number of directions), then applied to
        the directions' input components; `de` by forward mode through `system.eps`.
        """
        self._check_u_star(x, u_star)
        eps = lambda y: self.system.eps(y, x_star)  # noqa: E731
        e = eps(x)
        de = vmap(lambda v: jvp(eps, (x,), (v,))[1], in_dims=1)(dirs).permute(1, 2, 0)  # (B,q,r)
        z1, z2 = (select_inputs(net.spec, x, x_star, self.chart) for net in (self.k1, self.k2))
        h1, pull1 = self.k1.hidden_and_pullback(z1)
        h2, pull2 = self.k2.hidden_and_pullback(z2)
        B, H, q, m = x.shape[0], self.hidden_dim, self.system.q, self.system.m
        last1, last2 = self.k1.layers[-1], self.k2.layers[-1]
        k1, k2 = last1(h1).reshape(B, m, H), last2(h2).reshape(B, H, q)
        t = torch.tanh(k2 @ e.unsqueeze(-1))  # (B, H, 1)
        u = (k1 @ t).squeeze(-1) + u_star
        a = k1 * (1.0 - t * t).transpose(1, 2)  # (B, m, H)
        du = (a @ k2) @ de
        # d u_i / d K2[h, j] = a[i, h] e[j]; d u_i / d K1[l, h] = delta_il t[h].
        # outer product a (x) e as a batched product: its backward is products too, not sums
        g2 = (a.reshape(B, m * H, 1) @ e.unsqueeze(1)).reshape(B, m, H * q) @ last2.weight
        g1 = torch.einsum("ihc,bh->bic", last1.weight.reshape(m, H, -1), t[..., 0])
        for net, pull, g in ((self.k1, pull1, g1), (self.k2, pull2, g2)):
            k = len(net.spec.in_indices)
            tangents = input_tangents(net.spec, x, dirs, self.chart)  # (B, r, k)
            du = du + pull(g)[:, :, :k] @ tangents.transpose(1, 2)
        return u, du


class QuadrotorSpecs(NamedTuple):
    """The three nets of a quadrotor model: the metric's `theta` and the controller's `k1`, `k2`."""

    metric: MLPSpec
    k1: MLPSpec
    k2: MLPSpec


# Quadrotor dimensions (state [p, v, vec(R)], intrinsic [p, v, omega], u = [thrust/m, omega_B]).
_QUAD_N, _QUAD_Q, _QUAD_M = 15, 9, 4
_QUAD_VEL_ROT = tuple(range(3, 15))  # x[3:15]: velocity and rotation (translation invariance)


def default_quadrotor_specs(hidden: tuple[int, ...] = (128, 128)) -> QuadrotorSpecs:
    """The paper's shapes: W on `x[3:15]` (q x q); `K1 (m, 3n)`, `K2 (3n, q)`, paired on x[3:15]."""
    hidden = tuple(hidden)
    width = 3 * _QUAD_N
    return QuadrotorSpecs(
        metric=MLPSpec(_QUAD_VEL_ROT, hidden, _QUAD_Q, _QUAD_Q),
        k1=MLPSpec(_QUAD_VEL_ROT, hidden, _QUAD_M, width, paired=True),
        k2=MLPSpec(_QUAD_VEL_ROT, hidden, width, _QUAD_Q, paired=True),
    )

"""`TrainConfig`: the frozen, nested configuration of one training run, with its defaults.

Defaults are the paper's hyperparameters and the public reference implementation's sampling
domain. Precedence is CLI > TOML file > defaults (`load_train_config`); unknown keys,
wrong types and invalid values raise `ConfigError` naming the dotted key. TOML has no null, so an
optional value (`loss.margin`) is given by leaving its key out; the resolved config (every value
filled in, `TrainConfig.to_dict`) is what runs record.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

from rccm_verify.config import dataclass_from_dict, dataclass_to_dict, load_toml, merge_overrides
from rccm_verify.systems.quadrotor.domain import default_domain
from rccm_verify.systems.domain import domain_from_dict, domain_type
from rccm_verify.errors import ConfigError
from rccm_verify.systems.base import make_system

__all__ = [
    "SystemConfig", "NetConfig", "ModelConfig", "RCCMConfig", "LossConfig", "DataConfig",
    "MineConfig", "OptimConfig", "RuntimeConfig", "TrainConfig", "load_train_config",
]

_VEL_ROT = tuple(range(3, 15))  # quadrotor x[3:15]: velocity and vec(R) (translation invariance)


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (value > 0 and math.isfinite(value)):
            raise ConfigError(f"{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class SystemConfig:
    """Which system to train on: `make_system(name, params)`. Missing params take the system's
    defaults, filled in here (and validated: bad params are a `ConfigError`)."""

    name: str = "quadrotor"
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", make_system(self.name, self.params).params_dict())


@dataclass(frozen=True)
class NetConfig:
    """One MLP: state entries it reads, hidden widths, activation (output shape is implied)."""

    in_indices: tuple[int, ...] = _VEL_ROT
    hidden: tuple[int, ...] = (128, 128)
    activation: str = "tanh"


@dataclass(frozen=True)
class ModelConfig:
    """Networks: dual metric `Theta (q, q)`; controller `K1 (m, width)`, `K2 (width, q)`."""

    metric: NetConfig = field(default_factory=NetConfig)
    k1: NetConfig = field(default_factory=NetConfig)
    k2: NetConfig = field(default_factory=NetConfig)
    width: int = 45  # H = 3 n for the quadrotor (n = 15)

    def __post_init__(self) -> None:
        _positive(self, "width")


@dataclass(frozen=True)
class RCCMConfig:
    """Certificate scalars: `lam` fixed; `alpha = softplus(.)`, `mu = softplus(.)` learned from
    `alpha_init`, `mu_init`; metric bounds `m_low I <= M <= m_up I`; `robust = false`: plain CCM.
    The loss penalises `alpha_weight * ReLU(alpha - alpha_low)`."""

    robust: bool = True
    lam: float = 0.5
    m_low: float = 0.1
    m_up: float = 10.0
    alpha_low: float = 0.7
    alpha_weight: float = 1.0
    alpha_init: float = 1.0
    mu_init: float = 0.5

    def __post_init__(self) -> None:
        _positive(self, "lam", "m_low", "m_up", "alpha_low", "alpha_weight", "alpha_init", "mu_init")
        if self.m_low >= self.m_up:
            raise ConfigError(f"m_low ({self.m_low}) must be below m_up ({self.m_up})")


@dataclass(frozen=True)
class LossConfig:
    """`L_PD` estimator ("exact" eigenvalues or the paper's "random" directions), number of
    random directions, strictness margin (`None`: `0.1 * rccm.lam`, filled in by `TrainConfig`),
    weight of the extra RCCM term `L_PD(-Ccm)` (`ccm_weight`, 0: none), weight of the equality
    terms `||C2||_F, ||C3||_F` (`equality_weight`; the certificate never uses C2, C3), weight of
    `L_PD(-C1)` at states drawn from the gridding box of the domain (`c1_box_weight`, 0: none;
    `rccm_verify.systems.quadrotor.state_box.box_from_domain`, a superset of the domain's states, which is where
    certify grids C1), and of `L_PD(-C1)` at the training points (`c1_weight`, default 1; 0
    drops C1 from training altogether, an experiment only: certify grids C1 regardless)."""

    estimator: Literal["exact", "random"] = "exact"
    num_dirs: int = 1024
    margin: float | None = None
    ccm_weight: float = 0.0
    equality_weight: float = 1.0
    c1_box_weight: float = 0.0
    c1_weight: float = 1.0

    def __post_init__(self) -> None:
        _positive(self, "num_dirs")
        if not (self.c1_weight >= 0 and math.isfinite(self.c1_weight)):
            raise ConfigError(f"c1_weight must be non-negative and finite, got {self.c1_weight!r}")
        if not (self.c1_box_weight >= 0 and math.isfinite(self.c1_box_weight)):
            raise ConfigError(
                f"c1_box_weight must be non-negative and finite, got {self.c1_box_weight!r}")
        if not (self.ccm_weight >= 0 and math.isfinite(self.ccm_weight)):
            raise ConfigError(f"ccm_weight must be non-negative and finite, got {self.ccm_weight!r}")
        if not (self.equality_weight >= 0 and math.isfinite(self.equality_weight)):
            raise ConfigError(
                f"equality_weight must be non-negative and finite, got {self.equality_weight!r}")
        if self.margin is not None and not (self.margin >= 0 and math.isfinite(self.margin)):
            raise ConfigError(f"margin must be non-negative and finite, got {self.margin!r}")


@dataclass(frozen=True)
class DataConfig:
    """Sizes of the training and validation sets (drawn with different seeds) and batches;
    `vertex_fraction` of the training rows get `(u*, w)` at random box vertices (validation
    stays uniform); `c1_box_batch` gridding-box states per step for `loss.c1_box_weight`
    (fresh every step; validation uses `n_val // 8` fixed ones)."""

    n_train: int = 131072
    n_val: int = 32768
    batch_size: int = 1024
    val_batch_size: int = 4096
    vertex_fraction: float = 0.0
    c1_box_batch: int = 256

    def __post_init__(self) -> None:
        _positive(self, "n_train", "n_val", "batch_size", "val_batch_size", "c1_box_batch")
        if not 0.0 <= self.vertex_fraction <= 1.0:
            raise ConfigError(f"vertex_fraction must lie in [0, 1], got {self.vertex_fraction!r}")
        if self.batch_size > self.n_train:
            raise ConfigError(f"batch_size ({self.batch_size}) exceeds n_train ({self.n_train})")


@dataclass(frozen=True)
class MineConfig:
    """Hard-example mining after every epoch but the last (`pool = 0`: off): the `keep` worst of
    `pool` fresh samples, after `steps` sign-gradient steps of `step_size` x box width in
    `(u*, w)`, overwrite `keep` random training rows (`synthesis.hard_examples`).

    Worst-case state mining (`state_keep = 0`: off; `synthesis.state_mining`): from the
    `state_worst` worst training rows and `state_starts` random starts (half chart-box corners,
    half uniform points), `state_steps` sign-gradient steps of `state_step_size` x box width in
    the domain's chart coordinates with `(u*, w)` at the worst vertex of `state_condition`
    ("r1": lambda_max(R1) at the model's (alpha, mu); "ccm": lambda_max(Ccm), the only one of
    the plain CCM); the `state_keep` best points overwrite as many other random training rows."""

    pool: int = 0
    keep: int = 4096
    steps: int = 3
    step_size: float = 0.5
    state_keep: int = 0
    state_starts: int = 128
    state_worst: int = 32
    state_steps: int = 10
    state_step_size: float = 0.2
    state_condition: Literal["r1", "ccm"] = "r1"

    def __post_init__(self) -> None:
        _positive(self, "keep", "step_size", "state_step_size")
        if self.pool < 0 or self.steps < 0:
            raise ConfigError(f"pool and steps must be non-negative, got {self.pool}, {self.steps}")
        if 0 < self.pool < self.keep:
            raise ConfigError(f"mine.keep ({self.keep}) exceeds mine.pool ({self.pool})")
        for name in ("state_keep", "state_starts", "state_worst", "state_steps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be non-negative, got {getattr(self, name)}")
        if self.state_step_size > 1:
            raise ConfigError(f"state_step_size must be at most 1 (box widths), "
                              f"got {self.state_step_size!r}")
        if self.state_keep > self.state_starts + self.state_worst:
            raise ConfigError(f"mine.state_keep ({self.state_keep}) exceeds the starts "
                              f"state_starts + state_worst ({self.state_starts + self.state_worst})")


@dataclass(frozen=True)
class OptimConfig:
    """Adam with learning rate `lr`, multiplied by `lr_gamma` every `lr_step_epochs` epochs;
    optional gradient-norm clipping (`grad_clip`, leave out for none)."""

    epochs: int = 30
    lr: float = 1e-3
    lr_step_epochs: int = 10
    lr_gamma: float = 0.1
    grad_clip: float | None = None

    def __post_init__(self) -> None:
        _positive(self, "epochs", "lr", "lr_step_epochs", "lr_gamma")
        if self.grad_clip is not None:
            _positive(self, "grad_clip")


@dataclass(frozen=True)
class RuntimeConfig:
    """Device, torch CPU threads, model selection on validation ("val_loss": lowest total loss;
    "val_all": highest fraction of points meeting every condition, ties by loss; "last": the
    final epoch, for losses whose total rises by design, e.g. an alpha term above alpha_low)."""

    device: Literal["cpu", "cuda"] = "cpu"
    threads: int = 1
    select_on: Literal["val_loss", "val_all", "last"] = "val_loss"

    def __post_init__(self) -> None:
        _positive(self, "threads")


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run needs; `seed` seeds initialisation, data and shuffling."""

    seed: int = 0
    system: SystemConfig = field(default_factory=SystemConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    rccm: RCCMConfig = field(default_factory=RCCMConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    data: DataConfig = field(default_factory=DataConfig)
    mine: MineConfig = field(default_factory=MineConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    domain: Any = field(default_factory=default_domain)  # of `system.name`'s registered type

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ConfigError(f"seed must be non-negative, got {self.seed}")
        if self.loss.c1_box_weight > 0 and self.system.name != "quadrotor":
            raise ConfigError("loss.c1_box_weight needs the quadrotor: the gridding box is in "
                              f"(v, roll, pitch, yaw), got system {self.system.name!r}")
        if self.mine.pool and self.mine.keep > self.data.n_train:
            raise ConfigError(f"mine.keep ({self.mine.keep}) exceeds n_train ({self.data.n_train})")
        replaced = self.mine.state_keep + (self.mine.keep if self.mine.pool else 0)
        if replaced > self.data.n_train:
            raise ConfigError(f"mined rows ({replaced}: mine.keep + mine.state_keep) exceed "
                              f"n_train ({self.data.n_train})")
        if self.mine.state_keep and self.mine.state_condition != "ccm" and not self.rccm.robust:
            raise ConfigError("mine.state_condition must be \"ccm\" for the plain CCM "
                              "(rccm.robust = false has no R1)")
        if self.mine.state_keep and not callable(getattr(self.domain, "chart", None)):
            raise ConfigError("mine.state_keep needs a domain with a chart() (state coordinates)")
        expected = domain_type(self.system.name)
        if not isinstance(self.domain, expected):
            raise ConfigError(f"domain: system {self.system.name!r} needs a [domain] table of "
                              f"kind {expected.kind!r}, got kind "
                              f"{getattr(self.domain, 'kind', type(self.domain).__name__)!r}")
        if self.loss.margin is None:  # resolve the documented default once, here
            resolved = dataclasses.replace(self.loss, margin=0.1 * self.rccm.lam)
            object.__setattr__(self, "loss", resolved)

    def to_dict(self) -> dict[str, Any]:
        """The resolved config as plain data (lists for tuples), loadable by `from_dict`."""
        return dataclass_to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """From plain data; `ConfigError` naming the dotted key on any problem.

        `data["domain"]` is read as the domain type registered for the system (`kind` optional);
        where that type has a `default()`, boxes left out keep its defaults (box by box), and a
        config without a [domain] table gets the default domain of its system.
        """
        if isinstance(data, Mapping):
            system = data.get("system", {})
            name = system.get("name", SystemConfig.name) if isinstance(system, Mapping) else None
            base = _registered_default(name) if isinstance(name, str) else None
            if isinstance(name, str) and isinstance(data.get("domain"), Mapping):
                domain = data["domain"]
                if base is not None:
                    domain = merge_overrides(base.to_dict(), domain)
                data = {**data, "domain": domain_from_dict(domain, system=name)}
            elif "domain" not in data and base is not None:
                data = {**data, "domain": base}
        return dataclass_from_dict(cls, data)


def _registered_default(system: str) -> Any:
    """The default domain of `system`'s registered domain type (its `default()` classmethod),
    or None when the type has none (then the config must give a whole [domain] table)."""
    try:
        cls = domain_type(system)
    except ConfigError:
        return None  # an unknown system: its own check names it
    make = getattr(cls, "default", None)
    return make() if callable(make) else None


def load_train_config(
    path: str | os.PathLike[str] | None, overrides: Mapping[str, Any] | None = None
) -> TrainConfig:
    """Defaults < TOML file at `path` (if given) < `overrides` (dotted keys, None skipped)."""
    data = load_toml(path) if path is not None else {}
    return TrainConfig.from_dict(merge_overrides(data, overrides or {}))

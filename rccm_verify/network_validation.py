"""Validation of network architectures: the fields of an MLP spec, the metric's `(q, m_up)` and
the fit of the controller's two nets to a system. Each problem raises one `ConfigError` line
naming the field; nothing here builds a network.
"""

from __future__ import annotations

from typing import Any, Collection, Protocol

from rccm_verify.errors import ConfigError

__all__ = ["positive_int", "check_mlp_spec", "check_metric", "check_controller"]


class _SpecFields(Protocol):
    in_indices: tuple[int, ...]
    hidden: tuple[int, ...]
    out_rows: int
    out_cols: int
    out_bias: bool
    activation: str
    paired: bool


def positive_int(value: Any) -> bool:
    """True for an `int` (not a `bool`) above zero."""
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def check_mlp_spec(spec: _SpecFields, activations: Collection[str]) -> None:
    """`ConfigError` unless `spec` has non-empty distinct non-negative `in_indices`, positive
    `hidden` widths and output sizes, boolean flags and an activation among `activations`."""
    idx = spec.in_indices
    if not isinstance(idx, tuple) or not idx:
        raise ConfigError("in_indices: expected a non-empty list of state indices")
    if any(not isinstance(i, int) or isinstance(i, bool) or i < 0 for i in idx):
        raise ConfigError(f"in_indices: expected non-negative integers, got {list(idx)}")
    if len(set(idx)) != len(idx):
        raise ConfigError(f"in_indices: repeated index in {list(idx)}")
    if not isinstance(spec.hidden, tuple) or not all(positive_int(h) for h in spec.hidden):
        raise ConfigError(f"hidden: expected positive layer widths, got {spec.hidden!r}")
    for name in ("out_rows", "out_cols"):
        if not positive_int(getattr(spec, name)):
            raise ConfigError(f"{name}: expected a positive integer, got {getattr(spec, name)!r}")
    for name in ("out_bias", "paired"):
        if not isinstance(getattr(spec, name), bool):
            raise ConfigError(f"{name}: expected true or false, got {getattr(spec, name)!r}")
    if spec.activation not in activations:
        raise ConfigError(
            f"activation: unknown {spec.activation!r} (allowed: {', '.join(activations)})"
        )


def check_metric(spec: _SpecFields, q: Any, m_up: Any) -> float:
    """`m_up` as a float after checking that `spec` gives an unpaired `Theta (q, q)` and that
    `q` is a positive integer and `m_up` positive and finite."""
    if not positive_int(q):
        raise ConfigError(f"q: expected a positive integer, got {q!r}")
    if (spec.out_rows, spec.out_cols) != (q, q):
        raise ConfigError(
            f"metric: Theta must be {q} x {q}, spec gives {spec.out_rows} x {spec.out_cols}"
        )
    if spec.paired:
        raise ConfigError("metric: the metric network cannot be paired (it depends on x only)")
    m_up = float(m_up)
    if not (0.0 < m_up < float("inf")):
        raise ConfigError(f"m_up: expected a positive finite number, got {m_up!r}")
    return m_up


def check_controller(spec_k1: _SpecFields, spec_k2: _SpecFields, n: int | None, q: int,
                     m: int) -> None:
    """`ConfigError` unless `K1 (m, H)` and `K2 (H, q)` chain and both nets read states of a
    system with `n` entries (`n = None`: chart networks, whose width the chart map checks)."""
    if spec_k1.out_rows != m:
        raise ConfigError(f"controller: K1 must have m = {m} rows, spec gives {spec_k1.out_rows}")
    if spec_k2.out_cols != q:
        raise ConfigError(f"controller: K2 must have q = {q} columns, spec gives {spec_k2.out_cols}")
    if spec_k1.out_cols != spec_k2.out_rows:
        raise ConfigError(
            f"controller: K1 columns ({spec_k1.out_cols}) must equal K2 rows ({spec_k2.out_rows})"
        )
    for name, spec in (("k1", spec_k1), ("k2", spec_k2)):
        if n is not None and max(spec.in_indices) >= n:
            raise ConfigError(f"controller: {name} in_indices exceed the state dimension {n}")

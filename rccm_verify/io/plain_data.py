"""Plain data of a checkpoint: deep copies restricted to what `torch.load(weights_only=True)`
reads back, and typed look-ups of a stored table's keys. Problems raise `CheckpointError`
naming the dotted key (`metric.q`, `controller.k1.spec`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import Tensor

from rccm_verify.errors import CheckpointError

__all__ = ["plain_copy", "need"]


def plain_copy(value: Any, where: str, *, tensors: bool = False) -> Any:
    """Deep copy of plain data (dict with str keys, list, tuple, str, int, float, bool, None);
    0-d tensors and numpy scalars become Python numbers; other tensors only if `tensors`
    (detached CPU copies). `where` is the dotted path of `value` for the error message."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, Mapping):
        bad = [k for k in value if not isinstance(k, str)]
        if bad:
            raise CheckpointError(f"{where}: keys must be strings, got {bad[0]!r}")
        return {k: plain_copy(v, f"{where}.{k}", tensors=tensors) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_copy(v, f"{where}[{i}]", tensors=tensors) for i, v in enumerate(value)]
    if isinstance(value, Tensor):
        if tensors:
            return value.detach().cpu().clone()
        if value.numel() == 1 and value.ndim == 0:
            return value.item()
    if type(value).__module__ == "numpy" and hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        return value.item()
    raise CheckpointError(f"{where}: cannot store a {type(value).__name__} (plain data only)")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def need(data: Any, key: str, kind: type | tuple[type, ...], where: str = "") -> Any:
    """`data[key]` checked to be of `kind` (a `bool` is no number); `where` is the dotted path
    of `data` ("" at the top level)."""
    if not isinstance(data, Mapping):
        raise CheckpointError(f"'{where}' must be a table, got {type(data).__name__}")
    if key not in data:
        raise CheckpointError(f"missing key '{_join(where, key)}'")
    value = data[key]
    numeric = kind in (int, float, (int, float))
    if not isinstance(value, kind) or (numeric and isinstance(value, bool)):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise CheckpointError(f"'{_join(where, key)}' must be {names}, got {type(value).__name__}")
    return value

"""Which `CellModel` holds a checkpoint: by the plant's name (`linear`, `pvtol`).

`not_applicable_reason(ckpt, domain) -> str | None` says why no model holds it ("not applicable:
..."), `model_for(ckpt, domain) -> CellModel` builds the model (`InputError` otherwise) and
`enclose(model, lo, hi, gain) -> CellBlocks` encloses its dual blocks over cells `[lo, hi]
(B, d)` (`certify.worst_case.enclosure`, `certify.worst_case.pvtol_enclosure`);
`enclose_metric(model, lo, hi) -> Interval (B, q, q)` encloses `W` alone, and
`metric_reads(model) -> (d,) bools` says which chart coordinates `W` reads and
`metric_coordinates(model) -> MetricCoordinates` which state coordinates they form.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor

from certify.gridding import interval as iv
from certify.worst_case.enclosure import CellBlocks, MetricCoordinates, enclose_cells
from certify.worst_case.enclosure import metric_coordinates as linear_coordinates
from certify.worst_case.enclosure import metric_enclosure as linear_metric
from certify.worst_case.enclosure import metric_reads as linear_reads
from certify.worst_case.model import CellModel, LinearModel
from certify.worst_case.model import not_applicable_reason as linear_reason
from certify.worst_case.pvtol_enclosure import enclose_pvtol
from certify.worst_case.pvtol_enclosure import metric_coordinates as pvtol_coordinates
from certify.worst_case.pvtol_enclosure import metric_enclosure as pvtol_metric
from certify.worst_case.pvtol_enclosure import metric_reads as pvtol_reads
from certify.worst_case.pvtol_model import PvtolModel, pvtol_reason
from rccm_verify.errors import InputError

__all__ = ["PLANTS", "enclose", "enclose_metric", "metric_coordinates", "metric_reads",
           "model_for", "not_applicable_reason"]

PLANTS = {"linear": (linear_reason, LinearModel.from_checkpoint),
          "pvtol": (pvtol_reason, PvtolModel.from_checkpoint)}


def _name(ckpt: Any) -> Any:
    return getattr(getattr(ckpt, "system", None), "name", None)


def not_applicable_reason(ckpt: Any, domain: Any) -> str | None:
    """Why `worst_case` cannot run on `ckpt` over `domain` ("not applicable: ..."), or None."""
    entry = PLANTS.get(_name(ckpt))
    if entry is None:
        return (f"not applicable: the worst case over cells supports the linear and pvtol "
                f"plants only, got {_name(ckpt)!r}")
    return entry[0](ckpt, domain)


def model_for(ckpt: Any, domain: Any) -> CellModel:
    """The plant's model of `ckpt` over `domain`; `InputError` ("not applicable: ...")."""
    reason = not_applicable_reason(ckpt, domain)
    if reason is not None:
        raise InputError(reason)
    return PLANTS[_name(ckpt)][1](ckpt, domain)


def enclose(model: CellModel, lo: Tensor, hi: Tensor, gain: Any) -> CellBlocks:
    """The dual blocks' enclosures over `[lo, hi] (B, d)` at `gain` (`lam, c, mu, alpha`)."""
    if isinstance(model, LinearModel):
        return enclose_cells(model, lo, hi, gain.lam, gain.c, gain.mu, gain.alpha)
    if isinstance(model, PvtolModel):
        return enclose_pvtol(model, lo, hi, gain.lam, gain.c, gain.mu, gain.alpha)
    raise InputError(f"no enclosure for {type(model).__name__}")


_METRIC = ((LinearModel, linear_metric, linear_reads, linear_coordinates),
           (PvtolModel, pvtol_metric, pvtol_reads, pvtol_coordinates))


def _metric_functions(model: CellModel) -> tuple[Any, Any, Any]:
    for kind, *functions in _METRIC:
        if isinstance(model, kind):
            return tuple(functions)
    raise InputError(f"no enclosure for {type(model).__name__}")


def enclose_metric(model: CellModel, lo: Tensor, hi: Tensor) -> iv.Interval:
    """The enclosure of `W (B, q, q)` alone over the cells `[lo, hi] (B, d)`."""
    return _metric_functions(model)[0](model, lo, hi)


def metric_reads(model: CellModel) -> tuple[bool, ...]:
    """`(d,)`: the chart coordinates `W` reads (`W` is constant along the others)."""
    return _metric_functions(model)[1](model)


def metric_coordinates(model: CellModel) -> MetricCoordinates:
    """The state coordinates `W` reads and the chart coordinates that form them."""
    return _metric_functions(model)[2](model)

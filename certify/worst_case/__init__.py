"""Worst case of Ccm, R1 and R2 over the whole domain by branch and bound on rigorous cell
enclosures of the dual blocks (the `linear` and `pvtol` plants).

`worst_case(ckpt, domain, lam, c, mu, alpha, max_cells=...) -> WorstCaseResult`;
`not_applicable_reason(ckpt, domain) -> str | None`. Modules: `model` (what is read of the
checkpoint, the `CellModel` protocol), `pvtol_model`, `plants` (the model by plant name),
`enclosure` (interval enclosures of the dual blocks and the congruence argument), `pvtol_enclosure`,
`bounds` (per-cell bounds and the plain evaluator's check), `search` (the refinement), `result`.
`metric_worst_case(ckpt, domain, m_low, max_cells=...) -> MetricWorstCase` is a separate, small
branch and bound of the metric's upper bound `lambda_max(W) <= 1/m_low` (`metric_cells`, over
the box of the state coordinates `W` reads: `metric_space`; `metric_result`).
"""

from certify.worst_case.bounds import CONDITIONS, Gain, cell_bounds, plain_values
from certify.worst_case.enclosure import CellBlocks, enclose_cells
from certify.worst_case.metric_cells import metric_worst_case
from certify.worst_case.metric_result import MetricCounterexample, MetricWorstCase
from certify.worst_case.model import CellModel, LinearModel
from certify.worst_case.plants import enclose_metric, metric_reads, model_for, not_applicable_reason
from certify.worst_case.pvtol_model import PvtolModel
from certify.worst_case.result import ConditionVolume, CounterexamplePoint, WorstCaseResult
from certify.worst_case.search import worst_case

__all__ = [
    "worst_case", "not_applicable_reason", "WorstCaseResult", "ConditionVolume",
    "CounterexamplePoint", "LinearModel", "Gain", "CONDITIONS", "cell_bounds", "plain_values",
    "CellBlocks", "enclose_cells", "CellModel", "PvtolModel", "model_for",
    "metric_worst_case", "MetricWorstCase", "MetricCounterexample", "enclose_metric",
    "metric_reads",
]

"""Falsification: projected gradient ascent of each RCCM condition over the domain's states,
with the `(u*, w)` box handled exactly at its vertices, and float64 confirmation of every
counterexample by the plain evaluator.
"""

from certify.falsification.result import ConditionResult, FalsificationResult, FoundPoint
from certify.falsification.search import falsify
from certify.falsification.starts import Starts, start_points

__all__ = ["ConditionResult", "FalsificationResult", "FoundPoint", "Starts", "falsify",
           "start_points"]

"""Convex synthesis of certified protocol parameters (cvxpy + Clarabel)."""

from ._pareto import ParetoRow, ParetoTable, pareto_table
from ._synthesize import DEFAULT_BETA0_MARGIN, Synthesis, beta0_minimum, synthesize
from ._theorem1 import Theorem1Frontier
from ._theorem23 import Recipe23

__all__ = [
    "DEFAULT_BETA0_MARGIN",
    "ParetoRow",
    "ParetoTable",
    "Recipe23",
    "Synthesis",
    "Theorem1Frontier",
    "beta0_minimum",
    "pareto_table",
    "synthesize",
]

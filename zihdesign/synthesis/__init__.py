"""Synthesis of certified protocol parameters: closed forms first, cvxpy + Clarabel as cross-check."""

from zihdesign.synthesis._pareto import ParetoRow, ParetoTable, pareto_table
from zihdesign.synthesis._plot import plot_pareto
from zihdesign.synthesis._synthesize import (
    DEFAULT_BETA0_MARGIN,
    DEFAULT_MARGIN,
    OBJECTIVES,
    Synthesis,
    beta0_minimum,
    synthesize,
    transmissions_to_precision,
)
from zihdesign.synthesis._theorem1 import ClosedForm1, Theorem1Frontier
from zihdesign.synthesis._theorem23 import Recipe23

__all__ = [
    "DEFAULT_BETA0_MARGIN",
    "DEFAULT_MARGIN",
    "OBJECTIVES",
    "ClosedForm1",
    "ParetoRow",
    "ParetoTable",
    "Recipe23",
    "Synthesis",
    "Theorem1Frontier",
    "beta0_minimum",
    "pareto_table",
    "plot_pareto",
    "synthesize",
    "transmissions_to_precision",
]

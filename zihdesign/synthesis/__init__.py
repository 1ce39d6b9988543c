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
from zihdesign.synthesis._weights import (
    MAX_CODESIGN_AGENTS,
    MAX_CODESIGN_EDGES,
    WeightCandidate,
    WeightSearch,
    check_codesign_size,
    search_weights,
    weight_sdp,
)

__all__ = [
    "DEFAULT_BETA0_MARGIN",
    "DEFAULT_MARGIN",
    "MAX_CODESIGN_AGENTS",
    "MAX_CODESIGN_EDGES",
    "OBJECTIVES",
    "ClosedForm1",
    "ParetoRow",
    "ParetoTable",
    "Recipe23",
    "Synthesis",
    "Theorem1Frontier",
    "WeightCandidate",
    "WeightSearch",
    "beta0_minimum",
    "check_codesign_size",
    "pareto_table",
    "plot_pareto",
    "search_weights",
    "synthesize",
    "transmissions_to_precision",
    "weight_sdp",
]

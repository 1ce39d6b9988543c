"""Agent models: linear discrete-time agents and uncertain strict-feedback agents."""

from ._equations import FUNCTIONS, expression_to_text, parse_expression, validate_name
from ._initial import InitialSet, sup_abs_linear_over_box
from ._linear import (
    CanonicalForm,
    LinearPlant,
    controllability_matrix,
    h_values,
    predicted_consensus_state,
    predicted_consensus_state_user,
    warn_if_trivial,
)
from ._strict_feedback import StrictFeedbackPlant, h_from_rho

__all__ = [
    "FUNCTIONS",
    "CanonicalForm",
    "InitialSet",
    "LinearPlant",
    "StrictFeedbackPlant",
    "controllability_matrix",
    "expression_to_text",
    "h_from_rho",
    "parse_expression",
    "h_values",
    "predicted_consensus_state",
    "predicted_consensus_state_user",
    "sup_abs_linear_over_box",
    "validate_name",
    "warn_if_trivial",
]

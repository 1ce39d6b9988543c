"""Agent models: linear discrete-time agents and uncertain strict-feedback agents."""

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

__all__ = [
    "CanonicalForm",
    "InitialSet",
    "LinearPlant",
    "controllability_matrix",
    "h_values",
    "predicted_consensus_state",
    "predicted_consensus_state_user",
    "sup_abs_linear_over_box",
    "warn_if_trivial",
]

"""Agent models: linear discrete-time agents and uncertain strict-feedback agents.

The names are imported on first use (PEP 562): linear agents need neither sympy nor
casadi, which only the strict-feedback modules load.
"""

from typing import TYPE_CHECKING

_LAZY = {
    "FUNCTIONS": "._equations",
    "expression_to_text": "._equations",
    "parse_expression": "._equations",
    "validate_name": "._equations",
    "InitialSet": "._initial",
    "sup_abs_linear_over_box": "._initial",
    "CanonicalForm": "._linear",
    "LinearPlant": "._linear",
    "controllability_matrix": "._linear",
    "h_values": "._linear",
    "predicted_consensus_state": "._linear",
    "predicted_consensus_state_user": "._linear",
    "warn_if_trivial": "._linear",
    "StrictFeedbackPlant": "._strict_feedback",
    "NormalForm": "._normal_form",
    "h_from_rho": "._normal_form",
}

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from zihdesign.plant._equations import (
        FUNCTIONS,
        expression_to_text,
        parse_expression,
        validate_name,
    )
    from zihdesign.plant._initial import InitialSet, sup_abs_linear_over_box
    from zihdesign.plant._linear import (
        CanonicalForm,
        LinearPlant,
        controllability_matrix,
        h_values,
        predicted_consensus_state,
        predicted_consensus_state_user,
        warn_if_trivial,
    )
    from zihdesign.plant._normal_form import NormalForm, h_from_rho
    from zihdesign.plant._strict_feedback import StrictFeedbackPlant


def __getattr__(name: str):
    import importlib

    where = _LAZY.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(where, __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "FUNCTIONS",
    "CanonicalForm",
    "InitialSet",
    "LinearPlant",
    "NormalForm",
    "StrictFeedbackPlant",
    "controllability_matrix",
    "expression_to_text",
    "h_from_rho",
    "h_values",
    "parse_expression",
    "predicted_consensus_state",
    "predicted_consensus_state_user",
    "sup_abs_linear_over_box",
    "validate_name",
    "warn_if_trivial",
]

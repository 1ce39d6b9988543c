"""The conditions of Theorems 1-3 and the certificates built from them."""

from zihdesign.theorems import _quantities as quantities
from zihdesign.theorems._certify import (
    THEOREMS,
    Certificate,
    Condition,
    EsoHeadroom,
    beta0_infimum,
    certify,
)

__all__ = [
    "THEOREMS",
    "Certificate",
    "Condition",
    "EsoHeadroom",
    "beta0_infimum",
    "certify",
    "quantities",
]

"""The conditions of Theorems 1-3 and the certificates built from them."""

from zihdesign.theorems import _quantities as quantities
from zihdesign.theorems._certify import (
    THEOREMS,
    Certificate,
    Condition,
    EsoHeadroom,
    beta0_infimum,
    certify,
    evaluation_points,
)
from zihdesign.theorems._family import FamilyCertificate, certify_family

__all__ = [
    "THEOREMS",
    "Certificate",
    "Condition",
    "EsoHeadroom",
    "FamilyCertificate",
    "beta0_infimum",
    "certify",
    "certify_family",
    "evaluation_points",
    "quantities",
]

"""The conditions of Theorems 1-3 and the certificates built from them."""

from zihdesign.theorems import _quantities as quantities
from zihdesign.theorems._baseline import BaselineCheck, check_baseline, feng_ishii_level_bound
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
    "BaselineCheck",
    "Certificate",
    "Condition",
    "EsoHeadroom",
    "FamilyCertificate",
    "beta0_infimum",
    "certify",
    "certify_family",
    "check_baseline",
    "evaluation_points",
    "feng_ishii_level_bound",
    "quantities",
]

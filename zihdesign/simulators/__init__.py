"""Deprecated alias kept for one release: use :mod:`zihdesign.sim` (engines) and
:mod:`zihdesign` / :mod:`zihdesign.workflow` (Spec-level simulation and studies)."""

import warnings

from zihdesign.protocol import bits_per_sample, quantize
from zihdesign.sim import (
    DIVERGENCE_THRESHOLD,
    SUMMARY_KEYS,
    LinearSimulation,
    consensus_limit,
    simulate_feng_ishii,
    simulate_zih_canonical,
    simulate_zih_linear,
)
from zihdesign.workflow import (
    DosSweep,
    MarginStudy,
    Verification,
    dos_level_sweep,
    empirical_margins,
    feng_ishii_level_bound,
    simulate,
)

warnings.warn(
    "zihdesign.simulators is deprecated and will be removed in 0.3: import the engines from "
    "zihdesign.sim and simulate/Verification/dos_level_sweep/empirical_margins from zihdesign",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = [
    "DIVERGENCE_THRESHOLD",
    "SUMMARY_KEYS",
    "DosSweep",
    "LinearSimulation",
    "MarginStudy",
    "Verification",
    "bits_per_sample",
    "consensus_limit",
    "dos_level_sweep",
    "empirical_margins",
    "feng_ishii_level_bound",
    "quantize",
    "simulate",
    "simulate_feng_ishii",
    "simulate_zih_canonical",
    "simulate_zih_linear",
]

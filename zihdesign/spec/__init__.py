"""Spec files (TOML, version 1)."""

from zihdesign.spec._load import MAX_SPEC_BYTES, load_spec, spec_hash
from zihdesign.spec._schema import (
    BaselineSection,
    BaselineTuneSection,
    DesignSection,
    GraphSection,
    InitialSection,
    NetworkSection,
    SimulateSection,
    Spec,
    SpectralBoxSection,
)
from zihdesign.spec._toml import dump_spec_toml

__all__ = [
    "MAX_SPEC_BYTES",
    "BaselineSection",
    "BaselineTuneSection",
    "DesignSection",
    "GraphSection",
    "InitialSection",
    "NetworkSection",
    "SimulateSection",
    "Spec",
    "SpectralBoxSection",
    "dump_spec_toml",
    "load_spec",
    "spec_hash",
]

"""Spec files (TOML, version 1)."""

from zihdesign.spec._load import load_spec, spec_hash
from zihdesign.spec._schema import (
    DesignSection,
    GraphSection,
    InitialSection,
    NetworkSection,
    SimulateSection,
    Spec,
)

__all__ = [
    "DesignSection",
    "GraphSection",
    "InitialSection",
    "NetworkSection",
    "SimulateSection",
    "Spec",
    "load_spec",
    "spec_hash",
]

"""Simulation engines: pure functions of the model, the Laplacian, the protocol parameters,
the success pattern and the initial states (no Spec is seen here).

- :func:`simulate_zih_canonical`, :func:`simulate_zih_linear` -- the zooming-in-and-holding
  protocol (101) for known linear agents, vectorized over agents and Monte-Carlo runs.
- :func:`simulate_feng_ishii` -- the zooming-in/zooming-out baseline (124), (125), (130).
- :class:`LinearSimulation` -- the linear result (summary, trajectories, ``plot()``).
- :class:`SimulationResult` -- the interface every simulation result implements.
- :func:`consensus_limit` -- the final consensus state (127).

See ``docs/simulation.md``; the Spec-level entry point is :func:`zihdesign.simulate`.
"""

from zihdesign.protocol import bits_per_sample, quantize
from zihdesign.sim._baseline import simulate_feng_ishii
from zihdesign.sim._interface import SIGNALS, SimulationResult
from zihdesign.sim._linear import (
    DIVERGENCE_THRESHOLD,
    consensus_limit,
    simulate_zih_canonical,
    simulate_zih_linear,
)
from zihdesign.sim._result import SUMMARY_KEYS, LinearSimulation

__all__ = [
    "DIVERGENCE_THRESHOLD",
    "SIGNALS",
    "SUMMARY_KEYS",
    "LinearSimulation",
    "SimulationResult",
    "bits_per_sample",
    "consensus_limit",
    "quantize",
    "simulate_feng_ishii",
    "simulate_zih_canonical",
    "simulate_zih_linear",
]

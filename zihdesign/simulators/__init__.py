"""Vectorized verification simulators for known linear agents (Section IV).

- :func:`simulate_zih_canonical` -- the zooming-in-and-holding protocol (101) with the
  encoder/decoder of Section IV and the scaling function (100)/(82), in canonical
  coordinates; vectorized over agents and a batch of Monte-Carlo runs.
- :func:`simulate_zih_linear` -- the same for agents in the user's coordinates
  (``x_c = P x``).
- :func:`simulate_feng_ishii` -- the zooming-in/zooming-out baseline (124), (125), (130).
- :class:`LinearSimulation` -- the result (summary figures, trajectories, ``plot()``).
- :func:`quantize`, :func:`bits_per_sample` -- the quantizer (20) and its bit count.
- :func:`consensus_limit` -- the final consensus state (127).

See ``docs/simulation.md``.
"""

from ._baseline import simulate_feng_ishii
from ._linear import (
    DIVERGENCE_THRESHOLD,
    consensus_limit,
    simulate_zih_canonical,
    simulate_zih_linear,
)
from ._margins import MarginStudy, empirical_margins
from ._quantizer import bits_per_sample, quantize
from ._result import SUMMARY_KEYS, LinearSimulation
from ._sweep import DosSweep, dos_level_sweep, feng_ishii_level_bound
from ._verify import Verification, simulate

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

"""The zooming-in-and-holding law itself, each piece once (Sections III and IV).

Every piece has a numpy form (the linear engines, the tests) and, where the compiled
nonlinear simulator needs it, a CasADi form next to it (casadi is imported only when
such a form is called).

- :func:`quantize`, :func:`quantize_casadi`, :func:`quantize_into` -- the uniform
  quantizer (20) and its vector form Q; :func:`bits_per_sample` -- its bit count.
- :func:`log_zoom_rate`, :func:`zoom_count`, :func:`scaling`, :func:`scaling_casadi`,
  :func:`beta_sequence` -- the zoom-in/hold scaling function (82), (100) (and the floor of
  (40)) in one exact log form, with ``1 - gamma1`` carried exactly.
- :func:`consensus_term`, :func:`consensus_term_casadi`, :func:`coupling_operator` -- the
  consensus law ``-c L chi`` of (16), (39), (101); :func:`consensus_limit`,
  :func:`limit_direction` -- the final consensus state (127).

Examples
--------
>>> from zihdesign.protocol import bits_per_sample, quantize, beta_sequence
>>> quantize([0.49, 0.5, 9.0], 3).tolist(), bits_per_sample(3)
([0.0, 1.0, 3.0], 3)
>>> beta_sequence(1.0, 0.5, [True, False, True]).tolist()
[1.0, 1.0, 0.5]
"""

from zihdesign.protocol._consensus import (
    consensus_limit,
    consensus_term,
    consensus_term_casadi,
    coupling_operator,
    limit_direction,
)
from zihdesign.protocol._quantizer import bits_per_sample, quantize, quantize_casadi, quantize_into
from zihdesign.protocol._scaling import (
    beta_sequence,
    log_zoom_rate,
    scaling,
    scaling_casadi,
    zoom_count,
)

__all__ = [
    "beta_sequence",
    "bits_per_sample",
    "consensus_limit",
    "consensus_term",
    "consensus_term_casadi",
    "coupling_operator",
    "limit_direction",
    "log_zoom_rate",
    "quantize",
    "quantize_casadi",
    "quantize_into",
    "scaling",
    "scaling_casadi",
    "zoom_count",
]

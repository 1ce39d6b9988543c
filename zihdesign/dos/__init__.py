"""DoS attack models and patterns for the zooming-in-and-holding protocol.

Transmission attempts happen at ``t = kT``; a :class:`DosPattern` records which ones
succeeded (``k`` in H_v). Attempt 0 always succeeds (the paper's v0 = 0) and DoS hits
all links at once. Models draw patterns one at a time (``sample``) or as a Monte-Carlo
batch (``sample_batch``); :func:`make_dos_model` builds a model from a ``[dos]`` table.
"""

from zihdesign.dos._base import DosModel
from zihdesign.dos._models import (
    PAPER_VB_FAILED,
    Bernoulli,
    BoundedLosses,
    FailedInstants,
    GilbertElliott,
    NoDos,
    Periodic,
    SustainedAttack,
)
from zihdesign.dos._pattern import (
    DosPattern,
    batch_summary,
    failure_runs,
    failure_spans,
    longest_failure_run,
    shade_attacks,
)
from zihdesign.dos._persis_tesi import (
    PersisTesi,
    PersisTesiFigures,
    persis_tesi_figures,
    persis_tesi_omega,
)
from zihdesign.dos._spec import MODEL_KEYS, MODELS, PAPER_SCENARIOS, make_dos_model

__all__ = [
    "MODELS",
    "MODEL_KEYS",
    "PAPER_SCENARIOS",
    "PAPER_VB_FAILED",
    "Bernoulli",
    "BoundedLosses",
    "DosModel",
    "DosPattern",
    "FailedInstants",
    "GilbertElliott",
    "NoDos",
    "Periodic",
    "PersisTesi",
    "PersisTesiFigures",
    "SustainedAttack",
    "batch_summary",
    "failure_runs",
    "failure_spans",
    "longest_failure_run",
    "make_dos_model",
    "persis_tesi_figures",
    "persis_tesi_omega",
    "shade_attacks",
]

"""Verification: a design simulated under the spec's DoS attack (see :func:`verify_design`).

:func:`~zihdesign.simulate` itself lives in :mod:`zihdesign.workflow._simulate`; the
result classes :class:`Verification` and :class:`SavedSimulation` in
:mod:`zihdesign.workflow._results`.
"""

from __future__ import annotations

from dataclasses import replace

from zihdesign.workflow._blocks import VerificationRecord
from zihdesign.workflow._results import SavedSimulation, Verification
from zihdesign.workflow._simulate import simulate

__all__ = ["SavedSimulation", "Verification", "verify_design"]

def verify_design(
    problem,
    design,
    *,
    runs=None,
    seed=None,
    steps=None,
    baseline=None,
    tolerance=None,
    progress=False,
    record=None,
    max_memory=None,
):
    """Simulate ``design`` on ``problem`` and return it with ``verification`` filled in.

    Parameters are those of :func:`~zihdesign.simulate`; the problem is not rebuilt and
    the design's frozen ESO settings are used (nothing is tuned here).
    """
    v = simulate(
        problem,
        runs=runs,
        seed=seed,
        steps=steps,
        baseline=baseline,
        design=design,
        tolerance=tolerance,
        progress=progress,
        record=record,
        max_memory=max_memory,
    )
    return replace(design, verification=VerificationRecord(run=v))

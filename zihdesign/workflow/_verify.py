"""Verification: a design simulated under the spec's DoS attack (see :func:`verify_design`).

:func:`~zihdesign.simulate` itself lives in :mod:`zihdesign.workflow._simulate`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign.workflow._blocks import VerificationRecord

__all__ = ["SavedSimulation", "Verification", "verify_design"]

SIMULATION_JSON = "simulation.json"
TRAJECTORIES_NPZ = "trajectories.npz"
CONSENSUS_PNG = "consensus.png"


@dataclass(frozen=True, eq=False)
class SavedSimulation:
    """A simulation set read back by :meth:`Verification.load` (hashes checked).

    Attributes
    ----------
    folder : Path
    summary : dict
        simulation.json (with its ``outputs`` block).
    arrays : dict of numpy.ndarray
        trajectories.npz (the baseline's arrays are prefixed ``baseline_``).
    """

    folder: Path
    summary: dict
    arrays: dict = field(repr=False)


@dataclass(frozen=True, eq=False)
class Verification:
    """A design simulated under attack.

    Attributes
    ----------
    design : Design
        The design that was simulated (certified or not).
    result : LinearSimulation or NonlinearSimulation
        All runs (trajectories kept for small batches).
    baseline : LinearSimulation or None
        The Feng-Ishii baseline on the same patterns and initial states.
    trace : LinearSimulation or NonlinearSimulation
        Run 0 with full trajectories (for the figure and trajectories.npz).
    baseline_trace : LinearSimulation or None
    dos : dict
        The attack model's table and the seeds used.
    """

    design: Any
    result: Any
    baseline: Any
    trace: Any
    baseline_trace: Any
    dos: dict

    def summary(self) -> dict[str, Any]:
        """The simulation.json content."""
        out = dict(self.result.summary())
        out["scheme"] = "zooming-in-and-holding"
        out["certified"] = bool(self.design.certified)
        out["dos"] = dict(self.dos)
        if self.baseline is not None:
            b = dict(self.baseline.summary())
            b["scheme"] = "feng-ishii"
            out["baseline"] = b
        return out

    def save(self, out: str | Path) -> dict[str, Path]:
        """Write simulation.json, trajectories.npz and consensus.png into ``out`` as one set.

        The three files are staged in ``out/.staging-<pid>-<random>/`` and published
        together (see :mod:`zihdesign._core.io`): simulation.json is renamed in last and its
        ``outputs`` block records the sha256 of the other two, which
        :meth:`load` checks. An error or interrupt before the publish leaves ``out``
        with its old set and no temporary file.

        Returns
        -------
        dict
            ``{"json": path, "npz": path, "png": path}``.
        """
        from zihdesign._core.io import lock, stage

        summary = self.summary()
        with lock(out), stage(out, SIMULATION_JSON) as st:
            self._write_npz(st.path(TRAJECTORIES_NPZ), st.folder)
            fig = self.plot()
            try:
                fig.savefig(st.path(CONSENSUS_PNG), dpi=120, format="png")
            finally:
                import matplotlib.pyplot as plt

                plt.close(fig)
            paths = st.publish(summary)
        return {"json": paths[SIMULATION_JSON], "npz": paths[TRAJECTORIES_NPZ],
                "png": paths[CONSENSUS_PNG]}

    def _write_npz(self, target: Path, scratch: Path) -> None:
        if self.baseline_trace is None:
            self.trace.save_npz(target)
            return
        # both traces go into one file; the baseline's arrays get a "baseline_" prefix
        ours, theirs = scratch / "ours-part.npz", scratch / "baseline-part.npz"
        self.trace.save_npz(ours)
        self.baseline_trace.save_npz(theirs)
        with np.load(ours, allow_pickle=False) as z:
            data = dict(z)
        with np.load(theirs, allow_pickle=False) as z:
            data.update({f"baseline_{k}": v for k, v in z.items()})
        ours.unlink()
        theirs.unlink()
        np.savez(target, **data)

    @staticmethod
    def load(out: str | Path) -> SavedSimulation:
        """Read a set written by :meth:`save`, checking that its files belong together.

        Parameters
        ----------
        out : path
            The folder holding simulation.json (or the simulation.json itself).

        Returns
        -------
        SavedSimulation
            The summary and the trajectory arrays (not a re-runnable Verification:
            simulation.json keeps the summary, not the design objects).

        Raises
        ------
        OutputError
            simulation.json is missing or unreadable, or trajectories.npz /
            consensus.png do not match the sha256 it records (files of two runs).
        """
        import io

        from zihdesign._core.io import check_outputs, read_json, read_verified

        out = Path(out)
        folder = out.parent if out.name == SIMULATION_JSON else out
        summary = read_json(folder / SIMULATION_JSON)  # errors name the file
        check_outputs(folder, summary, SIMULATION_JSON)
        # the arrays come from the very bytes whose sha256 was checked
        raw = read_verified(folder, summary, SIMULATION_JSON, TRAJECTORIES_NPZ)
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return SavedSimulation(folder, summary, arrays)

    def plot(self, **kw):
        """delta_i1(k) (linear) or y_i(t) (nonlinear) with failed attempts shaded."""
        if self.baseline_trace is not None:
            return self.trace.plot(baseline=self.baseline_trace, **kw)
        return self.trace.plot(**kw)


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
    # imported here only while Verification is defined in this module (it moves to
    # workflow/_results.py); then this import goes to the top
    from zihdesign.workflow._simulate import simulate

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

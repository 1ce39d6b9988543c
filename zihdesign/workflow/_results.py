"""The result objects of the workflow: a verified design and a batch of nonlinear runs.

:class:`Verification` (a design simulated under its spec's attack, what
:func:`zihdesign.simulate` returns), :class:`SavedSimulation` (a simulation set read back
from disk) and :class:`NonlinearRuns` (the nonlinear runs of one verification).
:class:`Verification` and :class:`NonlinearRuns` implement the one simulation-result
interface :class:`zihdesign.sim._interface.SimulationResult`.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from zihdesign._core.fmt import Summary
from zihdesign._core.io import check_outputs, lock, read_json, read_verified, stage, to_jsonable
from zihdesign.errors import SimulationError
from zihdesign.sim._interface import SimulationResult, check_run, check_signal, summary_lines
from zihdesign.sim._nonlinear_result import RECORDABLE, residual_consensus_error

if TYPE_CHECKING:
    from zihdesign.workflow._design import Design

__all__ = [
    "CONSENSUS_PNG",
    "SIMULATION_JSON",
    "TRAJECTORIES_NPZ",
    "NonlinearRuns",
    "SavedSimulation",
    "Verification",
]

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
    """A design simulated under attack; itself a :class:`SimulationResult`.

    The interface's figures (``runs``, ``final_consensus_error``, ``failure_spans``, ...)
    are those of ``result`` (all runs); ``time`` and run 0's signals come from ``trace``.

    Attributes
    ----------
    design : Design
        The design that was simulated (certified or not).
    result : SimulationResult
        All runs (trajectories kept for small batches): a LinearSimulation or NonlinearRuns.
    baseline : SimulationResult or None
        The Feng-Ishii baseline on the same patterns and initial states.
    trace : SimulationResult
        Run 0 with full trajectories (for the figure and trajectories.npz).
    baseline_trace : SimulationResult or None
    dos : dict
        The attack model's table and the seeds used.
    """

    design: Design
    result: SimulationResult
    baseline: SimulationResult | None
    trace: SimulationResult
    baseline_trace: SimulationResult | None
    dos: dict

    # the interface (zihdesign.sim._interface) ---------------------------------------------
    @property
    def scheme(self) -> str:
        """The scheme of ``result`` (``"zih"``)."""
        return self.result.scheme

    @property
    def dt(self) -> float:
        """Sampling period T in seconds."""
        return self.trace.dt

    @property
    def time(self) -> np.ndarray:
        """The trace's recorded instants in seconds."""
        return self.trace.time

    @property
    def recorded_attempts(self) -> np.ndarray:
        """The trace's recorded attempt indices."""
        return self.trace.recorded_attempts

    @property
    def runs(self) -> int:
        """Monte-Carlo runs."""
        return self.result.runs

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return self.result.n_agents

    @property
    def steps(self) -> int:
        """Attempts simulated after the initial instant."""
        return self.result.steps

    @property
    def final_consensus_error(self) -> np.ndarray:
        """``(runs,)`` final consensus errors."""
        return self.result.final_consensus_error

    @property
    def consensus_reached(self) -> np.ndarray:
        """``(runs,)`` bool."""
        return self.result.consensus_reached

    def failure_spans(self, run: int = 0) -> list[tuple[float, float]]:
        """``(start, width)`` in seconds of each run of failed attempts of run ``run``."""
        return self.result.failure_spans(run)

    def stopped_at(self, run: int = 0) -> int | None:
        """Attempt at which run ``run`` diverged, None if it did not."""
        return self.result.stopped_at(run)

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """Recorded signal ``name`` of run ``run`` on :attr:`time` (run 0 from ``trace``;
        another run only if ``result`` recorded it on the same instants), or None."""
        check_signal(name, run, self.runs)
        if run == 0:
            return self.trace.signal(name, 0)
        if not np.array_equal(self.result.recorded_attempts, self.recorded_attempts):
            return None
        return self.result.signal(name, run)

    def summary(self) -> Summary:
        """The simulation.json content; prints as ``zihdesign simulate`` reports it."""
        out = self.result.summary().to_dict()
        out["scheme"] = "zooming-in-and-holding"
        out["certified"] = bool(self.design.certified)
        out["dos"] = dict(self.dos)
        if self.baseline is not None:
            b = self.baseline.summary().to_dict()
            b["scheme"] = "feng-ishii"
            out["baseline"] = b
        lines = [f"design: {self.design!r}",
                 *summary_lines(out, T=float(self.design.parameters.T),
                                steps=self.dos.get("steps"))]
        return Summary(out, lines)

    def to_dict(self) -> dict[str, Any]:
        """The simulation.json content (JSON-ready)."""
        return to_jsonable(self.summary().to_dict(), nan="keep")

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
        summary = self.summary().to_dict()
        with lock(out), stage(out, SIMULATION_JSON) as st:
            self._write_npz(st.path(TRAJECTORIES_NPZ), st.folder)
            fig = self.plot()
            try:
                fig.savefig(st.path(CONSENSUS_PNG), dpi=120, format="png")
            finally:
                fig.close()  # made for the file: no pyplot figure left behind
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
        out = Path(out)
        folder = out.parent if out.name == SIMULATION_JSON else out
        summary = read_json(folder / SIMULATION_JSON)  # errors name the file
        check_outputs(folder, summary, SIMULATION_JSON)
        # the arrays come from the very bytes whose sha256 was checked
        raw = read_verified(folder, summary, SIMULATION_JSON, TRAJECTORIES_NPZ)
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return SavedSimulation(folder, summary, arrays)

    def plot(self, kind: str | None = None, **kw: Any) -> Any:
        """delta_i1(kT) (linear) or y_i(t) (nonlinear) against t in seconds, failed attempts
        shaded; with a baseline both side by side.

        Parameters
        ----------
        kind : {"outputs", "eso"}, optional
            Nonlinear designs only: the outputs (Figs. 2 and 4, the default) or one
            agent's ESO estimates (``"eso"``, Fig. 3; ``agent=`` picks the agent).
        **kw
            Passed to the trace's ``plot`` (``run``, ``ax``, ``titles``, ``agent``, ...).

        Returns
        -------
        ResultPlot
            A pyplot figure (Jupyter displays it), its axes and lines.
        """
        if kind is not None:
            if not isinstance(self.trace, NonlinearRuns):
                raise SimulationError(
                    f"kind={kind!r} is for nonlinear designs; a linear verification draws "
                    "delta_i1(kT) only", field="plot.kind")
            kw["kind"] = kind
        if self.baseline_trace is not None:
            return self.trace.plot(baseline=self.baseline_trace, **kw)
        return self.trace.plot(**kw)



@dataclass(frozen=True, eq=False)
class NonlinearRuns:
    """One or more nonlinear closed-loop runs, as one :class:`SimulationResult`.

    ``time`` and ``recorded_attempts`` are run 0's (the trace, recorded finely); another
    run's :meth:`signal` is given only when it was recorded on the same instants.

    Attributes
    ----------
    results : tuple of NonlinearSimulationResult
    batched : bool
        Whether :meth:`summary` reports per-run lists and an ``aggregate``.
    eso : dict
        The ESO settings used (``eps``, ``l``, ``M``, ``source``).
    """

    results: tuple
    batched: bool
    eso: dict = field(default_factory=dict)

    @property
    def runs(self) -> int:
        """Number of runs."""
        return len(self.results)

    # the interface (zihdesign.sim._interface) ---------------------------------------------
    @property
    def scheme(self) -> str:
        """``"zih"``."""
        return self.results[0].scheme

    @property
    def dt(self) -> float:
        """Sampling period T in seconds."""
        return self.results[0].dt

    @property
    def time(self) -> np.ndarray:
        """Run 0's recorded instants in seconds."""
        return self.results[0].time

    @property
    def recorded_attempts(self) -> np.ndarray:
        """Run 0's recorded attempt indices."""
        return self.results[0].recorded_attempts

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return self.results[0].n_agents

    @property
    def steps(self) -> int:
        """Attempts after the initial instant."""
        return self.results[0].steps

    @property
    def final_consensus_error(self) -> np.ndarray:
        """``(runs,)`` final ``max_{i,j} |y_i - y_j|``."""
        return np.concatenate([r.final_consensus_error for r in self.results])

    @property
    def consensus_reached(self) -> np.ndarray:
        """``(runs,)`` bool."""
        return np.concatenate([r.consensus_reached for r in self.results])

    def failure_spans(self, run: int = 0) -> list[tuple[float, float]]:
        """``(start, width)`` in seconds of each run of failed attempts of run ``run``."""
        check_run(run, self.runs)
        return self.results[run].failure_spans()

    def stopped_at(self, run: int = 0) -> int | None:
        """Attempt at which run ``run`` diverged, None if it did not."""
        check_run(run, self.runs)
        return self.results[run].stopped_at()

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """Recorded signal ``name`` of run ``run`` on :attr:`time`, or None."""
        check_signal(name, run, self.runs)
        res = self.results[run]
        if run and not np.array_equal(res.recorded_attempts, self.recorded_attempts):
            return None  # recorded on other instants than run 0's
        return res.signal(name)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: every run's :meth:`NonlinearSimulationResult.to_dict`, the ESO
        settings and the summary."""
        return {
            "kind": "zihdesign.workflow.nonlinear_runs",
            "batched": self.batched,
            "eso": to_jsonable(self.eso, nan="keep"),
            "summary": to_jsonable(self._summary_data(), nan="keep"),
            "results": [r.to_dict() for r in self.results],
        }

    def _run_summary(self, i: int) -> dict[str, Any]:
        res = self.results[i]
        s = res.summary().to_dict()
        resid = residual_consensus_error(res)
        s["residual_consensus_error"] = resid if math.isfinite(resid) else None
        s["consensus_held_final_window"] = bool(resid <= s["consensus_tolerance"])
        return s

    def summary(self) -> Summary:
        """simulation.json figures: the simulator's summary keys (which include the linear
        ones), ``residual_consensus_error`` (max spread of y over the last 10 % of the
        horizon) and ``eso``; for a batch per-run lists plus ``runs`` and ``aggregate``."""
        data = self._summary_data()
        return Summary(data, summary_lines(data, T=self.dt, steps=self.steps),
                       title=f"nonlinear zih simulation, {self.runs} run(s), N = {self.n_agents}")

    def _summary_data(self) -> dict[str, Any]:
        per = [self._run_summary(i) for i in range(self.runs)]
        if not self.batched:
            out = per[0]
            out["eso"] = dict(self.eso)
            return out
        shared = (
            "horizon",
            "bits_per_link_per_attempt",
            "consensus_tolerance",
            "eso_transient_tau0",
            "predicted_consensus_state",
        )
        out: dict[str, Any] = {
            key: per[0][key] if key in shared else [d[key] for d in per] for key in per[0]
        }
        reached = np.array([d["consensus_reached"] for d in per])
        final = np.array([d["final_consensus_error"] for d in per], dtype=float)
        resid = np.array(
            [
                np.inf if d["residual_consensus_error"] is None else d["residual_consensus_error"]
                for d in per
            ],
            dtype=float,
        )
        qmax = np.array([d["max_quantizer_argument"] for d in per], dtype=float)
        out["runs"] = self.runs
        out["eso"] = dict(self.eso)
        out["aggregate"] = {
            "consensus_rate": float(np.mean(reached)),
            "runs_reaching_consensus": int(np.count_nonzero(reached)),
            "worst_final_consensus_error": float(np.max(final)),
            "median_final_consensus_error": float(np.median(final)),
            "worst_residual_consensus_error": (
                float(np.max(resid)) if np.all(np.isfinite(resid)) else None
            ),
            "runs_with_saturation": int(sum(d["quantizer_saturations"] > 0 for d in per)),
            "max_quantizer_argument": float(np.max(qmax)) if qmax.size else None,
            "diverged_runs": int(sum(d["status"] != "ok" for d in per)),
            "mean_dos_fraction": float(np.mean([d["dos_fraction"] for d in per])),
            "max_consecutive_losses": int(max(d["max_consecutive_losses"] for d in per)),
            "runs_with_eso_saturation_after_transient": int(
                sum(d["eso_saturation_after_transient"] for d in per)
            ),
            "worst_eso_error_after_transient": float(
                max(d["eso_error_after_transient"] for d in per)
            ),
        }
        return out

    def plot(self, kind: str = "outputs", *, run: int = 0, **kw):
        """y_i(t) of run ``run``, failed attempts shaded (``kind="eso"``: rho_j and rho_hat_j).

        Returns
        -------
        ResultPlot
            See :meth:`zihdesign.sim.NonlinearSimulationResult.plot`.
        """
        check_run(run, self.runs)
        return self.results[run].plot(kind, **kw)

    def save_npz(self, path: str | Path) -> Path:
        """Write run 0's recorded arrays, per-run figures and a JSON ``meta`` to ``path``."""
        path = Path(path)
        first = self.results[0]
        arrays: dict[str, np.ndarray] = {}
        for name in ("t", "k", "y", "beta", "dos", *RECORDABLE):
            arr = getattr(first, name, None)
            if arr is not None:
                arrays[name] = np.asarray(arr)
        arrays["success"] = np.asarray(first.success)
        if self.runs > 1:
            per = [self._run_summary(i) for i in range(self.runs)]
            arrays["runs_final_consensus_error"] = np.array(
                [d["final_consensus_error"] for d in per], dtype=float
            )
            arrays["runs_residual_consensus_error"] = np.array(
                [
                    np.inf
                    if d["residual_consensus_error"] is None
                    else d["residual_consensus_error"]
                    for d in per
                ],
                dtype=float,
            )
            arrays["runs_diverged"] = np.array([d["status"] != "ok" for d in per])
        meta = {
            "summary": to_jsonable(self._summary_data(), nan="keep"),
            "params": to_jsonable(first.params, nan="keep"),
            "eso": to_jsonable(self.eso, nan="keep"),
        }
        np.savez(path, meta=np.array(json.dumps(meta, allow_nan=True)), **arrays)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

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
from zihdesign.errors import OutputError, SimulationError
from zihdesign.sim._beyond import not_covered_line
from zihdesign.sim._interface import (
    LINEAR_SHARED,
    NONLINEAR_SHARED,
    SIMULATION_FORMAT,
    TOP_LEVEL,
    SimulationResult,
    TimeResponseExports,
    batch_form,
    check_run,
    check_signal,
    run_figures,
    summary_lines,
    upgrade_summary,
)
from zihdesign.sim._nonlinear_result import residual_consensus_error
from zihdesign.theorems import BaselineCheck

if TYPE_CHECKING:
    from zihdesign.workflow._design import Design

__all__ = [
    "CONSENSUS_PNG",
    "SIMULATION_JSON",
    "TRAJECTORIES_FORMAT",
    "TRAJECTORIES_NPZ",
    "NonlinearRuns",
    "SavedSimulation",
    "Verification",
    "upgrade_arrays",
    "write_trajectories",
]

SIMULATION_JSON = "simulation.json"
TRAJECTORIES_NPZ = "trajectories.npz"
CONSENSUS_PNG = "consensus.png"


#: trajectories.npz format: 2 holds every recorded run, time last (docs/simulation-json.md).
TRAJECTORIES_FORMAT = 2
#: trajectories.npz names of the interface's signals (zihdesign.sim._interface.SIGNALS).
_NPZ_NAMES = {
    "state": "states",
    "output": "outputs",
    "beta": "beta",
    "disagreement": "disagreement",
    "quantizer_argument": "quantizer_argument",
    "eso_error": "eso_error",
}


def _time_last(res: Any, name: str) -> np.ndarray | None:
    """Signal ``name`` of every run of ``res``: run axis first, time last."""
    per = [res.signal(name, i) for i in range(res.runs)]
    if any(a is None for a in per):
        return None
    return np.stack([np.moveaxis(np.asarray(a), 0, -1) for a in per])


def write_trajectories(target: Path, result: Any, baseline: Any = None, *,
                       meta: dict | None = None) -> Path:
    """Write trajectories.npz (format 2): every recorded run of ``result``, time last.

    Arrays: ``format_version``, ``T``, ``time`` and ``attempt`` ``(n_rec,)``, ``success``
    ``(runs, steps + 1)``, and each recorded signal with the run axis first and time
    last: ``states`` ``(runs, N, r, n_rec)``, ``outputs`` ``(runs, N, n_rec)``, ``beta``
    ``(runs, n_rec)``, ``disagreement``, ``quantizer_argument``, ``eso_error``
    (nonlinear); the baseline's as ``baseline_<name>`` (with ``baseline_attempt``);
    ``meta``: JSON text (the summary and the design's attributes).
    """
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(TRAJECTORIES_FORMAT),
        "T": np.array(float(result.dt)),
        "time": np.asarray(result.time, dtype=float),
        "attempt": np.asarray(result.recorded_attempts, dtype=np.int64),
        "success": np.asarray(result.success, dtype=bool).reshape(result.runs, -1),
    }
    for sig, key in _NPZ_NAMES.items():
        arr = _time_last(result, sig)
        if arr is not None:
            arrays[key] = arr
    if baseline is not None:
        arrays["baseline_attempt"] = np.asarray(baseline.recorded_attempts, dtype=np.int64)
        for sig, key in _NPZ_NAMES.items():
            arr = _time_last(baseline, sig)
            if arr is not None:
                arrays[f"baseline_{key}"] = arr
    text = json.dumps(meta or {}, allow_nan=True)
    np.savez(target, meta=np.array(text), **arrays)
    return target


def _upgrade_part(arrays: dict, prefix: str, T: float | None) -> None:
    """Add the format-2 names of one scheme's format-1 arrays (``prefix`` "" or
    "baseline_"); the old time-first ``beta`` is kept as ``beta_record``."""
    g = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    if prefix == "" and any(k.startswith("baseline_") for k in g):
        g = {k: v for k, v in g.items() if not k.startswith("baseline_")}
    put = {}
    if "record_steps" in g:  # a LinearSimulation.save_npz file: (n_rec, runs, ...)
        k = np.asarray(g["record_steps"], dtype=np.int64)
        put["attempt"] = k
        if "x" in g:
            x = np.asarray(g["x"], dtype=float)
            put["states"] = np.moveaxis(x, 0, -1)
            put["outputs"] = np.moveaxis(x[..., 0], 0, -1)
            dis = g.get("disagreement")
            dis = x - x.mean(axis=2, keepdims=True) if dis is None else np.asarray(dis)
            put["disagreement"] = np.moveaxis(dis, 0, -1)
        if "beta" in g:
            put["beta_record"] = g["beta"]
            put["beta"] = np.asarray(g["beta"], dtype=float).T
        if "argument" in g:
            put["quantizer_argument"] = np.moveaxis(np.asarray(g["argument"]), 0, -1)
    elif "k" in g and "t" in g:  # a nonlinear run: (n, N, ...), no run axis
        put["attempt"] = np.asarray(g["k"], dtype=np.int64)
        put["time"] = np.asarray(g["t"], dtype=float)
        put["outputs"] = np.asarray(g["y"], dtype=float).T[None]
        put["beta_record"] = g["beta"]
        put["beta"] = np.asarray(g["beta"], dtype=float)[None]
        if "x" in g:
            x = np.asarray(g["x"], dtype=float)
            put["states"] = np.moveaxis(x, 0, -1)[None]
            put["disagreement"] = np.moveaxis(x - x.mean(axis=1, keepdims=True), 0, -1)[None]
        if "eso_error" in g:
            put["eso_error"] = np.moveaxis(np.asarray(g["eso_error"]), 0, -1)[None]
        if "success" in g:
            put["success"] = np.atleast_2d(np.asarray(g["success"], dtype=bool))
    if prefix == "" and T is not None and "attempt" in put:
        put.setdefault("time", put["attempt"] * T)
        put["T"] = np.array(T)
    arrays.update({f"{prefix}{k}": v for k, v in put.items()})


def upgrade_arrays(arrays: dict) -> dict:
    """trajectories.npz arrays in format 2 (a format-1 file, run 0 only and time first,
    gets the format-2 names beside its own)."""
    out = dict(arrays)
    if "format_version" in out:
        return out
    meta = {}
    if "meta" in out:
        try:
            meta = json.loads(str(out["meta"]))
        except ValueError:
            meta = {}
    params = meta.get("params") or {}
    T = params.get("T")
    _upgrade_part(out, "", None if T is None else float(T))
    if any(k.startswith("baseline_") for k in out):
        _upgrade_part(out, "baseline_", None)
    out["format_version"] = np.array(1)
    return out


def _one_run_summary(s: dict, i: int) -> dict:
    """Run ``i`` of a simulation.json (format 2) as a one-run simulation.json."""
    shared = NONLINEAR_SHARED if "horizon" in s else LINEAR_SHARED
    figures = run_figures(s, i)
    out = batch_form([{k: v for k, v in figures.items() if k not in TOP_LEVEL}], shared)
    out.update({k: s[k] for k in TOP_LEVEL if k in s and k not in ("runs", "aggregate",
                                                                     "baseline")})
    if isinstance(s.get("baseline"), dict):
        b = s["baseline"]
        bf = run_figures(b, i)
        out["baseline"] = {
            **batch_form([{k: v for k, v in bf.items() if k not in TOP_LEVEL}], LINEAR_SHARED),
            **({"scheme": b["scheme"]} if "scheme" in b else {}),
        }
    return out


@dataclass(frozen=True, eq=False)
class SavedSimulation(TimeResponseExports):
    """A simulation set read back by :meth:`Verification.load` (hashes checked).

    Its time response is that of the file: :attr:`time`, :attr:`states` ``(runs, N, r,
    n_rec)``, :attr:`outputs`, :attr:`beta`, :attr:`success`, :meth:`signal` (time
    first), :meth:`to_xarray`, :meth:`to_pandas` and :meth:`to_mat`. Sets written before
    format 2 hold run 0 only, and their simulation.json one run's scalars: both are
    upgraded on reading (:func:`zihdesign.sim._interface.upgrade_summary`,
    :func:`upgrade_arrays`).

    Attributes
    ----------
    folder : Path
    summary : dict
        simulation.json (with its ``outputs`` block), in the current shape.
    arrays : dict of numpy.ndarray
        trajectories.npz (the baseline's arrays are prefixed ``baseline_``).
    """

    folder: Path
    summary: dict
    arrays: dict = field(repr=False)

    @property
    def scheme(self) -> str:
        """``"zih"``: simulation sets hold the zooming-in-and-holding runs."""
        return "zih"

    @property
    def dt(self) -> float:
        """Sampling period T in seconds."""
        if "T" in self.arrays:
            return float(self.arrays["T"])
        return float(self.time[1] / self.recorded_attempts[1]) if self.time.size > 1 else 1.0

    @property
    def time(self) -> np.ndarray:
        """``(n_rec,)`` seconds of the recorded instants."""
        return np.asarray(self.arrays["time"], dtype=float)

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n_rec,)`` recorded attempt indices."""
        return np.asarray(self.arrays["attempt"], dtype=np.int64)

    @property
    def success(self) -> np.ndarray:
        """``(runs, steps + 1)`` the DoS patterns of the recorded runs."""
        return np.atleast_2d(np.asarray(self.arrays["success"], dtype=bool))

    @property
    def runs(self) -> int:
        """Recorded runs (all runs of the set; run 0 only for a format-1 file)."""
        return int(self.success.shape[0])

    @property
    def steps(self) -> int:
        """Attempts after the initial instant."""
        return int(self.success.shape[1]) - 1

    @property
    def states(self) -> np.ndarray | None:
        """``(runs, N, r, n_rec)`` agent states, time last."""
        return self.arrays.get("states")

    @property
    def outputs(self) -> np.ndarray | None:
        """``(runs, N, n_rec)`` outputs, time last."""
        return self.arrays.get("outputs")

    @property
    def beta(self) -> np.ndarray | None:
        """``(runs, n_rec)`` scaling function, time last."""
        return self.arrays.get("beta")

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """Recorded signal ``name`` of run ``run``, time first, or None."""
        check_signal(name, run, self.runs)
        arr = self.arrays.get(_NPZ_NAMES[name])
        return None if arr is None else np.moveaxis(np.asarray(arr)[run], -1, 0)

    def run(self, i: int) -> SavedSimulation:
        """Run ``i`` alone: its arrays (run axis kept, of length one) and its figures as a
        one-run simulation.json (``aggregate`` of that run)."""
        check_run(i, self.runs)
        R = self.runs
        arrays = {}
        for key, arr in self.arrays.items():
            per_run = key.removeprefix("baseline_") in (*_NPZ_NAMES.values(), "success")
            arrays[key] = arr[i : i + 1] if per_run and np.ndim(arr) and len(arr) == R else arr
        return SavedSimulation(self.folder, _one_run_summary(self.summary, i), arrays)

    def _export_attrs(self) -> dict[str, Any]:
        meta = self.arrays.get("meta")
        try:
            attrs = json.loads(str(meta)).get("attrs") if meta is not None else None
        except ValueError:
            attrs = None
        return dict(attrs or {"T": self.dt})

def _tuned_line(b: dict) -> str:
    """The tuned baseline's outcome in the form of summary_lines' baseline line."""
    err = b.get("final_consensus_error")
    err = max(err) if isinstance(err, list) else err
    ok = b.get("consensus_reached")
    ok = sum(bool(v) for v in ok) if isinstance(ok, list) else ok
    runs = b.get("runs", 1)
    return (f"tuned baseline feng-ishii: final consensus error "
            f"{'-' if err is None else format(err, '.6g')}, consensus in {ok} of {runs} "
            f"run(s), bits per link per attempt {b.get('bits_per_link_per_attempt')}")


def _bits_line(bits: dict) -> str:
    """Bits per link and attempt of each scheme (simulation.json ``bits``)."""
    parts = [f"zihdesign {bits['zih']}", f"baseline {bits['baseline']} (K = {bits['baseline_K']})"]
    if "baseline_tuned" in bits:
        parts.append(f"tuned baseline {bits['baseline_tuned']} (K = {bits['baseline_tuned_K']})")
    return ("bits per link per attempt" + (" (equal bits)" if bits.get("equal_bits") else "")
            + ": " + ", ".join(parts))


@dataclass(frozen=True, eq=False)
class Verification(TimeResponseExports):
    """A design simulated under attack; itself a :class:`SimulationResult`.

    The interface's figures (``runs``, ``final_consensus_error``, ``failure_spans``, ...)
    and the recorded signals (``time``, ``states``, ``signal(name, run)``, ...) are those
    of ``result``, which :func:`zihdesign.simulate` records for every run on one set of
    instants (its ``record``); ``trace`` is run 0 of it, drawn by :meth:`plot`.

    Attributes
    ----------
    design : Design
        The design that was simulated (certified or not).
    result : SimulationResult
        All runs (trajectories kept for small batches): a LinearSimulation or NonlinearRuns.
    baseline : SimulationResult or None
        The Feng-Ishii baseline on the same patterns and initial states.
    trace : SimulationResult
        Run 0 (``result.run(0)``), for the figure.
    baseline_trace : SimulationResult or None
    dos : dict
        The attack model's table and the seeds used.
    baseline_check : BaselineCheck or None
        The baseline's ``[baseline]`` table against the conditions the paper restates
        (:func:`~zihdesign.theorems.check_baseline`), when the baseline was run.
    baseline_tuned : SimulationResult or None
        The tuned baseline (the best point of ``baseline_tuning``) on the same patterns
        and initial states, when ``tune_baseline`` found one.
    baseline_tuned_trace : SimulationResult or None
        Its run 0.
    baseline_tuning : BaselineTuning or None
        The search (grid, best point, runner-up), when ``tune_baseline`` was asked.
    bits : dict or None
        Bits per link and attempt of each scheme that ran (``zih``, ``baseline``,
        ``baseline_tuned``), the baselines' K and whether ``equal_bits`` was asked.
    """

    design: Design
    result: SimulationResult
    baseline: SimulationResult | None
    trace: SimulationResult
    baseline_trace: SimulationResult | None
    dos: dict
    baseline_check: BaselineCheck | None = None
    baseline_tuned: SimulationResult | None = None
    baseline_tuned_trace: SimulationResult | None = None
    baseline_tuning: Any = None
    bits: dict | None = None

    # the interface (zihdesign.sim._interface) ---------------------------------------------
    @property
    def scheme(self) -> str:
        """The scheme of ``result`` (``"zih"``)."""
        return self.result.scheme

    @property
    def dt(self) -> float:
        """Sampling period T in seconds."""
        return self.result.dt

    @property
    def time(self) -> np.ndarray:
        """``(n_rec,)`` seconds of the recorded instants of every run."""
        return self.result.time

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n_rec,)`` recorded attempt indices."""
        return self.result.recorded_attempts

    @property
    def states(self) -> np.ndarray | None:
        """``(runs, N, r, n_rec)`` agent states, time last (see :mod:`zihdesign.sim._interface`)."""
        return self.result.states

    @property
    def outputs(self) -> np.ndarray | None:
        """``(runs, N, n_rec)`` outputs ``y_i = x_i1``, time last."""
        return self.result.outputs

    @property
    def beta(self) -> np.ndarray | None:
        """``(runs, n_rec)`` scaling function, time last."""
        return self.result.beta

    @property
    def success(self) -> np.ndarray:
        """``(runs, steps + 1)`` the DoS patterns (True = attempt delivered)."""
        return self.result.success

    def run(self, i: int) -> Verification:
        """Run ``i`` alone (with the baseline's run ``i``), as a one-run Verification."""
        check_run(i, self.runs)
        one = self.result.run(i)
        bl = None if self.baseline is None else self.baseline.run(i)
        tl = None if self.baseline_tuned is None else self.baseline_tuned.run(i)
        return Verification(self.design, one, bl, one, bl, {**self.dos, "run": i, "runs": 1},
                            self.baseline_check, tl, tl, self.baseline_tuning, self.bits)

    def _export_attrs(self) -> dict[str, Any]:
        """The design essentials for the exports' attributes (netCDF-safe later)."""
        p = self.design.parameters
        prov = getattr(self.design, "provenance", None)
        engine = getattr(self.result, "_export_attrs", dict)()  # eps, l, M; coordinates
        return {
            **engine,
            "T": float(p.T),
            "K": int(p.K),
            "c": float(p.c),
            "gamma1": float(p.gamma1),
            "one_minus_gamma1": float(p.one_minus_gamma1),
            "beta0": float(p.beta0),
            "k": [float(v) for v in p.k],
            "certified": bool(self.design.certified),
            "spec_sha256": None if prov is None else prov.spec_sha256,
            "dos_seed": self.dos.get("seed"),
            "initial_states_seed": self.dos.get("initial_states_seed"),
        }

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
        """Recorded signal ``name`` of run ``run`` on :attr:`time` (time first), or None."""
        check_signal(name, run, self.runs)
        return self.result.signal(name, run)

    def summary(self) -> Summary:
        """The simulation.json content; prints as ``zihdesign simulate`` reports it.

        One shape whatever the number of runs (docs/simulation-json.md): the per-run
        figures as lists of ``runs`` entries (run-independent ones once), ``runs``,
        ``aggregate``, ``format_version`` (2), ``scheme``, ``certified``, ``dos`` and,
        when run, ``baseline`` in the same form.
        """
        out = self.result.summary(batched=True).to_dict()
        out["format_version"] = SIMULATION_FORMAT
        out["scheme"] = "zooming-in-and-holding"
        out["certified"] = bool(self.design.certified)
        out["dos"] = dict(self.dos)
        if self.baseline is not None:
            b = self.baseline.summary(batched=True).to_dict()
            b["scheme"] = "feng-ishii"
            out["baseline"] = b
        if self.baseline_check is not None:
            out["baseline_check"] = self.baseline_check.to_dict()
        if self.baseline_tuning is not None:
            tb: dict[str, Any] = {}
            if self.baseline_tuned is not None:
                tb = self.baseline_tuned.summary(batched=True).to_dict()
                tb["scheme"] = "feng-ishii"
            best = self.baseline_tuning.best_point
            tb["parameters"] = (None if best is None else best.table(
                self.baseline_tuning.gamma1, self.baseline_tuning.beta0))
            tb["tuning"] = self.baseline_tuning.to_dict()
            out["baseline_tuned"] = tb
        if self.bits is not None:
            out["bits"] = dict(self.bits)
        lines = [f"design: {self.design!r}",
                 *summary_lines(out, T=float(self.design.parameters.T),
                                steps=self.dos.get("steps"))]
        if self.baseline_check is not None:
            lines += self.baseline_check.lines()
        if self.baseline_tuning is not None:
            lines += self.baseline_tuning.lines()
        if self.baseline_tuned is not None:
            lines.append(_tuned_line(out["baseline_tuned"]))
        # the baseline's own line gives its bits; the comparison line only when it compares
        if self.bits is not None and (self.bits.get("equal_bits") or "baseline_tuned" in self.bits):
            lines.append(_bits_line(self.bits))
        if out.get("covered_by_theorems") is False:  # per-link DoS, switching graphs
            lines.insert(1, not_covered_line(out))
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
        del scratch  # one file written directly (the set is staged by the caller)
        write_trajectories(target, self.result, self.baseline, meta={
            "summary": to_jsonable(self.summary().to_dict(), nan="keep"),
            "attrs": to_jsonable(self._export_attrs(), nan="keep"),
        })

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
            consensus.png do not match the sha256 it records (files of two runs), or
            the figures or arrays are not those of a simulation set.
        """
        out = Path(out)
        folder = out.parent if out.name == SIMULATION_JSON else out
        summary = read_json(folder / SIMULATION_JSON)  # errors name the file
        check_outputs(folder, summary, SIMULATION_JSON)
        # the arrays come from the very bytes whose sha256 was checked
        raw = read_verified(folder, summary, SIMULATION_JSON, TRAJECTORIES_NPZ)
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        try:
            return SavedSimulation(folder, upgrade_summary(summary), upgrade_arrays(arrays))
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            # a hand-edited or foreign file: name it, never a raw KeyError
            raise OutputError(
                f"{folder / SIMULATION_JSON}: not a simulation set zihdesign can read "
                f"({type(exc).__name__}: {exc})",
                field=SIMULATION_JSON,
            ) from None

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
class NonlinearRuns(TimeResponseExports):
    """One or more nonlinear closed-loop runs, as one :class:`SimulationResult`.

    ``time`` and ``recorded_attempts`` are the union of the runs' recorded instants (the
    same for every run that did not diverge: :func:`zihdesign.simulate` records every
    run on one decimation); a run's signals (:meth:`signal`, time first, and the
    time-last :attr:`states`, :attr:`outputs`, :attr:`beta`) are NaN on the instants it
    did not record (after it diverged).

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
        """``(n_rec,)`` seconds of the recorded instants (``recorded_attempts * dt``)."""
        return self.recorded_attempts * self.dt

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n_rec,)`` attempt indices recorded by any run (sorted union)."""
        ks = [np.asarray(r.recorded_attempts, dtype=np.int64) for r in self.results]
        if all(np.array_equal(k, ks[0]) for k in ks[1:]):
            return ks[0]
        return np.unique(np.concatenate(ks))

    def _on_grid(self, arr: np.ndarray | None, run: int) -> np.ndarray | None:
        """Run ``run``'s time-first ``arr`` on :attr:`recorded_attempts`, NaN where the run
        recorded nothing."""
        if arr is None:
            return None
        grid = self.recorded_attempts
        k = np.asarray(self.results[run].recorded_attempts, dtype=np.int64)
        if np.array_equal(k, grid):
            return arr
        out = np.full((grid.size, *arr.shape[1:]), np.nan)
        out[np.searchsorted(grid, k)] = arr
        return out

    def _stack(self, name: str) -> np.ndarray | None:
        """Signal ``name`` of every run, time last, with the run axis first."""
        per = [self.signal(name, i) for i in range(self.runs)]
        if any(a is None for a in per):
            return None
        return np.stack([np.moveaxis(np.asarray(a, dtype=float), 0, -1) for a in per])

    @property
    def states(self) -> np.ndarray | None:
        """``(runs, N, r, n_rec)`` plant states, time last (None unless every run recorded
        ``x``)."""
        return self._stack("state")

    @property
    def outputs(self) -> np.ndarray:
        """``(runs, N, n_rec)`` outputs ``y_i``, time last."""
        return self._stack("output")

    @property
    def beta(self) -> np.ndarray:
        """``(runs, n_rec)`` scaling function, time last."""
        return self._stack("beta")

    @property
    def success(self) -> np.ndarray:
        """``(runs, steps + 1)`` the DoS patterns (True = attempt delivered)."""
        return np.stack([np.asarray(r.success, dtype=bool) for r in self.results])

    def run(self, i: int) -> NonlinearRuns:
        """Run ``i`` alone, as a one-run NonlinearRuns (``batched=False``)."""
        check_run(i, self.runs)
        return NonlinearRuns((self.results[i],), False, dict(self.eso))

    def _export_attrs(self) -> dict[str, Any]:
        out = self.results[0]._export_attrs()
        out.pop("status", None)
        if self.eso.get("source"):
            out["eso_source"] = self.eso["source"]
        return out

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
        """Recorded signal ``name`` of run ``run`` on :attr:`time` (time first; NaN where the
        run recorded nothing), or None."""
        check_signal(name, run, self.runs)
        return self._on_grid(self.results[run].signal(name), run)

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

    def summary(self, *, batched: bool | None = None) -> Summary:
        """simulation.json figures: the simulator's summary keys (which include the linear
        ones), ``residual_consensus_error`` (max spread of y over the last 10 % of the
        horizon) and ``eso``; in the batch form (``batched``, default :attr:`batched`;
        simulation.json always) per-run lists plus ``runs`` and ``aggregate``."""
        data = self._summary_data(self.batched if batched is None else bool(batched))
        return Summary(data, summary_lines(data, T=self.dt, steps=self.steps),
                       title=f"nonlinear zih simulation, {self.runs} run(s), N = {self.n_agents}")

    def _summary_data(self, batched: bool | None = None) -> dict[str, Any]:
        batched = self.batched if batched is None else batched
        per = [self._run_summary(i) for i in range(self.runs)]
        if not batched:
            out = per[0]
            out["eso"] = dict(self.eso)
            return out
        out = batch_form(per, NONLINEAR_SHARED)
        out["eso"] = dict(self.eso)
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
        """Write every run's recorded signals (trajectories.npz format 2, see
        :func:`write_trajectories`), the summary, params and ESO settings in ``meta``."""
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        meta = {
            "summary": to_jsonable(self._summary_data(), nan="keep"),
            "params": to_jsonable(self.results[0].params, nan="keep"),
            "eso": to_jsonable(self.eso, nan="keep"),
            "attrs": to_jsonable(self._export_attrs(), nan="keep"),
        }
        return write_trajectories(path, self, meta=meta)

"""Result of a linear quantized-consensus simulation (zooming-in-and-holding or baseline).

Everything here is post-processing and bookkeeping; the time stepping lives in
``_linear.py`` (the protocol of this paper) and ``_baseline.py`` (Feng-Ishii).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign._core.fmt import Summary, number
from zihdesign._core.io import to_jsonable
from zihdesign.dos import failure_spans
from zihdesign.errors import SimulationError
from zihdesign.sim._interface import (
    LINEAR_SHARED,
    TimeResponseExports,
    batch_form,
    check_run,
    check_signal,
    summary_lines,
)
from zihdesign.sim._plot import plot_consensus

__all__ = ["LinearSimulation"]

#: Keys of :meth:`LinearSimulation.summary` for one run (the CLI's simulation.json).
SUMMARY_KEYS = (
    "attempts",
    "successful_transmissions",
    "dos_fraction",
    "max_consecutive_losses",
    "quantizer_saturations",
    "max_quantizer_argument",
    "final_consensus_error",
    "final_mean_state",
    "predicted_consensus_state",
    "bits_per_link_per_attempt",
    "consensus_reached",
    "consensus_tolerance",
    "diverged_at_attempt",
)

# dtype of every array field, for from_dict / load_npz.
_ARRAY_DTYPES: dict[str, Any] = {
    "success": np.bool_,
    "final_state": np.float64,
    "final_mean_state": np.float64,
    "final_consensus_error": np.float64,
    "predicted_consensus_state": np.float64,
    "prediction_error": np.float64,
    "final_h": np.float64,
    "final_chi": np.float64,
    "final_xhat": np.float64,
    "final_beta": np.float64,
    "max_quantizer_argument": np.float64,
    "quantizer_saturations": np.int64,
    "first_saturation": np.int64,
    "successful_transmissions": np.int64,
    "max_consecutive_losses": np.int64,
    "diverged_at": np.int64,
    "halted_at": np.int64,
    "record_steps": np.int64,
    "x": np.float64,
    "h": np.float64,
    "chi": np.float64,
    "xhat": np.float64,
    "disagreement": np.float64,
    "beta_record": np.float64,
    "argument": np.float64,
    "codes": np.int64,
    "max_argument_per_attempt": np.float64,
    "saturations_per_attempt": np.int64,
    "consensus_attempt": np.int64,
}
_TRAJECTORY_FIELDS = (
    "record_steps",
    "x",
    "h",
    "chi",
    "xhat",
    "disagreement",
    "beta_record",
    "argument",
    "codes",
    "max_argument_per_attempt",
    "saturations_per_attempt",
)


def _from_jsonable(value: Any, dtype: Any) -> np.ndarray | None:
    if value is None:
        return None
    if dtype is np.float64:
        arr = np.array(value, dtype=object)
        arr[arr == None] = np.nan  # noqa: E711 -- elementwise test on an object array
        return arr.astype(np.float64)
    return np.asarray(value, dtype=dtype)


def _renamed(d: Any) -> dict[str, Any]:
    """Files written before the time-last members name ``beta_record`` ``beta``."""
    d = dict(d)
    if "beta" in d and "beta_record" not in d:
        d["beta_record"] = d.pop("beta")
    return d


def consensus_error(states: np.ndarray) -> np.ndarray:
    """``max_{i,j} ||x_i - x_j||_inf`` for states of shape ``(..., N, r)``.

    The maximum over pairs of the inf-norm equals the largest per-component spread
    ``max_i x_il - min_i x_il``, which needs no pairwise array.
    """
    return (states.max(axis=-2) - states.min(axis=-2)).max(axis=-1)


@dataclass(frozen=True, eq=False, repr=False)
class LinearSimulation(TimeResponseExports):
    """Outcome of :func:`simulate_zih_canonical`, :func:`simulate_zih_linear` or
    :func:`simulate_feng_ishii` for one run or a Monte-Carlo batch.

    Arrays always carry the run axis (``runs`` first after the time axis); ``batched``
    says whether the caller asked for a batch, which only changes :meth:`summary`.
    Attempt ``k`` is the transmission attempt at ``t = kT``, ``k = 0..steps``; attempt
    0 is the initialisation ``v_0 = 0`` and carries no data.

    Attributes
    ----------
    scheme : str
        ``"zih"`` (this paper, quantized), ``"zih-ideal"`` (unquantized reference,
        ``chi = h`` at successful attempts) or ``"feng-ishii"`` (baseline (124)-(130)).
    coordinates : str
        ``"canonical"`` or ``"user"``: the coordinates of ``x``, ``final_state``,
        ``final_mean_state`` and ``predicted_consensus_state``.
    params : dict
        The parameters of the run (JSON-ready).
    batched : bool
        Whether the input was a batch (then :meth:`summary` reports per-run lists).
    success : numpy.ndarray
        ``(runs, steps+1)`` bool, the DoS pattern (``True`` = attempt in ``H_v``).
    final_state : numpy.ndarray
        ``(runs, N, r)`` states at the last attempt (at divergence for diverged runs).
    final_mean_state : numpy.ndarray
        ``(runs, r)``, ``mean_i x_i`` at the end.
    final_consensus_error : numpy.ndarray
        ``(runs,)``, ``max_{i,j} ||x_i - x_j||_inf`` at the end.
    predicted_consensus_state : numpy.ndarray or None
        ``(runs, r)``, the limit (127) (``None`` for the baseline, whose states grow).
    prediction_error : numpy.ndarray or None
        ``(runs,)``, ``max_i ||x_i(end) - x*||_inf``.
    final_h, final_chi : numpy.ndarray or None
        ``(runs, N)`` final ``h_i`` and encoder states ``chi_i`` (zooming-in-and-holding).
    final_xhat : numpy.ndarray or None
        ``(runs, N, r)`` final encoder states ``xhat_i`` (baseline).
    final_beta : numpy.ndarray
        ``(runs,)`` final scaling function.
    max_quantizer_argument : numpy.ndarray
        ``(runs,)``, largest ``|argument|`` over all quantized samples that were
        delivered (NaN when none was, and for the unquantized reference).
    quantizer_saturations : numpy.ndarray
        ``(runs,)``, number of delivered samples with ``|argument| > K + 1/2``.
    first_saturation : numpy.ndarray
        ``(runs,)``, first attempt with a saturation event, -1 if none.
    successful_transmissions : numpy.ndarray
        ``(runs,)``, successful attempts among ``k = 1..steps``.
    max_consecutive_losses : numpy.ndarray
        ``(runs,)``, longest run of failed attempts.
    diverged_at : numpy.ndarray
        ``(runs,)``, attempt at which a state exceeded the divergence threshold and the
        run was stopped, -1 if never.
    halted_at : numpy.ndarray
        ``(runs,)``, first attempt the encoder skipped because the scaling function had
        fallen below float64 resolution (see the docs), -1 if never.
    consensus_tolerance : float
        Absolute tolerance of ``consensus_reached`` and ``prediction_agrees``.
    bits_per_link_per_attempt : int or None
        Bits of one packet on one directed link (``None``: unquantized reference).
    directed_links : int
        Number of ordered pairs ``(i, j)`` with ``a_ij > 0``.
    record_steps : numpy.ndarray or None
        ``(n_rec,)`` attempts at which trajectories were recorded.
    x : numpy.ndarray or None
        ``(n_rec, runs, N, r)`` states.
    h, chi : numpy.ndarray or None
        ``(n_rec, runs, N)`` (zooming-in-and-holding).
    xhat : numpy.ndarray or None
        ``(n_rec, runs, N, r)`` (baseline).
    disagreement : numpy.ndarray or None
        ``(n_rec, runs, N, r)``, ``x_i - mean_j x_j`` computed without the common mode
        (baseline only: there the common mode grows like ``A^k`` and subtracting the
        mean from ``x`` would lose all digits; use :meth:`delta`).
    beta_record : numpy.ndarray or None
        ``(n_rec, runs)`` scaling function, time first (:attr:`beta` is time last; files
        of earlier versions call this array ``beta``).
    argument : numpy.ndarray or None
        ``(n_rec, runs, N)`` (or ``(..., N, r)`` for the baseline) quantizer arguments
        at delivered attempts; NaN where nothing was delivered.
    codes : numpy.ndarray or None
        Integer codes ``Delta`` of the same shape; 0 where nothing was delivered.
    max_argument_per_attempt : numpy.ndarray or None
        ``(steps+1, runs)`` ``max_i |argument|`` at every delivered attempt (NaN else).
    saturations_per_attempt : numpy.ndarray or None
        ``(steps+1, runs)`` saturation events per attempt.
    consensus_attempt : numpy.ndarray or None
        ``(runs,)`` attempt from which the consensus error of the states stays within
        ``consensus_tolerance`` to the end; -1 for a run that ends out of consensus or
        diverged. Only with ``track_consensus=True`` (zooming-in-and-holding engines).
    """

    scheme: str
    coordinates: str
    params: dict
    batched: bool
    success: np.ndarray
    final_state: np.ndarray
    final_mean_state: np.ndarray
    final_consensus_error: np.ndarray
    predicted_consensus_state: np.ndarray | None
    prediction_error: np.ndarray | None
    final_h: np.ndarray | None
    final_chi: np.ndarray | None
    final_xhat: np.ndarray | None
    final_beta: np.ndarray
    max_quantizer_argument: np.ndarray
    quantizer_saturations: np.ndarray
    first_saturation: np.ndarray
    successful_transmissions: np.ndarray
    max_consecutive_losses: np.ndarray
    diverged_at: np.ndarray
    halted_at: np.ndarray
    consensus_tolerance: float
    bits_per_link_per_attempt: int | None
    directed_links: int
    record_steps: np.ndarray | None = None
    x: np.ndarray | None = None
    h: np.ndarray | None = None
    chi: np.ndarray | None = None
    xhat: np.ndarray | None = None
    disagreement: np.ndarray | None = None
    beta_record: np.ndarray | None = None
    argument: np.ndarray | None = None
    codes: np.ndarray | None = None
    max_argument_per_attempt: np.ndarray | None = None
    saturations_per_attempt: np.ndarray | None = None
    consensus_attempt: np.ndarray | None = None

    # ------------------------------------------------------------------ derived
    @property
    def steps(self) -> int:
        """Number of attempts after the initial instant (``success`` has steps+1)."""
        return int(self.success.shape[1]) - 1

    @property
    def runs(self) -> int:
        """Number of Monte-Carlo runs."""
        return int(self.success.shape[0])

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return int(self.final_state.shape[1])

    @property
    def order(self) -> int:
        """State dimension r."""
        return int(self.final_state.shape[2])

    @property
    def attempts(self) -> int:
        """Data-carrying attempts ``k = 1..steps`` (attempt 0 is the initialisation)."""
        return self.steps

    @property
    def dos_fraction(self) -> np.ndarray:
        """``(runs,)`` fraction of the attempts ``k = 1..steps`` that failed."""
        if self.steps == 0:
            return np.zeros(self.runs)
        return 1.0 - self.successful_transmissions / self.steps

    @property
    def consensus_reached(self) -> np.ndarray:
        """``(runs,)``: final consensus error within tolerance and the run not diverged."""
        return (self.final_consensus_error <= self.consensus_tolerance) & (self.diverged_at < 0)

    @property
    def prediction_agrees(self) -> np.ndarray | None:
        """``(runs,)``: every final state within ``consensus_tolerance`` of (127)."""
        if self.prediction_error is None:
            return None
        return (self.prediction_error <= self.consensus_tolerance) & (self.diverged_at < 0)

    @property
    def diverged(self) -> np.ndarray:
        """``(runs,)`` bool, the run was stopped at the divergence threshold."""
        return self.diverged_at >= 0

    @property
    def total_bits_sent(self) -> np.ndarray | None:
        """``(runs,)`` bits put on the network: every attempt ``k = 1..steps`` on every
        directed link sends one packet, jammed or not."""
        if self.bits_per_link_per_attempt is None:
            return None
        total = self.steps * self.directed_links * self.bits_per_link_per_attempt
        return np.full(self.runs, total, dtype=np.int64)

    @property
    def total_bits_delivered(self) -> np.ndarray | None:
        """``(runs,)`` bits received: packets of successful attempts only."""
        if self.bits_per_link_per_attempt is None:
            return None
        per = self.directed_links * self.bits_per_link_per_attempt
        return self.successful_transmissions * per

    def delta(self) -> np.ndarray:
        """``(n_rec, runs, N, r)`` disagreement ``delta_i = x_i - (1/N) sum_j x_j``.

        The quantity of the paper's Figs. 5-6 (``delta_i1`` is ``[..., 0]``).
        """
        if self.disagreement is not None:
            return self.disagreement
        if self.x is None:
            raise SimulationError(
                "no recorded trajectories; simulate with record='full' or a decimation",
                field="simulate.record",
            )
        return self.x - self.x.mean(axis=2, keepdims=True)

    # ------------------------------------------------------------------ the interface
    @property
    def dt(self) -> float:
        """Sampling period T in seconds; 1.0 for the Feng-Ishii baseline, whose engine
        works in attempts (its ``time`` then counts attempts)."""
        return float(self.params.get("T", 1.0))

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n_rec,)`` attempts at which trajectories were recorded (empty if none)."""
        if self.record_steps is None:
            return np.zeros(0, dtype=np.int64)
        return np.asarray(self.record_steps, dtype=np.int64)

    @property
    def time(self) -> np.ndarray:
        """``(n_rec,)`` seconds of the recorded instants, ``k * dt``."""
        return self.recorded_attempts * self.dt

    def failure_spans(self, run: int = 0) -> list[tuple[float, float]]:
        """``(start, width)`` in seconds of each run of failed attempts of run ``run``."""
        check_run(run, self.runs)
        return failure_spans(self.success[run], self.dt)

    def stopped_at(self, run: int = 0) -> int | None:
        """Attempt at which run ``run`` was stopped (diverged; for the baseline also the
        scaling function's resolution halt), None if it ran to the end."""
        check_run(run, self.runs)
        halted = int(self.halted_at[run]) if self.scheme == "feng-ishii" else -1
        stop = max(int(self.diverged_at[run]), halted)
        return stop if stop >= 0 else None

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """Recorded signal ``name`` of run ``run``, time first (see
        :mod:`zihdesign.sim._interface`); None if not recorded (``eso_error`` never is)."""
        check_signal(name, run, self.runs)
        if name == "beta":
            return None if self.beta_record is None else self.beta_record[:, run]
        if name == "quantizer_argument":
            return None if self.argument is None else self.argument[:, run]
        if name == "eso_error":
            return None
        if self.x is None:
            return None
        if name == "state":
            return self.x[:, run]
        if name == "output":
            return self.x[:, run, :, 0]
        if self.disagreement is not None:
            return self.disagreement[:, run]
        # one run's disagreement only: delta() of the whole batch per run made writing R
        # runs O(R^2) in time and memory
        xr = self.x[:, run]
        return xr - xr.mean(axis=1, keepdims=True)  # "disagreement"

    # ------------------------------------------------------------------ time last
    @property
    def states(self) -> np.ndarray | None:
        """``(runs, N, r, n_rec)`` states at the recorded instants, time last (None if
        not recorded); the time-first array is :attr:`x`."""
        return None if self.x is None else np.moveaxis(self.x, 0, -1)

    @property
    def outputs(self) -> np.ndarray | None:
        """``(runs, N, n_rec)`` outputs ``y_i = x_i1``, time last."""
        return None if self.x is None else np.moveaxis(self.x[..., 0], 0, -1)

    @property
    def beta(self) -> np.ndarray | None:
        """``(runs, n_rec)`` scaling function, time last (time first: :attr:`beta_record`)."""
        return None if self.beta_record is None else self.beta_record.T

    def run(self, i: int) -> LinearSimulation:
        """Run ``i`` alone: a one-run LinearSimulation (``batched=False``) with the same
        recorded instants."""
        check_run(i, self.runs)
        changes: dict[str, Any] = {"batched": False}
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, np.ndarray) or f.name == "record_steps":
                continue
            if f.name in _TRAJECTORY_FIELDS:
                changes[f.name] = v[:, i : i + 1]  # time-first arrays: runs on axis 1
            else:
                changes[f.name] = v[i : i + 1]  # every other array leads with runs
        return replace(self, **changes)

    @classmethod
    def concat(cls, parts: list[LinearSimulation], *, batched: bool) -> LinearSimulation:
        """Runs simulated in chunks, joined into one result (in order).

        Every part must be recorded on the same instants (one ``record``); time-first
        trajectories are joined on their run axis (1), every other array on axis 0.
        ``parts`` is emptied (its arrays are released as they are joined).
        """
        first = parts[0]
        if len(parts) == 1:
            return replace(first, batched=batched) if first.batched != batched else first
        ks = [p.recorded_attempts for p in parts]
        if any(not np.array_equal(k, ks[0]) for k in ks[1:]):
            raise SimulationError("parts recorded on different instants", field="simulate.record")
        names = [f.name for f in fields(first)
                 if isinstance(getattr(first, f.name), np.ndarray) and f.name != "record_steps"]
        # join field by field, each part's array let go once joined, so that the peak is
        # about one record (not the parts and the result at once) when the caller drops
        # its own references (as zihdesign.simulate does)
        pieces = {name: [getattr(p, name) for p in parts] for name in names}
        keep = replace(first, **{name: None for name in names if name in _TRAJECTORY_FIELDS})
        parts.clear()
        del first
        changes: dict[str, Any] = {"batched": batched}
        for name in names:
            axis = 1 if name in _TRAJECTORY_FIELDS else 0
            changes[name] = np.concatenate(pieces.pop(name), axis=axis)
        return replace(keep, **changes)

    def _export_attrs(self) -> dict[str, Any]:
        p = self.params
        keys = ("T", "K", "c", "gamma1", "one_minus_gamma1", "beta0", "gamma2", "k", "spec_sha256")
        out = {key: p[key] for key in keys if p.get(key) is not None}
        # "coordinates" is a CF attribute name netCDF readers reinterpret
        out["state_coordinates"] = self.coordinates
        return out

    # ------------------------------------------------------------------ summary
    def _run_summary(self, i: int) -> dict[str, Any]:
        pred = self.predicted_consensus_state
        return {
            "attempts": self.attempts,
            "successful_transmissions": int(self.successful_transmissions[i]),
            "dos_fraction": float(self.dos_fraction[i]),
            "max_consecutive_losses": int(self.max_consecutive_losses[i]),
            "quantizer_saturations": int(self.quantizer_saturations[i]),
            "max_quantizer_argument": to_jsonable(float(self.max_quantizer_argument[i])),
            "final_consensus_error": float(self.final_consensus_error[i]),
            "final_mean_state": [float(v) for v in self.final_mean_state[i]],
            "predicted_consensus_state": None if pred is None else [float(v) for v in pred[i]],
            "bits_per_link_per_attempt": self.bits_per_link_per_attempt,
            "consensus_reached": bool(self.consensus_reached[i]),
            "consensus_tolerance": float(self.consensus_tolerance),
            "diverged_at_attempt": int(self.diverged_at[i]) if self.diverged_at[i] >= 0 else None,
        }

    def summary(self, *, batched: bool | None = None) -> Summary:
        """The figures of the CLI's ``simulation.json`` (JSON-ready), printable.

        Parameters
        ----------
        batched : bool, optional
            Report the batch form (per-run lists, ``runs``, ``aggregate``) also for one
            run; default :attr:`batched`. simulation.json always uses the batch form.

        Returns
        -------
        Summary
            For one run exactly the keys ``attempts, successful_transmissions,
            dos_fraction, max_consecutive_losses, quantizer_saturations,
            max_quantizer_argument, final_consensus_error, final_mean_state,
            predicted_consensus_state, bits_per_link_per_attempt, consensus_reached,
            consensus_tolerance, diverged_at_attempt``. For a batch the per-run figures
            become lists (the run-independent ``attempts``, ``bits_per_link_per_attempt``
            and ``consensus_tolerance`` stay scalars) and ``runs`` and ``aggregate`` are
            added (:func:`zihdesign.sim._interface.batch_form`).
        """
        data = self._summary_data(self.batched if batched is None else bool(batched))
        return Summary(data, summary_lines(data, T=self.dt, steps=self.steps),
                       title=f"{self.scheme} simulation, N = {self.n_agents}")

    def _summary_data(self, batched: bool) -> dict[str, Any]:
        if not batched:
            return self._run_summary(0)
        return batch_form([self._run_summary(i) for i in range(self.runs)], LINEAR_SHARED)

    # ------------------------------------------------------------------ (de)serialise
    def to_dict(self, *, trajectories: bool = True) -> dict[str, Any]:
        """JSON-ready dict of every field (NaN -> ``None``), plus derived figures.

        Parameters
        ----------
        trajectories : bool
            Include the recorded trajectories (can be large).
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            if not trajectories and f.name in _TRAJECTORY_FIELDS:
                continue
            out[f.name] = to_jsonable(getattr(self, f.name))
        out["derived"] = to_jsonable(
            {
                "steps": self.steps,
                "runs": self.runs,
                "n_agents": self.n_agents,
                "order": self.order,
                "dos_fraction": self.dos_fraction,
                "consensus_reached": self.consensus_reached,
                "prediction_agrees": self.prediction_agrees,
                "total_bits_sent": self.total_bits_sent,
                "total_bits_delivered": self.total_bits_delivered,
            }
        )
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LinearSimulation:
        """Inverse of :meth:`to_dict` (derived figures are recomputed, not read)."""
        kwargs: dict[str, Any] = {}
        d = _renamed(d)
        for f in fields(cls):
            if f.name not in d:
                continue  # trajectories left out by to_dict(trajectories=False)
            value = d[f.name]
            if f.name in _ARRAY_DTYPES:
                value = _from_jsonable(value, _ARRAY_DTYPES[f.name])
            elif f.name == "params":
                value = dict(value)
            kwargs[f.name] = value
        return cls(**kwargs)

    def save_npz(self, path: str | Path, *, compressed: bool = False) -> Path:
        """Write every array (trajectories included) and the metadata to ``path``.

        Scalars and ``params`` go into a JSON string under the key ``meta``; read the
        file back with :meth:`load_npz` or plain :func:`numpy.load`.
        """
        path = Path(path)
        arrays = {
            f.name: getattr(self, f.name)
            for f in fields(self)
            if f.name in _ARRAY_DTYPES and getattr(self, f.name) is not None
        }
        meta = {
            f.name: to_jsonable(getattr(self, f.name))
            for f in fields(self)
            if f.name not in _ARRAY_DTYPES
        }
        saver = np.savez_compressed if compressed else np.savez
        saver(path, meta=np.array(json.dumps(meta)), **arrays)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load_npz(cls, path: str | Path) -> LinearSimulation:
        """Read a file written by :meth:`save_npz`."""
        with np.load(Path(path), allow_pickle=False) as data:
            kwargs: dict[str, Any] = json.loads(str(data["meta"]))
            stored = _renamed({name: data[name] for name in data.files})
            for name in _ARRAY_DTYPES:
                kwargs[name] = stored.get(name)
        return cls(**kwargs)

    # ------------------------------------------------------------------ display
    def plot(self, baseline: LinearSimulation | None = None, **kwargs: Any) -> Any:
        """Figures 5-6 of the paper: ``delta_i1(kT) = x_i1 - mean_j x_j1`` against t = kT.

        Time in seconds, the attempt index k on the top axis; failed attempts shaded with
        one legend entry ("DoS (failed attempts)"); long runs drawn through their min/max
        envelope (every peak kept). With ``baseline`` (e.g. the Feng-Ishii run on the same
        DoS pattern) both are drawn side by side. Keyword arguments go to
        :func:`zihdesign.sim._plot.plot_consensus` (``run``, ``component``, ``ax``, ``titles``).
        Needs recorded trajectories (``record != "summary"``).

        Returns
        -------
        ResultPlot
            A pyplot figure (Jupyter displays it), its axes and lines; ``savefig`` works
            as on the figure.
        """
        return plot_consensus(self, baseline, **kwargs)

    def __repr__(self) -> str:
        reached = int(np.count_nonzero(self.consensus_reached))
        parts = [
            f"scheme={self.scheme!r}",
            f"coordinates={self.coordinates!r}",
            f"runs={self.runs}",
            f"N={self.n_agents}",
            f"r={self.order}",
            f"steps={self.steps}",
            f"consensus_reached={reached}/{self.runs}",
            f"worst_error={number(float(np.max(self.final_consensus_error)), 3)}",
            f"saturations={int(np.sum(self.quantizer_saturations))}",
            f"dos_fraction={number(float(np.mean(self.dos_fraction)), 3)}",
        ]
        if np.any(self.diverged):
            parts.append(f"diverged={int(np.count_nonzero(self.diverged))}")
        parts.append("recorded" if self.x is not None else "summary-only")
        return f"LinearSimulation({', '.join(parts)})"

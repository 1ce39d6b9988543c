"""The one interface of every simulation result: linear, baseline, nonlinear and verified.

:class:`SimulationResult` is what the report, the CLI and ``plot()`` rely on; they never
ask which engine produced a result. Implemented by
:class:`~zihdesign.sim.LinearSimulation` (this paper's protocol and the Feng-Ishii
baseline), :class:`~zihdesign.sim.NonlinearSimulationResult` (one nonlinear run),
``NonlinearRuns`` (a batch of them) and :class:`~zihdesign.Verification`.

Conventions
-----------
* Per-run figures (``final_consensus_error``, ``consensus_reached``) are arrays of shape
  ``(runs,)``, also for a single run.
* Recorded signals have the recorded instants on their first axis, as ``time`` (seconds,
  ``t = k dt``) and ``recorded_attempts`` (the attempt index ``k``) have; one run is
  selected by ``run``. :func:`SimulationResult.signal` names and shapes:

  ======================= =============================== =====================================
  name                    shape                           meaning
  ======================= =============================== =====================================
  ``beta``                ``(n_rec,)``                    the scaling function beta(kT)
  ``quantizer_argument``  ``(n_rec, N)`` (baseline:       argument of the quantizer (20) at
                          ``(n_rec, N, r)``)              delivered attempts, NaN elsewhere
  ``state``               ``(n_rec, N, r)``               agent states (user coordinates)
  ``disagreement``        ``(n_rec, N, r)``               ``x_i - (1/N) sum_j x_j``
  ``output``              ``(n_rec, N)``                  ``y_i = x_i1``
  ``eso_error``           ``(n_rec, N, r + 1)``           signed ESO error ``[rho; F] - rho_hat``
  ======================= =============================== =====================================

  ``signal`` returns ``None`` for a signal the result did not record (or has not: a linear
  run has no ESO).
* **Time responses, time last** (python-control's convention: time on the last axis,
  ``.time`` in seconds, ``dt`` the sample period). ``.states``, ``.outputs``,
  ``.beta`` and ``.success`` are views of the recorded signals:

  ================== ================================ ==========================
  member             result of one or more runs       ``NonlinearSimulationResult``
  ================== ================================ ==========================
  ``states``         ``(runs, N, r, n_rec)``          ``(N, r, n_rec)``
  ``outputs``        ``(runs, N, n_rec)``             ``(N, n_rec)``
  ``beta``           ``(runs, n_rec)``                ``(n_rec,)``
  ``success``        ``(runs, steps + 1)``            ``(steps + 1,)``
  ================== ================================ ==========================

  A result that can hold a batch (``LinearSimulation``, ``NonlinearRuns``,
  ``Verification``) keeps the run axis also for one run, as ``final_consensus_error``
  does; the one-run nonlinear result has none. The order is run, agent, component,
  time rather than python-control's ``(nstates, ntraces, ntimes)``: the runs are
  independent Monte-Carlo replicas (``states[i]`` is run ``i``, as ``result.run(i)``),
  and one agent's state ``x_i`` is a row of the paper's ``(N, r)`` state array, not a
  slice of one flat state vector; time last lets ``plt.plot(r.time, r.outputs[i, j])``
  draw agent ``j`` of run ``i``. ``success`` has every attempt ``k = 0..steps`` (the
  DoS pattern, ``True`` = attempt in ``H_v``), not only the recorded ones. A signal not
  recorded is None. The time-first arrays stay reachable by :meth:`SimulationResult.signal`
  (and the engines' own fields, e.g. ``LinearSimulation.x`` / ``beta_record``).
* ``to_xarray()``, ``to_pandas()`` and ``to_mat(path)`` export the same arrays (see
  :func:`to_xarray`, :func:`to_pandas`, :func:`to_mat`).
* ``failure_spans(run)`` are ``(start, width)`` pairs in seconds, from
  :func:`zihdesign.dos.failure_spans` (the one owner of runs of failed attempts): a failed
  attempt k covers ``[kT, (k+1)T)``.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from zihdesign._core.fmt import Summary, number
from zihdesign._core.io import to_jsonable, write_atomic
from zihdesign.errors import SimulationError

__all__ = [
    "LINEAR_SHARED",
    "NONLINEAR_SHARED",
    "SIGNALS",
    "SIMULATION_FORMAT",
    "SimulationResult",
    "TimeResponseExports",
    "aggregate",
    "batch_form",
    "check_run",
    "check_signal",
    "netcdf_attrs",
    "run_figures",
    "summary_lines",
    "to_mat",
    "to_pandas",
    "to_xarray",
    "upgrade_summary",
]

#: The names :meth:`SimulationResult.signal` knows (see the module docstring).
SIGNALS = ("beta", "quantizer_argument", "state", "disagreement", "output", "eso_error")


@runtime_checkable
class SimulationResult(Protocol):
    """What every simulation result offers (see the module docstring for shapes)."""

    @property
    def scheme(self) -> str:
        """``"zih"`` (this paper), ``"zih-ideal"`` (unquantized) or ``"feng-ishii"``."""
        ...

    @property
    def dt(self) -> float:
        """The sampling period T in seconds (the name python-control uses)."""
        ...

    @property
    def time(self) -> np.ndarray:
        """``(n_rec,)`` seconds of the recorded instants (``recorded_attempts * dt``)."""
        ...

    @property
    def recorded_attempts(self) -> np.ndarray:
        """``(n_rec,)`` attempt index k of each recorded instant."""
        ...

    @property
    def runs(self) -> int:
        """Number of Monte-Carlo runs."""
        ...

    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        ...

    @property
    def steps(self) -> int:
        """Attempts after the initial instant (the horizon is ``steps * dt``)."""
        ...

    @property
    def final_consensus_error(self) -> np.ndarray:
        """``(runs,)`` disagreement at the end of each run."""
        ...

    @property
    def consensus_reached(self) -> np.ndarray:
        """``(runs,)`` bool: final error within tolerance and the run not diverged."""
        ...

    def failure_spans(self, run: int = 0) -> list[tuple[float, float]]:
        """``(start, width)`` in seconds of each run of failed attempts of run ``run``."""
        ...

    def stopped_at(self, run: int = 0) -> int | None:
        """Attempt at which run ``run`` stopped early (diverged), None if it did not."""
        ...

    def signal(self, name: str, run: int = 0) -> np.ndarray | None:
        """The recorded signal ``name`` of run ``run`` (time first), or None."""
        ...

    @property
    def states(self) -> np.ndarray | None:
        """Agent states, time last: ``(runs, N, r, n_rec)`` (one nonlinear run: no run axis)."""
        ...

    @property
    def outputs(self) -> np.ndarray | None:
        """Outputs ``y_i = x_i1``, time last: ``(runs, N, n_rec)``."""
        ...

    @property
    def beta(self) -> np.ndarray | None:
        """The scaling function at the recorded instants: ``(runs, n_rec)``."""
        ...

    @property
    def success(self) -> np.ndarray:
        """The DoS pattern, every attempt ``k = 0..steps``: ``(runs, steps + 1)`` bool."""
        ...

    def run(self, i: int) -> Any:
        """Run ``i`` as a result of its own (same class, one run)."""
        ...

    def to_xarray(self) -> Any:
        """An ``xarray.Dataset`` with dims run, agent, state, time (see :func:`to_xarray`)."""
        ...

    def to_pandas(self) -> Any:
        """A tidy long ``pandas.DataFrame`` (see :func:`to_pandas`)."""
        ...

    def to_mat(self, path: str | Path) -> Path:
        """A MATLAB ``.mat`` file (see :func:`to_mat`)."""
        ...

    def summary(self) -> Summary:
        """The figures (simulation.json content) as a printable read-only mapping."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready content."""
        ...

    def plot(self, *args: Any, **kwargs: Any) -> Any:
        """The consensus figure: a :class:`~zihdesign.ResultPlot` on a pyplot figure."""
        ...


class TimeResponseExports:
    """``to_xarray`` / ``to_pandas`` / ``to_mat`` for a result that gives its design
    attributes as ``_export_attrs()`` (the one implementation every result shares)."""

    __slots__ = ()

    def _export_attrs(self) -> dict[str, Any]:  # pragma: no cover - every result overrides
        return {}

    def to_xarray(self) -> Any:
        """Every recorded run as an :class:`xarray.Dataset` (dims run, agent, state, time),
        the design's figures as attrs (see :func:`zihdesign.sim.to_xarray`)."""
        return to_xarray(self, self._export_attrs())

    def to_pandas(self) -> Any:
        """Every recorded run's states as a tidy long DataFrame (see
        :func:`zihdesign.sim.to_pandas`)."""
        return to_pandas(self)

    def to_mat(self, path: str | Path) -> Path:
        """Write every recorded run to a MATLAB file, atomically (see
        :func:`zihdesign.sim.to_mat`)."""
        return to_mat(self, path, self._export_attrs())


def check_run(run: int, runs: int) -> None:
    """Raise a :class:`SimulationError` unless ``run`` indexes one of ``runs`` runs."""
    if isinstance(run, bool) or not isinstance(run, (int, np.integer)) or not 0 <= run < runs:
        raise SimulationError(f"run must be in 0..{runs - 1}, got {run!r}", field="signal.run")


def check_signal(name: str, run: int, runs: int) -> None:
    """Raise a :class:`SimulationError` for an unknown signal or run index."""
    if name not in SIGNALS:
        raise SimulationError(
            f"unknown signal {name!r}; valid: {', '.join(SIGNALS)}", field="signal.name"
        )
    check_run(run, runs)


#: simulation.json format: 2 has per-run lists and an ``aggregate`` whatever ``runs`` is.
SIMULATION_FORMAT = 2
#: Run-independent summary keys that stay scalars in the batch form (linear engines).
LINEAR_SHARED = ("attempts", "bits_per_link_per_attempt", "consensus_tolerance")
#: The same for the nonlinear engine (its ``attempts`` stop where a run diverged).
NONLINEAR_SHARED = (
    "horizon",
    "bits_per_link_per_attempt",
    "consensus_tolerance",
    "eso_transient_tau0",
    "predicted_consensus_state",
)
#: Keys of a simulation.json (or a design.json ``verification``) that are not per run.
TOP_LEVEL = ("runs", "aggregate", "scheme", "certified", "dos", "baseline", "eso", "outputs",
             "format_version")


def _finite(values: Any) -> list[float]:
    out = []
    for v in values:
        if v is not None and math.isfinite(float(v)):
            out.append(float(v))
    return out


def aggregate(per: list[Mapping[str, Any]]) -> dict[str, Any]:
    """The ``aggregate`` block of simulation.json from the runs' own summaries.

    ``consensus_rate`` and ``runs_reaching_consensus``, the worst and median final
    consensus error, ``runs_with_saturation``, the largest finite quantizer argument,
    ``diverged_runs``, ``mean_dos_fraction`` and the longest loss run; for nonlinear runs
    also the worst residual error (None when a run diverged), the runs with ESO
    saturation after the transient and the largest ESO error after it.
    """
    reached = [bool(d["consensus_reached"]) for d in per]
    final = np.array([np.inf if d["final_consensus_error"] is None
                      else float(d["final_consensus_error"]) for d in per])
    qarg = _finite(d.get("max_quantizer_argument") for d in per)
    out: dict[str, Any] = {
        "consensus_rate": float(np.mean(reached)),
        "runs_reaching_consensus": int(sum(reached)),
        "worst_final_consensus_error": float(np.max(final)),
        "median_final_consensus_error": float(np.median(final)),
        "runs_with_saturation": int(sum(int(d["quantizer_saturations"]) > 0 for d in per)),
        "max_quantizer_argument": max(qarg) if qarg else None,
        "diverged_runs": int(sum(d.get("diverged_at_attempt") is not None
                                 or d.get("status", "ok") != "ok" for d in per)),
        "mean_dos_fraction": float(np.mean([float(d["dos_fraction"]) for d in per])),
        "max_consecutive_losses": int(max(int(d["max_consecutive_losses"]) for d in per)),
    }
    if "residual_consensus_error" in per[0]:
        resid = [d["residual_consensus_error"] for d in per]
        out["worst_residual_consensus_error"] = (
            None if any(v is None for v in resid) else float(max(resid)))
    if "eso_saturation_after_transient" in per[0]:
        out["runs_with_eso_saturation_after_transient"] = int(
            sum(bool(d["eso_saturation_after_transient"]) for d in per))
        out["worst_eso_error_after_transient"] = float(
            max(float(d["eso_error_after_transient"]) for d in per))
    return out


def batch_form(per: list[Mapping[str, Any]], shared: tuple[str, ...]) -> dict[str, Any]:
    """The runs' summaries as one: per-run lists (``shared`` keys once), ``runs`` and
    :func:`aggregate` (the simulation.json shape whatever the number of runs)."""
    out: dict[str, Any] = {
        key: per[0][key] if key in shared else [d[key] for d in per] for key in per[0]
    }
    out["runs"] = len(per)
    out["aggregate"] = aggregate(per)
    return out


def upgrade_summary(s: Mapping[str, Any]) -> dict[str, Any]:
    """A simulation.json (or design.json ``verification``) in the current shape.

    Files before format 2 kept one run's figures as scalars (lists only for a batch);
    they come back with per-run lists of one, ``runs = 1`` and an ``aggregate``, the
    baseline block too. A current file is returned as it is (a fresh dict).
    """
    out = dict(s)
    if "aggregate" not in out:
        shared = NONLINEAR_SHARED if "horizon" in out else LINEAR_SHARED
        per = {k: v for k, v in out.items() if k not in TOP_LEVEL}
        rest = {k: v for k, v in out.items() if k in TOP_LEVEL}
        out = {**batch_form([per], shared), **rest}
    b = out.get("baseline")
    if isinstance(b, Mapping) and "aggregate" not in b:
        scheme = b.get("scheme")
        per = {k: v for k, v in b.items() if k not in TOP_LEVEL}
        out["baseline"] = {**batch_form([per], LINEAR_SHARED),
                           **({"scheme": scheme} if scheme is not None else {})}
    out.setdefault("format_version", 1)
    return out


def run_figures(s: Mapping[str, Any], run: int = 0) -> dict[str, Any]:
    """One run's figures of a simulation.json in either shape: the per-run lists of the
    batch form indexed at ``run``, the baseline blocks' too (shared keys and the other
    blocks as they are); a one-run summary of format 1 is returned as it is."""
    if "aggregate" not in s:
        return dict(s)
    keep = {*TOP_LEVEL, *(NONLINEAR_SHARED if "horizon" in s else LINEAR_SHARED)}
    out = {k: v if k in keep or not isinstance(v, list) else v[run] for k, v in s.items()}
    for key in ("baseline", "baseline_tuned"):  # the baselines on the same run
        b = s.get(key)
        if isinstance(b, Mapping):
            out[key] = run_figures(b, run)
    return out


def summary_lines(s: Mapping[str, Any], *, T: float, steps: int | None) -> list[str]:
    """The readable lines of a run's (or a batch's) figures: what ``zihdesign simulate``
    prints. ``s`` holds the simulation.json keys (either shape: per-run lists with
    ``aggregate``, or one run's scalars); ``T`` is the sampling period and ``steps`` the
    attempts simulated (for the divergence line). A batch gets its aggregate line; one
    run (also in the list form) its own figures."""
    lines: list[str] = []
    agg = s.get("aggregate")
    if agg and s.get("runs", 1) != 1:
        lines.append(
            f"runs: {s['runs']}, consensus rate {agg['consensus_rate']:.3f}, worst final "
            f"consensus error {agg['worst_final_consensus_error']:.3g}, runs with "
            f"quantizer saturation {agg['runs_with_saturation']}"
            + (f", DIVERGED runs {agg['diverged_runs']}" if agg.get("diverged_runs") else "")
        )
    else:
        one = run_figures(s)
        k = one.get("diverged_at_attempt")
        if k is not None or one.get("status") == "diverged":
            k = k if k is not None else round(float(one.get("diverged_at") or 0.0) / float(T))
            lines.append(
                f"DIVERGED at attempt {k} (t = {k * float(T):g} s) of {steps}: the "
                "states left the representable range; the figures below are at divergence"
            )
        lines.append(
            f"attempts {one['attempts']}, successful {one['successful_transmissions']}, DoS "
            f"fraction {one['dos_fraction']:.3f}, longest loss run {one['max_consecutive_losses']}"
        )
        lines.append(
            f"final consensus error {one['final_consensus_error']:.6g} "
            f"(consensus reached: {one['consensus_reached']}, tolerance "
            f"{one['consensus_tolerance']:g}); quantizer saturations {one['quantizer_saturations']}"
        )
        if one.get("predicted_consensus_state") is not None:
            lines.append(
                f"final mean state {number(one['final_mean_state'])}, predicted (127) "
                f"{number(one['predicted_consensus_state'])}"
            )
    b = s.get("baseline")
    if b is not None:
        err = b.get("final_consensus_error")
        if isinstance(err, list):
            err = max(err)
        lines.append(
            f"baseline feng-ishii: final consensus error "
            f"{number(None) if err is None else format(err, '.6g')}, "
            f"bits per link per attempt {b.get('bits_per_link_per_attempt')}"
        )
    return lines


# ---------------------------------------------------------------------------- exports
def _lift(a: Any, one: bool) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a)
    return a[None] if one else a


def _batch_arrays(res: Any) -> dict[str, Any]:
    """The time-last arrays of ``res``, with a run axis also for a one-run result."""
    one = np.ndim(res.success) == 1
    out = {name: _lift(getattr(res, name), one) for name in ("states", "outputs", "beta", "success")}
    if out["states"] is None:
        raise SimulationError(
            "no recorded states to export; simulate with record='full', a decimation N or "
            "'final'",
            field="simulate.record",
        )
    runs = out["success"].shape[0]
    dis = [res.signal("disagreement", i) for i in range(runs)]
    out["disagreement"] = (
        None if any(d is None for d in dis) else np.stack([np.moveaxis(d, 0, -1) for d in dis])
    )
    out["time"] = np.asarray(res.time, dtype=float)
    out["attempt"] = np.asarray(res.recorded_attempts, dtype=np.int64)
    return out


def netcdf_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """``attrs`` as netCDF-safe values: str, int and float kept, bool as 0/1, numpy
    scalars as Python ones, sequences and mappings as JSON text, None left out."""
    out: dict[str, Any] = {}
    for key, v in attrs.items():
        if v is None:
            continue
        if isinstance(v, (bool, np.bool_)):
            out[key] = int(bool(v))
        elif isinstance(v, (int, np.integer)):
            out[key] = int(v)
        elif isinstance(v, (float, np.floating)):
            out[key] = float(v)
        elif isinstance(v, str):
            out[key] = v
        else:
            out[key] = json.dumps(to_jsonable(v, nan="keep"), allow_nan=True)
    return out


def to_xarray(res: Any, attrs: Mapping[str, Any] | None = None) -> Any:
    """The recorded time response of ``res`` as an :class:`xarray.Dataset`.

    Dimensions ``run`` (0-based, as :meth:`SimulationResult.run`), ``agent`` (1..N, the
    paper's labels), ``state`` (1..r), ``time`` (coordinate in seconds, with the
    attempt index ``k`` as the non-dimension coordinate ``attempt``) and ``k`` (every
    attempt ``0..steps``, for the DoS pattern). Variables: ``states`` and
    ``disagreement`` (run, agent, state, time), ``outputs`` (run, agent, time), ``beta``
    (run, time) and ``success`` (run, k). ``attrs`` (the design: scheme, T, K, c, gamma1,
    beta0, the spec's sha256 when known) are made netCDF-safe by :func:`netcdf_attrs`.

    Raises
    ------
    SimulationError
        Nothing was recorded (``record="summary"``).
    """
    import xarray as xr

    a = _batch_arrays(res)
    R, N, r, _ = a["states"].shape
    steps = a["success"].shape[1] - 1
    coords = {
        "run": np.arange(R),
        "agent": np.arange(1, N + 1),
        "state": np.arange(1, r + 1),
        "time": ("time", a["time"], {"units": "s"}),
        "attempt": ("time", a["attempt"]),
        "k": np.arange(steps + 1),
    }
    data: dict[str, Any] = {"states": (("run", "agent", "state", "time"), a["states"])}
    if a["disagreement"] is not None:
        data["disagreement"] = (("run", "agent", "state", "time"), a["disagreement"])
    if a["outputs"] is not None:
        data["outputs"] = (("run", "agent", "time"), a["outputs"])
    if a["beta"] is not None:
        data["beta"] = (("run", "time"), a["beta"])
    data["success"] = (("run", "k"), a["success"].astype(bool))
    base = {"scheme": res.scheme, "T": res.dt, "steps": res.steps}
    return xr.Dataset(data, coords=coords, attrs=netcdf_attrs({**base, **dict(attrs or {})}))


def to_pandas(res: Any) -> Any:
    """The recorded states of ``res`` as one tidy long :class:`pandas.DataFrame`.

    One row per run, agent, state component and recorded instant (``runs x N x r x
    n_rec`` rows), columns ``run`` (0-based), ``agent`` (1..N), ``state`` (1..r),
    ``time`` (s), ``attempt`` (k), ``value`` (the state ``x_i,state``), then one column
    per other signal on the same row: ``disagreement`` (``x_i - mean_j x_j``, that
    component), ``beta`` (of the run at that instant) and ``success`` (attempt k
    delivered). The output ``y_i`` is the ``state == 1`` rows.
    """
    import pandas as pd

    a = _batch_arrays(res)
    states = a["states"]
    R, N, r, n = states.shape
    run, agent, comp, t = (ix.ravel() for ix in np.indices((R, N, r, n), dtype=np.int64))
    k = a["attempt"][t]
    cols: dict[str, Any] = {
        "run": run,
        "agent": agent + 1,
        "state": comp + 1,
        "time": a["time"][t],
        "attempt": k,
        "value": states.ravel(),
    }
    if a["disagreement"] is not None:
        cols["disagreement"] = a["disagreement"].ravel()
    if a["beta"] is not None:
        cols["beta"] = a["beta"][run, t]
    cols["success"] = a["success"][run, k]
    return pd.DataFrame(cols)


def to_mat(res: Any, path: str | Path, attrs: Mapping[str, Any] | None = None) -> Path:
    """Write the recorded time response of ``res`` to a MATLAB ``.mat`` file, atomically.

    Variables (MATLAB names): ``time`` and ``attempt`` (row vectors ``1 x n_rec``),
    ``x`` and ``delta`` (``runs x N x r x n_rec``: states and disagreement), ``y``
    (``runs x N x n_rec``), ``beta`` (``runs x n_rec``), ``success`` (``runs x (steps +
    1)`` logical), ``T``, ``scheme`` and the design figures of ``attrs`` (numbers and
    text; lists as JSON text). Indices are MATLAB's ``x(run, agent, component, instant)``.
    """
    from scipy.io import savemat

    a = _batch_arrays(res)
    mdict: dict[str, Any] = {
        "time": a["time"].reshape(1, -1),
        "attempt": a["attempt"].astype(float).reshape(1, -1),
        "x": a["states"],
        "success": a["success"].astype(bool),
    }
    if a["disagreement"] is not None:
        mdict["delta"] = a["disagreement"]
    if a["outputs"] is not None:
        mdict["y"] = a["outputs"]
    if a["beta"] is not None:
        mdict["beta"] = a["beta"]
    base = {"scheme": res.scheme, "T": res.dt, "steps": res.steps}
    for key, v in netcdf_attrs({**base, **dict(attrs or {})}).items():
        name = "".join(c if c.isalnum() else "_" for c in key)  # a valid MATLAB name
        if name not in mdict:
            mdict[name] = v
    buf = io.BytesIO()
    savemat(buf, mdict, do_compression=True, oned_as="row")
    return write_atomic(Path(path), buf.getvalue())

"""The eps line search of Remark 3 and the ESO design of strict-feedback agents.

Theorems 1 and 2 guarantee practical consensus for every eps below some eps† that no
constructive formula gives (Remark 3: "such parameters can be decided by a simple trial
and error procedure ... or by a simple line search"). :func:`tune_eps` is that line
search, made reproducible:

* The grid (``[tuning] eps_grid``) is tried from the **largest** eps down (a larger eps
  is a cheaper, less stiff observer, with smaller peaking), and the search **stops at
  the first eps for which every run succeeds**; smaller eps are not simulated.
* Every eps sees the **same** Monte-Carlo runs (common random numbers): ``runs`` initial
  states drawn uniformly from the initial set and ``runs`` DoS patterns drawn from the
  spec's ``[dos]`` model, with generators seeded by ``[seed, 10]`` (DoS) and
  ``[seed, 11]`` (initial states).
* A run **succeeds** when it does not diverge, the quantizer never saturates at a
  successful attempt (``|argument| <= K + 1/2``), no ESO estimate is saturated after the
  transient (``t >= [tuning] transient``), and the outputs are in practical consensus at
  the end: ``max |y_i - y_j| <= sigma`` over the last 10 % of the horizon. A failed run
  is counted under its first failing criterion in that order (``failures``) and under
  every criterion it fails (``reasons``).
* The saturation bounds M are the operating-set bounds of ``zihdesign/eso/_eso.py`` unless
  given. After an eps succeeds, M is refined with the envelope of the successful runs
  (``M_margin`` times the largest |rho_j| and |F| after the transient, keeping the
  larger of the two bounds); if that raises some M_j by more than 5 %, the same eps is
  re-run with the new M and the search resumes downwards from it if it no longer
  succeeds (at most two refinements).
* A tuning run is stopped as diverged once a plant state exceeds 1000 max(1, M_1..M_r)
  (the simulator's own threshold, 1e6, makes diverging runs the most expensive ones).

What is and is not guaranteed: a chosen eps passed the runs simulated, nothing more; the
theorems give no eps† to compare with.

The runs of a trial go through the campaign engine (:func:`~zihdesign.workflow._engine.map_tasks`)
in tasks of ``batch_size`` runs: ``workers=1`` (the default: a tuning of a few dozen runs
is over before a cluster has started) simulates them in this process, ``workers=None``
on a local Dask cluster, ``scheduler=`` on an existing one. A task carries the spec (not
the :class:`Problem`, whose compiled plant does not pickle), the protocol parameters and
its runs' initial states and DoS patterns, and returns per-run figures only (no
trajectories), so the choice, the trials and M are identical for every worker count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from zihdesign._core.plot import ResultPlot, subplots
from zihdesign._core.progress import bar
from zihdesign._core.warnings import warn

# M_RAISE_TOL and run_envelope moved to the eso layer; the old names stay importable here.
from zihdesign.eso import M_RAISE_TOL, EsoBounds, raise_M, run_envelope  # noqa: F401
from zihdesign.gains import validate_eso_gains
from zihdesign.workflow._engine import map_tasks
from zihdesign.workflow._nonlinear import (
    RESIDUAL_WINDOW,
    default_eso_gains,
    initial_states,
    residual_consensus_error,
    simulate_runs,
)
from zihdesign.workflow._problem import as_problem, eso_bounds_of
from zihdesign.workflow._problem import dos_model as _dos_model

__all__ = [
    "EpsTrial",
    "EpsTuning",
    "classify_runs",
    "eso_bounds_of",
    "eso_design",
    "run_envelope",
    "tune_eps",
]

FAILURE_KINDS = ("diverged", "quantizer_saturation", "eso_saturation", "no_consensus")
_MAX_REFINEMENTS = 2
#: A tuning run is stopped as diverged once a plant state exceeds this factor times
#: max(1, M_1, ..., M_r).
DIVERGENCE_FACTOR = 1e3


def classify_runs(results, sigma: float, window: float | None = None) -> list[list[str]]:
    """Failure reasons of each run (empty list = success), in :data:`FAILURE_KINDS` order."""
    window = RESIDUAL_WINDOW if window is None else window
    out = []
    for res in results:
        st = res.stats
        why = []
        if res.status != "ok":
            why.append("diverged")
        if int(st["quantizer_saturations"]) > 0:
            why.append("quantizer_saturation")
        if int(st["eso_saturation_count_after_transient"]) > 0:
            why.append("eso_saturation")
        if residual_consensus_error(res, window) > sigma:
            why.append("no_consensus")
        out.append(why)
    return out


@dataclass(frozen=True)
class EpsTrial:
    """The Monte-Carlo runs at one eps.

    Attributes
    ----------
    eps : float
    runs, successes : int
    failures : dict
        Failed runs by their first failing criterion (:data:`FAILURE_KINDS`).
    reasons : dict
        Runs failing each criterion (a run may count several times).
    worst_residual_consensus_error : float
        Largest ``max |y_i - y_j|`` over the final 10 % of the horizon (inf: diverged).
    worst_eso_error_after_transient : list of float
        Per state j, the largest ``|rho_j - rho_hat_j|`` after the transient.
    max_quantizer_argument : float
    M : tuple of float
        Saturation bounds used.
    seconds : float
    note : str
    """

    eps: float
    runs: int
    successes: int
    failures: dict
    reasons: dict
    worst_residual_consensus_error: float
    worst_eso_error_after_transient: list
    max_quantizer_argument: float
    M: tuple
    seconds: float
    note: str = ""

    @property
    def rate(self) -> float:
        return self.successes / self.runs if self.runs else 0.0

    def to_dict(self) -> dict[str, Any]:
        resid = self.worst_residual_consensus_error
        return {
            "eps": self.eps,
            "runs": self.runs,
            "successes": self.successes,
            "success_rate": self.rate,
            "failures": dict(self.failures),
            "reasons": dict(self.reasons),
            "worst_residual_consensus_error": None if not math.isfinite(resid) else resid,
            "worst_eso_error_after_transient": list(self.worst_eso_error_after_transient),
            "max_quantizer_argument": self.max_quantizer_argument,
            "M": list(self.M),
            "seconds": self.seconds,
            "note": self.note,
        }


@dataclass(frozen=True)
class EpsTuning:
    """The result of :func:`tune_eps`.

    Attributes
    ----------
    trials : tuple of EpsTrial
        In the order simulated (largest eps first; re-checks after an M refinement are
        separate trials with a ``note``).
    chosen : float or None
        The largest grid eps whose runs all succeeded (with the final M); None if none.
    reason : str
        Why this eps (and why not the larger ones).
    M : tuple of float
        The saturation bounds in force for ``chosen``.
    envelope : tuple of float or None
        Largest |rho_j|, |F| after the transient in the runs of ``chosen``.
    settings : dict
        Grid, runs, seed, sigma, transient, horizon, DoS table, l, M fixed or not.
    """

    trials: tuple
    chosen: float | None
    reason: str
    M: tuple
    envelope: tuple | None
    settings: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.chosen is not None

    def table(self) -> str:
        """A plain-text table of the trials."""
        head = (
            f"{'eps':>10} {'success':>9} {'diverged':>9} {'q-sat':>6} {'eso-sat':>8} "
            f"{'no-cons':>8} {'resid':>10}  note"
        )
        lines = [head]
        for t in self.trials:
            f = t.failures
            resid = t.worst_residual_consensus_error
            lines.append(
                f"{t.eps:>10.3g} {t.successes:>4}/{t.runs:<4} {f['diverged']:>9} "
                f"{f['quantizer_saturation']:>6} {f['eso_saturation']:>8} "
                f"{f['no_consensus']:>8} {resid:>10.3g}  {t.note}"
            )
        lines.append(f"chosen: {self.chosen} ({self.reason})")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {
            "chosen": self.chosen,
            "reason": self.reason,
            "M": list(self.M),
            "envelope": None if self.envelope is None else list(self.envelope),
            "trials": [t.to_dict() for t in self.trials],
            "settings": dict(self.settings),
        }

    def plot(self, ax=None):
        """Success rate against eps (log scale), the chosen eps marked.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw there; a new pyplot figure otherwise.

        Returns
        -------
        ResultPlot
        """
        fig, grid = subplots(1, 1, ax=ax, figsize=(5.5, 3.2))
        ax = grid[0, 0]
        eps = [t.eps for t in self.trials]
        rate = [t.rate for t in self.trials]
        ax.plot(eps, rate, "o-", lw=1.2)
        if self.chosen is not None:
            ax.axvline(
                self.chosen, color="0.5", ls="--", lw=1, label=f"chosen eps = {self.chosen:g}"
            )
            ax.legend(fontsize="small")
        ax.set_xscale("log")
        ax.set_xlabel(r"$\varepsilon$")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.05, 1.05)
        return ResultPlot.of(fig, grid)


class ProblemRef:
    """A :class:`Problem` as a task carries it: the problem itself in this process, its
    spec (a small pickle) on the way to a worker, which rebuilds the problem once.

    The rebuilt problem is equal to the original: a Problem is a function of its spec
    (and budget), which is what :func:`as_problem` computes from.
    """

    __slots__ = ("_budget", "_key", "_problem", "_spec")

    def __init__(self, problem) -> None:
        self._problem = problem
        self._spec = problem.spec
        self._budget = problem.budget
        self._key = None

    def __getstate__(self) -> dict:
        # the compiled plant of a strict-feedback problem does not pickle: send the spec
        if self._key is None:
            self._key = self._spec.model_dump_json()
        key = self._key
        return {"spec": self._spec, "budget": self._budget, "key": key}

    def __setstate__(self, state: dict) -> None:
        self._spec, self._budget, self._key = state["spec"], state["budget"], state["key"]
        self._problem = None

    def get(self):
        """The problem (rebuilt once per worker process from the spec)."""
        if self._problem is None:
            hit = _WORKER_PROBLEMS.get(self._key)
            if hit is None:
                hit = as_problem(self._spec, max_memory=self._budget)
                _WORKER_PROBLEMS.clear()  # one campaign's problem at a time per worker
                _WORKER_PROBLEMS[self._key] = hit
            self._problem = hit
        return self._problem


_WORKER_PROBLEMS: dict = {}


@dataclass(frozen=True)
class _RunFigures:
    """What the line search needs of one run (a task returns these, not trajectories)."""

    why: tuple
    eso_error_by_state: tuple
    residual: float
    max_quantizer_argument: float
    envelope: tuple | None


@dataclass(frozen=True)
class _EpsTask:
    """One batch of runs at one eps: picklable, a few kB plus the batch's patterns."""

    problem: ProblemRef
    params: Any
    eps: float
    l: tuple  # noqa: E741
    M: tuple
    x0: np.ndarray
    z0: np.ndarray
    success: np.ndarray
    sigma: float
    tau0: float
    batch_size: int
    threshold: float


def _run_eps_task(task: _EpsTask) -> list[_RunFigures]:
    """Simulate one batch of tuning runs and reduce each to its :class:`_RunFigures`."""
    res = simulate_runs(
        task.problem.get(),
        task.params,
        eps=task.eps,
        l=list(task.l),
        M=list(task.M),
        x0=task.x0,
        z0=task.z0,
        success=task.success,
        sigma=task.sigma,
        tau0=task.tau0,
        record=("rho", "rho_hat", "eso_error"),
        decimate=1,
        batch_size=task.batch_size,
        progress=False,
        divergence_threshold=task.threshold,
    )
    why = classify_runs(res, task.sigma)
    return [
        _RunFigures(
            tuple(w),
            tuple(float(v) for v in r.stats["eso_error_after_transient_by_state"]),
            float(residual_consensus_error(r)),
            float(r.stats["max_quantizer_argument"]),
            run_envelope([r], task.tau0),
        )
        for r, w in zip(res, why, strict=True)
    ]


def _envelope_of(figures) -> tuple | None:
    """:func:`run_envelope` of all runs, from the per-run envelopes (max is exact)."""
    env = None
    for f in figures:
        if f.envelope is not None:
            cur = np.asarray(f.envelope)
            env = cur if env is None else np.maximum(env, cur)
    return None if env is None else tuple(float(v) for v in env)


def _trial(eps, figures, M, seconds, note="") -> EpsTrial:
    failures = dict.fromkeys(FAILURE_KINDS, 0)
    reasons = dict.fromkeys(FAILURE_KINDS, 0)
    for f in figures:
        if f.why:
            failures[f.why[0]] += 1
        for kind in f.why:
            reasons[kind] += 1
    n = len(figures[0].eso_error_by_state) if figures else 0
    eso_err = np.zeros(n)
    for f in figures:
        eso_err = np.maximum(eso_err, np.asarray(f.eso_error_by_state))
    resid = max((f.residual for f in figures), default=math.inf)
    qmax = max((f.max_quantizer_argument for f in figures), default=0.0)
    return EpsTrial(
        float(eps),
        len(figures),
        sum(1 for f in figures if not f.why),
        failures,
        reasons,
        float(resid),
        eso_err.tolist(),
        qmax,
        tuple(float(v) for v in M),
        float(seconds),
        note,
    )


def _dos(problem, dos_model):
    """The attack of the tuning runs: ``dos_model`` (a model or a ``[dos]`` table), else
    the problem's."""
    if dos_model is None:
        return problem.dos, dict(problem.dos_table)
    if isinstance(dos_model, dict):
        return _dos_model(dos_model)
    return dos_model, dos_model.to_dict()


def tune_eps(
    problem,
    params,
    *,
    grid=None,
    runs: int | None = None,
    seed: int | None = None,
    sigma: float | None = None,
    transient: float | None = None,
    horizon: float | None = None,
    M=None,
    l=None,  # noqa: E741
    dos_model=None,
    margin: float | None = None,
    refine_M: bool = True,
    batch_size: int = 1,
    progress: bool = False,
    workers: int | None = 1,
    scheduler: Any = None,
    _bound_M=None,
) -> EpsTuning:
    """Find the largest eps on the grid for which every Monte-Carlo run succeeds.

    Parameters
    ----------
    problem : Problem
        A strict-feedback problem (graph, plant, initial set, ``[dos]``, ``[tuning]``).
    params : ProtocolParameters
        c, gamma1, beta0, K, k, T of the protocol.
    grid : sequence of float, optional
        eps values (default ``[tuning] eps_grid``), tried from the largest down.
    runs, seed, sigma, transient, horizon : optional
        Default from ``[tuning]``.
    M : sequence of float, optional
        Fixed saturation bounds (no refinement); default: the operating-set bounds,
        refined from the envelope (``refine_M``).
    l : sequence of float, optional
        ESO gains (default ``[design] l`` or ``choose_eso_gains(r, eso_bandwidth)``).
    dos_model : DosModel or dict, optional
        Default: the spec's ``[dos]`` (no attack without one).
    margin : float, optional
        ``M_margin`` for the refinement (default ``[tuning] M_margin``).
    batch_size : int
        Runs per compiled simulator call and per engine task (1 is fastest, see
        ``workflow/_nonlinear.py``).
    progress : bool
        A bar over the grid and one over each trial's runs, on a terminal.
    workers : int or None
        1 (default): the runs are simulated in this process, one after the other; n > 1:
        on a local Dask cluster of n workers; None: one worker per core. The result is
        the same for every choice (module docstring).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler to run the trials on.

    Returns
    -------
    EpsTuning
    """
    spec = problem.spec
    tun = spec.tuning
    r = problem.plant.relative_degree
    grid = sorted({float(e) for e in (tun.eps_grid if grid is None else grid)}, reverse=True)
    runs = int(tun.runs if runs is None else runs)
    seed = int(tun.seed if seed is None else seed)
    sigma = float(tun.sigma if sigma is None else sigma)
    transient = float(tun.transient if transient is None else transient)
    horizon = float(tun.horizon if horizon is None else horizon)
    margin = float(tun.M_margin if margin is None else margin)
    T = float(params.T)
    steps = max(1, math.ceil(horizon / T - 1e-9))
    if l is None:
        l = default_eso_gains(spec, r)  # noqa: E741
    l = [float(v) for v in l]  # noqa: E741
    fixed_M = M is not None
    if fixed_M:
        M_cur = tuple(float(v) for v in M)
    elif _bound_M is not None:  # the operating-set bound, computed by the caller
        M_cur = tuple(float(v) for v in _bound_M)
    else:
        M_cur = eso_bounds_of(
            problem, k=params.k, margin=margin, given=(), horizon=steps * T, warn=False
        ).M
    model, table = _dos(problem, dos_model)
    success = np.asarray(
        model.sample_batch(runs, steps + 1, T=T, rng=np.random.default_rng([seed, 10])), dtype=bool
    )
    x0, z0 = initial_states(problem, runs, np.random.default_rng([seed, 11]))
    tau0 = min(transient, steps * T)

    ref = ProblemRef(problem)
    size = max(1, int(batch_size))

    def simulate(eps, Mv):
        t0 = time.perf_counter()
        # a plant state 1000 times beyond the bounds on rho is a failed run: stop it there
        # (diverging runs are the expensive ones: their substeps are refined)
        thr = DIVERGENCE_FACTOR * max(1.0, *(abs(v) for v in Mv[:-1]))
        tasks = [
            _EpsTask(ref, params, float(eps), tuple(l), tuple(Mv), x0[a : a + size],
                     z0[a : a + size], success[a : a + size], sigma, tau0, size, thr)
            for a in range(0, runs, size)
        ]
        chunks = map_tasks(_run_eps_task, tasks, workers=workers, scheduler=scheduler,
                           progress=progress, desc=f"eps = {eps:g}")
        return [f for chunk in chunks for f in chunk], time.perf_counter() - t0

    trials: list[EpsTrial] = []
    chosen = None
    envelope = None
    reason = ""
    refinements = 0
    idx = 0
    with bar("tuning eps", len(grid), progress=progress) as tick:
        while idx < len(grid):
            eps = grid[idx]
            tick.advance(0, description=f"tuning eps: {eps:g} ({runs} runs)")
            res, sec = simulate(eps, M_cur)
            note = (
                "re-check with M refined from the envelope"
                if (trials and trials[-1].eps == eps)
                else ""
            )
            trial = _trial(eps, res, M_cur, sec, note)
            trials.append(trial)
            if trial.successes < trial.runs:
                idx += 1
                tick.advance()
                continue
            env = _envelope_of(res)
            envelope = env
            if fixed_M or not refine_M or env is None or refinements >= _MAX_REFINEMENTS:
                chosen = eps
                break
            M_new = raise_M(M_cur, env, margin)
            if M_new == M_cur:
                chosen = eps
                break
            M_cur = M_new
            refinements += 1  # re-run the same eps with the refined M
    larger = [t for t in trials if chosen is None or t.eps > chosen]
    if chosen is not None:
        if larger:
            why = ", ".join(
                f"eps = {t.eps:g}: {t.successes}/{t.runs} ("
                + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in t.failures.items() if v)
                + ")"
                for t in larger
            )
            reason = f"largest grid eps with all {runs} runs successful; larger eps failed: {why}"
        else:
            reason = f"the largest grid eps; all {runs} runs successful"
    else:
        reason = "no grid eps succeeded in all runs; lower the grid or relax sigma"
    settings = {
        "grid": grid,
        "runs": runs,
        "seed": seed,
        "sigma": sigma,
        "transient": transient,
        "horizon": steps * T,
        "steps": steps,
        "dos": table,
        "l": l,
        "M_fixed": fixed_M,
        "M_margin": margin,
        "residual_window": 0.1,
        "seeds": {"dos": [seed, 10], "initial_states": [seed, 11]},
    }
    return EpsTuning(tuple(trials), chosen, reason, tuple(M_cur), envelope, settings)


def eso_design(problem, params=None, *, progress: bool = False, **tune_kw) -> dict[str, Any]:
    """ESO settings of a strict-feedback design: the spec's where given, tuned otherwise.

    Parameters
    ----------
    problem : Problem
    params : ProtocolParameters, optional
        Needed when eps is tuned (the Monte-Carlo runs simulate the protocol).
    **tune_kw
        Passed to :func:`tune_eps`.

    Returns
    -------
    dict
        ``{"eps", "l", "M", "bounds": EsoBounds.to_dict(), "tuning": EpsTuning.to_dict() or
        None, "given": [...]}``, JSON-ready. With ``[design] eps`` given nothing is
        simulated and ``tuning`` is None; a given ``[design] M`` is used as it is and
        checked (``bounds["messages"]``). If no grid eps succeeds, the one with the best
        success rate (the smallest among ties) is returned and ``tuning["chosen"]`` is
        None, with a :class:`~zihdesign.ZihWarning`.
    """
    spec = problem.spec
    d = spec.design
    r = problem.plant.relative_degree
    k = params.k if params is not None else problem.k
    given = [name for name in ("eps", "l", "M") if getattr(d, name) is not None]
    l = default_eso_gains(spec, r)  # noqa: E741
    validate_eso_gains(l)
    bounds = eso_bounds_of(
        problem, k=k, given=d.M, horizon=tune_kw.get("horizon"), margin=tune_kw.get("margin")
    )
    tuning = None
    if d.eps is not None:
        eps = float(d.eps)
        M = list(bounds.M)
    else:
        if params is None:
            raise ValueError("tuning eps needs the protocol parameters (params)")
        free_M = tuple(bounds.margin * v for v in bounds.operating_sup)
        tuning = tune_eps(
            problem,
            params,
            l=l,
            M=d.M,
            progress=progress,
            _bound_M=None if d.M is not None else free_M,
            **tune_kw,
        )
        if tuning.envelope is not None:
            bounds = bounds.with_envelope(tuning.envelope)
        if tuning.chosen is not None:
            eps = tuning.chosen
        else:
            best = max(tuning.trials, key=lambda t: (t.rate, -t.eps))
            eps = best.eps
            warn(f"no eps on the grid succeeded in every run; using eps = {eps:g} "
                 f"({best.successes}/{best.runs} runs)")
        M = list(tuning.M) if d.M is None else [float(v) for v in d.M]
        if d.M is None:
            bounds = replace(bounds, M=tuple(M))
    return {
        "eps": float(eps),
        "l": [float(v) for v in l],
        "M": [float(v) for v in M],
        "given": given,
        "bounds": bounds.to_dict(),
        "tuning": None if tuning is None else tuning.to_dict(),
    }

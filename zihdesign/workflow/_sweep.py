"""How much DoS each scheme tolerates: a sweep over attack levels on shared patterns.

Each level is one task of the campaign engine
(:func:`~zihdesign.workflow._engine.map_tasks`): ``workers=1`` (the default, as fast as
before for the sweeps a report or a test makes) runs the levels in this process,
``workers=None`` on a local Dask cluster with one worker per core, ``scheduler=`` on an
existing one. A task carries the spec, the protocol and baseline parameters, the shared
initial states and the level's seed; the worker draws the level's DoS patterns from
``[seed, 0, i]`` as the serial loop did, so the rows are identical for every worker count.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from zihdesign._core.plot import ResultPlot, subplots
from zihdesign.dos import Bernoulli
from zihdesign.errors import SimulationError
from zihdesign.protocol import bits_per_sample
from zihdesign.spec import BaselineSection
from zihdesign.theorems import feng_ishii_level_bound
from zihdesign.workflow._baseline_tune import BaselineTuning, equal_bits_K, tune_baseline
from zihdesign.workflow._campaign_summary import PAPER_BASELINE_BREAKDOWN
from zihdesign.workflow._engine import map_tasks
from zihdesign.workflow._make import synthesized_design
from zihdesign.workflow._problem import as_problem
from zihdesign.workflow._simulate import run_feng_ishii, run_zih_linear
from zihdesign.workflow._tuning import ProblemRef

__all__ = [
    "DosSweep",
    "DosSweepRow",
    "dos_level_sweep",
    "dos_level_table",
    "feng_ishii_level_bound",
]


def dos_level_table(level: float, model: str = "bernoulli") -> dict:
    """The ``[dos]`` table of one DoS level of a sweep (the one place a level becomes an
    attack): ``bernoulli``, every attempt lost with probability ``level``."""
    if model != "bernoulli":
        raise SimulationError(f"unknown sweep model {model!r}; valid: bernoulli", field="model")
    if not 0 <= level < 1:
        raise SimulationError(f"levels must lie in [0, 1), got {level}", field="levels")
    return {"model": "bernoulli", "p": float(level)}


@dataclass(frozen=True)
class DosSweepRow:
    """Consensus rates of both schemes at one DoS level."""

    level: float
    mean_dos_fraction: float
    zih_consensus_rate: float
    zih_saturation_rate: float
    baseline_consensus_rate: float
    baseline_saturation_rate: float
    baseline_median_relative_error: float
    tuned_consensus_rate: float | None = None
    tuned_saturation_rate: float | None = None
    tuned_median_relative_error: float | None = None


@dataclass(frozen=True)
class DosSweep:
    """The outcome of :func:`dos_level_sweep`.

    A baseline run "reaches consensus" when its quantizer never saturates and its final
    consensus error, relative to the size of the (diverging) states, is below
    ``relative_tolerance``; ours when the absolute consensus tolerance is met. The
    ``tuned_*`` figures of the rows are those of the tuned baseline (``tuned``, its
    ``[baseline]`` table), when one was run; ``*_bits`` are each scheme's bits per link
    and attempt (``equal_bits``: both baselines at :func:`equal_bits_K` of ours).
    """

    model: str
    rows: tuple[DosSweepRow, ...]
    runs: int
    steps: int
    seed: int
    relative_tolerance: float
    theoretical_baseline_level: float | None
    zih_bits: int | None = None
    baseline_bits: int | None = None
    tuned_bits: int | None = None
    equal_bits: bool = False
    tuned: dict | None = None
    theoretical_tuned_level: float | None = None

    def breakdown(self, scheme: str = "baseline", rate: float = 0.5) -> float | None:
        """The smallest level at which the consensus rate drops below ``rate``.

        ``scheme``: ``"baseline"`` (the spec's table), ``"tuned"`` or ``"zih"``.
        """
        key = {"baseline": "baseline_consensus_rate", "tuned": "tuned_consensus_rate"}.get(
            scheme, "zih_consensus_rate")
        for r in self.rows:
            v = getattr(r, key)
            if v is not None and v < rate:
                return r.level
        return None

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "model": self.model,
            "runs": self.runs,
            "steps": self.steps,
            "seed": self.seed,
            "relative_tolerance": self.relative_tolerance,
            "theoretical_baseline_level": self.theoretical_baseline_level,
            "baseline_breakdown": self.breakdown("baseline"),
            "zih_breakdown": self.breakdown("zih"),
            "tuned_breakdown": self.breakdown("tuned") if self.tuned is not None else None,
            "zih_bits": self.zih_bits,
            "baseline_bits": self.baseline_bits,
            "tuned_bits": self.tuned_bits,
            "equal_bits": self.equal_bits,
            "tuned": self.tuned,
            "theoretical_tuned_level": self.theoretical_tuned_level,
            "rows": [asdict(r) for r in self.rows],
        }

    @classmethod
    def from_dict(cls, d: dict) -> DosSweep:
        """Inverse of :meth:`to_dict` (a dict without the bits / tuned keys loads too)."""
        rows = tuple(DosSweepRow(**r) for r in d["rows"])
        keep = ("zih_bits", "baseline_bits", "tuned_bits", "equal_bits", "tuned",
                "theoretical_tuned_level")
        return cls(d["model"], rows, d["runs"], d["steps"], d["seed"],
                   d["relative_tolerance"], d.get("theoretical_baseline_level"),
                   **{k: d[k] for k in keep if k in d})

    def __repr__(self) -> str:
        return (f"DosSweep({self.model}, {len(self.rows)} levels, runs={self.runs}, "
                f"steps={self.steps}, breakdown zih={self.breakdown('zih')}, "
                f"baseline={self.breakdown('baseline')}"
                + (f", tuned={self.breakdown('tuned')}" if self.tuned is not None else "")
                + (", equal bits" if self.equal_bits else "") + ")")

    def plot(self, ax=None, *, paper_level: float | None = PAPER_BASELINE_BREAKDOWN):
        """Consensus rate of each scheme against the DoS level, with its bits.

        Remark 8's bound for the baseline's (and the tuned baseline's) gamma1, gamma2 is
        drawn dashed, the breakdown level the paper reports (~0.07) dotted.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw there; a new pyplot figure otherwise.
        paper_level : float or None
            The paper's observed breakdown of the baseline, Section V-B (None: not
            drawn; the campaign figure marks it on every DoS-level axis too).

        Returns
        -------
        ResultPlot
        """
        fig, grid = subplots(1, 1, ax=ax, figsize=(6.0, 3.4))
        ax = grid[0, 0]
        lv = [r.level for r in self.rows]

        def bits(b):
            return "" if b is None else f" ({b} bits)"

        ax.plot(lv, [r.zih_consensus_rate for r in self.rows], "o-",
                label="zooming-in and holding" + bits(self.zih_bits))
        ax.plot(lv, [r.baseline_consensus_rate for r in self.rows], "s-",
                label="Feng-Ishii baseline, [baseline] table" + bits(self.baseline_bits))
        if self.tuned is not None:
            ax.plot(lv, [r.tuned_consensus_rate for r in self.rows], "^-",
                    label=f"Feng-Ishii baseline, tuned (gamma2 = {self.tuned['gamma2']:g})"
                    + bits(self.tuned_bits))
        if self.theoretical_baseline_level is not None:
            ax.axvline(self.theoretical_baseline_level, color="C1", ls="--", lw=1,
                       label=f"Remark 8 bound, table ({self.theoretical_baseline_level:.3g})")
        if self.tuned is not None and self.theoretical_tuned_level is not None:
            ax.axvline(self.theoretical_tuned_level, color="C2", ls="--", lw=1,
                       label=f"Remark 8 bound, tuned ({self.theoretical_tuned_level:.3g})")
        if paper_level is not None:
            ax.axvline(paper_level, color="0.4", ls=":", lw=1.2,
                       label=f"paper's observed breakdown (~{paper_level:g})")
        ax.set_xlabel(f"DoS level ({self.model} loss probability)")
        ax.set_ylabel("consensus rate")
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=8)
        return ResultPlot.of(fig, grid)


@dataclass(frozen=True)
class _LevelTask:
    """One DoS level of a sweep: picklable, the spec plus the shared initial states."""

    problem: ProblemRef
    params: Any
    baseline: Any
    x0: np.ndarray
    seed: int
    index: int
    level: float
    steps: int
    relative_tolerance: float
    tuned: Any = None


def _baseline_rates(theirs, tol: float) -> tuple[float, float, float]:
    """Consensus rate, saturation rate and median relative error of a baseline batch."""
    scale = np.maximum(np.max(np.abs(theirs.final_state), axis=(1, 2)), 1.0)
    rel = theirs.final_consensus_error / scale
    ok = (theirs.quantizer_saturations == 0) & (rel < tol) & (theirs.diverged_at < 0)
    return (float(np.mean(ok)), float(np.mean(theirs.quantizer_saturations > 0)),
            float(np.median(rel)))


def _run_level(task: _LevelTask) -> DosSweepRow:
    """Both schemes on the level's DoS patterns (drawn from ``[seed, 0, index]``)."""
    problem, p, b, x0 = task.problem.get(), task.params, task.baseline, task.x0
    success = Bernoulli(dos_level_table(task.level)["p"]).sample_batch(
        x0.shape[0], task.steps + 1, T=p.T, rng=np.random.default_rng([task.seed, 0, task.index])
    )
    ours = run_zih_linear(problem, p, x0, success, record="summary")
    theirs = run_feng_ishii(problem, b, x0, success, record="summary")
    tuned = (None, None, None)
    if task.tuned is not None:
        tuned = _baseline_rates(
            run_feng_ishii(problem, task.tuned, x0, success, record="summary"),
            task.relative_tolerance)
    return DosSweepRow(
        float(task.level),
        float(np.mean(ours.dos_fraction)),
        float(np.mean(ours.consensus_reached)),
        float(np.mean(ours.quantizer_saturations > 0)),
        *_baseline_rates(theirs, task.relative_tolerance),
        *tuned,
    )


def dos_level_sweep(
    spec,
    levels,
    *,
    runs: int = 20,
    steps: int | None = None,
    seed: int = 0,
    model: str = "bernoulli",
    relative_tolerance: float = 1e-6,
    progress: bool = False,
    workers: int | None = 1,
    scheduler: Any = None,
    tuned: Any = None,
    equal_bits: bool = False,
) -> DosSweep:
    """Run our design and the Feng-Ishii baseline(s) on the same random attacks per level.

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict
        A linear spec with a ``[baseline]`` table.
    levels : sequence of float
        Loss probabilities (``bernoulli``) in [0, 1).
    runs, steps, seed : int
        Monte-Carlo runs per level, attempts per run and the seed of the patterns.
    progress : bool
        Show a bar (one step per level) on a terminal.
    workers : int or None
        1 (default): the levels run in this process; n > 1: on a local Dask cluster of n
        workers; None: one worker per core. The rows are the same for every choice.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler.
    tuned : BaselineTuning, dict or True, optional
        Also run a tuned baseline on the same patterns: a :class:`BaselineTuning`'s best
        point, a ``[baseline]``-style dict (Kc, gamma2, K; gamma1, beta0 default to the
        spec's), or True to run :func:`~zihdesign.tune_baseline` on the spec first (at
        equal bits when ``equal_bits``).
    equal_bits : bool
        Both baselines at zihdesign's bits per link and attempt: K =
        :func:`~zihdesign.workflow.equal_bits_K` of ``ceil(log2(2K + 1))`` of our K.

    Returns
    -------
    DosSweep
    """
    if model != "bernoulli":
        raise SimulationError(f"unknown sweep model {model!r}; valid: bernoulli", field="model")
    problem = as_problem(spec)
    if problem.spec.baseline is None or problem.canonical is None:
        raise SimulationError(
            "the sweep needs a linear plant and a [baseline] table", field="baseline"
        )
    levels = [float(v) for v in levels]
    for lev in levels:  # all checked before any work starts
        dos_level_table(lev, model)
    d = synthesized_design(problem)
    p, b = d.parameters, problem.spec.baseline
    r = problem.plant.A.shape[0]
    zih_bits = bits_per_sample(int(p.K))
    k_eq = equal_bits_K(zih_bits, r) if equal_bits else None
    if k_eq is not None:
        b = b.model_copy(update={"K": k_eq})
    tb = _tuned_table(problem, tuned, d, equal_bits, progress)
    if tb is not None and k_eq is not None:
        tb = tb.model_copy(update={"K": k_eq})
    steps = int(steps or problem.spec.simulate.steps or 200)
    x0 = problem.initial.draw(problem.graph.n, runs, np.random.default_rng([seed, 1]))
    ref = ProblemRef(problem)
    tasks = [
        _LevelTask(ref, p, b, x0, int(seed), i, lev, steps, float(relative_tolerance), tb)
        for i, lev in enumerate(levels)
    ]
    rows = map_tasks(_run_level, tasks, workers=workers, scheduler=scheduler,
                     progress=progress, desc="DoS sweep")
    return DosSweep(
        model,
        tuple(rows),
        runs,
        steps,
        seed,
        relative_tolerance,
        feng_ishii_level_bound(float(b.gamma1), float(b.gamma2)),
        zih_bits=zih_bits,
        baseline_bits=r * bits_per_sample(int(b.K)),
        tuned_bits=None if tb is None else r * bits_per_sample(int(tb.K)),
        equal_bits=bool(equal_bits),
        tuned=None if tb is None else {"Kc": [float(v) for v in tb.Kc],
                                       "gamma1": float(tb.gamma1), "gamma2": float(tb.gamma2),
                                       "beta0": float(tb.beta0), "K": int(tb.K)},
        theoretical_tuned_level=None if tb is None else feng_ishii_level_bound(
            float(tb.gamma1), float(tb.gamma2)),
    )


def _tuned_table(problem, tuned, design, equal_bits: bool, progress: bool):
    """The tuned baseline's ``[baseline]`` table (a BaselineSection), or None."""
    if tuned is None or tuned is False:
        return None
    if tuned is True:
        tuned = tune_baseline(problem, design=design, equal_bits=equal_bits, progress=progress)
    if isinstance(tuned, BaselineTuning):
        table = tuned.baseline_table()
    elif isinstance(tuned, Mapping):
        table = dict(tuned)
    else:
        raise SimulationError(
            f"must be a BaselineTuning, a [baseline]-style dict or True, got "
            f"{type(tuned).__name__}", field="tuned")
    base = problem.spec.baseline.model_dump()
    base.pop("tune", None)
    table.pop("tune", None)
    try:
        return BaselineSection(**{**base, **table})
    except ValueError as exc:
        raise SimulationError(f"not a valid [baseline] table: {exc}", field="tuned") from None

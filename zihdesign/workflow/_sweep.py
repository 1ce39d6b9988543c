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

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from zihdesign._core.plot import ResultPlot, subplots
from zihdesign.dos import Bernoulli
from zihdesign.errors import SimulationError
from zihdesign.theorems import feng_ishii_level_bound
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


@dataclass(frozen=True)
class DosSweep:
    """The outcome of :func:`dos_level_sweep`.

    A baseline run "reaches consensus" when its quantizer never saturates and its final
    consensus error, relative to the size of the (diverging) states, is below
    ``relative_tolerance``; ours when the absolute consensus tolerance is met.
    """

    model: str
    rows: tuple[DosSweepRow, ...]
    runs: int
    steps: int
    seed: int
    relative_tolerance: float
    theoretical_baseline_level: float | None

    def breakdown(self, scheme: str = "baseline", rate: float = 0.5) -> float | None:
        """The smallest level at which the consensus rate drops below ``rate``."""
        key = "baseline_consensus_rate" if scheme == "baseline" else "zih_consensus_rate"
        for r in self.rows:
            if getattr(r, key) < rate:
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
            "rows": [asdict(r) for r in self.rows],
        }

    def plot(self, ax=None):
        """Consensus rate of both schemes against the DoS level.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw there; a new pyplot figure otherwise.

        Returns
        -------
        ResultPlot
        """
        fig, grid = subplots(1, 1, ax=ax, figsize=(6.0, 3.4))
        ax = grid[0, 0]
        lv = [r.level for r in self.rows]
        ax.plot(lv, [r.zih_consensus_rate for r in self.rows], "o-", label="zooming-in and holding")
        ax.plot(
            lv, [r.baseline_consensus_rate for r in self.rows], "s-", label="Feng-Ishii baseline"
        )
        if self.theoretical_baseline_level is not None:
            ax.axvline(
                self.theoretical_baseline_level,
                color="0.5",
                ls="--",
                label="baseline's certified level",
            )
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


def _run_level(task: _LevelTask) -> DosSweepRow:
    """Both schemes on the level's DoS patterns (drawn from ``[seed, 0, index]``)."""
    problem, p, b, x0 = task.problem.get(), task.params, task.baseline, task.x0
    success = Bernoulli(dos_level_table(task.level)["p"]).sample_batch(
        x0.shape[0], task.steps + 1, T=p.T, rng=np.random.default_rng([task.seed, 0, task.index])
    )
    ours = run_zih_linear(problem, p, x0, success, record="summary")
    theirs = run_feng_ishii(problem, b, x0, success, record="summary")
    scale = np.maximum(np.max(np.abs(theirs.final_state), axis=(1, 2)), 1.0)
    rel = theirs.final_consensus_error / scale
    ok_b = (
        (theirs.quantizer_saturations == 0)
        & (rel < task.relative_tolerance)
        & (theirs.diverged_at < 0)
    )
    return DosSweepRow(
        float(task.level),
        float(np.mean(ours.dos_fraction)),
        float(np.mean(ours.consensus_reached)),
        float(np.mean(ours.quantizer_saturations > 0)),
        float(np.mean(ok_b)),
        float(np.mean(theirs.quantizer_saturations > 0)),
        float(np.median(rel)),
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
) -> DosSweep:
    """Run our design and the Feng-Ishii baseline on the same random attacks per level.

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
    steps = int(steps or problem.spec.simulate.steps or 200)
    x0 = problem.initial.draw(problem.graph.n, runs, np.random.default_rng([seed, 1]))
    ref = ProblemRef(problem)
    tasks = [
        _LevelTask(ref, p, b, x0, int(seed), i, lev, steps, float(relative_tolerance))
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
    )

"""A tuned Feng-Ishii baseline, and the baseline's K at equal bits.

:func:`tune_baseline` searches the zooming-in/zooming-out scheme's zoom-out rate
``gamma2`` (from just above the spectral radius of A upwards), its quantization
parameter ``K`` and, when ``[baseline.tune] Kc_poles`` gives pole sets, the feedback
gain ``Kc`` (pole placement of ``A - lambda B Kc``, python-control) for the smallest
final consensus error without saturation under the spec's own DoS model. Every grid
point is a task of the campaign engine (:func:`~zihdesign.workflow._engine.map_tasks`):
the same DoS patterns (``default_rng([dos seed, 0])``) and initial states
(``default_rng([seed, 1])``) as :func:`~zihdesign.simulate` for every point, so the
points differ in their parameters only and the figures do not depend on the worker
count.

:func:`equal_bits_K` is the largest baseline K that sends no more bits per link and
attempt than a zihdesign design: the baseline quantizes r components with
``ceil(log2(2K + 1))`` bits each, zihdesign one scalar.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from zihdesign._core.plot import ResultPlot, subplots
from zihdesign.errors import SimulationError, SpecError
from zihdesign.protocol import bits_per_sample
from zihdesign.sim import simulate_feng_ishii
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE
from zihdesign.spec._schema import (
    MAX_K,
    MAX_TUNE_POINTS,
    TUNE_GAMMA2_FACTORS,
    TUNE_K,
    BaselineTuneSection,
)
from zihdesign.workflow._engine import map_tasks
from zihdesign.workflow._make import synthesized_design
from zihdesign.workflow._problem import as_problem
from zihdesign.workflow._tuning import ProblemRef

__all__ = [
    "MAX_TUNE_WORK",
    "BaselinePoint",
    "BaselineTuning",
    "baseline_table",
    "equal_bits_K",
    "place_baseline_gain",
    "tune_baseline",
]

#: Most agent-attempts of one search (points x runs x (steps + 1) x N): at ~1e8 per
#: second on one core a full search stays within about a minute of CPU time.
MAX_TUNE_WORK = 6_000_000_000


def equal_bits_K(bits: int, r: int) -> int:
    """The largest baseline K with ``r * ceil(log2(2K + 1)) <= bits``.

    Parameters
    ----------
    bits : int
        The budget in bits per link and attempt (zihdesign's ``ceil(log2(2K + 1))``).
    r : int
        Components the baseline quantizes per link and attempt (the agents' order).

    Returns
    -------
    int
        ``2**(b - 1) - 1`` with ``b = bits // r`` bits per component (``ceil(log2(2K +
        1)) <= b`` is ``2K + 1 <= 2**b``).

    Raises
    ------
    SimulationError
        ``bits < 2 r``: not even K = 1 (2 bits per component) fits (field ``equal_bits``).
    """
    bits, r = int(bits), int(r)
    if r < 1:
        raise SimulationError(f"needs r >= 1 components, got {r}", field="equal_bits")
    per = bits // r
    if per < 2:
        raise SimulationError(
            f"a budget of {bits} bits per link and attempt cannot carry the baseline's {r} "
            f"components (K = 1 needs 2 bits each, {2 * r} in all): give zihdesign a larger "
            "K ([network] K or bits)",
            field="equal_bits",
        )
    return int(min(2 ** (per - 1) - 1, MAX_K))


def baseline_table(problem, r: int):
    """The spec's ``[baseline]`` table, checked against the plant's order."""
    bcfg = problem.spec.baseline
    if bcfg is None:
        raise SpecError(
            "the feng-ishii baseline needs a [baseline] table with Kc, gamma1, "
            "gamma2, beta0, K (the paper's AUV values: Kc = [0.0720, -0.4426, "
            "0.4029], gamma1 = 0.9, gamma2 = 4.8, beta0 = 100, K = 1600)",
            field="baseline",
        )
    if len(bcfg.Kc) != r:
        raise SpecError(f"Kc needs {r} entries, got {len(bcfg.Kc)}", field="baseline.Kc")
    return bcfg


def _worst_radius(A: np.ndarray, B: np.ndarray, kc: np.ndarray, lams: np.ndarray) -> float:
    """``max_lambda rho(A - lambda B Kc)`` over the nonzero Laplacian eigenvalues."""
    bk = np.outer(B, kc)
    return float(max(np.abs(np.linalg.eigvals(A - lam * bk)).max() for lam in lams))


def _nonzero_eigenvalues(graph) -> np.ndarray:
    """The Laplacian's nonzero eigenvalues (connected graph: all but the smallest)."""
    if graph.n <= 2000:
        ev = np.linalg.eigvalsh(graph.laplacian.toarray())
        return np.unique(np.round(ev[1:], 12))
    s = graph.spectrum()  # a large graph: the interval [lambda2, lambda_N] sampled
    return np.linspace(float(s.lambda2), float(s.lambda_n), 65)


def place_baseline_gain(A: Any, B: Any, laplacian_eigenvalues: Any, poles: Any):
    """A gain ``Kc`` of (130) by pole placement of ``A - lambda B Kc``.

    One gain cannot place the poles of every mode ``A - lambda_i B Kc`` at once (they
    are linear in lambda); the poles are placed at each of lambda2, lambda_N and their
    midpoint in turn (python-control's ``place``) and the gain with the smallest worst
    spectral radius over all given eigenvalues is kept.

    Parameters
    ----------
    A, B : array_like
        The agents' (r, r) state and (r,) input matrices.
    laplacian_eigenvalues : array_like
        The nonzero eigenvalues the modes are checked at.
    poles : sequence of float
        r distinct real poles with ``|p| < 1``.

    Returns
    -------
    tuple
        ``(Kc, worst_radius, lambda_placed)``.
    """
    import control  # deferred: heavy

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(-1)
    lams = np.asarray(laplacian_eigenvalues, dtype=float)
    p = [float(v) for v in poles]
    if len(p) != A.shape[0]:
        raise SpecError(f"needs {A.shape[0]} poles (one per state), got {len(p)}",
                        field="baseline.tune.Kc_poles")
    best = None
    for lam in sorted({float(lams.min()), float(lams.max()), float(lams.min() + lams.max()) / 2}):
        try:
            kc = np.asarray(control.place(A, (lam * B).reshape(-1, 1), p), dtype=float).ravel()
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise SpecError(f"pole placement failed for poles {p}: {exc}",
                            field="baseline.tune.Kc_poles") from None
        worst = _worst_radius(A, B, kc, lams)
        if best is None or worst < best[1]:
            best = (kc, worst, lam)
    return best


@dataclass(frozen=True)
class BaselinePoint:
    """One point of the grid and its figures over the runs.

    A run "reaches consensus" when its absolute final consensus error is within the
    tolerance of :func:`~zihdesign.simulate`, its quantizer never saturated and it
    neither diverged nor halted. ``counts``: the consensus rate is at least the
    search's ``min_rate`` and every mode ``A - lambda_i B Kc`` is Schur stable.
    """

    index: int
    gamma2: float
    K: int
    Kc: tuple[float, ...]
    kc_source: str
    kc_radius: float
    bits_per_link_per_attempt: int
    consensus_rate: float
    saturation_rate: float
    divergence_rate: float
    median_final_consensus_error: float | None
    worst_final_consensus_error: float | None
    counts: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``Kc`` a list)."""
        return {**{f: getattr(self, f) for f in self.__dataclass_fields__}, "Kc": list(self.Kc)}

    @classmethod
    def from_dict(cls, d: dict) -> BaselinePoint:
        """Inverse of :meth:`to_dict`."""
        return cls(**{**d, "Kc": tuple(float(v) for v in d["Kc"])})

    def table(self, gamma1: float, beta0: float) -> dict[str, Any]:
        """This point as a ``[baseline]`` table."""
        return {"scheme": "feng-ishii", "Kc": list(self.Kc), "gamma1": gamma1,
                "gamma2": self.gamma2, "beta0": beta0, "K": self.K}

    def __str__(self) -> str:
        err = self.median_final_consensus_error
        return (f"gamma2 = {self.gamma2:g}, K = {self.K} ({self.bits_per_link_per_attempt} "
                f"bits), Kc = {self.kc_source}: consensus {self.consensus_rate:.3g}, "
                f"saturated {self.saturation_rate:.3g}, median error "
                f"{'-' if err is None else format(err, '.3g')}")


@dataclass(frozen=True)
class BaselineTuning:
    """The outcome of :func:`tune_baseline`: the grid, the best point and the runner-up.

    Attributes
    ----------
    points : tuple of BaselinePoint
        Every grid point: Kc slowest, then gamma2, then K fastest.
    best, runner_up : int or None
        Indices into ``points`` of the counting points with the smallest median final
        consensus error (ties: fewer bits, then smaller gamma2); None when none counts.
    """

    points: tuple[BaselinePoint, ...]
    best: int | None
    runner_up: int | None
    gamma1: float
    beta0: float
    spectral_radius: float
    runs: int
    steps: int
    seed: int
    dos_seed: int
    min_rate: float
    consensus_tolerance: float
    equal_bits: bool = False
    bit_budget: int | None = None
    dos: dict = field(default_factory=dict)

    @property
    def best_point(self) -> BaselinePoint | None:
        """The chosen point (None when no point counts)."""
        return None if self.best is None else self.points[self.best]

    @property
    def runner_up_point(self) -> BaselinePoint | None:
        """The second-best counting point, or None."""
        return None if self.runner_up is None else self.points[self.runner_up]

    def baseline_table(self) -> dict[str, Any]:
        """The best point as a ``[baseline]`` table (SimulationError when none counts)."""
        b = self.best_point
        if b is None:
            raise SimulationError(
                f"no point of the {len(self.points)}-point grid reaches consensus without "
                f"saturation in {self.min_rate:.0%} of the runs: widen [baseline.tune] "
                "gamma2 / K or lower min_rate",
                field="baseline.tune",
            )
        return b.table(self.gamma1, self.beta0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the simulation.json ``baseline_tuned.tuning`` block)."""
        return {
            "kind": "zihdesign.baseline_tuning",
            "best": self.best,
            "runner_up": self.runner_up,
            "gamma1": self.gamma1,
            "beta0": self.beta0,
            "spectral_radius": self.spectral_radius,
            "runs": self.runs,
            "steps": self.steps,
            "seed": self.seed,
            "dos_seed": self.dos_seed,
            "min_rate": self.min_rate,
            "consensus_tolerance": self.consensus_tolerance,
            "equal_bits": self.equal_bits,
            "bit_budget": self.bit_budget,
            "dos": dict(self.dos),
            "points": [p.to_dict() for p in self.points],
        }

    @classmethod
    def from_dict(cls, d: dict) -> BaselineTuning:
        """Inverse of :meth:`to_dict`."""
        kw = {k: v for k, v in d.items() if k not in ("kind", "points")}
        return cls(points=tuple(BaselinePoint.from_dict(p) for p in d["points"]), **kw)

    def lines(self) -> list[str]:
        """The CLI's lines: grid size, best point and runner-up."""
        n_ok = sum(p.counts for p in self.points)
        head = (f"tuned baseline: {len(self.points)} points x {self.runs} run(s) x "
                f"{self.steps} attempts, {n_ok} reach consensus without saturation "
                f"(rho(A) = {self.spectral_radius:.4g})")
        if self.equal_bits:
            head += f", equal bits ({self.bit_budget} per link and attempt)"
        out = [head]
        out.append(f"  best:      {self.best_point}" if self.best is not None
                   else "  best:      none")
        if self.runner_up is not None:
            out.append(f"  runner-up: {self.runner_up_point}")
        return out

    def __repr__(self) -> str:
        b = self.best_point
        chosen = "none" if b is None else f"gamma2={b.gamma2:g}, K={b.K}, Kc={b.kc_source}"
        return (f"BaselineTuning({len(self.points)} points, runs={self.runs}, "
                f"steps={self.steps}, best: {chosen})")

    def plot(self, ax=None):
        """The median final consensus error over (gamma2, K) for the best point's Kc.

        Points that do not count are drawn hollow, the best as a star and the
        runner-up as a diamond.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw there; a new pyplot figure otherwise.

        Returns
        -------
        ResultPlot
        """
        fig, grid = subplots(1, 1, ax=ax, figsize=(6.0, 3.6))
        ax = grid[0, 0]
        kc = (self.best_point or self.points[0]).kc_source
        pts = [p for p in self.points if p.kc_source == kc]
        floor = 1e-300
        for p in pts:
            err = p.median_final_consensus_error
            y = max(err, floor) if err is not None and math.isfinite(err) else None
            if y is None:
                continue
            ax.scatter(p.gamma2, y, s=12 + 6 * math.log2(p.K),
                       facecolors="C0" if p.counts else "none", edgecolors="C0")
        for idx, mark, lab in ((self.best, "*", "best"), (self.runner_up, "D", "runner-up")):
            if idx is None or self.points[idx].kc_source != kc:
                continue
            p = self.points[idx]
            ax.scatter(p.gamma2, max(p.median_final_consensus_error or floor, floor),
                       marker=mark, s=120, color="C3", zorder=3,
                       label=f"{lab}: gamma2 = {p.gamma2:g}, K = {p.K}")
        ax.axhline(self.consensus_tolerance, color="0.5", ls=":", lw=1,
                   label="consensus tolerance")
        ax.set_yscale("log")
        ax.set_xlabel(r"zoom-out rate $\gamma_2$ (marker size: K)")
        ax.set_ylabel("median final consensus error")
        ax.set_title(f"Kc: {kc}; filled: reaches consensus without saturation", fontsize=9)
        ax.legend(fontsize=8)
        return ResultPlot.of(fig, grid)


@dataclass(frozen=True)
class _PointTask:
    """One grid point: picklable; the patterns and initial states shared by every point."""

    problem: ProblemRef
    index: int
    gamma1: float
    gamma2: float
    beta0: float
    K: int
    Kc: tuple[float, ...]
    success: np.ndarray
    x0: np.ndarray
    tol: float
    backend: str = "numpy"


def _run_point(task: _PointTask) -> dict[str, Any]:
    problem = task.problem.get()
    res = simulate_feng_ishii(
        problem.plant.A, problem.plant.B, problem.graph.laplacian, Kc=np.asarray(task.Kc),
        gamma1=task.gamma1, gamma2=task.gamma2, beta0=task.beta0, K=task.K,
        success=task.success, x0=task.x0, record="summary", consensus_tolerance=task.tol,
        backend=task.backend,
    )
    return point_figures(res)


def point_figures(res) -> dict[str, Any]:
    """Consensus/saturation/divergence rates and the final errors of a baseline batch."""
    err = np.asarray(res.final_consensus_error, dtype=float).reshape(-1)
    sat = np.asarray(res.quantizer_saturations).reshape(-1) > 0
    stopped = (np.asarray(res.diverged_at).reshape(-1) >= 0) | (
        np.asarray(res.halted_at).reshape(-1) >= 0)
    ok = np.asarray(res.consensus_reached).reshape(-1) & ~sat & ~stopped
    fin = err[np.isfinite(err)]
    return {
        "consensus_rate": float(np.mean(ok)),
        "saturation_rate": float(np.mean(sat)),
        "divergence_rate": float(np.mean(stopped)),
        "median_final_consensus_error": float(np.median(err)) if fin.size == err.size else None,
        "worst_final_consensus_error": float(np.max(err)) if fin.size == err.size else None,
    }


def _rank(points: list[BaselinePoint]) -> list[int]:
    ok = [p for p in points if p.counts]
    ok.sort(key=lambda p: (p.median_final_consensus_error, p.bits_per_link_per_attempt,
                           p.gamma2, p.index))
    return [p.index for p in ok]


def tune_baseline(
    spec,
    *,
    design=None,
    runs: int | None = None,
    steps: int | None = None,
    seed: int | None = None,
    equal_bits: bool = False,
    workers: int | None = 1,
    scheduler: Any = None,
    progress: bool = False,
    backend: str = "auto",
) -> BaselineTuning:
    """Search the Feng-Ishii baseline's gamma2, K and Kc under the spec's DoS model.

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict
        A linear spec with a ``[baseline]`` table (its gamma1 and beta0 are kept; its Kc
        is always a candidate) and optionally ``[baseline.tune]`` (docs/spec.md):
        ``gamma2`` (default ``max(1, rho(A))`` times 1.02 ... 3), ``K`` (25 ... 1600),
        ``Kc_poles`` (pole sets, each placed by :func:`place_baseline_gain`), ``runs``
        (1 for a deterministic attack, else 8), ``min_rate`` (1), ``steps``.
    design : Design, optional
        zihdesign's design, for ``equal_bits`` (default ``zihdesign.design(spec)``).
    runs, steps, seed : int, optional
        Override ``[baseline.tune] runs`` / ``steps`` (default ``[simulate] steps``,
        else 400) and the seed (default ``[simulate] seed``; the DoS patterns use
        ``[dos] seed`` when given, as :func:`~zihdesign.simulate` does).
    equal_bits : bool
        Fix K to :func:`equal_bits_K` of zihdesign's bits per link and attempt (the K
        axis is then that one value).
    workers, scheduler, progress
        As for :func:`~zihdesign.workflow.dos_level_sweep`: 1 (default) in this process,
        n or None (one per core) on a local Dask cluster, or an existing scheduler.
    backend : {"auto", "numpy", "numba"}
        The baseline's engine per point (:func:`~zihdesign.sim.simulate_feng_ishii`):
        ``"auto"`` (default) the compiled kernel when numba imports, about ten times
        faster on long horizons and bit-identical to the numpy reference.

    Returns
    -------
    BaselineTuning

    Raises
    ------
    SpecError
        No linear plant or no ``[baseline]`` table; a pole set that cannot be placed.
    SimulationError
        The grid over :data:`~zihdesign.spec._schema.MAX_TUNE_POINTS` points
        (``baseline.tune``) or over :data:`MAX_TUNE_WORK` agent-attempts
        (``baseline.tune.runs``), checked before anything is simulated.
    """
    problem = as_problem(spec)
    if problem.plant_type != "linear" or problem.canonical is None:
        raise SpecError("the Feng-Ishii baseline is for known linear agents", field="baseline")
    A = np.asarray(problem.plant.A, dtype=float)
    B = np.asarray(problem.plant.B, dtype=float).reshape(-1)
    r, N = A.shape[0], problem.graph.n
    bcfg = baseline_table(problem, r)
    tune = bcfg.tune or BaselineTuneSection()
    sim = problem.spec.simulate
    rho = float(np.abs(np.linalg.eigvals(A)).max())
    # (125) needs gamma2 > 1, and with unstable agents the open-loop estimates drift by
    # rho(A) per lost attempt: that is where a useful zoom-out rate starts
    floor = max(1.0, rho)
    g2_axis = ([float(g) for g in tune.gamma2] if tune.gamma2
               else [round(floor * f, 6) for f in TUNE_GAMMA2_FACTORS])
    budget_bits = None
    if equal_bits:
        design = design if design is not None else synthesized_design(problem)
        budget_bits = bits_per_sample(int(design.parameters.K))
        k_axis = [equal_bits_K(budget_bits, r)]
    else:
        k_axis = [int(k) for k in (tune.K or TUNE_K)]
    lams = _nonzero_eigenvalues(problem.graph)
    table_kc = np.asarray(bcfg.Kc, dtype=float)
    kcs = [("[baseline] Kc", table_kc, _worst_radius(A, B, table_kc, lams))]
    for poles in tune.Kc_poles or []:
        kc, worst, _ = place_baseline_gain(A, B, lams, poles)
        kcs.append((f"poles {[float(v) for v in poles]}", kc, worst))
    n_points = len(kcs) * len(g2_axis) * len(k_axis)
    if n_points > MAX_TUNE_POINTS:
        raise SimulationError(f"the grid has {n_points:,} points > budget {MAX_TUNE_POINTS:,}",
                              field="baseline.tune")
    dos_random = bool(getattr(problem.dos, "random", True))
    box = getattr(problem.initial, "box", None) is not None
    runs = int(runs if runs is not None else (tune.runs or (8 if dos_random or box else 1)))
    steps = int(steps if steps is not None else (tune.steps or sim.steps or 400))
    if runs < 1:
        raise SimulationError(f"must be >= 1, got {runs}", field="baseline.tune.runs")
    if steps < 1:
        raise SimulationError(f"must be >= 1, got {steps}", field="baseline.tune.steps")
    work = n_points * runs * (steps + 1) * N
    if work > MAX_TUNE_WORK:
        raise SimulationError(
            f"{n_points:,} points x {runs:,} runs x {steps + 1:,} attempts x {N:,} agents = "
            f"{work:,.3g} agent-attempts > budget {MAX_TUNE_WORK:,.3g}: fewer runs, steps or "
            "grid points", field="baseline.tune.runs")
    problem.budget.simulation(steps=steps, runs=runs, agents=N, states=r, recorded_instants=0,
                              recorded_runs=0, field="baseline.tune.runs")
    base_seed = int(seed if seed is not None else sim.seed)
    spec_dos = problem.spec.dos
    dos_seed = int(spec_dos.get("seed", base_seed)) if (spec_dos and seed is None) else base_seed
    success = np.asarray(problem.dos.sample_batch(runs, steps + 1, T=problem.T,
                                                  rng=np.random.default_rng([dos_seed, 0])),
                         dtype=bool)
    x0 = problem.initial.draw(N, runs, np.random.default_rng([base_seed, 1]))
    tol = (sim.tolerance if sim.tolerance is not None
           else CONSENSUS_TOLERANCE_SCALE * max(1.0, float(np.max(np.abs(x0)))))
    g1, b0 = float(bcfg.gamma1), float(bcfg.beta0)
    ref = ProblemRef(problem)
    meta, tasks = [], []
    for src, kc, worst in kcs:
        for g2 in g2_axis:
            for K in k_axis:
                meta.append((src, kc, worst, g2, K))
                tasks.append(_PointTask(ref, len(tasks), g1, g2, b0, K,
                                        tuple(float(v) for v in kc), success, x0, float(tol),
                                        backend))
    figs = map_tasks(_run_point, tasks, workers=workers, scheduler=scheduler,
                     progress=progress, desc="baseline tuning")
    min_rate = float(tune.min_rate)
    points = []
    for i, ((src, kc, worst, g2, K), f) in enumerate(zip(meta, figs, strict=True)):
        counts = (f["consensus_rate"] >= min_rate - 1e-12 and worst < 1.0
                  and f["median_final_consensus_error"] is not None)
        points.append(BaselinePoint(i, float(g2), int(K), tuple(float(v) for v in kc), src,
                                    float(worst), r * bits_per_sample(int(K)), counts=counts,
                                    **f))
    order = _rank(points)
    return BaselineTuning(
        points=tuple(points),
        best=order[0] if order else None,
        runner_up=order[1] if len(order) > 1 else None,
        gamma1=g1,
        beta0=b0,
        spectral_radius=rho,
        runs=runs,
        steps=steps,
        seed=base_seed,
        dos_seed=dos_seed,
        min_rate=min_rate,
        consensus_tolerance=float(tol),
        equal_bits=bool(equal_bits),
        bit_budget=budget_bits,
        dos=dict(problem.dos_table),
    )

"""Simulation of a design under the spec's DoS attack, with an optional baseline.

The glue between a :class:`~zihdesign.Problem` / :class:`~zihdesign.Design` and the
simulation engines: it draws the DoS patterns (the problem's attack model) and the
initial states (:meth:`InitialSet.draw <zihdesign.plant._initial.InitialSet.draw>`)
from seeded generators, runs the zooming-in-and-holding simulation and the Feng-Ishii
baseline on exactly the same patterns and initial states, and packages the result as a
:class:`~zihdesign.Verification` (simulation.json).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from dataclasses import replace as _replace
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign._core.budget import Budget
from zihdesign._core.progress import track
from zihdesign._core.warnings import warn
from zihdesign.errors import SimulationError, SpecError
from zihdesign.protocol import bits_per_sample
from zihdesign.sim import LinearSimulation, simulate_feng_ishii, simulate_zih_linear
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE
from zihdesign.spec import Spec
from zihdesign.theorems import BaselineCheck, check_baseline
from zihdesign.workflow._baseline_tune import baseline_table, equal_bits_K
from zihdesign.workflow._baseline_tune import tune_baseline as _tune_baseline
from zihdesign.workflow._beyond import check_linear, check_patterns, draw_beyond, run_beyond
from zihdesign.workflow._horizon import AUTO_SAFETY, auto_steps, short_horizon_message
from zihdesign.workflow._make import _refuse_optimize, synthesized_design
from zihdesign.workflow._native import spec_or_keywords
from zihdesign.workflow._nonlinear import _TRACE_MAX_INSTANTS, simulate_nonlinear_problem
from zihdesign.workflow._problem import Problem, as_problem
from zihdesign.workflow._results import Verification

__all__ = [
    "AUTO_RECORD_BYTES",
    "baseline_check",
    "baseline_table",
    "recorded_instants",
    "run_feng_ishii",
    "run_zih_linear",
    "simulate",
]

SpecLike = Problem | Spec | str | Path | dict
#: At most this many bytes of record by default (``record=None``), counted as the budget
#: does (``runs x N x (8 states + 28) x instants``): every run on every d-th attempt with
#: the smallest d that fits. 256 MB keeps every attempt of 20 AUV runs of 40,000 attempts
#: (the paper's Monte-Carlo size), as before every run was recorded.
AUTO_RECORD_BYTES = 256_000_000


def _batch(model, runs: int, steps: int, T: float, rng) -> np.ndarray:
    return np.asarray(model.sample_batch(runs, steps + 1, T=T, rng=rng), dtype=bool)


def simulate(
    spec: SpecLike | None = None,
    *,
    runs: int | None = None,
    seed: int | None = None,
    steps: int | str | None = None,
    baseline: str | Mapping | None = None,
    design=None,
    tolerance: float | None = None,
    progress: bool = False,
    record: int | str | None = None,
    max_memory: Budget | str | int | None = None,
    name: str | None = None,
    graph: Any = None,
    network: Mapping | None = None,
    T: float | None = None,
    K: int | None = None,
    levels: int | None = None,
    bits: int | None = None,
    plant: Any = None,
    initial: Any = None,
    dos: Mapping | None = None,
    simulate: Mapping | None = None,
    tuning: Mapping | None = None,
    tune_baseline: bool = False,
    equal_bits: bool = False,
    workers: int | None = 1,
) -> Verification:
    """Simulate a spec's design under its ``[dos]`` attack.

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict, optional
        A :class:`Problem` is used as it is (nothing is built again); a dict may hold
        native objects. Leave it out to give the spec as keywords (below).
    runs : int, optional
        Monte-Carlo runs (default ``[simulate] runs``, 1). With more than one run the
        initial states are drawn uniformly from ``[initial] box`` when a box is given.
    seed : int, optional
        Seed of the DoS patterns and initial states (default ``[dos] seed`` /
        ``[simulate] seed``).
    steps : int or "auto", optional
        Transmission attempts (default ``[simulate] steps``, else 400). ``"auto"``: the
        expected attempts for the consensus error to reach the tolerance, from the
        design's bound and the DoS model's success fraction, times 1.25
        (:meth:`Design.horizon <zihdesign.Design.horizon>`); a linear simulation whose
        ``steps`` fall short of that prediction and that does not reach consensus in every
        run warns (one line).
    baseline : {"feng-ishii"} or dict, optional
        Also run the zooming-in/zooming-out baseline with the spec's ``[baseline]``. In
        the keyword form a dict is the ``[baseline]`` table itself, and it is run.
    design : Design or dict, optional
        Parameters to simulate; default ``zihdesign.design(spec)`` (which, for
        strict-feedback agents without ``[design] eps``, tunes eps *before* anything is
        simulated here). A strict-feedback simulation uses the design's frozen ESO
        settings (``Design.eso``) and never tunes: a design without them needs
        ``[design] eps`` or ``[simulate] eps``, else :class:`SpecError`. In the keyword
        form a dict is the ``[design]`` table.
    tolerance : float, optional
        Consensus tolerance (default ``[simulate] tolerance`` or the simulator's).
    progress : bool
        Show a progress bar for long Monte-Carlo batches.
    record : "auto", "full", int or "final", optional
        What every run keeps for trajectories.npz, the time responses (``states``,
        ``to_xarray()``, ...) and the figure: ``"full"`` every attempt, an int N every
        N-th attempt (and the last), ``"final"`` the initial and final states only.
        Default (None or ``"auto"``): every attempt when the record fits in 256 MB
        (:data:`AUTO_RECORD_BYTES`), else the smallest decimation that fits (strict-
        feedback agents: also at most 20,000 instants per run). The states take
        ``runs x N x states x recorded instants x 8`` bytes, the whole record about
        ``runs x N x (8 states + 28) x recorded instants`` (h, chi, the quantizer
        arguments and codes besides; strict-feedback agents record ``4 r + n_z + 7``
        numbers per agent and instant: x, z, rho, the ESO estimates and errors, h,
        h_bar, chi, the quantizer argument, y); it is refused over ``max_memory``
        before anything is simulated. The summary figures
        (simulation.json) are accumulated over every attempt whatever is recorded.
    max_memory : int or str, optional
        Memory budget (bytes or e.g. ``"8GiB"``; default 4 GiB, or the problem's). The
        DoS patterns (drawn up front, one per run and attempt) and the recorded
        trajectories are estimated and refused over budget before anything is simulated.
    name, graph, network, T, K, levels, bits, plant, initial, dos, simulate, tuning : optional
        The rest of the spec in keyword form, as in :func:`~zihdesign.design` (docs/api.md,
        "Native inputs"); giving both ``spec`` and keywords is a :class:`SpecError`.
    tune_baseline : bool
        Also search the baseline's gamma2, K and Kc under the spec's DoS model
        (:func:`~zihdesign.tune_baseline`, ``[baseline.tune]``) and run the best point
        on the same patterns and initial states: simulation.json's ``baseline_tuned``
        block (implies ``baseline="feng-ishii"``).
    equal_bits : bool
        Give the baseline(s) the bits per link and attempt of zihdesign's design: K is
        :func:`~zihdesign.workflow.equal_bits_K` of ``ceil(log2(2K + 1))`` of the
        design's K (implies ``baseline="feng-ishii"``); simulation.json's ``bits``
        block gives each scheme's bits.
    workers : int or None
        Workers of the tuning search (1: this process; see :func:`~zihdesign.tune_baseline`).

    Raises
    ------
    SimulationError
        ``steps x runs x agents x states`` over the memory budget (the message gives
        the estimate), or ``runs`` / ``steps`` / ``record`` out of range.
    """
    # keyword form: a dict design / baseline is a spec table, not a Design / scheme name
    design_table = design if isinstance(design, Mapping) else None
    baseline_table_ = baseline if isinstance(baseline, Mapping) else None
    if design_table is not None:
        design = None
    if baseline_table_ is not None:
        baseline = baseline_table_.get("scheme", "feng-ishii")
    if (tune_baseline or equal_bits) and not baseline:
        baseline = "feng-ishii"
    spec = spec_or_keywords(
        spec, "simulate", name=name, graph=graph, network=network, T=T, K=K, levels=levels,
        bits=bits, plant=plant, initial=initial, design=design_table, dos=dos,
        simulate=simulate, baseline=baseline_table_, tuning=tuning,
    )
    problem = as_problem(spec, max_memory=max_memory)
    # the spec's graph is not the co-designed one: simulating it, with or without a
    # design, would run on the weights as given
    _refuse_optimize(problem)
    budget = problem.budget
    spec = problem.spec
    sim = spec.simulate
    runs = int(runs if runs is not None else sim.runs)
    auto = isinstance(steps, str) and steps.strip().lower() == "auto"
    if auto:  # the horizon the design's bound predicts (workflow/_horizon.py)
        design = design if design is not None else synthesized_design(problem)
        steps = auto_steps(problem, design, tolerance=tolerance)
    elif isinstance(steps, str):
        raise SimulationError(f"must be a positive integer or 'auto', got {steps!r}",
                              field="simulate.steps")
    steps = problem.steps(steps)
    if runs < 1:
        raise SimulationError(f"must be >= 1, got {runs}", field="simulate.runs")
    if steps < 1:
        raise SimulationError(f"must be >= 1, got {steps}", field="simulate.steps")
    if seed is not None and (isinstance(seed, bool) or int(seed) != seed or seed < 0):
        raise SimulationError(f"must be an integer >= 0, got {seed!r}", field="simulate.seed")
    record = _record_option(record)
    try:
        every = _decimation(problem, steps=steps, runs=runs, record=record)
        _check_budget(problem, budget, steps=steps, runs=runs, every=every)
    except SimulationError as exc:
        if not auto:
            raise
        raise SimulationError(
            f"steps 'auto' chose {steps:,} attempts (the predicted horizon x "
            f"{AUTO_SAFETY:g}), over the budget: {str(exc).removeprefix(f'{exc.field}: ')}",
            field="simulate.steps",
        ) from None
    if design is None:
        design = synthesized_design(problem)
    short = None
    if not auto and problem.plant_type == "linear":
        short = short_horizon_message(problem, design, steps, tolerance=tolerance)
    base_seed = int(seed if seed is not None else sim.seed)
    dos_seed = int(spec.dos.get("seed", base_seed)) if (spec.dos and seed is None) else base_seed
    T = problem.T
    if problem.beyond is not None:  # per-link DoS / switching: not covered (docs/beyond.md)
        return _simulate_beyond(problem, design, runs=runs, steps=steps, dos_seed=dos_seed,
                                base_seed=base_seed, tol=tolerance if tolerance is not None
                                else sim.tolerance, baseline=baseline, every=every)
    success = _batch(problem.dos, runs, steps, T, np.random.default_rng([dos_seed, 0]))
    x_rng = np.random.default_rng([base_seed, 1])
    tol = tolerance if tolerance is not None else sim.tolerance
    ptype = problem.plant_type
    dos_info = {
        **problem.dos_table,
        "seed": dos_seed,
        "runs": runs,
        "steps": steps,
        "initial_states_seed": base_seed,
    }
    tuning_ = None
    bits = None
    if ptype == "linear":
        overrides = _baseline_overrides(problem, design, baseline, equal_bits)
        tuned_cfg = None
        if tune_baseline:
            tspec = baseline_table(problem, problem.plant.A.shape[0]).tune
            tuning_ = _tune_baseline(
                problem, design=design, seed=seed, equal_bits=equal_bits, workers=workers,
                steps=steps if tspec is None or tspec.steps is None else None,
                progress=progress,
            )
            if tuning_.best_point is None:
                warn(tuning_.lines()[0] + ": no tuned baseline to run")
            else:
                tuned_cfg = baseline_table(problem, problem.plant.A.shape[0]).model_copy(
                    update=tuning_.baseline_table())
        out = _simulate_linear(problem, design, success, runs, x_rng, tol, baseline, progress,
                               every, overrides=overrides, tuned_cfg=tuned_cfg)
        if baseline:
            r = problem.plant.A.shape[0]
            bits = {
                "equal_bits": bool(equal_bits),
                "zih": bits_per_sample(int(design.parameters.K)),
                "baseline": r * bits_per_sample(int(overrides.get("K", problem.spec.baseline.K))),
                "baseline_K": int(overrides.get("K", problem.spec.baseline.K)),
            }
            if tuned_cfg is not None:
                bits["baseline_tuned"] = r * bits_per_sample(int(tuned_cfg.K))
                bits["baseline_tuned_K"] = int(tuned_cfg.K)
    elif ptype == "strict-feedback":
        if baseline:
            raise SpecError(
                "the Feng-Ishii baseline is for known linear agents", field="baseline"
            )
        out = simulate_nonlinear_problem(
            problem, design, success, runs, x_rng, tol, progress, decimate=every
        )
    else:
        raise SpecError("simulation needs a [plant] (linear or strict-feedback)", field="plant")
    result, bl, trace, bl_trace = out[:4]
    tuned, tuned_trace = out[4:6] if len(out) > 4 else (None, None)
    missed = int(np.size(result.consensus_reached) - np.count_nonzero(result.consensus_reached))
    if short is not None and missed:
        # only when it explains something: the conservative bound often predicts more
        # than a run needs, and a run that reached consensus needs no hint
        warn(f"consensus not reached in {missed:,} of {runs:,} runs: {short}")
    check = None
    if bl is not None:  # the failed fraction of attempts 1..steps, mean over the runs
        check = baseline_check(problem, observed=1.0 - float(np.mean(success[:, 1:])))
    return Verification(design, result, bl, trace, bl_trace, dos_info, check,
                        baseline_tuned=tuned, baseline_tuned_trace=tuned_trace,
                        baseline_tuning=tuning_, bits=bits)


def _baseline_overrides(problem, design, baseline, equal_bits: bool) -> dict:
    """``{"K": K}`` of the paper's baseline at zihdesign's bits (``equal_bits``), else ``{}``."""
    if not (baseline and equal_bits):
        return {}
    r = problem.plant.A.shape[0]
    return {"K": equal_bits_K(bits_per_sample(int(design.parameters.K)), r)}


def baseline_check(problem, observed: float | None = None) -> BaselineCheck:
    """The spec's ``[baseline]`` table against the conditions the paper restates.

    Remark 8's DoS level is the attack model's long-run failed fraction, when the model
    has one (``1 - success_fraction(T)``); without one that row is left out.
    """
    bcfg = baseline_table(problem, problem.plant.A.shape[0])
    frac = None if problem.dos is None else problem.dos.success_fraction(problem.T)
    return check_baseline(
        problem.plant.A,
        problem.plant.B,
        problem.graph.laplacian,
        Kc=bcfg.Kc,
        gamma1=float(bcfg.gamma1),
        gamma2=float(bcfg.gamma2),
        dos_level=None if frac is None else 1.0 - float(frac),
        observed_level=observed,
    )


def _record_option(record) -> int | str | None:
    """``None`` (auto), a decimation N >= 1 (``"full"``: 1), or ``"final"``."""
    if record is None or record == "auto":
        return None
    if record == "full":
        return 1
    if record == "final":
        return record
    if isinstance(record, str) and record.strip().isdigit():
        record = int(record)
    if isinstance(record, (int, np.integer)) and not isinstance(record, bool) and record >= 1:
        return int(record)
    raise SimulationError(
        "must be a positive integer N (record every N-th attempt), 'full', 'final' or "
        f"'auto', got {record!r}",
        field="simulate.record",
    )


def _record_states(problem) -> int:
    """Numbers recorded per agent and instant (the budget's ``states``)."""
    if problem.plant_type == "strict-feedback":
        r = problem.plant.relative_degree
        return 4 * r + (problem.states_per_agent - r) + 7
    return problem.states_per_agent


def recorded_instants(steps: int, every: int) -> int:
    """Instants kept when every ``every``-th attempt of ``0..steps`` and the last are."""
    return math.ceil((steps + 1) / every) + (1 if steps % every else 0)


def _decimation(problem, *, steps: int, runs: int, record) -> int:
    """The recording decimation of every run (see :func:`simulate`, ``record``)."""
    if record == "final":
        return steps
    if record is not None:
        return int(record)
    # the record as the budget counts it: 8 bytes per state plus ~28 of the engine's
    # per-agent bookkeeping (h, chi, quantizer argument and code) per agent and instant
    per_instant = runs * problem.graph.n * (8 * _record_states(problem) + 28)
    fit = max(2, AUTO_RECORD_BYTES // per_instant)
    if problem.plant_type == "strict-feedback":
        fit = min(fit, _TRACE_MAX_INSTANTS)
    every = max(1, math.ceil((steps + 1) / (fit - 1)))
    return min(every, steps)


def _check_budget(problem, budget: Budget, *, steps: int, runs: int, every: int) -> int:
    """Estimate the simulation's memory from its sizes and refuse it over budget."""
    states = problem.states_per_agent
    # the budget's record term is instants x runs x agents x (8 states + 28) bytes; a
    # strict-feedback run records more per agent than its states: scale the runs
    scale = math.ceil(_record_states(problem) / states)
    return budget.simulation(
        steps=steps,
        runs=runs,
        agents=problem.graph.n,
        states=states,
        recorded_instants=recorded_instants(steps, every),
        recorded_runs=runs * scale,
        field="simulate.runs" if runs > steps else "simulate.steps",
    )


def _chunks(runs: int, progress: bool):
    size = max(1, min(runs, 100))
    edges = [*range(0, runs, size), runs]
    spans = list(itertools.pairwise(edges))
    if len(spans) > 1:
        return track(spans, f"simulating {runs} runs", progress=progress)
    return spans


def run_zih_linear(problem, params, x0, success, *, record="full", tol=None):
    """Protocol (101) for the problem's linear agents with the given parameters."""
    p = params
    return simulate_zih_linear(
        problem.canonical,
        p.k,
        problem.graph,  # the Graph, validated when built: no second check per chunk
        x0_user=x0,
        success=success,
        T=p.T,
        c=p.c,
        gamma1=p.gamma1,
        one_minus_gamma1=p.one_minus_gamma1,
        beta0=p.beta0,
        K=p.K,
        record=record,
        consensus_tolerance=tol,
        backend="auto",  # the fused compiled kernel on big graphs; bit-identical
    )


def run_feng_ishii(problem, bcfg, x0, success, *, record="full", tol=None):
    """The Feng-Ishii baseline (124), (125), (130) with a ``[baseline]`` table."""
    return simulate_feng_ishii(
        problem.plant.A,
        problem.plant.B,
        problem.graph.laplacian,
        Kc=bcfg.Kc,
        gamma1=bcfg.gamma1,
        gamma2=bcfg.gamma2,
        beta0=bcfg.beta0,
        K=bcfg.K,
        success=success,
        x0=x0,
        record=record,
        consensus_tolerance=tol,
    )


def _without_attempt_stats(res):
    return dataclasses.replace(res, max_argument_per_attempt=None, saturations_per_attempt=None)


def _simulate_linear(problem, design, success, runs, rng, tol, baseline, progress, every, *,
                     overrides=None, tuned_cfg=None):
    p = design.parameters
    x0 = problem.initial.draw(problem.graph.n, runs, rng)
    r = x0.shape[2]
    if tol is None:
        # the engine's default over the whole batch, not per chunk of 100 runs: a run's
        # consensus flag must not depend on which runs share its chunk
        tol = CONSENSUS_TOLERANCE_SCALE * max(1.0, float(np.max(np.abs(x0))))
    # every run is recorded on the same instants (every ``every``-th attempt)
    record = "full" if every == 1 else every
    bcfg = None
    if baseline:
        if baseline != "feng-ishii":
            raise SpecError(f"unknown baseline {baseline!r}; valid: feng-ishii", field="baseline")
        bcfg = baseline_table(problem, r)
        if overrides:
            bcfg = bcfg.model_copy(update=overrides)
    results, bres, tres = [], [], []
    # a decimated record of many runs keeps no per-attempt statistics: they are (steps+1)
    # x runs whatever the decimation (16 bytes per attempt and run: 6.4 GB for 10,000 x
    # 40,000 of "final"), and nothing at this level reads them
    lean = every > 1 and runs > 1
    for a, b in _chunks(runs, progress):
        sl = slice(a, b)
        res = run_zih_linear(problem, p, x0[sl], success[sl], record=record, tol=tol)
        results.append(_without_attempt_stats(res) if lean else res)
        if bcfg is not None:
            res = run_feng_ishii(problem, bcfg, x0[sl], success[sl], record=record, tol=tol)
            bres.append(_without_attempt_stats(res) if lean else res)
        if tuned_cfg is not None:
            res = run_feng_ishii(problem, tuned_cfg, x0[sl], success[sl], record=record, tol=tol)
            tres.append(_without_attempt_stats(res) if lean else res)
    result = LinearSimulation.concat(results, batched=runs > 1)
    bl = LinearSimulation.concat(bres, batched=runs > 1) if bres else None
    tl = LinearSimulation.concat(tres, batched=runs > 1) if tres else None
    trace = result.run(0) if runs > 1 else result
    bl_trace = None if bl is None else (bl.run(0) if runs > 1 else bl)
    tl_trace = None if tl is None else (tl.run(0) if runs > 1 else tl)
    return result, bl, trace, bl_trace, tl, tl_trace


def _simulate_beyond(problem, design, *, runs, steps, dos_seed, base_seed, tol, baseline,
                     every):
    """:func:`simulate` of a spec with ``[dos] per_link`` or ``[graph] switching``.

    Streams: the network-wide pattern from ``default_rng([dos_seed, 0])`` (as without
    the extension), link e's from ``[dos_seed, 0, e + 1]``, the random switching from
    ``[switching seed or seed, 2]``, the initial states from ``[seed, 1]``.
    """
    setup = problem.beyond
    check_linear(problem, baseline)
    check_patterns(problem, runs=runs, steps=steps)
    sw_seed = setup.seed if setup.seed is not None else base_seed

    def rng_of(key):
        if key == 2:
            return np.random.default_rng([sw_seed, 2])
        return np.random.default_rng([dos_seed, *((key,) if key == 0 else key)])

    success, gidx = draw_beyond(setup, problem.dos, runs=runs, steps=steps, T=problem.T,
                                rng_of=rng_of)
    x0 = problem.initial.draw(problem.graph.n, runs, np.random.default_rng([base_seed, 1]))
    if tol is None:  # one tolerance for the whole batch, as _simulate_linear
        tol = CONSENSUS_TOLERANCE_SCALE * max(1.0, float(np.max(np.abs(x0))))
    record = "full" if every == 1 else every
    result = run_beyond(problem, design.parameters, x0, success, gidx, record=record,
                        tol=tol)
    result = _replace(result, batched=runs > 1)
    trace = result.run(0) if runs > 1 else result
    dos_info = {
        **problem.dos_table,
        "seed": dos_seed,
        "runs": runs,
        "steps": steps,
        "initial_states_seed": base_seed,
        "beyond": setup.to_dict(),
    }
    return Verification(design, result, None, trace, None, dos_info)

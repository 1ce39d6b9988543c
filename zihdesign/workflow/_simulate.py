"""Simulation of a design under the spec's DoS attack, with an optional baseline.

The glue between a :class:`~zihdesign.Problem` / :class:`~zihdesign.Design` and the
simulation engines: it draws the DoS patterns (the problem's attack model) and the
initial states (:meth:`InitialSet.draw <zihdesign.plant._initial.InitialSet.draw>`)
from seeded generators, runs the zooming-in-and-holding simulation and the Feng-Ishii
baseline on exactly the same patterns and initial states, and packages the result as a
:class:`~zihdesign.Verification` (simulation.json).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign._core.budget import Budget
from zihdesign._core.progress import track
from zihdesign._core.warnings import warn
from zihdesign.errors import SimulationError, SpecError
from zihdesign.sim import simulate_feng_ishii, simulate_zih_linear
from zihdesign.spec import Spec
from zihdesign.workflow._horizon import AUTO_SAFETY, auto_steps, short_horizon_message
from zihdesign.workflow._make import synthesized_design
from zihdesign.workflow._native import spec_or_keywords
from zihdesign.workflow._nonlinear import (
    _BATCH_MAX_INSTANTS,
    _TRACE_MAX_INSTANTS,
    simulate_nonlinear_problem,
)
from zihdesign.workflow._problem import Problem, as_problem
from zihdesign.workflow._results import Verification

__all__ = ["baseline_table", "run_feng_ishii", "run_zih_linear", "simulate"]

SpecLike = Problem | Spec | str | Path | dict
_FULL_RECORD_LIMIT = 20_000_000  # floats of x kept for the trajectories file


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
        ``steps`` fall short of that prediction warns (one line).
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
    record : int or "final", optional
        What run 0 keeps for trajectories.npz and the figure: every N-th attempt (and
        the last), or only the first and final states. Default: every attempt when it
        fits (linear agents), at most 20,000 instants (strict-feedback agents).
    max_memory : int or str, optional
        Memory budget (bytes or e.g. ``"8GiB"``; default 4 GiB, or the problem's). The
        DoS patterns (drawn up front, one per run and attempt) and the recorded
        trajectories are estimated and refused over budget before anything is simulated.
    name, graph, network, T, K, levels, bits, plant, initial, dos, simulate, tuning : optional
        The rest of the spec in keyword form, as in :func:`~zihdesign.design` (docs/api.md,
        "Native inputs"); giving both ``spec`` and keywords is a :class:`SpecError`.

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
    spec = spec_or_keywords(
        spec, "simulate", name=name, graph=graph, network=network, T=T, K=K, levels=levels,
        bits=bits, plant=plant, initial=initial, design=design_table, dos=dos,
        simulate=simulate, baseline=baseline_table_, tuning=tuning,
    )
    problem = as_problem(spec, max_memory=max_memory)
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
        _check_budget(problem, budget, steps=steps, runs=runs, record=record)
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
    if not auto and problem.plant_type == "linear":
        short = short_horizon_message(problem, design, steps, tolerance=tolerance)
        if short is not None:
            warn(short)
    base_seed = int(seed if seed is not None else sim.seed)
    dos_seed = int(spec.dos.get("seed", base_seed)) if (spec.dos and seed is None) else base_seed
    T = problem.T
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
    trace_every = None if record is None else (steps if record == "final" else record)
    if ptype == "linear":
        out = _simulate_linear(
            problem, design, success, runs, x_rng, tol, baseline, progress, trace_every
        )
    elif ptype == "strict-feedback":
        if baseline:
            raise SpecError(
                "the Feng-Ishii baseline is for known linear agents", field="baseline"
            )
        out = simulate_nonlinear_problem(
            problem, design, success, runs, x_rng, tol, progress, trace_decimate=trace_every
        )
    else:
        raise SpecError("simulation needs a [plant] (linear or strict-feedback)", field="plant")
    result, bl, trace, bl_trace = out
    return Verification(design, result, bl, trace, bl_trace, dos_info)


def _record_option(record) -> int | str | None:
    """``None``, a decimation N >= 1, or ``"final"`` (first and last state only)."""
    if record is None or record == "final":
        return record
    if isinstance(record, str) and record.strip().isdigit():
        record = int(record)
    if isinstance(record, (int, np.integer)) and not isinstance(record, bool) and record >= 1:
        return int(record)
    raise SimulationError(
        f"must be a positive integer N (record every N-th attempt) or 'final', got {record!r}",
        field="simulate.record",
    )


def _check_budget(problem, budget: Budget, *, steps: int, runs: int, record) -> int:
    """Estimate the simulation's memory from its sizes and refuse it over budget."""
    n = problem.graph.n
    ptype = problem.plant_type
    states = problem.states_per_agent
    if record == "final":
        instants, rec_runs = 2, 1
    elif record is not None:
        instants, rec_runs = math.ceil((steps + 1) / record) + 1, 1
    elif ptype == "strict-feedback":
        instants = min(steps + 1, _TRACE_MAX_INSTANTS) + min(steps + 1, _BATCH_MAX_INSTANTS)
        rec_runs = runs
    else:
        small = runs * (steps + 1) * n * states <= _FULL_RECORD_LIMIT
        instants, rec_runs = steps + 1, (runs if small else 1)
    return budget.simulation(
        steps=steps,
        runs=runs,
        agents=n,
        states=states,
        recorded_instants=instants,
        recorded_runs=rec_runs,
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
        problem.graph.laplacian,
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


def _simulate_linear(problem, design, success, runs, rng, tol, baseline, progress, every=None):
    p = design.parameters
    x0 = problem.initial.draw(problem.graph.n, runs, rng)
    n, r = x0.shape[1], x0.shape[2]
    # with an explicit --record the batch keeps summaries only and run 0 the decimation
    small = every is None and runs * (success.shape[1]) * n * r <= _FULL_RECORD_LIMIT
    trace_record = "full" if every is None else every

    def ours(sl, record):
        return run_zih_linear(problem, p, x0[sl], success[sl], record=record, tol=tol)

    bcfg = None
    if baseline:
        if baseline != "feng-ishii":
            raise SpecError(f"unknown baseline {baseline!r}; valid: feng-ishii", field="baseline")
        bcfg = baseline_table(problem, r)

    def theirs(sl, record):
        return run_feng_ishii(problem, bcfg, x0[sl], success[sl], record=record, tol=tol)

    first = slice(0, 1)
    if every is not None and runs == 1:
        # one run: its decimated recording is also the result (the summary figures are
        # accumulated over every attempt whatever is recorded)
        result = trace = _concat([ours(first, trace_record)], False)
        bl = bl_trace = _concat([theirs(first, trace_record)], False) if bcfg is not None else None
        return result, bl, trace, bl_trace
    results, bres = [], []
    spans = [(0, runs)] if small else _chunks(runs, progress)
    for a, b in spans:
        sl = slice(a, b)
        results.append(ours(sl, "full" if small else "summary"))
        if bcfg is not None:
            bres.append(theirs(sl, "full" if small else "summary"))
    result = _concat(results, runs > 1)
    bl = _concat(bres, runs > 1) if bres else None
    trace = ours(first, trace_record) if not (small and runs == 1) else result
    bl_trace = None
    if bcfg is not None:
        bl_trace = theirs(first, trace_record) if not (small and runs == 1) else bl
    return result, bl, trace, bl_trace


def _concat(parts, batched: bool):
    """Join summary-recorded chunks along the run axis (their arrays lead with runs)."""
    if len(parts) == 1:
        out = parts[0]
        return replace(out, batched=batched) if out.batched != batched else out
    first = parts[0]
    n0 = first.success.shape[0]
    changes: dict[str, Any] = {"batched": batched}
    for f in fields(first):
        v = getattr(first, f.name)
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n0:
            changes[f.name] = np.concatenate([getattr(p, f.name) for p in parts], axis=0)
    return replace(first, **changes)

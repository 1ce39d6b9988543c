"""Glue between a strict-feedback :class:`~zihdesign.Problem` / Design and the compiled
nonlinear simulator (``zihdesign/sim/_nonlinear.py``).

:func:`simulate_nonlinear_problem` is what :mod:`zihdesign.workflow._simulate` calls for
strict-feedback plants; :func:`nonlinear_model`, :func:`initial_states`,
:func:`eso_settings` and :func:`simulate_runs` are shared with the eps tuning
(``zihdesign/workflow/_tuning.py``).

Conventions
-----------
* ``[initial] box`` / ``states`` rows are the r chain states, then the zero states. With
  ``coordinates = "normal-form"`` the chain rows are rho_1..rho_r and are mapped to the
  original states with the plant's exact inverse ``x(rho)`` (per agent, since the
  parameters differ); with ``"original"`` they are x_1..x_r.
* Initial states are drawn by :meth:`InitialSet.draw
  <zihdesign.plant._initial.InitialSet.draw>` (uniform over the box with the caller's
  generator when there is more than one run or no explicit states; the explicit states
  otherwise, repeated with only the DoS pattern changing).
* The ESO settings (eps, l, M) are an :class:`~zihdesign.eso.EsoSettings`, frozen before
  anything is simulated: the design's (``Design.eso``) when it has them, else the
  spec's ``[design] eps`` with ``[design] l`` or ``choose_eso_gains(r,
  bandwidth=eso_bandwidth)`` and ``[design] M`` or the operating-set bound of
  ``zihdesign/eso/_eso.py``; ``[simulate] eps`` overrides eps for a verification. A
  simulation never tunes eps: that is :func:`zihdesign.design`'s job (the Remark-3 line
  search of ``workflow/_tuning.py``); without an eps anywhere :func:`eso_settings`
  raises :class:`~zihdesign.errors.SpecError`.
* The consensus tolerance is the caller's ``tol`` (``[simulate] tolerance``), else
  ``[tuning] sigma``; the end of the ESO transient for the ``*_after_transient`` figures
  is ``[tuning] transient`` seconds (capped at the horizon).
* Runs are simulated one compiled call each (``batch_size = 1``): the simulator refines
  the substeps of an interval for the whole batch whenever one run needs it, and on the
  Section V-A plant a batch of 8 runs took 22 s where 8 single runs took 4.5 s.
"""

from __future__ import annotations

import math
import weakref
from typing import Any

import numpy as np

from zihdesign._core.progress import track
from zihdesign.errors import SpecError
from zihdesign.eso import EsoSettings
from zihdesign.gains import choose_eso_gains
from zihdesign.sim._nonlinear_result import RESIDUAL_WINDOW, residual_consensus_error
from zihdesign.workflow._problem import eso_bounds_of
from zihdesign.workflow._results import NonlinearRuns

__all__ = [
    "RESIDUAL_WINDOW",
    "NonlinearRuns",
    "default_eso_gains",
    "eso_settings",
    "initial_states",
    "nonlinear_model",
    "residual_consensus_error",
    "simulate_nonlinear_problem",
    "simulate_runs",
]

_TRACE_MAX_INSTANTS = 20_000

_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def nonlinear_model(plant) -> Any:
    """The simulator's :class:`NonlinearModel` of a :class:`StrictFeedbackPlant` (cached)."""
    hit = _MODELS.get(plant)
    if hit is not None:
        return hit
    from zihdesign.sim._nonlinear import NonlinearModel

    fns = plant.casadi_functions()
    P = np.asarray(plant.parameter_values, dtype=float).reshape(plant.n_agents, -1)
    model = NonlinearModel(fns["f"], fns["rho"], fns["F_x"], fns["w"], P, name="strict-feedback")
    _MODELS[plant] = model
    return model


def initial_states(problem, runs: int, rng, initial=None) -> tuple[np.ndarray, np.ndarray]:
    """Initial states ``(x0, z0)`` of shapes (runs, N, r) and (runs, N, n_z), original states.

    Drawn by :meth:`InitialSet.draw` of ``initial`` (default the problem's; see the
    module docstring); normal-form rows are mapped to the original states with the
    plant's exact inverse, agent by agent.
    """
    plant = problem.plant
    init = problem.initial if initial is None else initial
    r = plant.relative_degree
    nz = len(plant.zero_states)
    X = init.draw(problem.graph.n, runs, rng)
    if X.shape[-1] != r + nz:
        raise SpecError(
            f"initial rows must be the {r} chain states then the {nz} zero states, got "
            f"{X.shape[-1]}",
            field="initial",
        )
    chain, z0 = X[..., :r], X[..., r:]
    P = np.asarray(plant.parameter_values, dtype=float)
    if init.coordinates == "normal-form":
        x0 = plant.from_rho(chain, P if P.size else None)
    else:
        x0 = chain
    return np.ascontiguousarray(x0, dtype=float), np.ascontiguousarray(z0, dtype=float)


def eso_settings(problem, design=None) -> EsoSettings:
    """The ESO settings a simulation of ``design`` uses (module docstring); never tunes.

    Raises
    ------
    SpecError
        Neither the design (``Design.eso``) nor the spec (``[design] eps`` or
        ``[simulate] eps``) gives eps: design the problem with :func:`zihdesign.design`
        first, which tunes eps before anything is simulated.
    """
    spec = problem.spec
    r = problem.plant.relative_degree
    block = getattr(design, "eso", None)
    if block is not None:
        out = block.settings
    else:
        d = spec.design
        eps = d.eps if d.eps is not None else spec.simulate.eps
        if eps is None:
            raise SpecError(
                "the simulation needs the ESO's eps: give [design] eps (or [simulate] eps), "
                "or simulate a design made by zihdesign.design, which tunes it",
                field="design.eps",
            )
        l = default_eso_gains(spec, r)  # noqa: E741
        if d.M is not None:
            M = [float(v) for v in d.M]
        else:
            M = list(eso_bounds_of(problem).M)
        out = EsoSettings(float(eps), tuple(l), tuple(M), "spec")
    if spec.simulate.eps is not None:
        out = out.with_eps(float(spec.simulate.eps), out.source + " (eps from [simulate] eps)")
    return out.check(r)


def default_eso_gains(spec, r: int) -> list[float]:
    """``[design] l``, else ``choose_eso_gains(r, bandwidth=[design] eso_bandwidth)``."""
    d = spec.design
    if d.l is not None:
        return [float(v) for v in d.l]
    return choose_eso_gains(r, bandwidth=float(d.eso_bandwidth)).tolist()


def simulate_runs(
    problem,
    params,
    *,
    eps: float,
    l,  # noqa: E741
    M,
    x0: np.ndarray,
    z0: np.ndarray,
    success: np.ndarray,
    sigma: float | None = None,
    tau0: float | None = None,
    record: Any = (),
    decimate: int = 1,
    trace_record: Any = None,
    trace_decimate: int | None = None,
    batch_size: int = 1,
    progress: bool = False,
    **sim_kw,
) -> tuple:
    """Simulate runs ``x0[i], z0[i], success[i]`` of one design; a tuple of results.

    ``trace_record`` / ``trace_decimate`` (if given) apply to run 0 only. Runs are
    simulated ``batch_size`` per compiled call (see the module docstring).
    """
    from zihdesign.sim._nonlinear import simulate_zih_nonlinear_batch

    model = nonlinear_model(problem.plant)
    R = int(x0.shape[0])
    success = np.asarray(success, dtype=bool)
    if success.ndim == 1:
        success = np.broadcast_to(success, (R, success.size))
    kw = dict(
        T=float(params.T),
        c=float(params.c),
        gamma1=float(params.gamma1),
        beta0=float(params.beta0),
        K=int(params.K),
        eps=float(eps),
        k=list(params.k),
        l=list(l),
        M=list(M),
        sigma=sigma,
        tau0=tau0,
        **sim_kw,
    )
    lap = problem.graph.laplacian
    out: list = []
    size = max(1, int(batch_size))
    a0 = 1 if trace_record is not None else 0
    spans = [(0, 1)] if a0 else []
    spans += [(a, min(R, a + size)) for a in range(a0, R, size)]
    if len(spans) > 1:
        spans = track(spans, f"simulating {R} runs", progress=progress)
    for a, b in spans:
        first = a == 0 and trace_record is not None
        res = simulate_zih_nonlinear_batch(
            model,
            lap,
            x0=x0[a:b],
            z0=z0[a:b],
            success=success[a:b],
            record=trace_record if first else record,
            decimate=(trace_decimate or decimate) if first else decimate,
            **kw,
        )
        out.extend(res)
    return tuple(out)


def _decimation(steps: int, limit: int) -> int:
    return max(1, math.ceil((steps + 1) / limit))


def simulate_nonlinear_problem(
    problem, design, success, runs, rng, tol, progress, decimate: int | None = None
):
    """Simulate ``design`` on ``problem``'s strict-feedback agents under the DoS ``success``.

    Parameters
    ----------
    problem : Problem
        Graph, plant and initial set.
    design : Design
        ``parameters`` (c, gamma1, beta0, K, k, T) and optionally ``eso`` (the ESO
        settings; see :func:`eso_settings`).
    success : bool array, shape (runs, steps + 1)
        The DoS patterns; the horizon is ``steps * T``.
    runs : int
    rng : numpy.random.Generator
        For the initial states (uniform over the box, see :func:`initial_states`).
    tol : float or None
        Consensus tolerance (default ``[tuning] sigma``).
    progress : bool
    decimate : int, optional
        Record every run (all of :data:`~zihdesign.sim.RECORDABLE`) every this many
        attempts and the last (default: at most 20,000 instants per run).

    Returns
    -------
    (NonlinearRuns, None, NonlinearRuns, None)
        All runs (recorded on the same instants), no baseline, run 0 alone, no
        baseline trace.
    """
    if problem.plant is None or not hasattr(problem.plant, "relative_degree"):
        raise SpecError("the nonlinear simulation needs a strict-feedback [plant]", field="plant")
    success = np.atleast_2d(np.asarray(success, dtype=bool))
    runs = int(runs)
    if success.shape[0] != runs:
        success = np.broadcast_to(success[:1], (runs, success.shape[1]))
    steps = success.shape[1] - 1
    T = float(design.parameters.T)
    eso = eso_settings(problem, design)  # frozen before any run starts
    x0, z0 = initial_states(problem, runs, rng)
    tun = problem.spec.tuning
    sigma = float(tol) if tol is not None else float(tun.sigma)
    tau0 = min(float(tun.transient), steps * T)
    results = simulate_runs(
        problem,
        design.parameters,
        eps=eso.eps,
        l=eso.l,
        M=eso.M,
        x0=x0,
        z0=z0,
        success=success,
        sigma=sigma,
        tau0=tau0,
        record="all",
        decimate=decimate or _decimation(steps, _TRACE_MAX_INSTANTS),
        progress=progress,
    )
    result = NonlinearRuns(results, runs > 1, eso.to_dict())
    trace = result.run(0)
    return result, None, trace, None

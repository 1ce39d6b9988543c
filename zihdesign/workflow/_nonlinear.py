"""Glue between a strict-feedback :class:`~zihdesign.Problem` / Design and the compiled
nonlinear simulator (``_nonlinear.py``).

:func:`simulate_nonlinear_problem` is what :mod:`zihdesign.workflow._verify` calls for
strict-feedback plants; :func:`nonlinear_model`, :func:`initial_states`,
:func:`eso_settings` and :func:`simulate_runs` are shared with the eps tuning
(``zihdesign/workflow/_tuning.py``).

Conventions
-----------
* ``[initial] box`` / ``states`` rows are the r chain states, then the zero states. With
  ``coordinates = "normal-form"`` the chain rows are rho_1..rho_r and are mapped to the
  original states with the plant's exact inverse ``x(rho)`` (per agent, since the
  parameters differ); with ``"original"`` they are x_1..x_r.
* Initial states are drawn uniformly from the box (with the caller's generator) when
  there is more than one run or no explicit states; explicit states are used as they are
  for a single run (and repeated, with only the DoS pattern changing, when there is no
  box).
* The ESO settings (eps, l, M) come from ``design.extras["eso"]`` when the design has
  them, else from the spec: ``[simulate] eps`` (a verification override), then
  ``[design] eps``; ``[design] l`` or ``choose_eso_gains(r, bandwidth=eso_bandwidth)``;
  ``[design] M`` or the operating-set bound of ``synthesis/_eso.py``. Without any eps the
  Remark-3 line search of ``synthesis/_tuning.py`` is run (slow; ``design()`` stores its
  result in ``extras["eso"]``).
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

from zihdesign.errors import SpecError
from zihdesign.sim._nonlinear_result import RESIDUAL_WINDOW, residual_consensus_error
from zihdesign.workflow._results import NonlinearRuns

__all__ = [
    "RESIDUAL_WINDOW",
    "NonlinearRuns",
    "eso_settings",
    "initial_states",
    "nonlinear_model",
    "residual_consensus_error",
    "simulate_nonlinear_problem",
    "simulate_runs",
]

_TRACE_MAX_INSTANTS = 20_000
_BATCH_MAX_INSTANTS = 2_000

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


def initial_states(problem, runs: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """Initial states ``(x0, z0)`` of shapes (runs, N, r) and (runs, N, n_z), original states.

    Drawn uniformly from ``[initial] box`` when ``runs > 1`` or no explicit states are
    given; explicit states otherwise (see the module docstring).
    """
    plant = problem.plant
    init = problem.initial
    N = problem.graph.n
    r = plant.relative_degree
    nz = len(plant.zero_states)
    if init.empty:
        raise SpecError("simulation needs [initial] states or box", field="initial")
    if init.box is not None and (runs > 1 or init.states is None):
        X = init.sample(N, runs, rng)
    else:
        X = np.broadcast_to(init.states, (runs, *init.states.shape)).copy()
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


def eso_settings(problem, design=None) -> dict[str, Any]:
    """``{"eps", "l", "M", "source"}`` for a simulation of ``design`` (module docstring)."""
    from zihdesign.gains import choose_eso_gains, validate_eso_gains

    spec = problem.spec
    r = problem.plant.relative_degree
    extras = getattr(design, "extras", None) or {}
    eso = extras.get("eso") if isinstance(extras, dict) else None
    if eso and all(eso.get(k) is not None for k in ("eps", "l", "M")):
        out = {
            "eps": float(eso["eps"]),
            "l": [float(v) for v in eso["l"]],
            "M": [float(v) for v in eso["M"]],
            "source": "design.extras.eso",
        }
    else:
        d = spec.design
        eps = d.eps if d.eps is not None else spec.simulate.eps  # no tuning when overridden
        l = [float(v) for v in d.l] if d.l is not None else None  # noqa: E741
        M = [float(v) for v in d.M] if d.M is not None else None
        source = "spec"
        if eps is None:
            from zihdesign.workflow._tuning import eso_design

            tuned = eso_design(problem, design.parameters if design is not None else None)
            eps, l, M = tuned["eps"], tuned["l"], tuned["M"]  # noqa: E741
            source = "tuned (zihdesign.workflow._tuning.eso_design)"
        if l is None:
            l = choose_eso_gains(r, bandwidth=float(d.eso_bandwidth)).tolist()  # noqa: E741
        if M is None:
            from zihdesign.eso._eso import eso_bounds

            M = list(eso_bounds(problem).M)
        out = {"eps": float(eps), "l": l, "M": M, "source": source}
    if spec.simulate.eps is not None:
        out["eps"] = float(spec.simulate.eps)
        out["source"] += " (eps from [simulate] eps)"
    validate_eso_gains(out["l"])
    if len(out["l"]) != r + 1:
        raise SpecError(f"l needs r + 1 = {r + 1} entries, got {len(out['l'])}", field="design.l")
    if len(out["M"]) != r + 1:
        raise SpecError(f"M needs r + 1 = {r + 1} entries, got {len(out['M'])}", field="design.M")
    return out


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
    if progress and len(spans) > 1:
        from rich.progress import track

        spans = track(spans, description="simulating", transient=True)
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
    problem, design, success, runs, rng, tol, progress, trace_decimate: int | None = None
):
    """Simulate ``design`` on ``problem``'s strict-feedback agents under the DoS ``success``.

    Parameters
    ----------
    problem : Problem
        Graph, plant and initial set.
    design : Design
        ``parameters`` (c, gamma1, beta0, K, k, T) and optionally ``extras["eso"]``.
    success : bool array, shape (runs, steps + 1)
        The DoS patterns; the horizon is ``steps * T``.
    runs : int
    rng : numpy.random.Generator
        For the initial states (uniform over the box, see :func:`initial_states`).
    tol : float or None
        Consensus tolerance (default ``[tuning] sigma``).
    progress : bool
    trace_decimate : int, optional
        Record run 0 every this many attempts (default: at most 20,000 instants).

    Returns
    -------
    (NonlinearRuns, None, NonlinearRuns, None)
        All runs, no baseline, run 0 with full trajectories, no baseline trace.
    """
    if problem.plant is None or not hasattr(problem.plant, "relative_degree"):
        raise SpecError("the nonlinear simulation needs a strict-feedback [plant]", field="plant")
    success = np.atleast_2d(np.asarray(success, dtype=bool))
    runs = int(runs)
    if success.shape[0] != runs:
        success = np.broadcast_to(success[:1], (runs, success.shape[1]))
    steps = success.shape[1] - 1
    T = float(design.parameters.T)
    eso = eso_settings(problem, design)
    x0, z0 = initial_states(problem, runs, rng)
    tun = problem.spec.tuning
    sigma = float(tol) if tol is not None else float(tun.sigma)
    tau0 = min(float(tun.transient), steps * T)
    results = simulate_runs(
        problem,
        design.parameters,
        eps=eso["eps"],
        l=eso["l"],
        M=eso["M"],
        x0=x0,
        z0=z0,
        success=success,
        sigma=sigma,
        tau0=tau0,
        record=(),
        decimate=_decimation(steps, _BATCH_MAX_INSTANTS),
        trace_record="all",
        trace_decimate=max(trace_decimate or 1, _decimation(steps, _TRACE_MAX_INSTANTS)),
        progress=progress,
    )
    result = NonlinearRuns(results, runs > 1, eso)
    trace = NonlinearRuns(results[:1], False, eso)
    return result, None, trace, None

"""Simulation engines: pure functions of the model, the Laplacian, the protocol parameters,
the success pattern and the initial states (no Spec is seen here).

- :func:`simulate_zih_canonical`, :func:`simulate_zih_linear` -- the zooming-in-and-holding
  protocol (101) for known linear agents, vectorized over agents and Monte-Carlo runs.
- :func:`simulate_feng_ishii` -- the zooming-in/zooming-out baseline (124), (125), (130).
- :class:`LinearSimulation` -- the linear result (summary, trajectories, ``plot()``).
- :class:`SimulationResult` -- the interface every simulation result implements, with its
  time responses (``.time``, ``.states``, time last) and their exports :func:`to_xarray`,
  :func:`to_pandas`, :func:`to_mat`; :func:`upgrade_summary` and :func:`run_figures` read
  simulation.json in either shape.
- :func:`simulate_zih_nonlinear`, :func:`simulate_zih_nonlinear_batch`,
  :class:`NonlinearModel`, :class:`NonlinearSimulationResult` -- the compiled simulator of
  Section III (imported on first use: they need casadi).
- :class:`SimOptions`, :class:`NonlinearSimOptions` -- the engines' frozen options;
  ``SimOptions.backend`` (and ``backend=`` on the three linear entry points) selects the
  numpy reference or the bit-identical compiled kernel (numba, loaded only then).
- :func:`consensus_limit` -- the final consensus state (127) (home:
  :mod:`zihdesign.protocol`).

See ``docs/simulation.md``, ``docs/simulation_nonlinear.md`` and ``docs/kernel.md``; the Spec-level entry point
is :func:`zihdesign.simulate`.
"""

from typing import TYPE_CHECKING

from zihdesign.protocol import bits_per_sample, consensus_limit, quantize
from zihdesign.sim._baseline import simulate_feng_ishii
from zihdesign.sim._beyond import BeyondSimulation, simulate_zih_beyond, union_links
from zihdesign.sim._interface import (
    SIGNALS,
    SimulationResult,
    run_figures,
    to_mat,
    to_pandas,
    to_xarray,
    upgrade_summary,
)
from zihdesign.sim._linear import simulate_zih_canonical, simulate_zih_linear
from zihdesign.sim._options import DIVERGENCE_THRESHOLD, NonlinearSimOptions, SimOptions
from zihdesign.sim._result import SUMMARY_KEYS, LinearSimulation

# The nonlinear engine needs casadi: its names load on first use (PEP 562), so that
# `import zihdesign.sim` (and the linear engines) work without casadi importable.
_LAZY = {
    "NonlinearModel": "._nl_model",
    "NonlinearSimulationResult": "._nonlinear_result",
    "simulate_zih_nonlinear": "._nonlinear",
    "simulate_zih_nonlinear_batch": "._nonlinear",
}

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from zihdesign.sim._nl_model import NonlinearModel
    from zihdesign.sim._nonlinear import simulate_zih_nonlinear, simulate_zih_nonlinear_batch
    from zihdesign.sim._nonlinear_result import NonlinearSimulationResult


def __getattr__(name: str):
    import importlib

    where = _LAZY.get(name)
    if where is None:
        raise AttributeError(f"module 'zihdesign.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(where, __name__), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


__all__ = [
    "DIVERGENCE_THRESHOLD",
    "SIGNALS",
    "SUMMARY_KEYS",
    "BeyondSimulation",
    "LinearSimulation",
    "NonlinearModel",
    "NonlinearSimOptions",
    "NonlinearSimulationResult",
    "SimOptions",
    "SimulationResult",
    "bits_per_sample",
    "consensus_limit",
    "quantize",
    "run_figures",
    "simulate_feng_ishii",
    "simulate_zih_beyond",
    "simulate_zih_canonical",
    "simulate_zih_linear",
    "simulate_zih_nonlinear",
    "simulate_zih_nonlinear_batch",
    "to_mat",
    "to_pandas",
    "to_xarray",
    "union_links",
    "upgrade_summary",
]

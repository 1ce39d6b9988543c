"""zihdesign: certified zooming-in-and-holding quantized consensus under DoS attacks.

The main entry point is :func:`design`; :func:`check` certifies given parameters and
:func:`pareto` tabulates the bits/speed trade-off. Lower-level stages live in the
subpackages :mod:`zihdesign.graph`, :mod:`zihdesign.theorems`,
:mod:`zihdesign.synthesis`, :mod:`zihdesign.spec`.
"""

from typing import TYPE_CHECKING

from zihdesign._version import __version__
from zihdesign.errors import InfeasibleError, SolverError, SpecError, ZihError

# The public names are imported on first use (PEP 562): `import zihdesign` and the CLI's
# start-up stay cheap (cvxpy alone takes over a second), and the CLI has installed its
# SIGINT/SIGTERM handling before the heavy imports run, so even a Ctrl-C at start-up
# ends in one line instead of a traceback.
_LAZY = {
    "Problem": ".workflow._problem",
    "build_problem": ".workflow._problem",
    "check": ".workflow._api",
    "design": ".workflow._api",
    "normal_form": ".workflow._api",
    "pareto": ".workflow._api",
    "codesign": ".workflow._codesign",
    "Codesign": ".workflow._codesign",
    "Design": ".workflow._design",
    "Campaign": ".workflow._campaign",
    "campaign": ".workflow._campaign",
    "Horizon": ".workflow._horizon",
    "LoopbackResult": ".workflow._loopback",
    "loopback": ".workflow._loopback",
    "Graph": ".graph",
    "Spectrum": ".graph",
    "family": ".graph",
    "ProtocolParameters": ".parameters",
    "SimulationResult": ".sim._interface",
    "Verification": ".workflow._results",
    "DosSweep": ".workflow._sweep",
    "dos_level_sweep": ".workflow._sweep",
    "BaselineTuning": ".workflow._baseline_tune",
    "tune_baseline": ".workflow._baseline_tune",
    "MarginStudy": ".workflow._margins",
    "empirical_margins": ".workflow._margins",
    "simulate": ".workflow._simulate",
    "Spec": ".spec",
    "load_spec": ".spec",
    "ParetoTable": ".synthesis",
    "pareto_table": ".synthesis",
    "synthesize": ".synthesis",
    "Certificate": ".theorems",
    "ResultPlot": "._core.plot",
    "Condition": ".theorems",
    "certify": ".theorems",
}

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from zihdesign._core.plot import ResultPlot
    from zihdesign.graph import Graph, Spectrum, family
    from zihdesign.parameters import ProtocolParameters
    from zihdesign.sim._interface import SimulationResult
    from zihdesign.spec import Spec, load_spec
    from zihdesign.synthesis import ParetoTable, pareto_table, synthesize
    from zihdesign.theorems import Certificate, Condition, certify
    from zihdesign.workflow._api import check, design, normal_form, pareto
    from zihdesign.workflow._baseline_tune import BaselineTuning, tune_baseline
    from zihdesign.workflow._campaign import Campaign, campaign
    from zihdesign.workflow._codesign import Codesign, codesign
    from zihdesign.workflow._design import Design
    from zihdesign.workflow._horizon import Horizon
    from zihdesign.workflow._loopback import LoopbackResult, loopback
    from zihdesign.workflow._margins import MarginStudy, empirical_margins
    from zihdesign.workflow._problem import Problem, build_problem
    from zihdesign.workflow._results import Verification
    from zihdesign.workflow._simulate import simulate
    from zihdesign.workflow._sweep import DosSweep, dos_level_sweep


def __getattr__(name: str):
    import importlib

    where = _LAZY.get(name)
    if where is None:
        try:  # subpackages, e.g. zihdesign.graph after a bare `import zihdesign`
            return importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module 'zihdesign' has no attribute {name!r}") from None
    # sys.modules caches the import, so a repeated access costs one dictionary lookup
    return getattr(importlib.import_module(where, __name__), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


__all__ = [
    "BaselineTuning",
    "Campaign",
    "Certificate",
    "Codesign",
    "Condition",
    "Design",
    "DosSweep",
    "Graph",
    "Horizon",
    "InfeasibleError",
    "LoopbackResult",
    "MarginStudy",
    "ParetoTable",
    "Problem",
    "ProtocolParameters",
    "ResultPlot",
    "SimulationResult",
    "SolverError",
    "Spec",
    "SpecError",
    "Spectrum",
    "Verification",
    "ZihError",
    "__version__",
    "build_problem",
    "campaign",
    "certify",
    "check",
    "codesign",
    "design",
    "dos_level_sweep",
    "empirical_margins",
    "family",
    "load_spec",
    "loopback",
    "normal_form",
    "pareto",
    "pareto_table",
    "simulate",
    "synthesize",
    "tune_baseline",
]

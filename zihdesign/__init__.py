"""zihdesign: certified zooming-in-and-holding quantized consensus under DoS attacks.

The main entry point is :func:`design`; :func:`check` certifies given parameters and
:func:`pareto` tabulates the bits/speed trade-off. Lower-level stages live in the
subpackages :mod:`zihdesign.graph`, :mod:`zihdesign.theorems`,
:mod:`zihdesign.synthesis`, :mod:`zihdesign.spec`.
"""

from ._api import Problem, build_problem, check, design, normal_form, pareto
from ._design import Design
from ._version import __version__
from .errors import InfeasibleError, SolverError, SpecError, ZihError
from .graph import Graph, Spectrum, family
from .parameters import ProtocolParameters
from .simulators._verify import Verification, simulate
from .spec import Spec, load_spec
from .synthesis import ParetoTable, pareto_table, synthesize
from .theorems import Certificate, Condition, certify

__all__ = [
    "Certificate",
    "Condition",
    "Design",
    "Graph",
    "InfeasibleError",
    "ParetoTable",
    "Problem",
    "ProtocolParameters",
    "SolverError",
    "Spec",
    "SpecError",
    "Spectrum",
    "Verification",
    "ZihError",
    "__version__",
    "build_problem",
    "certify",
    "check",
    "design",
    "family",
    "load_spec",
    "normal_form",
    "pareto",
    "pareto_table",
    "simulate",
    "synthesize",
]

"""What a design report draws, gathered on the workflow side.

The report layer renders only what it is given (it never sees a spec, builds a graph or
synthesizes). :func:`report_inputs` collects those objects for a :class:`Design`: the
communication graph (given, from the Problem, from the spec, or from the spec file named
in design.json's command or the spec TOML recorded there, when its SHA-256 still matches), the certified Pareto table, and the
strict-feedback equations rendered as LaTeX with the project's whitelist parser
(:class:`~zihdesign.plant._strict_feedback.StrictFeedbackPlant`, which never calls
``eval``/``sympify``/``parse_expr``) and :func:`sympy.latex`.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import Any

from zihdesign._core.fmt import number
from zihdesign.errors import SpecError, ZihError
from zihdesign.graph import Graph
from zihdesign.report import PlantEquations
from zihdesign.spec import Spec, load_spec, spec_hash
from zihdesign.synthesis import pareto_table
from zihdesign.workflow._problem import build_graph

__all__ = ["plant_equations", "report_inputs"]

#: Above this many agents the report's Pareto table stops at K = 8.
LARGE_N = 10_000
#: Graphs are rebuilt from a spec for drawing only up to this many agents.
MAX_REBUILT_AGENTS = 2_000_000


def report_inputs(design, *, spec=None, graph=None, pareto=None, problem=None,
                  campaign=None) -> dict[str, Any]:
    """The keyword arguments of :func:`zihdesign.report.build_report` /
    :func:`~zihdesign.report.write_report` for ``design``.

    Parameters
    ----------
    design : Design
    spec : Spec, path or TOML text, optional
        The spec the design came from (for the graph).
    graph : Graph or networkx.Graph, optional
        The communication graph (wins over ``spec``).
    pareto : ParetoTable, optional
        Computed with :func:`zihdesign.pareto_table` when not given (K = 1..16, or 1..8
        beyond 10^4 agents).
    problem : Problem, optional
        The problem the design was made from: its graph and plant are used as they are
        (nothing is built again).
    campaign : Campaign, optional
        A campaign (:func:`zihdesign.campaign`, or ``zihdesign.Campaign.load(OUT)``): its
        summary and figure become the report's campaign section.

    Returns
    -------
    dict
        ``graph``, ``graph_source``, ``pareto``, ``pareto_note`` and ``equations``, and
        ``campaign`` when one was given.
    """
    if graph is None and problem is not None and problem.has_graph:
        graph = problem.graph
        source = "the spec given"
    else:
        source = None
    if graph is not None and not isinstance(graph, Graph):
        graph = Graph.from_networkx(graph)  # a networkx graph
    if graph is None:
        graph, source = _graph_from_spec(design, spec)
    note = ""
    if pareto is None:
        pareto, note = _pareto(design)
    plant = problem.plant if problem is not None else None
    out = {
        "graph": graph,
        "graph_source": source,
        "pareto": pareto,
        "pareto_note": note,
        "equations": plant_equations(design.plant, design.extras.get("normal_form"), plant),
    }
    if campaign is not None:
        out["campaign"] = campaign_inputs(campaign)
    return out


def campaign_inputs(campaign) -> dict[str, Any]:
    """What the report's campaign section shows: ``{"summary", "figure", "source"}``.

    Parameters
    ----------
    campaign : Campaign
        A campaign (``zihdesign.Campaign.load(OUT)`` for a folder a campaign wrote).
    """
    c = campaign
    if not (callable(getattr(c, "summary_dict", None)) and callable(getattr(c, "plot", None))):
        raise SpecError(f"campaign must be a zihdesign.Campaign (zihdesign.Campaign.load(OUT) "
                        f"reads a campaign folder), got {type(c).__name__}", field="campaign")
    summary = c.summary_dict()
    figure = c.plot() if any(e["runs"] for e in summary["points"]) else None
    return {"summary": summary, "figure": figure, "source": str(c.out)}


def _graph_from_spec(design, spec) -> tuple[Graph | None, str | None]:
    """The graph of ``spec``, else of the spec in the recorded command if its SHA-256
    matches the one recorded; None when neither gives a graph of the design's N."""
    if design.spectrum.n > MAX_REBUILT_AGENTS:
        return None, None
    candidates: list[tuple[str, Any, str | None]] = []
    if spec is not None:
        candidates.append(("given", spec, None))
    repro = design.extras.get("reproducibility") or {}
    want = repro.get("spec_sha256")
    for arg in repro.get("command") or []:
        if isinstance(arg, str) and arg.endswith(".toml") and Path(arg).is_file() and want:
            candidates.append(("command", arg, want))
    recorded = repro.get("spec_toml")  # a design made from Python objects has no spec file
    if isinstance(recorded, str) and want:
        candidates.append(("recorded", recorded, want))
    for how, candidate, want_hash in candidates:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                s = candidate if isinstance(candidate, Spec) else load_spec(candidate)
                if want_hash is not None and spec_hash(s) != want_hash:
                    continue
                graph = build_graph(s.graph)
        except (ZihError, OSError, ValueError):
            continue
        if graph.n != design.spectrum.n:
            continue
        src = {"given": "the spec given",
               "recorded": "the spec recorded in design.json (same SHA-256 as when designed)",
               }.get(how, f"the spec {candidate} (same SHA-256 as when designed)")
        return graph, src
    return None, None


def _pareto(design):
    """The certified Pareto table of the design's spectrum, theorem, T, C_h and k."""
    p = design.parameters
    ch = design.C_h or {}
    C_h = ch.get("true_bound")
    C_h = float(C_h) if C_h is not None else float(p.C_h)
    if C_h < p.C_h:
        C_h = float(p.C_h)
    K_max = 8 if design.spectrum.n > LARGE_N else 16
    theorem = design.certificate.theorem
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            table = pareto_table(design.spectrum, theorem=theorem, T=p.T, C_h=C_h, k=p.k,
                                 K_max=K_max)
    except (ZihError, ArithmeticError, ValueError) as exc:
        return None, f"The Pareto table could not be computed: {exc}"
    note = (f"Computed for this report: Theorem {theorem}, K = 1..{K_max}, "
            f"C_h = {number(C_h, 8)}"
            + (" (the true bound, not the given C_h)" if C_h != p.C_h else "") + ".")
    return table, note


def _dot(latex_symbol: str) -> str:
    r"""``x_{1}`` -> ``\dot{x}_{1}``."""
    m = re.fullmatch(r"([A-Za-z]+|\\[A-Za-z]+)_\{(.+)\}", latex_symbol)
    if m:
        return rf"\dot{{{m.group(1)}}}_{{{m.group(2)}}}"
    return rf"\dot{{{latex_symbol}}}"


def plant_equations(table: dict | None, nf: dict | None, plant=None) -> PlantEquations | None:
    """A strict-feedback plant's equations, parameters and normal form (32) as LaTeX.

    ``table`` is the design's plant block; ``plant`` a StrictFeedbackPlant already built
    from it (else it is rebuilt with the whitelist parser). None for a plant without
    equations (a linear plant is rendered from its numbers); if the equations do not
    parse, a note says why and the report shows them as text.
    """
    if not table or not table.get("equations"):
        return None
    from zihdesign.plant._strict_feedback import StrictFeedbackPlant  # sympy: only here

    sf = plant if isinstance(plant, StrictFeedbackPlant) else None
    if sf is None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sf = StrictFeedbackPlant.from_dict(table)
        except Exception as exc:  # shown as text, with the reason
            return PlantEquations(notes=(
                f"The equations are shown as text ({type(exc).__name__}: {exc}).",))
    import sympy

    sym = sf.symbols
    equations = [(f"{_dot(sympy.latex(sym[name]))} = {sympy.latex(sf.rhs[name])}",
                  f"d{name}/dt = {table['equations'][name]}")
                 for name in (*sf.states, *sf.zero_states)]
    params: list[tuple[str | None, str]] = []
    for name in sf.parameter_names:
        e = sf.parameter_expression(name)
        if e is not None:
            params.append((f"{sympy.latex(sym[name])}(i) = {sympy.latex(e)}",
                           f"{name}(i) = {table['parameters'][name]}"))
        else:
            vals = table["parameters"][name]
            params.append((None, f"{name} = {number(vals)}  (agent i takes entry i)"))
    for name, e in zip(sf.disturbances, sf.signal_expressions, strict=True):
        params.append((f"{sympy.latex(sym[name])}(t) = {sympy.latex(e)}",
                       f"{name}(t) = {table['signals'][name]}"))
    r = len(sf.states)
    nf = nf or {}
    normal: list[tuple[str | None, str]] = [
        (rf"\rho_{{{j + 1}}} = {sympy.latex(e)}", f"rho{j + 1} = {nf.get('rho', [''] * r)[j]}")
        for j, e in enumerate(sf.rho)
    ]
    normal += [(rf"\dot{{\rho}}_{{{j + 1}}} = \rho_{{{j + 2}}}", f"drho{j + 1}/dt = rho{j + 2}")
               for j in range(r - 1)]
    normal.append((rf"\dot{{\rho}}_{{{r}}} = F + u,\quad F = {sympy.latex(sf.F)}",
                   f"drho{r}/dt = F + u, F = {nf.get('F', '')}"))
    normal += [(f"{_dot(sympy.latex(sym[name]))} = {sympy.latex(e)}", f"d{name}/dt = {e}")
               for name, e in zip(sf.zero_states, sf.F0, strict=True)]
    return PlantEquations(tuple(equations), tuple(params), tuple(normal))

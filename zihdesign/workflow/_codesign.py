"""Link-weight co-design: weights on the spec's edges chosen for the design objective, then designed as a given graph.

:func:`codesign` runs the search of :mod:`zihdesign.synthesis._weights` with the spec's
own synthesis as the score of every candidate, writes the chosen weights into the
spec's ``[graph] edges`` (``weights = "given"``: from there on they are an ordinary given
graph, the spectrum recomputed from scratch and the certificate re-derived by
:func:`zihdesign.certify`), designs that spec and reports the gain over uniform weights.
docs/codesign.md derives the reduction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from zihdesign._core.budget import Budget
from zihdesign.errors import InfeasibleError, SpecError
from zihdesign.graph import Graph, Spectrum
from zihdesign.spec import Spec
from zihdesign.synthesis import (
    Synthesis,
    WeightSearch,
    check_codesign_size,
    search_weights,
    transmissions_to_precision,
)
from zihdesign.synthesis._theorem1 import SolverLog
from zihdesign.workflow._blocks import codesign_lines
from zihdesign.workflow._design import Design
from zihdesign.workflow._make import synthesis_on, synthesized_design
from zihdesign.workflow._native import to_spec
from zihdesign.workflow._problem import Problem, as_problem, build_graph

__all__ = ["Codesign", "codesign", "codesign_figures"]

_CODESIGN_KEYS = ("weights", "max_degree", "weight_bounds")


def _score(objective: str):
    """Smaller is better: the objective first, then the other figures as tie-breaks."""

    def score(syn: Synthesis | None) -> tuple:
        if syn is None:
            return (math.inf,)
        o = syn.objective
        rate = -float(o["one_minus_gamma1"])
        if objective == "transmissions":
            return (float(o["transmissions_to_precision"]), rate)
        if objective == "bits":
            return (float(o["levels"]), rate)
        return (rate, float(o["levels"]))

    return score


def codesign_figures(syn: Synthesis, spectrum: Spectrum, precision: float) -> dict:
    """What the comparison reports of one synthesis: gamma1, transmissions, levels."""
    p = syn.parameters
    return {
        "gamma1": 1 - p.one_minus_gamma1,
        "one_minus_gamma1": p.one_minus_gamma1,
        "K": p.K,
        "levels": p.levels,
        "bits": p.bits,
        "c": p.c,
        "beta0": p.beta0,
        "transmissions_to_precision": transmissions_to_precision(
            p.beta0, p.one_minus_gamma1, precision
        ),
        "lambda2": spectrum.lambda2,
        "lambda_max": spectrum.lambda_max,
        "max_degree": spectrum.max_degree,
        "q": spectrum.lambda2 / spectrum.lambda_max,
        "delta": spectrum.max_degree / spectrum.lambda_max,
    }


@dataclass(frozen=True)
class Codesign:
    """The result of :func:`codesign`.

    Attributes
    ----------
    design : Design
        The certified design on the chosen weights (its spec's ``[graph] edges`` hold
        them; ``design.other["codesign"]`` is :meth:`comparison`).
    objective : str
        ``rate``, ``transmissions`` or ``bits``.
    uniform : dict or None
        gamma1, transmissions to precision, levels, ... of the same synthesis on uniform
        weights (None when uniform weights have no certified design).
    chosen : dict
        The same figures on the chosen weights.
    search : dict
        The outer search (:meth:`WeightSearch.to_dict`): every SDP solved, its status,
        value and the recomputed ``q = lambda2/lambda_N``, ``delta = d*/lambda_N``.
    edges : list of [i, j, w]
        The chosen weights (edges of weight 0 dropped).
    uniform_optimal : bool
        True when no weights beat uniform weights on the objective (the design is then
        the uniform one).
    precision : float
        The precision the transmissions are counted to.
    """

    design: Design
    objective: str
    uniform: dict | None
    chosen: dict
    search: dict
    edges: list
    uniform_optimal: bool
    precision: float

    def gain(self) -> dict:
        """Chosen against uniform: ratios of 1 - gamma1 and of transmissions, levels saved."""
        if self.uniform is None:
            return {"uniform": "no certified design"}
        u, c = self.uniform, self.chosen
        return {
            "one_minus_gamma1_ratio": c["one_minus_gamma1"] / u["one_minus_gamma1"],
            "transmissions_ratio": (
                c["transmissions_to_precision"] / u["transmissions_to_precision"]
                if u["transmissions_to_precision"] > 0
                else math.nan
            ),
            "levels_saved": u["levels"] - c["levels"],
        }

    def comparison(self) -> dict:
        """The ``codesign`` block of design.json (everything but the design)."""
        return {
            "objective": self.objective,
            "uniform_optimal": self.uniform_optimal,
            "precision": self.precision,
            "edges": [list(e) for e in self.edges],
            "chosen": dict(self.chosen),
            "uniform": None if self.uniform is None else dict(self.uniform),
            "gain": self.gain(),
            "search": dict(self.search),
            "covered": "the weights are a given graph for Theorems 1-3: the certificate is "
            "the ordinary one on the recomputed spectrum",
        }

    def to_dict(self) -> dict:
        """JSON-ready dict: the design.json content (with its ``codesign`` block)."""
        return self.design.to_dict()

    @classmethod
    def from_dict(cls, d: dict, *, spec=None, graph=None) -> Codesign:
        """Inverse of :meth:`to_dict`: the design re-checked (:meth:`Design.from_dict`).

        Raises
        ------
        SpecError
            The content has no ``codesign`` block (field ``design.json:codesign``).
        """
        block = d.get("codesign") if isinstance(d, Mapping) else None
        if not isinstance(block, Mapping):
            raise SpecError(
                "not a co-designed design.json (no codesign block)", field="design.json:codesign"
            )
        design = Design.from_dict(d, spec=spec, graph=graph)
        return cls(
            design,
            str(block["objective"]),
            None if block.get("uniform") is None else dict(block["uniform"]),
            dict(block["chosen"]),
            dict(block.get("search") or {}),
            [list(e) for e in block["edges"]],
            bool(block["uniform_optimal"]),
            float(block["precision"]),
        )

    def lines(self) -> list[str]:
        """The readable comparison (as :meth:`Design.summary` prints it)."""
        return codesign_lines(self.comparison())

    def __repr__(self) -> str:
        g = self.gain()
        ratio = g.get("one_minus_gamma1_ratio")
        shown = "n/a" if ratio is None else f"{ratio:.4g}"
        return (
            f"Codesign(objective={self.objective!r}, edges={len(self.edges)}, "
            f"uniform_optimal={self.uniform_optimal}, 1-gamma1 x {shown} over uniform, "
            f"{self.design.status})"
        )


def _weighted_spec(spec: Spec, edges: list, n: int) -> Spec:
    """The spec with the chosen weights as its given graph (codesign keys removed)."""
    data = spec.model_dump(exclude_unset=True)
    data["graph"] = {"edges": [list(e) for e in edges], "n": n}
    design = {k: v for k, v in data.get("design", {}).items() if k not in _CODESIGN_KEYS}
    if design:
        data["design"] = design
    else:
        data.pop("design", None)
    return Spec.model_validate(data)


def codesign(
    spec: Problem | Spec | Any,
    *,
    objective: str | None = None,
    margin: float | None = None,
    max_degree: float | None = None,
    weight_bounds: tuple[float, float] | None = None,
    tolerate_link_failures: int | None = None,
    argv: list[str] | None = None,
    max_memory: Budget | str | int | None = None,
    progress: bool = False,
) -> Codesign:
    """Choose nonnegative weights on the spec's edges for the design objective, then design.

    The weights maximise lambda2 / lambda_N at each of a grid of bounds on d* / lambda_N
    (an SDP solved by cvxpy + Clarabel; docs/codesign.md); each candidate is scored by
    the spec's own synthesis on its recomputed spectrum, the best is written into the
    spec as a given graph and designed as any other spec. Uniform weights are scored
    the same way and kept when nothing beats them (``uniform_optimal``).

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict
        The design problem; its ``[graph]`` gives the edge set (weights ignored).
    objective : {"rate", "transmissions", "bits"}, optional
        Overrides ``[design] objective``.
    margin : float, optional
        Overrides ``[design] margin``.
    max_degree : float, optional
        Overrides ``[design] max_degree``: the per-agent weighted-degree budget.
    weight_bounds : (lo, hi), optional
        Overrides ``[design] weight_bounds``.
    tolerate_link_failures : int, optional
        Must be 0 (or left out with ``[design] tolerate_link_failures = 0``): co-design
        is not combined with link-failure families.
    argv : list of str, optional
        The command (recorded in design.json).
    max_memory : int or str, optional
        Memory budget (the graph is checked against it).
    progress : bool
        Progress bars of the final design's eps tuning (strict-feedback agents).

    Returns
    -------
    Codesign

    Raises
    ------
    SpecError
        ``design.c`` given (the weights' scale is then not free), bounds that no weights
        meet, or a graph over the SDP budget (field ``design.weights``).
    SolverError
        A solver failure: status unknown, never infeasible, never uniform in its place.
    InfeasibleError
        Neither the co-designed nor the uniform weights have a certified design.
    """
    if not isinstance(spec, Problem):
        spec = to_spec(spec)
        if spec.graph.spectral_box is not None:
            raise SpecError(
                "a spectral box has no edges whose weights could be chosen; give the edges",
                field="graph.spectral_box",
            )
        # refuse an SDP too large before the spectrum of its graph is computed
        graph = build_graph(spec.graph, max_memory=max_memory)
        check_codesign_size(graph.n, graph.n_edges)
    problem = as_problem(spec, max_memory=max_memory)
    d = problem.spec.design
    k = tolerate_link_failures if tolerate_link_failures is not None else (
        d.tolerate_link_failures
    )
    if k or problem.family is not None:
        # the candidates are scored on the full graph's spectrum, not on a family's
        # envelope: combining the two is not done (docs/codesign.md, limits)
        raise SpecError(
            'weights = "optimize" is not combined with link failures: co-design first, then '
            "certify the co-designed spec (Design.spec_toml()) with --tolerate-link-failures",
            field="design.tolerate_link_failures",
        )
    if d.c is not None:
        raise SpecError(
            "weights = \"optimize\" chooses the weights' scale, which c absorbs: remove "
            "design.c (or give the weights and use weights = \"given\")",
            field="design.c",
        )
    objective = objective or d.objective
    bounds = weight_bounds if weight_bounds is not None else d.weight_bounds
    if bounds is not None:
        bounds = _check_bounds(bounds)
    budget = max_degree if max_degree is not None else d.max_degree
    if budget is not None and not (isinstance(budget, (int, float)) and 0 < budget < math.inf):
        raise SpecError(f"must be a finite number > 0, got {budget!r}", field="design.max_degree")
    score = _score(objective)
    cache: dict[Spectrum, Synthesis | None] = {}

    def synth(spectrum: Spectrum) -> Synthesis | None:
        # a Spectrum is a frozen value: equal figures share one synthesis
        if spectrum not in cache:
            try:
                cache[spectrum] = synthesis_on(
                    problem, spectrum, objective=objective, margin=margin
                )
            except InfeasibleError:
                cache[spectrum] = None
        return cache[spectrum]

    log = SolverLog()
    search: WeightSearch = search_weights(
        problem.graph,
        lambda s: score(synth(s)),
        bounds=bounds,
        max_degree=None if budget is None else float(budget),
        log=log,
    )
    edges = search.weighted_edges()
    wspec = _weighted_spec(problem.spec, edges, problem.graph.n)
    wproblem = as_problem(wspec, max_memory=problem.budget)
    out = synthesized_design(wproblem, objective=objective, margin=margin, argv=argv,
                             progress=progress)
    precision = (
        float(d.precision) if d.precision is not None else 1e-3 * float(problem.C_h)
    )
    chosen = codesign_figures(
        synthesis_on(wproblem, wproblem.spectrum, objective=objective, margin=margin),
        wproblem.spectrum,
        precision,
    )
    uniform_graph = Graph.from_edges([(i, j) for i, j in search.edges], n=problem.graph.n)
    uspec = uniform_graph.spectrum()
    usyn = synth(uspec)
    uniform = None if usyn is None else codesign_figures(usyn, uspec, precision)
    result = Codesign(
        out,
        objective,
        uniform,
        chosen,
        search.to_dict(),
        edges,
        search.uniform_optimal,
        precision,
    )
    design = replace(out, other={**out.other, "codesign": result.comparison()})
    return replace(result, design=design)


def _check_bounds(bounds) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in bounds)
    except (TypeError, ValueError):
        raise SpecError(
            f"must be [lo, hi], got {bounds!r}", field="design.weight_bounds"
        ) from None
    if not (0 <= lo <= hi and hi > 0 and not math.isnan(hi)):
        raise SpecError(
            f"must be [lo, hi] with 0 <= lo <= hi and hi > 0, got {bounds!r}",
            field="design.weight_bounds",
        )
    return lo, hi

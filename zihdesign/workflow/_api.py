"""The public pipeline: spec -> graph -> plant and gains -> C_h -> synthesis -> certificate.

Each stage is a function of its own so users can enter the pipeline anywhere; the CLI
calls only these. Every function takes a spec (path, TOML text, dict or
:class:`~zihdesign.spec.Spec`) or a ready :class:`~zihdesign.Problem`; the problem is
built once (:func:`~zihdesign.build_problem`) and handed on, never rebuilt.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from zihdesign._core.budget import Budget, check_pareto
from zihdesign.errors import SpecError
from zihdesign.spec import Spec
from zihdesign.synthesis import ParetoTable, pareto_table
from zihdesign.workflow._codesign import codesign
from zihdesign.workflow._design import Design
from zihdesign.workflow._make import (  # noqa: F401  (_fixed, _check_tuning: used by tests)
    _check_tuning,
    _design_margin,
    _fixed,
    checked_design,
    synthesized_design,
)
from zihdesign.workflow._native import spec_or_keywords, to_spec
from zihdesign.workflow._problem import (
    Problem,
    as_problem,
    build_graph,
    build_problem,
    check_chain_sizes,
    with_link_failures,
)
from zihdesign.workflow._verify import verify_design

__all__ = ["Problem", "build_graph", "build_problem", "check", "design", "normal_form", "pareto"]

SpecLike = Problem | Spec | str | Path | Mapping
#: The keywords design() hands to the verification (:func:`~zihdesign.simulate`).
_SIMULATE_OPTIONS = frozenset({"runs", "seed", "steps", "tolerance", "progress", "record"})


def design(
    spec: SpecLike | None = None,
    *,
    verify: bool = False,
    objective: str | None = None,
    margin: float | None = None,
    tolerate_link_failures: int | None = None,
    optimize_weights: bool = False,
    argv: list[str] | None = None,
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
    design: Mapping | None = None,
    dos: Mapping | None = None,
    simulate: Mapping | None = None,
    baseline: Mapping | str | None = None,
    tuning: Mapping | None = None,
    **simulate_options,
) -> Design:
    """Synthesize what the spec leaves free, certify it, and optionally verify it.

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict, optional
        The design problem (a :class:`Problem` is used as it is; a dict may hold native
        objects, see below). Leave it out to give the spec as keywords.
    verify : bool
        Also simulate the design under the spec's ``[dos]`` attack and put the result
        in ``Design.verification``.
    objective : {"rate", "transmissions", "bits"}, optional
        Overrides ``[design] objective`` (docs/synthesis.md).
    margin : float, optional
        Overrides ``[design] margin`` (default 1e-3): the relative slack every strict
        condition keeps; 0 asks for the supremum.
    tolerate_link_failures : int, optional
        Overrides ``[design] tolerate_link_failures``: certify the design for every
        graph left by removing at most this many edges (docs/families.md).
    optimize_weights : bool
        Co-design the link weights first, as ``[design] weights = "optimize"`` does
        (:func:`~zihdesign.codesign`; docs/codesign.md): the design is then made on the
        chosen weights and its ``other["codesign"]`` holds the gain over uniform weights.
    argv : list of str, optional
        The command that made the design (recorded for reproducibility).
    max_memory : int or str, optional
        Memory budget of the request (bytes or e.g. ``"8GiB"``; default 4 GiB, or the
        problem's): graph, eps tuning and verification sizes are checked against it
        before work starts.
    name, graph, network, T, K, levels, bits, plant, initial, design, dos, simulate, baseline, tuning : optional
        The spec in keyword form instead of ``spec`` (docs/api.md, "Native inputs"):
        each top-level table by its name, native objects accepted (a networkx graph, a
        python-control plant, an (N, n) array of initial states, numpy numbers), and
        T, K, levels, bits as keys of ``[network]``. Giving both ``spec`` and keywords
        is a :class:`~zihdesign.errors.SpecError`.
        ``baseline`` may also be the scheme to verify against (``"feng-ishii"``, as in
        :func:`~zihdesign.simulate`); a ``[baseline]`` table given here is also run
        when verifying.
    **simulate_options
        With ``verify``: ``runs``, ``seed``, ``steps``, ``tolerance``, ``progress``,
        ``record`` of :func:`~zihdesign.simulate`.

    Returns
    -------
    Design
        Its ``certificate`` is always certified: a request that cannot be certified
        raises :class:`~zihdesign.errors.InfeasibleError` with the best achievable value.
        A strict-feedback design carries its ESO settings (``eso``): eps is tuned here
        when the spec does not give it, so that simulations of the design never tune.
    """
    unknown = sorted(set(simulate_options) - _SIMULATE_OPTIONS)
    if unknown:
        # as Python does for any other function: a misspelled spec keyword (doss=) must
        # not vanish into the verification options
        raise TypeError(
            f"design() got unexpected keyword argument(s) {', '.join(map(repr, unknown))}; "
            f"simulation options: {', '.join(sorted(_SIMULATE_OPTIONS))}"
        )
    if isinstance(baseline, str):
        simulate_options["baseline"], baseline = baseline, None
    elif isinstance(baseline, Mapping) and verify:
        simulate_options.setdefault("baseline", baseline.get("scheme", "feng-ishii"))
    spec = spec_or_keywords(
        spec, "design", name=name, graph=graph, network=network, T=T, K=K, levels=levels, bits=bits,
        plant=plant, initial=initial, design=design, dos=dos, simulate=simulate,
        baseline=baseline, tuning=tuning,
    )
    if not isinstance(spec, Problem):
        spec = to_spec(spec)  # once: the co-design check below reads it
    wanted = (spec.spec if isinstance(spec, Problem) else spec).design.weights == "optimize"
    if optimize_weights or wanted:
        out = codesign(
            spec,
            objective=objective,
            margin=margin,
            tolerate_link_failures=tolerate_link_failures,
            argv=argv,
            max_memory=max_memory,
            progress=bool(simulate_options.get("progress", False)),
        ).design
        problem = out.problem  # the weighted graph: verification simulates on it
    else:
        problem = with_link_failures(
            as_problem(spec, max_memory=max_memory), tolerate_link_failures
        )
        out = synthesized_design(
            problem,
            objective=objective,
            margin=margin,
            argv=argv,
            progress=bool(simulate_options.get("progress", False)),
        )
    if verify:
        out = verify_design(problem, out, **simulate_options)
    return out


def check(
    spec: SpecLike | None = None,
    *,
    tolerate_link_failures: int | None = None,
    argv: list[str] | None = None,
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
    design: Mapping | None = None,
    dos: Mapping | None = None,
    simulate: Mapping | None = None,
    baseline: Mapping | None = None,
    tuning: Mapping | None = None,
) -> Design:
    """Certify the parameters a spec gives, synthesizing nothing.

    Missing parameters are an error (use :func:`design` to synthesize them); for
    Theorems 2/3 eps0 may be left out when c and gamma1 are given (it follows from (98)).

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict, optional
        As in :func:`design`; leave it out to give the spec as keywords.
    tolerate_link_failures : int, optional
        Overrides ``[design] tolerate_link_failures`` (as in :func:`design`).
    argv : list of str, optional
        The command that made the design (recorded for reproducibility).
    max_memory : int or str, optional
        Bounds the graph (default 4 GiB).
    name, graph, network, T, K, levels, bits, plant, initial, design, dos, simulate, baseline, tuning : optional
        The spec in keyword form instead of ``spec`` (docs/api.md, "Native inputs"):
        each top-level table by its name, native objects accepted (a networkx graph, a
        python-control plant, an (N, n) array of initial states, numpy numbers), and
        T, K, levels, bits as keys of ``[network]``. Giving both ``spec`` and keywords
        is a :class:`~zihdesign.errors.SpecError`.

    Returns
    -------
    Design
    """
    spec = spec_or_keywords(
        spec, "check", name=name, graph=graph, network=network, T=T, K=K, levels=levels, bits=bits,
        plant=plant, initial=initial, design=design, dos=dos, simulate=simulate,
        baseline=baseline, tuning=tuning,
    )
    problem = with_link_failures(as_problem(spec, max_memory=max_memory), tolerate_link_failures)
    return checked_design(problem, argv=argv)


def normal_form(
    spec: SpecLike | None = None,
    *,
    name: str | None = None,
    graph: Any = None,
    network: Mapping | None = None,
    T: float | None = None,
    K: int | None = None,
    levels: int | None = None,
    bits: int | None = None,
    plant: Any = None,
    initial: Any = None,
    design: Mapping | None = None,
    dos: Mapping | None = None,
    simulate: Mapping | None = None,
    baseline: Mapping | None = None,
    tuning: Mapping | None = None,
) -> dict:
    """The normal form (32) of a strict-feedback spec's plant.

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict, optional
        As in :func:`design`; leave it out to give the spec as keywords.
    name, graph, network, T, K, levels, bits, plant, initial, design, dos, simulate, baseline, tuning : optional
        The spec in keyword form instead of ``spec`` (docs/api.md, "Native inputs"):
        each top-level table by its name, native objects accepted (a networkx graph, a
        python-control plant, an (N, n) array of initial states, numpy numbers), and
        T, K, levels, bits as keys of ``[network]``. Giving both ``spec`` and keywords
        is a :class:`~zihdesign.errors.SpecError`.

    Returns
    -------
    dict
        ``{"rho": [...], "F": "...", "F0": [...], "inverse": {...}}`` with expressions
        in sympy syntax (rho in the original states; F and F0 in rho1..rhor, the zero
        states, disturbances and parameters).
    """
    spec = spec_or_keywords(
        spec, "normal_form", name=name, graph=graph, network=network, T=T, K=K, levels=levels, bits=bits,
        plant=plant, initial=initial, design=design, dos=dos, simulate=simulate,
        baseline=baseline, tuning=tuning,
    )
    if isinstance(spec, Problem):
        if spec.plant_type != "strict-feedback":
            raise SpecError(_NOT_STRICT_FEEDBACK, field="plant.type")
        return spec.normal_form
    spec = to_spec(spec)
    if spec.plant is None or spec.plant.get("type") != "strict-feedback":
        raise SpecError(_NOT_STRICT_FEEDBACK, field="plant.type")
    # only the plant is needed (no [initial], gains or C_h): the graph gives N
    from zihdesign.plant._strict_feedback import StrictFeedbackPlant

    check_chain_sizes(spec)
    n_agents = build_graph(spec.graph).n
    return StrictFeedbackPlant.from_table(
        spec.plant, n_agents=n_agents, where="plant"
    ).normal_form_dict()


_NOT_STRICT_FEEDBACK = 'normal-form needs a [plant] with type = "strict-feedback"'


def pareto(
    spec: SpecLike | None = None,
    *,
    K_max: int | None = None,
    shrink: float = 1e3,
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
    design: Mapping | None = None,
    dos: Mapping | None = None,
    simulate: Mapping | None = None,
    baseline: Mapping | None = None,
    tuning: Mapping | None = None,
    progress: bool = False,
) -> ParetoTable:
    """The certified Pareto table K = 1..K_max (bits against the fastest gamma1).

    Parameters
    ----------
    spec : Problem, Spec, path, TOML text or dict, optional
        As in :func:`design`; leave it out to give the spec as keywords.
    K_max : int, optional
        Largest K (default ``[design] K_max``); bounded by
        :data:`zihdesign._core.budget.MAX_PARETO_K` (one synthesis per K).
    shrink : float
        Passed to :func:`~zihdesign.synthesis.pareto_table`.
    max_memory : int or str, optional
        Bounds the graph (default 4 GiB).
    progress : bool
        Show a bar on a terminal (one synthesis per K).
    name, graph, network, T, K, levels, bits, plant, initial, design, dos, simulate, baseline, tuning : optional
        The spec in keyword form instead of ``spec`` (docs/api.md, "Native inputs"):
        each top-level table by its name, native objects accepted (a networkx graph, a
        python-control plant, an (N, n) array of initial states, numpy numbers), and
        T, K, levels, bits as keys of ``[network]``. Giving both ``spec`` and keywords
        is a :class:`~zihdesign.errors.SpecError`.

    Returns
    -------
    ParetoTable
    """
    if K_max is not None:
        check_pareto(K_max)
    spec = spec_or_keywords(
        spec, "pareto", name=name, graph=graph, network=network, T=T, K=K, levels=levels, bits=bits,
        plant=plant, initial=initial, design=design, dos=dos, simulate=simulate,
        baseline=baseline, tuning=tuning,
    )
    problem = as_problem(spec, max_memory=max_memory)
    d = problem.spec.design
    return pareto_table(
        problem.spectrum,
        theorem=problem.theorem,
        T=float(problem.spec.network.T),
        C_h=problem.C_h,
        k=problem.k,
        K_max=int(K_max or d.K_max),
        shrink=shrink,
        beta0_margin=float(d.beta0_margin),
        margin=_design_margin(d, None),
        progress=progress,
    )

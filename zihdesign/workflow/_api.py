"""The public pipeline: spec -> graph -> plant and gains -> C_h -> synthesis -> certificate.

Each stage is a function of its own so users can enter the pipeline anywhere; the CLI
calls only these.
"""

from __future__ import annotations

import platform
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign._core.budget import Budget, check_chain, check_pareto
from zihdesign.errors import SpecError
from zihdesign.graph import Graph, Spectrum, family
from zihdesign.parameters import ProtocolParameters
from zihdesign.plant._initial import InitialSet
from zihdesign.spec import Spec, load_spec, spec_hash
from zihdesign.synthesis import DEFAULT_MARGIN, ParetoTable, pareto_table, synthesize
from zihdesign.theorems import certify
from zihdesign.workflow._design import Design

__all__ = ["Problem", "build_graph", "build_problem", "check", "design", "normal_form", "pareto"]


@dataclass(frozen=True, eq=False)
class Problem:
    """Everything a spec determines before any synthesis.

    Attributes
    ----------
    spec : Spec
    graph : Graph
    spectrum : Spectrum
    plant : object or None
        A ``LinearPlant`` or a ``StrictFeedbackPlant``.
    canonical : object or None
        The linear plant's canonical form (99).
    k : tuple of float
        The h-gains (given, or chosen by the documented default).
    k_choice : dict or None
        How k was chosen (poles, method).
    theorem : str
    initial : InitialSet
    C_h_true : float or None
        sup |h_i(0)| over the initial states or set.
    C_h_source : str
    """

    spec: Spec
    graph: Graph
    spectrum: Spectrum
    plant: Any
    canonical: Any
    k: tuple[float, ...]
    k_choice: dict | None
    theorem: str
    initial: InitialSet
    C_h_true: float | None
    C_h_source: str

    @property
    def C_h(self) -> float:
        """The C_h in force: the given one if any, else the true bound."""
        given = self.spec.initial.C_h if self.spec.initial else None
        if given is not None:
            return float(given)
        if self.C_h_true is None:
            raise SpecError("give initial.C_h or initial states / box", field="initial")
        return float(self.C_h_true)


def _largest_index(edges) -> tuple[float, int]:
    """The largest finite agent index of an edge list and the edge that holds it."""
    best, where = 0.0, 0
    for i, e in enumerate(edges):
        for v in e[:2]:
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                fv = float(v)
                if np.isfinite(fv) and fv > best:
                    best, where = fv, i
    return best, where


def build_graph(section, *, max_memory: Budget | str | int | None = None) -> Graph:
    """The graph of a ``[graph]`` section (its size checked against the budget first)."""
    budget = Budget.of(max_memory)
    if section.edges is not None:
        n = section.n if isinstance(section.n, int) else None
        # an agent index sets N: [[1, 10**15]] would allocate a 10^15-agent Laplacian
        largest, where = _largest_index(section.edges)
        agents = max(int(largest), n or 0)
        # blame what sets N: the n given, or the edge with the largest agent index
        field = "graph.n" if n is not None and n >= largest else f"graph.edges[{where}]"
        budget.graph(agents=agents, edges=len(section.edges), field=field)
        return Graph.from_edges(section.edges, n)
    if section.adjacency is not None:
        rows = len(section.adjacency)
        budget.graph(agents=rows, edges=rows * (rows - 1) / 2, field="graph.adjacency")
        return Graph.from_adjacency(section.adjacency)
    return family(
        section.family, section.n, seed=section.seed, radius=section.radius, max_memory=budget
    )


def _check_chain_sizes(spec: Spec) -> None:
    """Chain length r (states, A rows, k entries) within budget before any plant is built."""
    table = spec.plant or {}
    ptype = table.get("type")
    if ptype == "strict-feedback" and isinstance(table.get("states"), list):
        check_chain(len(table["states"]), "plant.states")
    if ptype == "linear" and isinstance(table.get("A"), list):
        check_chain(len(table["A"]), "plant.A")
    if spec.design.k is not None:
        check_chain(len(spec.design.k) + 1, "design.k")
    if spec.design.poles is not None:
        check_chain(len(spec.design.poles), "design.poles")


def _as_spec(spec: Spec | str | Path | dict) -> Spec:
    return spec if isinstance(spec, Spec) else load_spec(spec)


def _linear_plant(table: dict, T: float):
    from zihdesign.plant._linear import LinearPlant, warn_if_trivial

    allowed = {"type", "A", "B"}
    for key in table:
        if key not in allowed:
            raise SpecError(
                f"unknown key {key!r} for a linear plant; valid keys: type, A, B",
                field=f"plant.{key}",
            )
    for key in ("A", "B"):
        if key not in table:
            raise SpecError("required key is missing", field=f"plant.{key}")
    plant = LinearPlant(table["A"], table["B"], T=T)
    warn_if_trivial(plant, stacklevel=4)
    return plant


def build_problem(
    spec: Spec | str | Path | dict, *, max_memory: Budget | str | int | None = None
) -> Problem:
    """Validate a spec and compute everything that does not need an optimizer.

    ``max_memory`` (bytes or a size text such as ``"8GiB"``; default 4 GiB) bounds the
    graph; the chain length is bounded too (see docs/spec.md, "Budgets").
    """
    spec = _as_spec(spec)
    _check_chain_sizes(spec)
    if spec.dos is not None:
        # certify and design do not sample the attack, but a [dos] they ignore is a
        # mistake the user should hear about before trusting the certificate
        from zihdesign.dos import make_dos_model

        make_dos_model(spec.dos)
    graph = build_graph(spec.graph, max_memory=max_memory)
    spectrum = graph.spectrum()
    plant = canonical = None
    ptype = None
    if spec.plant is not None:
        ptype = spec.plant.get("type")
        if ptype == "linear":
            plant = _linear_plant(spec.plant, float(spec.network.T))
            canonical = plant.canonical()
        elif ptype == "strict-feedback":
            from zihdesign.plant._strict_feedback import StrictFeedbackPlant

            plant = StrictFeedbackPlant.from_table(spec.plant, n_agents=graph.n, where="plant")
        else:
            raise SpecError(
                f"unknown plant type {ptype!r}; valid: linear, strict-feedback", field="plant.type"
            )
    theorem = spec.design.theorem
    if theorem == "auto":
        theorem = "3" if ptype == "linear" else "1"
    if ptype == "linear" and theorem != "3":
        raise SpecError(
            f"a linear plant is covered by Theorem 3, not Theorem {theorem}", field="design.theorem"
        )
    if ptype == "strict-feedback" and theorem == "3":
        raise SpecError("Theorem 3 is for known linear agents; use 1 or 2", field="design.theorem")

    r = None
    if plant is not None:
        r = plant.r if ptype == "linear" else plant.relative_degree
    k, k_choice = _gains(spec, ptype, r, canonical, graph.n)
    if r is None and k:
        r = len(k) + 1
    if r is not None and k and len(k) != r - 1:
        raise SpecError(
            f"k needs r - 1 = {r - 1} entries for r = {r} states, got {len(k)}", field="design.k"
        )
    initial = (
        InitialSet.from_section(
            spec.initial, n_agents=graph.n, n_states=_initial_dim(plant, ptype, r, spec)
        )
        if spec.initial is not None
        else InitialSet()
    )
    C_h_true, source = None, ""
    if not initial.empty:
        if not k and r is None:
            raise SpecError(
                "initial states need design.k (or a [plant]) to compute h_i(0)", field="design.k"
            )
        if ptype == "strict-feedback":
            C_h_true, source = _sup_abs_h_strict_feedback(plant, k, initial)
        else:
            C_h_true, source = initial.sup_abs_linear(_h_weights(canonical, k))
    if spec.initial is None:
        raise SpecError("give an [initial] section with states, box or C_h", field="initial")
    return Problem(
        spec,
        graph,
        spectrum,
        plant,
        canonical,
        tuple(k),
        k_choice,
        theorem,
        initial,
        C_h_true,
        source,
    )


def _initial_dim(plant, ptype, r, spec) -> int | None:
    if ptype == "strict-feedback":
        return r + len(plant.zero_states)  # chain states, then zero-dynamics states
    return r


def _gains(
    spec: Spec, ptype: str | None, r: int | None, canonical, n_agents: int
) -> tuple[list[float], dict | None]:
    """k as given, or by the documented default (poles, python-control placement).

    ``k_method = "optimize"`` (linear agents) minimizes C_h over the initial states or
    box with CasADi, subject to real distinct poles (see docs/gains.md).
    """
    from zihdesign.gains import (
        choose_discrete_k,
        choose_hurwitz_k,
        validate_discrete_k,
        validate_hurwitz_k,
    )

    if spec.design.k is not None:
        k = [float(v) for v in spec.design.k]
        if ptype == "linear":
            validate_discrete_k(k, field="design.k")
        elif ptype == "strict-feedback":
            validate_hurwitz_k(k, field="design.k")
        return k, {"method": "given"}
    d = spec.design
    if ptype == "linear":
        kw: dict[str, Any] = {"poles": d.poles, "method": d.k_method}
        if d.k_method == "optimize":
            init = spec.initial
            if init is not None and init.states is not None:
                x = np.asarray(init.states, dtype=float)
                if x.shape == (n_agents, r):
                    kw["x0"] = canonical.to_canonical(x)
            elif init is not None and init.box is not None and canonical.is_identity:
                b = np.asarray(init.box, dtype=float)
                kw["box"] = (b[:, 0], b[:, 1])
            else:
                raise SpecError(
                    'k_method = "optimize" minimizes C_h over initial.states (or '
                    "initial.box for a plant already in canonical form)",
                    field="design.k_method",
                )
        g = choose_discrete_k(r, **kw)
        return list(g.k), g.to_dict()
    if ptype == "strict-feedback":
        g = choose_hurwitz_k(r, poles=d.poles)
        return list(g.k), g.to_dict()
    if d.poles is not None or d.k_method != "place":
        raise SpecError("choosing k needs a [plant]; give design.k", field="design.poles")
    return [], None


def _h_weights(canonical, k) -> np.ndarray:
    """Row vector w with h = w . x(0) in the coordinates of the initial set.

    Linear plants: h is evaluated in the canonical form, x_c = P x, so w = [k, 1] P.
    Without a plant the initial set is already in canonical coordinates.
    """
    kk = np.append(np.asarray(k, dtype=float), 1.0)
    return kk if canonical is None else kk @ np.asarray(canonical.P)


def _sup_abs_h_strict_feedback(plant, k, initial: InitialSet) -> tuple[float, str]:
    """sup_i |h_i(0)| for strict-feedback agents (h = [k, 1] . rho, eq. (2)).

    In normal-form coordinates h is linear in rho, so states and boxes are exact. In the
    original coordinates explicit states are mapped through rho(x); a box is exact when
    the coordinate change is linear (rho = M x, as in the paper's (18)), agent by agent
    since the parameters may differ between agents.
    """
    r = plant.relative_degree
    kk = np.append(np.asarray(k, dtype=float), 1.0)
    P = np.asarray(plant.parameter_values)
    if initial.coordinates == "normal-form":
        if initial.states is not None:
            return float(np.max(np.abs(initial.states[:, :r] @ kk))), "the initial states"
        from zihdesign.plant._initial import sup_abs_linear_over_box

        return sup_abs_linear_over_box(kk, initial.box[:r]), "the initial box (normal form)"
    if initial.states is not None:
        h = plant.h_from_x(kk[:-1], initial.states[:, :r], P if P.size else None)
        return float(np.max(np.abs(h))), "the initial states"
    from zihdesign.plant._initial import sup_abs_linear_over_box

    best = 0.0
    for p in P if P.size else [None]:
        M = plant.rho_matrix(p)
        if M is None:
            # rho(x) is nonlinear: a rigorous interval branch-and-bound upper bound
            from zihdesign.plant._bounds import sup_abs_h_box

            upper, _lower = sup_abs_h_box(plant, kk[:-1], initial.box[:r], P if P.size else None)
            return float(upper), "the initial box (interval upper bound)"
        best = max(best, sup_abs_linear_over_box(kk @ np.asarray(M), initial.box[:r]))
    return best, "the initial box"


def _fixed(problem: Problem) -> dict:
    d = problem.spec.design
    return {
        "K": problem.spec.network.quantizer_K,
        "c": None if d.c is None else float(d.c),
        "one_minus_gamma1": d.delta,
        "eps0": None if d.eps0 is None else float(d.eps0),
        "beta0": None if d.beta0 is None else float(d.beta0),
    }


def _plant_block(problem: Problem) -> dict | None:
    if problem.plant is None:
        return None
    out = problem.plant.to_dict()
    if problem.canonical is not None:
        out["canonical"] = problem.canonical.to_dict()
        out["schur_stable"] = bool(problem.plant.is_schur)
    return out


def _reproducibility(spec: Spec, argv: list[str] | None) -> dict:
    import importlib.metadata as md

    versions = {}
    for pkg in ("numpy", "scipy", "sympy", "control", "casadi", "cvxpy", "clarabel", "networkx"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            versions[pkg] = None
    return {
        "spec_sha256": spec_hash(spec),
        "python": platform.python_version(),
        "packages": versions,
        "command": argv if argv is not None else list(sys.argv),
    }


def _make_design(
    problem: Problem, params: ProtocolParameters, cert, synthesized, solver, argv, objective=None
) -> Design:
    extras: dict[str, Any] = {
        "gains": problem.k_choice,
        "reproducibility": _reproducibility(problem.spec, argv),
    }
    if objective:
        extras["objective"] = objective
    if problem.plant is not None and hasattr(problem.plant, "normal_form_dict"):
        extras["normal_form"] = problem.plant.normal_form_dict()
    given = problem.spec.initial.C_h if problem.spec.initial else None
    return Design(
        problem.spec.name,
        problem.spectrum,
        params,
        cert,
        tuple(synthesized),
        {
            "value": params.C_h,
            "source": "given" if given is not None else problem.C_h_source,
            "true_bound": problem.C_h_true,
            "true_bound_over": problem.C_h_source or None,
        },
        solver,
        _plant_block(problem),
        None,
        extras,
    )


def _design_margin(section, override: float | None) -> float:
    if override is not None:
        m = float(override)
        if not 0 <= m <= 0.25:
            raise SpecError(f"must lie in [0, 0.25], got {override!r}", field="design.margin")
        return m
    return DEFAULT_MARGIN if section.margin is None else float(section.margin)


def design(
    spec: Spec | str | Path | dict,
    *,
    verify: bool = False,
    objective: str | None = None,
    margin: float | None = None,
    argv: list[str] | None = None,
    max_memory: Budget | str | int | None = None,
    **simulate_options,
) -> Design:
    """Synthesize what the spec leaves free, certify it, and optionally verify it.

    Parameters
    ----------
    spec : Spec, path, TOML text or dict
        The design problem.
    verify : bool
        Also simulate the design under the spec's ``[dos]`` attack and put the summary
        in ``Design.verification``.
    objective : {"rate", "transmissions", "bits"}, optional
        Overrides ``[design] objective`` (docs/synthesis.md).
    margin : float, optional
        Overrides ``[design] margin`` (default 1e-3): the relative slack every strict
        condition keeps; 0 asks for the supremum.
    argv : list of str, optional
        The command that made the design (recorded for reproducibility).
    max_memory : int or str, optional
        Memory budget of the request (bytes or e.g. ``"8GiB"``; default 4 GiB): graph,
        eps tuning and verification sizes are checked against it before work starts.

    Returns
    -------
    Design
        Its ``certificate`` is always certified: a request that cannot be certified
        raises :class:`~zihdesign.errors.InfeasibleError` with the best achievable value.
    """
    budget = Budget.of(max_memory)
    problem = build_problem(spec, max_memory=budget)
    fx = _fixed(problem)
    d = problem.spec.design
    objective = objective or d.objective
    syn = synthesize(
        problem.spectrum,
        theorem=problem.theorem,
        T=float(problem.spec.network.T),
        C_h=problem.C_h,
        k=problem.k,
        beta0_margin=float(d.beta0_margin),
        margin=_design_margin(d, margin),
        objective=objective,
        precision=None if d.precision is None else float(d.precision),
        gamma1_max=None if d.gamma1_max is None else float(d.gamma1_max),
        rtol=float(d.rtol),
        C_h_true=problem.C_h_true,
        C_h_source=problem.C_h_source,
        **fx,
    )
    out = _make_design(
        problem, syn.parameters, syn.certificate, syn.synthesized, syn.solver, argv, syn.objective
    )
    out = _with_eso(
        problem, out, progress=bool(simulate_options.get("progress", False)), budget=budget
    )
    if verify:
        from zihdesign.workflow._verify import verify_design

        out = verify_design(problem, out, max_memory=budget, **simulate_options)
    return out


def _check_tuning(problem: Problem, budget: Budget) -> None:
    """The eps line search simulates runs x horizon / T attempts per grid eps: bound it."""
    import math

    tun = problem.spec.tuning
    plant = problem.plant
    T = float(problem.spec.network.T)
    steps = math.ceil(float(tun.horizon) / T - 1e-9)
    states = plant.relative_degree + len(plant.zero_states)
    given_eps = problem.spec.design.eps is not None
    budget.tuning(
        runs=int(tun.runs),
        steps=float(steps),
        agents=problem.graph.n,
        states=states,
        grid=1 if given_eps else len(tun.eps_grid),
    )


def _with_eso(
    problem: Problem,
    d: Design,
    *,
    progress: bool = False,
    tune: bool = True,
    budget: Budget | None = None,
) -> Design:
    """Strict-feedback designs also carry the ESO: l, the saturation bounds M and eps.

    eps and M are not certified by the theorems (Remark 3): M comes from an NLP over
    the operating set plus simulated envelopes, eps from the seeded Monte-Carlo line
    search of docs/eso-tuning.md; both are reported in ``extras["eso"]``.
    """
    if problem.spec.plant is None or problem.spec.plant.get("type") != "strict-feedback":
        return d
    from dataclasses import replace

    from zihdesign.workflow._tuning import eso_design

    if not tune and problem.spec.design.eps is None:
        return d
    _check_tuning(problem, budget or Budget())
    eso = eso_design(problem, d.parameters, progress=progress)
    return replace(d, extras={**d.extras, "eso": eso})


def check(
    spec: Spec | str | Path | dict,
    *,
    argv: list[str] | None = None,
    max_memory: Budget | str | int | None = None,
) -> Design:
    """Certify the parameters a spec gives, synthesizing nothing.

    Missing parameters are an error (use :func:`design` to synthesize them); for
    Theorems 2/3 eps0 may be left out when c and gamma1 are given (it follows from (98)).
    ``max_memory`` bounds the graph (default 4 GiB).
    """
    budget = Budget.of(max_memory)
    problem = build_problem(spec, max_memory=budget)
    fx = _fixed(problem)
    missing = [name for name in ("K", "c", "beta0") if fx[name] is None]
    if fx["one_minus_gamma1"] is None:
        if problem.theorem != "1" and fx["eps0"] is not None and fx["c"] is not None:
            fx["one_minus_gamma1"] = (
                (1 - fx["eps0"])
                * fx["c"]
                * float(problem.spec.network.T)
                * problem.spectrum.lambda2
            )
        else:
            missing.append("gamma1")
    if missing:
        where = {"K": "network.K"}.get(missing[0], f"design.{missing[0]}")
        raise SpecError(
            f"certify needs every parameter; missing: {', '.join(missing)} "
            "(run `zihdesign design` to synthesize them)",
            field=where,
        )
    params = ProtocolParameters(
        T=float(problem.spec.network.T),
        K=int(fx["K"]),
        c=fx["c"],
        one_minus_gamma1=fx["one_minus_gamma1"],
        beta0=fx["beta0"],
        C_h=problem.C_h,
        k=problem.k,
        eps0=fx["eps0"] if problem.theorem != "1" else None,
    )
    if problem.theorem == "1" and fx["eps0"] is not None:
        raise SpecError("eps0 belongs to Theorems 2 and 3", field="design.eps0")
    margin = problem.spec.design.margin
    cert = certify(
        params,
        problem.spectrum,
        theorem=problem.theorem,
        C_h_true=problem.C_h_true,
        C_h_source=problem.C_h_source,
        margin=0.0 if margin is None else float(margin),
    )
    return _with_eso(
        problem, _make_design(problem, params, cert, (), {}, argv), tune=False, budget=budget
    )


def normal_form(spec: Spec | str | Path | dict) -> dict:
    """The normal form (32) of a strict-feedback spec's plant.

    Returns ``{"rho": [...], "F": "...", "F0": [...], "inverse": {...}}`` with
    expressions in sympy syntax (rho in the original states; F and F0 in rho1..rhor,
    the zero states, disturbances and parameters).
    """
    spec = _as_spec(spec)
    if spec.plant is None or spec.plant.get("type") != "strict-feedback":
        raise SpecError(
            'normal-form needs a [plant] with type = "strict-feedback"', field="plant.type"
        )
    from zihdesign.plant._strict_feedback import StrictFeedbackPlant

    _check_chain_sizes(spec)
    graph = build_graph(spec.graph)
    plant = StrictFeedbackPlant.from_table(spec.plant, n_agents=graph.n, where="plant")
    return plant.normal_form_dict()


def pareto(
    spec: Spec | str | Path | dict,
    *,
    K_max: int | None = None,
    shrink: float = 1e3,
    max_memory: Budget | str | int | None = None,
) -> ParetoTable:
    """The certified Pareto table K = 1..K_max (bits against the fastest gamma1).

    ``K_max`` is bounded by :data:`zihdesign._core.budget.MAX_PARETO_K` (one synthesis per K).
    """
    spec = _as_spec(spec)
    if K_max is not None:
        check_pareto(K_max)
    problem = build_problem(spec, max_memory=max_memory)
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
    )

"""The problem a spec poses, built once: graph, spectrum, plant, gains, C_h, attack model.

:func:`build_problem` is the only place in zihdesign where a spec becomes objects; every
workflow function (design, check, normal form, Pareto table, simulation, eps tuning and
the studies) takes either a spec or a ready :class:`Problem` and works on the latter, so
one command parses the spec, builds the graph, solves the spectrum, derives the normal
form and bounds C_h once each.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign._core.budget import Budget, check_chain
from zihdesign.dos import DosModel, NoDos, make_dos_model
from zihdesign.errors import SpecError
from zihdesign.eso import EsoBounds, eso_bounds
from zihdesign.gains import (
    choose_discrete_k,
    choose_hurwitz_k,
    validate_discrete_k,
    validate_hurwitz_k,
)
from zihdesign.graph import Graph, LinkFailureFamily, Spectrum, family, link_failure_family
from zihdesign.plant._initial import InitialSet, sup_abs_linear_over_box
from zihdesign.plant._linear import LinearPlant, warn_if_trivial
from zihdesign.spec import Spec
from zihdesign.workflow._beyond import BeyondSetup, beyond_setup
from zihdesign.workflow._native import spec_or_keywords, to_spec

__all__ = [
    "DEFAULT_STEPS",
    "BoxGraph",
    "Problem",
    "as_problem",
    "box_spectrum",
    "build_graph",
    "build_problem",
    "ch_bound",
    "check_chain_sizes",
    "dos_model",
    "with_link_failures",
]

#: Attempts simulated when neither the spec nor the caller says.
DEFAULT_STEPS = 400


class BoxGraph:
    """``Problem.graph`` of a spec that gives ``[graph] spectral_box``: no concrete graph.

    The design and its certificate need only the box's spectrum; everything that needs
    one graph (simulation, eps tuning, campaigns, drawing it) reaches for an attribute
    of it and gets a :class:`~zihdesign.errors.SpecError` naming ``graph.spectral_box``
    instead of a design for a graph that was never given.
    """

    def __init__(self, spectrum: Spectrum) -> None:
        object.__setattr__(self, "_spectrum", spectrum)

    def __getattr__(self, name: str):
        raise _no_graph(object.__getattribute__(self, "_spectrum"))

    def __bool__(self) -> bool:
        return False

    def __repr__(self) -> str:
        return f"BoxGraph({object.__getattribute__(self, '_spectrum')!r})"


def _no_graph(s: Spectrum) -> SpecError:
    return SpecError(
        f"[graph] spectral_box stands for every graph of N = {s.n} agents with lambda2 >= "
        f"{s.lambda2:g}, lambda_N <= {s.lambda_max:g}, d* <= {s.max_degree:g}, not for one: "
        "simulations, eps tuning, campaigns, C exports and graph drawings need a concrete "
        "graph (give edges, adjacency or family)",
        field="graph.spectral_box",
    )


def box_spectrum(section) -> Spectrum | None:
    """The spectral box of a ``[graph]`` section (None when it gives a concrete graph)."""
    b = getattr(section, "spectral_box", None)
    if b is None:
        return None
    return Spectrum.box(b.N, float(b.lambda2_min), float(b.lambda_max_max),
                        float(b.max_degree_max))


@dataclass(frozen=True, eq=False)
class Problem:
    """Everything a spec determines before any synthesis, built once by :func:`build_problem`.

    Attributes
    ----------
    spec : Spec
    graph : Graph or BoxGraph
        A :class:`BoxGraph` (any use of it is a SpecError) for ``[graph] spectral_box``.
    spectrum : Spectrum
        lambda2, lambda_N, d* of ``graph`` (the one eigensolve), or the spectral box
        (``method = "box"``).
    plant : LinearPlant or StrictFeedbackPlant or None
        A strict-feedback plant carries its normal form (32), derived when it was built.
    canonical : object or None
        The linear plant's canonical form (99).
    k : tuple of float
        The h-gains (given, or chosen by the documented default).
    k_choice : dict or None
        How k was chosen (poles, method).
    theorem : str
    initial : InitialSet
    C_h_true : float or None
        sup ``|h_i(0)|`` over the initial states or set (bounded once, by :func:`ch_bound`).
    C_h_source : str
    dos : DosModel
        The spec's ``[dos]`` attack (:class:`~zihdesign.dos.NoDos` without one).
    dos_table : dict
        The ``[dos]`` table as recorded in simulation.json (``{"model": "none"}``
        without one).
    budget : Budget
        The memory budget the problem was checked against; later stages (tuning,
        simulation) use it unless given another.
    family : LinkFailureFamily or None
        ``[design] tolerate_link_failures = k >= 1``: every graph left by at most k link
        failures with its own spectrum (``spectrum`` stays the full graph's); the design
        is synthesized against ``family.envelope`` and certified for every member.
    """

    spec: Spec
    graph: Graph | BoxGraph
    spectrum: Spectrum
    plant: Any
    canonical: Any
    k: tuple[float, ...]
    k_choice: dict | None
    theorem: str
    initial: InitialSet
    C_h_true: float | None
    C_h_source: str
    dos: DosModel = field(default_factory=NoDos)
    dos_table: dict = field(default_factory=lambda: {"model": "none"})
    budget: Budget = field(default_factory=Budget, repr=False)
    family: LinkFailureFamily | None = None
    #: ``[dos] per_link`` / ``[graph] switching`` (not covered by Theorems 1-3), checked;
    #: None when the spec asks for neither (docs/beyond.md).
    beyond: BeyondSetup | None = None

    @property
    def has_graph(self) -> bool:
        """False for ``[graph] spectral_box``: no concrete graph to simulate or draw."""
        return not isinstance(self.graph, BoxGraph)

    @property
    def design_spectrum(self) -> Spectrum:
        """The spectrum the synthesis designs against: the family's envelope, else
        ``spectrum``."""
        return self.spectrum if self.family is None else self.family.envelope

    @property
    def C_h(self) -> float:
        """The C_h in force: the given one if any, else the true bound."""
        given = self.spec.initial.C_h if self.spec.initial else None
        if given is not None:
            return float(given)
        if self.C_h_true is None:
            raise SpecError("give initial.C_h or initial states / box", field="initial")
        return float(self.C_h_true)

    @property
    def plant_type(self) -> str | None:
        """``"linear"``, ``"strict-feedback"`` or None (no ``[plant]``)."""
        return self.spec.plant.get("type") if self.spec.plant is not None else None

    @property
    def states_per_agent(self) -> int:
        """Simulated states per agent: chain and zero states, or the linear order r."""
        if self.plant_type == "strict-feedback":
            return self.plant.relative_degree + len(self.plant.zero_states)
        if self.canonical is not None:
            return int(self.canonical.r)
        return len(self.k) + 1

    @property
    def T(self) -> float:
        """The sampling period ``[network] T``."""
        return float(self.spec.network.T)

    def steps(self, steps: int | None = None) -> int:
        """Attempts a simulation runs: ``steps``, else ``[simulate] steps``, else
        ``[simulate] horizon / T`` rounded up, else :data:`DEFAULT_STEPS`."""
        if steps is not None:
            return int(steps)
        sim = self.spec.simulate
        if sim.steps is None and sim.horizon is not None:
            return math.ceil(float(sim.horizon) / self.T)
        return int(sim.steps or DEFAULT_STEPS)

    @property
    def eso_horizon(self) -> float:
        """The span the ESO's disturbance ranges must cover: the tuning runs' horizon
        and the verification's (``[simulate] horizon``, else its attempts x T)."""
        sim = self.spec.simulate
        simulated = (
            float(sim.horizon) if sim.horizon is not None else (sim.steps or DEFAULT_STEPS) * self.T
        )
        return max(float(self.spec.tuning.horizon), simulated)

    def eso_bounds(self, **kw: Any) -> EsoBounds:
        """The ESO bounds M of this strict-feedback problem with the spec's defaults.

        :func:`zihdesign.eso.eso_bounds` on this problem's plant, initial set, k, T and
        ESO horizon; keywords (``k``, ``margin``, ``given``, ``horizon``, ``warn``, ...)
        override the spec's ``[tuning] M_margin``, ``[design] M`` and so on (see
        :func:`eso_bounds_of`).
        """
        return eso_bounds_of(self, **kw)

    @cached_property
    def normal_form(self) -> dict | None:
        """The normal form (32) of a strict-feedback plant as text (None otherwise).

        Printed from the plant's derived normal form; nothing is derived again.
        """
        if self.plant_type != "strict-feedback":
            return None
        return self.plant.normal_form_dict()


def as_problem(
    spec: Problem | Spec | str | Path | Mapping, *, max_memory: Budget | str | int | None = None
) -> Problem:
    """``spec`` itself when it is a :class:`Problem`, else :func:`build_problem` of it.

    A dict may hold native objects (:func:`~zihdesign.workflow._native.native_spec`).

    A ready problem keeps the budget it was built with unless ``max_memory`` is given.
    """
    if isinstance(spec, Problem):
        if max_memory is not None:
            return replace(spec, budget=Budget.of(max_memory))
        return spec
    return _build(to_spec(spec), Budget.of(max_memory))


def with_link_failures(problem: Problem, k: int | None) -> Problem:
    """``problem`` tolerating ``k`` link failures (``--tolerate-link-failures``).

    None keeps the spec's ``[design] tolerate_link_failures``. The spec is updated too,
    so the design records (and remakes) what it was certified for.

    Raises
    ------
    SpecError
        ``k`` is not an integer >= 0.
    GraphError
        The edge connectivity does not exceed ``k``, or the family is over the
        enumeration bound (:func:`~zihdesign.graph.link_failure_family`).
    """
    if k is None or k == problem.spec.design.tolerate_link_failures:
        return problem
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise SpecError(
            f"must be an integer >= 0 (edges that may fail), got {k!r}",
            field="design.tolerate_link_failures",
        )
    _no_failures_in_a_box(problem.spectrum, int(k))
    design = problem.spec.design.model_copy(update={"tolerate_link_failures": int(k)})
    spec = problem.spec.model_copy(update={"design": design})
    return replace(problem, spec=spec, family=_family(problem.graph, int(k), problem.spectrum))


def _family(graph: Graph, k: int, spectrum: Spectrum) -> LinkFailureFamily | None:
    _no_failures_in_a_box(spectrum, k)
    return None if k == 0 else link_failure_family(graph, k, spectrum=spectrum)


def _no_failures_in_a_box(spectrum: Spectrum, k: int) -> None:
    if k and spectrum.method == "box":
        raise SpecError(
            "a spectral box has no edges to fail; lower its lambda2_min instead (every graph "
            "left by the failures must lie in the box)",
            field="design.tolerate_link_failures",
        )


def dos_model(table: Mapping[str, Any] | None, *, where: str = "dos") -> tuple[DosModel, dict]:
    """The attack model of a ``[dos]`` table and the table as recorded.

    The one place a spec's DoS table becomes a model: no table means no attack
    (:class:`~zihdesign.dos.NoDos`, recorded as ``{"model": "none"}``).
    """
    if table is None:
        return NoDos(), {"model": "none"}
    # ``per_link`` says how the model is drawn (once per link, docs/beyond.md), not
    # which model: the model never sees it, the recorded table keeps it
    model = {k: v for k, v in dict(table).items() if k != "per_link"}
    return make_dos_model(model, where=where), dict(table)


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
    """The graph of a ``[graph]`` section (its size checked against the budget first).

    Raises
    ------
    SpecError
        The section gives a spectral box: no concrete graph (field ``graph.spectral_box``).
    """
    budget = Budget.of(max_memory)
    box = box_spectrum(section)
    if box is not None:
        raise _no_graph(box)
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


def check_chain_sizes(spec: Spec) -> None:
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


def _linear_plant(table: dict, T: float):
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
    spec: Spec | str | Path | Mapping | None = None,
    *,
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
) -> Problem:
    """Validate a spec and compute everything that does not need an optimizer.

    Parameters
    ----------
    spec : Spec, path, TOML text or dict
        A dict may hold native objects: a networkx graph, a python-control plant, numpy
        arrays (docs/api.md, "Native inputs").
    max_memory : int or str, optional
        Bytes or a size text such as ``"8GiB"`` (default 4 GiB): bounds the graph here,
        and the eps tuning and simulations of the problem later; the chain length is
        bounded too (see docs/spec.md, "Budgets").
    name, graph, network, T, K, levels, bits, plant, initial, design, dos, simulate, baseline, tuning : optional
        The spec in keyword form instead of ``spec``: each top-level table by its name
        (native objects accepted as in a dict), and T, K, levels, bits as keys of
        ``[network]``. Giving both ``spec`` and keywords is a :class:`SpecError`.

    Returns
    -------
    Problem
        Pass it to :func:`~zihdesign.design`, :func:`~zihdesign.check`,
        :func:`~zihdesign.simulate`, ... instead of the spec to build nothing again.
    """
    spec = spec_or_keywords(
        spec, "build_problem", name=name, graph=graph, network=network, T=T, K=K,
        levels=levels, bits=bits, plant=plant, initial=initial, design=design, dos=dos,
        simulate=simulate, baseline=baseline, tuning=tuning,
    )
    if isinstance(spec, Problem):
        return as_problem(spec, max_memory=max_memory)
    return _build(to_spec(spec), Budget.of(max_memory))


def _build(spec: Spec, budget: Budget) -> Problem:
    """The problem of a validated spec (see :func:`build_problem`)."""
    check_chain_sizes(spec)
    # certify and design do not sample the attack, but a [dos] they ignore is a mistake
    # the user should hear about before trusting the certificate: built (and checked) here
    dos, dos_table = dos_model(spec.dos)
    spectrum = box_spectrum(spec.graph)
    if spectrum is not None:
        graph: Graph | BoxGraph = BoxGraph(spectrum)
    else:
        graph = build_graph(spec.graph, max_memory=budget)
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

            plant = StrictFeedbackPlant.from_table(spec.plant, n_agents=spectrum.n, where="plant")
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
    k, k_choice = _gains(spec, ptype, r, canonical, spectrum.n)
    if r is None and k:
        r = len(k) + 1
    if r is not None and k and len(k) != r - 1:
        raise SpecError(
            f"k needs r - 1 = {r - 1} entries for r = {r} states, got {len(k)}", field="design.k"
        )
    initial = (
        InitialSet.from_section(
            spec.initial, n_agents=spectrum.n, n_states=_initial_dim(plant, ptype, r)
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
        C_h_true, source = ch_bound(plant, canonical, k, initial)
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
        dos,
        dos_table,
        budget,
        _family(graph, spec.design.tolerate_link_failures, spectrum),
        beyond_setup(spec, graph),
    )


def _initial_dim(plant, ptype, r) -> int | None:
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


def ch_bound(plant, canonical, k, initial: InitialSet) -> tuple[float, str]:
    """sup_i ``|h_i(0)|`` over the initial states or box, and what it was taken over.

    The one C_h bound of a problem (called once, by :func:`build_problem`): linear in
    x(0) for linear agents and for strict-feedback agents given in normal-form
    coordinates or with a linear coordinate change; an interval branch-and-bound upper
    bound otherwise.
    """
    if plant is not None and hasattr(plant, "relative_degree"):
        return _sup_abs_h_strict_feedback(plant, k, initial)
    return initial.sup_abs_linear(_h_weights(canonical, k))


def _sup_abs_h_strict_feedback(plant, k, initial: InitialSet) -> tuple[float, str]:
    """sup_i ``|h_i(0)|`` for strict-feedback agents (h = [k, 1] . rho, eq. (2)).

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
        return sup_abs_linear_over_box(kk, initial.box[:r]), "the initial box (normal form)"
    if initial.states is not None:
        h = plant.h_from_x(kk[:-1], initial.states[:, :r], P if P.size else None)
        return float(np.max(np.abs(h))), "the initial states"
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


def eso_bounds_of(
    problem, *, k=None, margin=None, given=None, horizon=None, **kw
) -> EsoBounds:
    """:func:`zihdesign.eso.eso_bounds` of a strict-feedback problem, with the spec's defaults.

    ``k`` defaults to ``problem.k``, ``margin`` to ``[tuning] M_margin``, ``given`` to
    ``[design] M`` (``()`` ignores it) and the zero box to ``[initial] zero_box``. The
    disturbance ranges span the largest of ``[tuning] horizon``, the simulated horizon
    (``[simulate] horizon``, else ``steps * T``) and ``horizon``, so they cover the tuning
    runs and the verification runs. Other keywords go to ``eso_bounds``.
    """
    spec = problem.spec
    return eso_bounds(
        problem.plant,
        problem.initial,
        problem.k if k is None else k,
        T=problem.T,
        horizon=max(problem.eso_horizon, float(horizon or 0.0)),
        margin=float(spec.tuning.M_margin if margin is None else margin),
        given=spec.design.M if given is None else given,
        zero_box=spec.initial.zero_box if spec.initial is not None else None,
        **kw,
    )

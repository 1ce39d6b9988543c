"""Link-weight co-design: the SDP over the weights of a given edge set, and the outer search.

Every condition of Theorems 1-3 sees the graph only through lambda2, lambda_N and d* of
the weighted Laplacian ``L(w) = sum_e w_e a_e a_e^T``, and only through the scale-free
shape ``q = lambda2 / lambda_N`` and ``delta = d* / lambda_N`` (c absorbs the scale). For a
fixed ``delta_max`` the SDP below maximises ``s`` subject to

    L(w) + 11^T/N  >=  s (I - 11^T/N),     L(w) <= I,     deg_i(w) <= delta_max,
    w >= 0,   lo t <= w_e <= hi t,   deg_i(w) <= D t,   t >= 0,

(``>=`` in the PSD order; the ``11^T/N`` term lifts the consensus direction to eigenvalue 1
so that both cones have an interior, and the last three lines are the optional per-edge
bounds and degree budget, homogeneous in a scale ``t`` because only the shape matters).
Its value ``R(delta_max)`` bounds ``max {q : d*/lambda_N <= delta_max}`` from above, and the
weights it returns are a graph whose true ``(q, delta)`` is recomputed from scratch.
:func:`search_weights` evaluates the caller's design objective on the candidates of a
grid of ``delta_max`` in ``[1/2, 1]`` (``lambda_N / 2 <= d* <= lambda_N`` always) and keeps
the best; the derivation is in docs/codesign.md.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from decimal import ROUND_FLOOR, Decimal
from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign._core.budget import Budget
from zihdesign.errors import GraphError, InfeasibleError, SolverError, SpecError
from zihdesign.graph import Graph, Spectrum
from zihdesign.synthesis._theorem1 import SolverLog

__all__ = [
    "MAX_CODESIGN_AGENTS",
    "MAX_CODESIGN_EDGES",
    "WeightCandidate",
    "WeightSearch",
    "check_codesign_size",
    "search_weights",
    "weight_sdp",
]

#: Largest N of a weight SDP: two N x N semidefinite cones. Clarabel needs ~7 s at
#: N = 60 (280 edges) and ~80 s at N = 100 (510 edges) per SDP on one core, and a search
#: solves ~10 of them: N = 100 is ~13 minutes already.
MAX_CODESIGN_AGENTS = 100
#: Largest edge count of a weight SDP (one variable per edge).
MAX_CODESIGN_EDGES = 5000
#: Weights below this fraction of the largest one are the solver's zeros: the edge is
#: dropped (when no lower bound keeps it) unless that would disconnect the graph.
ZERO_WEIGHT = 1e-7
#: Grid points of delta_max strictly between 1/2 and the unconstrained optimum's delta.
GRID = 6
#: Refinement rounds around the best grid point (two SDPs each).
REFINE = 2


def check_codesign_size(n: int, edges: int) -> None:
    """Refuse a weight SDP too large to solve in minutes (field ``design.weights``)."""
    Budget.count(
        "design.weights",
        f"agents of the weight SDP (two {n} x {n} semidefinite cones)",
        n,
        MAX_CODESIGN_AGENTS,
        'use weights = "given", or co-design the weights of a smaller subgraph',
    )
    Budget.count(
        "design.weights",
        "edges of the weight SDP (one variable each)",
        edges,
        MAX_CODESIGN_EDGES,
        'use weights = "given" on a graph this dense',
    )


@dataclass(frozen=True)
class WeightCandidate:
    """One point of the outer search: the SDP at ``delta_max`` and the graph it gives.

    Attributes
    ----------
    delta_max : float or None
        The degree bound of the SDP (``d* <= delta_max`` with ``lambda_N <= 1``); None
        for the uniform weights.
    status : str
        cvxpy's status of the solve (``optimal``, ``optimal_inaccurate``, ...), or
        ``given`` for the uniform weights.
    sdp_value : float or None
        ``s``: the SDP's lower bound on lambda2 at lambda_N <= 1.
    weights : tuple of float
        The weights in edge order, scaled to the final units (empty if none).
    q, delta : float
        lambda2 / lambda_N and d* / lambda_N of those weights, recomputed by
        :func:`zihdesign.graph.laplacian_spectrum`.
    score : tuple
        The caller's objective (smaller is better); ``(inf,)`` when it has no design.
    note : str
        Why a candidate was not scored (disconnected, infeasible design), else empty.
    """

    delta_max: float | None
    status: str
    sdp_value: float | None
    weights: tuple[float, ...]
    q: float
    delta: float
    score: tuple
    note: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "delta_max": self.delta_max,
            "status": self.status,
            "sdp_value": self.sdp_value,
            "q": self.q,
            "delta": self.delta,
            # JSON has no infinity: an unscored candidate's entries are null
            "score": [float(x) if math.isfinite(x) else None for x in self.score],
            "note": self.note,
        }


@dataclass(frozen=True)
class WeightSearch:
    """The outcome of :func:`search_weights`.

    Attributes
    ----------
    edges : tuple of (int, int)
        The spec's edges, 1-based, in the order of every weight vector.
    weights : tuple of float
        The chosen weights (0 for an edge the optimum drops).
    best : WeightCandidate
    uniform : WeightCandidate
        The uniform weights, scored the same way.
    candidates : tuple of WeightCandidate
        Every SDP point of the search, in the order solved.
    upper_bound_q : float
        The SDP value at ``delta_max = 1``: no weights on these edges reach a larger
        lambda2 / lambda_N.
    solver : dict
        Calls and statuses, as in the synthesis's :class:`SolverLog`.
    """

    edges: tuple[tuple[int, int], ...]
    weights: tuple[float, ...]
    best: WeightCandidate
    uniform: WeightCandidate
    candidates: tuple[WeightCandidate, ...]
    upper_bound_q: float
    solver: dict = field(default_factory=dict)

    @property
    def uniform_optimal(self) -> bool:
        """Whether no candidate scored strictly better than the uniform weights."""
        return self.best is self.uniform

    def weighted_edges(self) -> list[list]:
        """``[[i, j, w], ...]`` of the chosen weights (edges of weight 0 left out)."""
        return [
            [i, j, w] for (i, j), w in zip(self.edges, self.weights, strict=True) if w > 0
        ]

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``codesign.search`` block of design.json)."""
        return {
            "uniform_optimal": self.uniform_optimal,
            "upper_bound_q": self.upper_bound_q,
            "best": self.best.to_dict(),
            "uniform": self.uniform.to_dict(),
            "candidates": [c.to_dict() for c in self.candidates],
            "solver": dict(self.solver),
        }

    def __repr__(self) -> str:
        return (
            f"WeightSearch(edges={len(self.edges)}, q={self.best.q:.6g} (uniform "
            f"{self.uniform.q:.6g}), delta={self.best.delta:.6g} (uniform "
            f"{self.uniform.delta:.6g}), uniform_optimal={self.uniform_optimal})"
        )


def _incidence(n: int, edges: Sequence[tuple[int, int]]) -> tuple[sp.csc_array, sp.csr_array]:
    """vec(L(w)) = Phi w (row-major) and deg(w) = D w, for 0-based edges."""
    rows, cols, vals = [], [], []
    for k, (i, j) in enumerate(edges):
        for r, c, v in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
            rows.append(r * n + c)
            cols.append(k)
            vals.append(v)
    phi = sp.csc_array((vals, (rows, cols)), shape=(n * n, len(edges)))
    ends = [e[0] for e in edges] + [e[1] for e in edges]
    deg = sp.csr_array((np.ones(2 * len(edges)), (ends, list(range(len(edges))) * 2)),
                       shape=(n, len(edges)))
    return phi, deg


def weight_sdp(
    n: int,
    edges: Sequence[tuple[int, int]],
    delta_max: float,
    *,
    bounds: tuple[float, float] | None = None,
    max_degree: float | None = None,
    log: Any = None,
) -> tuple[str, float, np.ndarray | None]:
    """Solve the weight SDP at one degree bound (module docstring; docs/codesign.md).

    Parameters
    ----------
    n : int
        Number of agents N.
    edges : sequence of (i, j)
        0-based agent pairs, each once.
    delta_max : float
        The bound on every weighted degree at ``lambda_N <= 1``, in [1/2, 1].
    bounds : (lo, hi), optional
        Per-edge weight bounds (only their ratio matters: the scale is free).
    max_degree : float, optional
        Per-agent budget on the weighted degree, in the units of ``bounds``.
    log : SolverLog, optional
        Records the status of every call.

    Returns
    -------
    (status, s, w)
        cvxpy's status, the optimal ``s`` and the normalized weights (``lambda_N <= 1``);
        ``w`` is None unless the status is optimal or optimal_inaccurate.

    Raises
    ------
    SolverError
        Clarabel failed twice (status unknown: never reported as infeasible).
    """
    import cvxpy as cp

    phi, deg = _incidence(n, edges)
    e = len(edges)
    w = cp.Variable(e, nonneg=True)
    s = cp.Variable()
    lap = cp.reshape(phi @ w, (n, n), order="C")
    ones = np.full((n, n), 1.0 / n)
    proj = np.eye(n) - ones
    cons = [lap + ones - s * proj >> 0, np.eye(n) - lap >> 0]
    if delta_max < 1:  # d* <= lambda_N <= 1 always: delta_max = 1 binds nothing
        cons.append(deg @ w <= delta_max)
    if bounds is not None or max_degree is not None:
        t = cp.Variable(nonneg=True)
        if bounds is not None:
            lo, hi = bounds
            if lo > 0:
                cons.append(w >= lo * t)
            if math.isfinite(hi):
                cons.append(w <= hi * t)
        if max_degree is not None:
            cons.append(deg @ w <= max_degree * t)
    prob = cp.Problem(cp.Maximize(s), cons)
    status = "solver_error"
    for attempt, opts in enumerate(
        ({}, {"max_iter": 400, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10})
    ):
        if attempt and log is not None:
            log.retries += 1
        try:
            with warnings.catch_warnings():
                # an inaccurate status is handled below (retried, then reported)
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=cp.CLARABEL, **opts)
            status = str(prob.status)
        except cp.SolverError:
            status = "solver_error"
        if log is not None:
            log.record(status)
        if status == cp.OPTIMAL and w.value is not None:
            return status, float(s.value), np.maximum(np.asarray(w.value, dtype=float), 0.0)
    if status == cp.OPTIMAL_INACCURATE and w.value is not None:
        return status, float(s.value), np.maximum(np.asarray(w.value, dtype=float), 0.0)
    raise SolverError(
        f"Clarabel failed on the weight SDP at d*/lambda_N <= {delta_max:.6g} (status "
        f"{status}); status unknown (not infeasible). Try weights = \"given\" or looser "
        "design.weight_bounds",
        field="design.weights",
    )


def _scaled(
    w: np.ndarray, deg: sp.csr_array, bounds: tuple[float, float] | None, budget: float | None
) -> np.ndarray:
    """The weights in final units: the largest weight 1 if allowed, else the nearest scale."""
    top = float(w.max())
    if not top > 0:
        return w
    lo_k, hi_k = 0.0, math.inf
    if bounds is not None:
        lo, hi = bounds
        pos = w[w > 0]
        if lo > 0:
            lo_k = lo / float(pos.min())
        hi_k = hi / top
    if budget is not None:
        hi_k = min(hi_k, budget / float((deg @ w).max()))
    kappa = min(max(1.0 / top, lo_k), hi_k)
    out = w * kappa
    if bounds is not None:
        # the SDP's ratio constraints hold to solver tolerance: clip the last digits
        out = np.where(out > 0, np.clip(out, bounds[0], bounds[1]), 0.0)
    return out


def _round6(w: np.ndarray, bounds: tuple[float, float] | None) -> np.ndarray:
    """Six significant digits, rounded down (a degree budget stays met), kept in bounds."""
    out = np.array([_down6(x) for x in w])
    if bounds is not None:
        out = np.where(out > 0, np.clip(out, bounds[0], bounds[1]), 0.0)
    return out


def _down6(x: float) -> float:
    # exact decimal arithmetic: float division by 1e-5 would round 1.0 down to 0.99999
    if not x > 0:
        return 0.0
    d = Decimal(x)
    q = d.quantize(Decimal(1).scaleb(d.adjusted() - 5), rounding=ROUND_FLOOR)
    return float(q)  # q <= x and x is a double: the nearest double to q is <= x


def _violation(
    w: np.ndarray, deg: sp.csr_array, bounds: tuple[float, float] | None, budget: float | None
) -> str:
    """Which constraint the final weights break (solver tolerance, or uniform weights
    that no scale fits), else empty."""
    pos = w[w > 0]
    if bounds is not None and (
        (bounds[0] > 0 and (pos.size < w.size or float(pos.min()) < bounds[0]))
        or float(w.max()) > bounds[1]
    ):
        return f"outside weight_bounds [{bounds[0]:g}, {bounds[1]:g}]"
    if budget is not None and float((deg @ w).max()) > budget * (1 + 1e-12):
        return f"a weighted degree exceeds max_degree = {budget:g}"
    return ""


def _figures(n: int, edges1: Sequence[tuple[int, int]], w: np.ndarray) -> tuple[Graph, Spectrum]:
    g = Graph.from_edges(
        [(i, j, float(x)) for (i, j), x in zip(edges1, w, strict=True) if x > 0], n=n,
        name="co-designed weights", where="design.weights",
    )
    return g, g.spectrum()


def search_weights(
    graph: Graph,
    score: Callable[[Spectrum], tuple],
    *,
    bounds: tuple[float, float] | None = None,
    max_degree: float | None = None,
    grid: int = GRID,
    refine: int = REFINE,
    log: Any = None,
) -> WeightSearch:
    """Choose nonnegative weights on ``graph``'s edges that minimise ``score``.

    Parameters
    ----------
    graph : Graph
        Its edge set is kept (no edge is added; an edge may get weight 0 unless a lower
        bound keeps it); its weights are ignored.
    score : callable
        Spectrum -> tuple, smaller is better (the design objective of the synthesis run
        on that spectrum; ``(inf,)`` when nothing is certified). It is evaluated on the
        spectrum recomputed from each candidate's weights, never on the SDP's figures.
    bounds : (lo, hi), optional
        Per-edge bounds ``0 <= lo <= w_e <= hi``.
    max_degree : float, optional
        Per-agent budget on the weighted degree.
    grid : int
        delta_max points strictly between 1/2 and the unconstrained optimum's delta.
    refine : int
        Rounds of two more SDPs each, halfway between the best point and its neighbours.
    log : SolverLog, optional

    Returns
    -------
    WeightSearch

    Raises
    ------
    SpecError
        Bounds or budget that no positive weights meet (field ``design.weight_bounds`` /
        ``design.max_degree``), or a graph over the SDP budget.
    SolverError
        A solver failure (status unknown, never infeasible, never uniform in its place).
    InfeasibleError
        No candidate and not the uniform weights (if they fit the bounds) has a finite
        score; the message says that only these weightings were tried.
    """
    log = log if log is not None else SolverLog()
    n = graph.n
    edges1 = tuple((i, j) for i, j, _ in graph.edges())
    edges0 = [(i - 1, j - 1) for i, j in edges1]
    check_codesign_size(n, len(edges0))
    _, deg = _incidence(n, edges0)
    if bounds is not None and max_degree is not None:
        lo_deg = float((deg @ np.full(len(edges0), bounds[0])).max())
        if lo_deg > max_degree:
            raise SpecError(
                f"max_degree = {max_degree:g} is below the degree {lo_deg:g} that the lower "
                f"weight bound {bounds[0]:g} forces on the busiest agent; raise max_degree "
                "or lower weight_bounds[0]",
                field="design.max_degree",
            )

    def candidate(
        delta_max: float | None, status: str, value: float | None, w: np.ndarray
    ) -> WeightCandidate:
        w = np.asarray(w, dtype=float)
        keep = bounds is not None and bounds[0] > 0
        if not keep:
            tiny = w < ZERO_WEIGHT * float(w.max())
            w = np.where(tiny, 0.0, w)
        exact = _scaled(w, deg, bounds, max_degree)
        w = _round6(exact, bounds)
        if max_degree is not None and float((deg @ w).max()) > max_degree:
            # rounding lifted a degree over the budget: keep the unrounded weights, whose
            # degrees meet it to the last bit or so (the scale was set by it)
            w = exact
        try:
            _, spec = _figures(n, edges1, w)
        except GraphError as exc:
            return WeightCandidate(delta_max, status, value, tuple(map(float, w)), 0.0, 1.0,
                                   (math.inf,), f"not a usable graph: {exc}")
        q = spec.lambda2 / spec.lambda_max
        dl = spec.max_degree / spec.lambda_max
        sc = tuple(score(spec))
        note = "" if math.isfinite(sc[0]) else "no certified design on this spectrum"
        broken = _violation(w, deg, bounds, max_degree)
        if broken:
            # reported with its figures, but it may not be chosen
            sc, note = (math.inf, *sc), broken
        return WeightCandidate(delta_max, status, value, tuple(map(float, w)), q, dl, sc, note)

    uniform = candidate(None, "given", None, np.ones(len(edges0)))
    cands: list[WeightCandidate] = []

    def solve(dm: float) -> None:
        status, value, w = weight_sdp(n, edges0, dm, bounds=bounds, max_degree=max_degree, log=log)
        cands.append(candidate(dm, status, value, w))

    solve(1.0)
    top = cands[0]
    upper = top.sdp_value
    # below the unconstrained optimum's delta lies the trade-off; above it nothing changes
    hi = min(max(top.delta, 0.5), 1.0)
    for k in range(grid, 0, -1):
        solve(0.5 + (hi - 0.5) * k / (grid + 1))
    for _ in range(refine):
        # the grid is coarse: halve the gaps beside the best point
        pts = sorted(cands, key=lambda c: c.delta_max)
        k = min(range(len(pts)), key=lambda i: pts[i].score)
        for nb in (k + 1, k - 1):
            if 0 <= nb < len(pts):
                solve(0.5 * (pts[k].delta_max + pts[nb].delta_max))
    best = min(cands, key=lambda c: c.score)
    # the uniform weights win ties: co-design must buy a strictly better objective
    if not best.score < uniform.score:
        best = uniform
    if not math.isfinite(best.score[0]):
        raise InfeasibleError(
            f"none of the {len(cands)} weightings the search proposed, nor uniform weights"
            + (f" ({uniform.note})" if uniform.note else "")
            + ", has a certified design (the synthesis run on each recomputed spectrum); "
            "relax the request (K, gamma1_max, margin) or the weight bounds",
            field="design.weights",
        )
    return WeightSearch(
        edges1,
        best.weights,
        best,
        uniform,
        tuple(cands),
        float(upper),
        log.to_dict(),
    )

"""The weight SDP against independent optima: grid searches with numpy eigenvalues and
closed forms (docs/codesign.md)."""

import itertools
import math

import numpy as np
import pytest

from zihdesign.errors import SolverError, SpecError
from zihdesign.graph import Graph
from zihdesign.synthesis import (
    MAX_CODESIGN_AGENTS,
    check_codesign_size,
    search_weights,
    weight_sdp,
)


def laplacian(n, edges, w):
    L = np.zeros((n, n))
    for (i, j), x in zip(edges, w, strict=True):
        L[i, i] += x
        L[j, j] += x
        L[i, j] -= x
        L[j, i] -= x
    return L


def grid_max_ratio(n, edges, steps):
    """max lambda2/lambda_N over a grid of weight ratios, the first weight fixed to 1
    (the ratio is scale-invariant), by batched numpy eigenvalues."""
    axis = np.linspace(0.02, 3.0, steps)
    best, arg = -1.0, None
    combos = np.array(list(itertools.product(axis, repeat=len(edges) - 1)))
    ws = np.hstack([np.ones((len(combos), 1)), combos])
    Ls = np.stack([laplacian(n, edges, w) for w in ws])
    ev = np.linalg.eigvalsh(Ls)
    q = ev[:, 1] / ev[:, -1]
    k = int(np.argmax(q))
    best, arg = float(q[k]), ws[k]
    return best, arg


@pytest.mark.parametrize(
    "n, edges",
    [
        (3, [(0, 1), (1, 2)]),  # path of 3
        (4, [(0, 1), (1, 2), (2, 3)]),  # path of 4
        (4, [(0, 1), (0, 2), (0, 3)]),  # star
        (4, [(0, 1), (1, 2), (0, 2), (2, 3)]),  # triangle with a pendant: non-uniform optimum
    ],
)
def test_sdp_value_is_the_grid_optimum_of_lambda2_over_lambda_n(n, edges):
    """At delta_max = 1 (no degree bound binds: d* <= lambda_N) the SDP value is
    max lambda2/lambda_N over all weights; a fine grid (independent) must not beat it and
    must come within its resolution."""
    status, s, w = weight_sdp(n, edges, 1.0)
    assert status == "optimal"
    grid, _ = grid_max_ratio(n, edges, 60 if len(edges) <= 3 else 24)
    assert grid <= s * (1 + 1e-6)
    assert grid >= s * (1 - 2e-2)
    ev = np.linalg.eigvalsh(laplacian(n, edges, w))
    assert ev[1] / ev[-1] == pytest.approx(s, rel=1e-5)  # the weights achieve the value


def test_triangle_with_pendant_optimum_is_not_uniform():
    n, edges = 4, [(0, 1), (1, 2), (0, 2), (2, 3)]
    _, s, _ = weight_sdp(n, edges, 1.0)
    ev = np.linalg.eigvalsh(laplacian(n, edges, np.ones(4)))
    assert s > 1.05 * ev[1] / ev[-1]  # 0.268 against uniform 1/4


@pytest.mark.parametrize("n", [3, 5, 8, 12])
def test_path_uniform_weights_are_optimal_closed_form(n):
    """On a path the SDP bound equals uniform weights' tan^2(pi / 2N) (closed form)."""
    edges = [(i, i + 1) for i in range(n - 1)]
    _, s, _ = weight_sdp(n, edges, 1.0)
    assert s == pytest.approx(math.tan(math.pi / (2 * n)) ** 2, rel=1e-6)


def test_sdp_constraints_hold_at_a_degree_bound():
    """The returned weights satisfy lambda_N <= 1, deg <= delta_max, lambda2 >= s (numpy)."""
    rng = np.random.default_rng(3)
    n = 9
    edges = [(i, i + 1) for i in range(n - 1)] + [
        tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(6)
    ]
    edges = sorted(set(edges))
    for dm in (0.55, 0.7, 0.9):
        _, s, w = weight_sdp(n, edges, dm)
        L = laplacian(n, edges, w)
        ev = np.linalg.eigvalsh(L)
        assert ev[-1] <= 1 + 1e-6
        assert L.diagonal().max() <= dm + 1e-6
        assert ev[1] >= s - 1e-6
        assert np.all(w >= 0)


def test_bounds_and_budget_hold_in_the_search():
    """weight_bounds and max_degree hold exactly in the final units."""
    edges = [(1, 2), (2, 3), (3, 4), (1, 3), (4, 5), (5, 6), (4, 6)]
    g = Graph.from_edges(edges)
    res = search_weights(g, lambda s: (-s.lambda2 / s.lambda_max,), bounds=(1.0, 3.0),
                         max_degree=6.0, grid=2, refine=0)
    w = np.array(res.weights)
    assert np.all(w >= 1.0) and np.all(w <= 3.0)
    deg = laplacian(6, [(i - 1, j - 1) for i, j in res.edges], w).diagonal()
    assert deg.max() <= 6.0
    with pytest.raises(SpecError, match="max_degree"):
        search_weights(g, lambda s: (0.0,), bounds=(2.0, 3.0), max_degree=3.0)


def test_scale_invariance_of_the_search():
    """The given weights are ignored and the objective sees only the shape: the same
    edges with weights x 7 give the same chosen weights."""
    edges = [(1, 2), (2, 3), (3, 4), (1, 3), (4, 5), (5, 6), (4, 6)]

    def score(s):
        return (-s.lambda2 / s.lambda_max,)

    a = search_weights(Graph.from_edges(edges), score, grid=2, refine=0)
    b = search_weights(Graph.from_edges([(i, j, 7.0) for i, j in edges]), score, grid=2,
                       refine=0)
    assert a.weights == b.weights
    # the ratio of the chosen graph is the same for any scale of the weights
    g1 = Graph.from_edges(a.weighted_edges())
    g7 = Graph.from_edges([[i, j, 7 * w] for i, j, w in a.weighted_edges()])
    s1, s7 = g1.spectrum(), g7.spectrum()
    assert s1.lambda2 / s1.lambda_max == pytest.approx(s7.lambda2 / s7.lambda_max, rel=1e-12)
    assert s1.max_degree / s1.lambda_max == pytest.approx(s7.max_degree / s7.lambda_max,
                                                          rel=1e-12)


def test_size_budget_names_the_field():
    with pytest.raises(SpecError, match=r"design\.weights") as info:
        check_codesign_size(MAX_CODESIGN_AGENTS + 1, 10)
    assert "weights = \"given\"" in str(info.value)


def test_solver_failure_is_unknown_not_infeasible(monkeypatch):
    import cvxpy as cp

    def boom(self, *a, **k):
        raise cp.SolverError("forced")

    monkeypatch.setattr(cp.Problem, "solve", boom)
    with pytest.raises(SolverError, match="status unknown"):
        weight_sdp(3, [(0, 1), (1, 2)], 1.0)
    with pytest.raises(SolverError):
        search_weights(Graph.from_edges([(1, 2), (2, 3)]), lambda s: (0.0,))


def test_theorem1_rate_search_reaches_the_brute_force_optimum():
    """Theorem 1's certified rate (closed-form frontier, margin 0) on a triangle with a
    2-edge tail: the weights the search picks are at least as good as the best of a
    16^4 grid over the weight ratios, each scored on numpy eigenvalues."""
    from zihdesign.graph import Spectrum
    from zihdesign.synthesis import ClosedForm1, synthesize

    edges = [(1, 2), (2, 3), (1, 3), (3, 4), (4, 5)]
    n = 5

    def frontier(spec):
        return ClosedForm1(spec.n, spec.lambda2, spec.lambda_max, spec.max_degree, 1.0).frontier(1)[1]

    def score(spec):
        return (-synthesize(spec, theorem="1", T=1.0, C_h=1.0, K=1).parameters.one_minus_gamma1,)

    res = search_weights(Graph.from_edges(edges), score)
    chosen = frontier(Graph.from_edges(res.weighted_edges()).spectrum())
    axis = np.linspace(0.05, 3.0, 16)
    ws = np.array([(1.0, *c) for c in itertools.product(axis, repeat=len(edges) - 1)])
    e0 = [(i - 1, j - 1) for i, j in edges]
    Ls = np.stack([laplacian(n, e0, w) for w in ws])
    ev = np.linalg.eigvalsh(Ls)
    dstar = Ls.diagonal(axis1=1, axis2=2).max(axis=1)
    grid = max(
        frontier(Spectrum.exact(n, a, b, d)) for a, b, d in zip(ev[:, 1], ev[:, -1], dstar, strict=True)
    )
    uniform = frontier(Graph.from_edges(edges).spectrum())
    assert chosen >= grid * (1 - 1e-6)
    assert chosen > 1.1 * uniform  # measured 0.003838 against 0.003307 (x 1.16)
    assert not res.uniform_optimal

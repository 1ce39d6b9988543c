"""Graphs: construction, Assumption A1 validation, spectra against closed forms."""

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zihdesign.errors import GraphError
from zihdesign.graph import Graph, family


def ring_l2(n):
    return 4 * math.sin(math.pi / n) ** 2


def path_l2(n):
    return 4 * math.sin(math.pi / (2 * n)) ** 2


@pytest.mark.parametrize(
    "g, lam2, lamn, dstar",
    [
        (family("star", 5), 1.0, 5.0, 4),  # the paper's 5-agent graph (NOTES.md)
        (family("ring", 2000), ring_l2(2000), 4.0, 2),
        (family("path", 2000), path_l2(2000), 4 * math.cos(math.pi / 4000) ** 2, 2),
        (family("complete", 40), 40.0, 40.0, 39),
        (
            family("grid", [30, 40]),
            path_l2(40),
            4 * math.cos(math.pi / 60) ** 2 + 4 * math.cos(math.pi / 80) ** 2,
            4,
        ),
        (family("petersen"), 2.0, 5.0, 3),
    ],
    ids=["star5", "ring2000", "path2000", "complete40", "grid30x40", "petersen"],
)
def test_spectrum_matches_closed_forms(g, lam2, lamn, dstar):
    s = g.spectrum()
    assert s.method == "dense"
    assert abs(s.lambda2 - lam2) <= 1e-9 * lam2
    assert abs(s.lambda_max - lamn) <= 1e-9 * lamn
    assert s.max_degree == dstar
    lo, hi = s.lambda2_bounds
    assert lo <= lam2 <= hi
    lo, hi = s.lambda_max_bounds
    assert lo <= lamn * (1 + 1e-15) and lamn <= hi * (1 + 1e-15)


def test_sparse_spectrum_matches_dense_and_closed_form():
    g = family("ring", 3000)
    s = g.spectrum(method="sparse")
    assert s.method == "sparse"
    assert abs(s.lambda2 - ring_l2(3000)) <= 1e-9 * ring_l2(3000)
    assert s.lambda2_bounds[0] <= ring_l2(3000) <= s.lambda2_bounds[1]
    assert s.lambda_max_bounds[1] >= 4.0  # Gershgorin 2 d* encloses lambda_N = 4
    assert s.lambda_max_bounds[0] <= 4.0


def test_auto_switches_to_sparse_above_dense_max():
    # a recognised family takes its closed form above dense_max; any other graph, sparse
    s = family("path", 50).spectrum(dense_max=10)
    assert s.method == "closed-form"
    assert abs(s.lambda2 - path_l2(50)) <= 1e-12 * path_l2(50)
    g = family("random-geometric", 60, seed=3, radius=0.3)
    s = g.spectrum(dense_max=10)
    d = g.spectrum(method="dense")
    assert s.method == "sparse"
    assert abs(s.lambda2 - d.lambda2) <= 1e-9 * d.lambda2


def test_constructors_agree():
    edges = [[1, 2], [1, 3], [1, 4], [1, 5]]
    a = Graph.from_edges(edges)
    b = Graph.from_adjacency(a.adjacency.toarray())
    c = Graph.from_networkx(nx.star_graph(4))
    for g in (a, b, c):
        assert g.n == 5 and g.n_edges == 4 and g.max_degree == 4
    assert Graph.from_dict(a.to_dict()).edges() == a.edges()


def test_weighted_edges():
    g = Graph.from_edges([[1, 2, 2.0], [2, 3, 0.5]])
    assert g.degrees.tolist() == [2.0, 2.5, 0.5]


@given(st.integers(3, 30), st.integers(0, 10_000), st.floats(0.3, 0.9))
def test_laplacian_rows_sum_to_zero_and_lambda2_positive(n, seed, p):
    rng = np.random.default_rng(seed)
    w = rng.integers(1, 5, size=(n, n)).astype(float)
    mask = np.triu(rng.random((n, n)) < p, 1)
    adj = np.where(mask, w, 0.0)
    adj = adj + adj.T
    # a spanning path keeps it connected whatever the random edges are
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = max(adj[i, i + 1], 1.0)
    g = Graph.from_adjacency(adj)
    lap = g.laplacian
    assert np.all(lap @ np.ones(n) == 0.0)  # exact: integer weights
    s = g.spectrum()
    assert s.lambda2 > 0 and s.lambda2_bounds[0] > 0
    assert s.lambda_max <= 2 * s.max_degree * (1 + 1e-12)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Graph.from_adjacency([[0, 1, 0], [1, 0, 1]]), "must be square"),
        (lambda: Graph.from_adjacency([[0, np.nan], [np.nan, 0]]), "non-finite"),
        (lambda: Graph.from_adjacency([[0, 1], [0, 0]]), "directed graphs are outside the theory"),
        (lambda: Graph.from_adjacency([[0, -1], [-1, 0]]), "negative weight"),
        (lambda: Graph.from_adjacency([[1, 1], [1, 0]]), "self-loop"),
        (
            lambda: Graph.from_edges([[1, 2], [3, 4], [4, 5]]),
            "disconnected: 2 components of sizes 3, 2",
        ),
        (lambda: Graph.from_adjacency([[0]]), "at least 2 agents"),
        (lambda: Graph.from_edges([[1, 1]]), "self-loop"),
        (lambda: Graph.from_edges([[0, 1]]), "numbered 1..N"),
        (lambda: Graph.from_edges([[1, 2], [2, 1]]), "repeats"),
        (lambda: Graph.from_networkx(nx.DiGraph([(0, 1), (1, 0)])), "directed"),
        (lambda: family("hexagon", 5), "unknown graph family"),
        (lambda: family("ring", 2), "n >= 3"),
        (lambda: family("random-geometric", 200, seed=1, radius=0.01), "raise graph.radius"),
    ],
)
def test_bad_graphs_get_clear_errors(build, message):
    with pytest.raises(GraphError, match=message) as info:
        build()
    assert isinstance(info.value, ValueError)


def test_random_geometric_is_seeded():
    a = family("random-geometric", 300, seed=4)
    b = family("random-geometric", 300, seed=4)
    assert a.edges() == b.edges()


def test_graph_plot_draws_the_graph_or_its_degree_histogram():
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    star = family("star", 5)
    fig = star.plot()
    assert isinstance(fig.figure, Figure) and fig.figure.number in plt.get_fignums()
    assert fig.axes.shape == (1, 1)
    ax = fig.axes[0, 0]
    assert ax.get_title() == "N = 5 agents, 4 edges"
    assert len(ax.collections) == 2  # edges and nodes
    fig.close()
    # into given axes, and summarized above max_nodes (one bar per distinct degree)
    fig2 = Figure()
    ax2 = fig2.subplots()
    assert star.plot(ax2, max_nodes=3).figure is fig2
    assert ax2.get_title().startswith("degree histogram, N = 5")
    heights = sorted(p.get_height() for p in ax2.patches)
    assert heights == [1.0, 4.0]  # the centre (degree 4) and four leaves (degree 1)

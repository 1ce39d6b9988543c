"""Link-failure families (issue 14, item 2) against an enumeration written here.

Every member is rebuilt in the test from the edge list with a plain numpy Laplacian and
``numpy.linalg.eigvalsh``; the edge connectivity against networkx's own definition
(no k-subset disconnects, some (k+1)-subset does) by brute force.
"""

from __future__ import annotations

import itertools
import math

import networkx as nx
import numpy as np
import pytest

from zihdesign.errors import GraphError
from zihdesign.graph import (
    Graph,
    edge_connectivity,
    family,
    link_failure_family,
)
from zihdesign.synthesis import synthesize
from zihdesign.theorems import certify, certify_family


def _laplacian(n: int, edges) -> np.ndarray:
    lap = np.zeros((n, n))
    for i, j, w in edges:
        lap[i - 1, j - 1] -= w
        lap[j - 1, i - 1] -= w
        lap[i - 1, i - 1] += w
        lap[j - 1, j - 1] += w
    return lap


def _members(n: int, edges, k: int):
    """(removed edges, eigenvalues) of every graph left by removing <= k edges."""
    out = []
    for j in range(k + 1):
        for sub in itertools.combinations(range(len(edges)), j):
            rest = [e for t, e in enumerate(edges) if t not in sub]
            ev = np.linalg.eigvalsh(_laplacian(n, rest))
            out.append((tuple((edges[t][0], edges[t][1]) for t in sub), ev))
    return out


def _weighted_graph() -> Graph:
    # a 2-connected 7-agent graph (ring plus two chords) with seeded weights in [0.5, 2]
    rng = np.random.default_rng(14)
    pairs = [(i, i % 7 + 1) for i in range(1, 8)] + [(1, 4), (2, 6)]
    return Graph.from_edges([(i, j, float(w)) for (i, j), w in
                             zip(pairs, rng.uniform(0.5, 2.0, len(pairs)), strict=True)])


GRAPHS = {
    "ring(7), k=1": (family("ring", 7), 1),
    "petersen, k=2": (family("petersen"), 2),
    "weighted, k=1": (_weighted_graph(), 1),
    "complete(6), k=3": (family("complete", 6), 3),
}


@pytest.mark.parametrize("name", list(GRAPHS))
def test_family_matches_explicit_enumeration(name):
    g, k = GRAPHS[name]
    fam = link_failure_family(g, k)
    ref = _members(g.n, g.edges(), k)
    assert fam.members == len(ref) == sum(math.comb(g.n_edges, j) for j in range(k + 1))
    assert len(fam.spectra) == len(fam.removed) == len(ref)
    lam2 = {removed: ev[1] for removed, ev in ref}
    lamn = {removed: ev[-1] for removed, ev in ref}
    for removed, s in zip(fam.removed, fam.spectra, strict=True):
        assert s.lambda2 == pytest.approx(lam2[removed], rel=1e-10, abs=1e-12)
        assert s.lambda_max == pytest.approx(lamn[removed], rel=1e-10)
        assert s.lambda2_bounds[0] <= lam2[removed] <= s.lambda2_bounds[1]
    worst = min(ref, key=lambda r: r[1][1])
    assert fam.worst_lambda2 == pytest.approx(worst[1][1], rel=1e-10)
    assert lam2[fam.worst_member] == pytest.approx(worst[1][1], rel=1e-10)
    # removing edges never raises lambda_N or d*: the envelope's top is the full graph's
    full = np.linalg.eigvalsh(_laplacian(g.n, g.edges()))
    env = fam.envelope
    assert env.lambda_max == pytest.approx(full[-1], rel=1e-12)
    assert env.max_degree == g.max_degree
    assert env.lambda2_bounds[0] <= worst[1][1] and full[1] <= env.lambda2_bounds[1]
    assert env.lambda_max_bounds[0] <= min(ev[-1] for _, ev in ref)
    assert full[-1] <= env.lambda_max_bounds[1]


@pytest.mark.parametrize("name", list(GRAPHS))
@pytest.mark.parametrize("theorem", ["1", "2", "3"])
def test_envelope_design_certifies_every_member(name, theorem):
    g, k = GRAPHS[name]
    fam = link_failure_family(g, k)
    syn = synthesize(fam.envelope, theorem=theorem, T=0.1, C_h=3.0, K=2)
    p = syn.parameters if theorem == "1" else syn.parameters.replace(eps0=None)
    fc = certify_family(p, fam, theorem=theorem, margin=1e-3)
    assert fc.certified and fc.n_failed == 0 and fc.checked == fam.members
    # each member rebuilt here from its remaining edges, its spectrum solved afresh
    for removed, _ev in _members(g.n, g.edges(), k):
        rest = [e for e in g.edges() if (e[0], e[1]) not in removed]
        cert = certify(p, Graph.from_edges(rest, n=g.n).spectrum(), theorem=theorem, margin=1e-3)
        assert cert.certified, (removed, [c.equation for c in cert.failed])


@pytest.mark.parametrize("theorem", ["1", "3"])
def test_full_graph_design_fails_the_family(theorem):
    # designed for the ring alone, the rate-optimal gamma1 is too fast for the paths it
    # leaves: the family certificate must say so and list the members that fail
    g = family("ring", 7)
    fam = link_failure_family(g, 1)
    p = synthesize(g.spectrum(), theorem=theorem, T=0.1, C_h=3.0, K=2).parameters
    fc = certify_family(p.replace(eps0=None), fam, theorem=theorem, margin=1e-3)
    assert not fc.certified
    assert fc.n_failed == 7  # every path fails; the ring itself holds
    assert {tuple(map(tuple, f["removed"])) for f in fc.failed} == {
        ((i, j),) for i, j, _ in g.edges()
    }
    assert "NOT certified for 7" in fc.describe()


def _brute_connectivity(g: Graph) -> int:
    edges = g.edges()
    for j in range(1, len(edges) + 1):
        for sub in itertools.combinations(range(len(edges)), j):
            h = nx.Graph()
            h.add_nodes_from(range(1, g.n + 1))
            h.add_edges_from((e[0], e[1]) for t, e in enumerate(edges) if t not in sub)
            if not nx.is_connected(h):
                return j
    raise AssertionError("unreachable")


@pytest.mark.parametrize(
    "g", [family("star", 5), family("ring", 6), family("petersen"), _weighted_graph()],
    ids=["star", "ring", "petersen", "weighted"],
)
def test_edge_connectivity_by_brute_force(g):
    assert edge_connectivity(g) == _brute_connectivity(g)


def test_ring_tolerates_one_failure_not_two():
    g = family("ring", 6)
    assert link_failure_family(g, 1).members == 7
    with pytest.raises(GraphError, match="edge connectivity is 2") as e:
        link_failure_family(g, 2)
    assert e.value.field == "design.tolerate_link_failures"


def test_star_tolerates_none():
    with pytest.raises(GraphError, match="edge connectivity is 1"):
        link_failure_family(family("star", 5), 1)
    assert link_failure_family(family("star", 5), 0).members == 1


def test_over_the_bound_weyl_box_holds_every_member():
    g = family("complete", 40)  # 780 edges: 1 + 780 + C(780, 2) = 304,591 graphs
    fam = link_failure_family(g, 2)
    assert fam.method == "weyl-box" and fam.members == 304_591 and fam.spectra == ()
    # Weyl: lambda2 - 2 (sum of the 2 largest weights) = 40 - 4, rounded down
    assert 36 - 1e-12 < fam.worst_lambda2 <= 36
    env = fam.envelope
    assert env.method == "box" and env.lambda2_bounds[0] == fam.worst_lambda2
    assert env.lambda_max_bounds[1] >= 40 and env.max_degree == 39
    p = synthesize(env, theorem="1", T=0.05, C_h=45.0, K=1).parameters
    fc = certify_family(p, fam, theorem="1", margin=1e-3)
    assert fc.certified and fc.checked == 1 and "not enumerated" in fc.describe()
    # seeded sample of members, each solved here: inside the box and certified
    rng = np.random.default_rng(14)
    edges = g.edges()
    for _ in range(60):
        drop = set(rng.choice(len(edges), size=int(rng.integers(0, 3)), replace=False).tolist())
        rest = [e for t, e in enumerate(edges) if t not in drop]
        ev = np.linalg.eigvalsh(_laplacian(40, rest))
        assert fam.worst_lambda2 <= ev[1] and ev[-1] <= env.lambda_max_bounds[1]
        cert = certify(p, Graph.from_edges(rest, n=40).spectrum(), theorem="1", margin=1e-3)
        assert cert.certified


def test_over_the_bound_with_a_vacuous_weyl_bound_is_refused():
    # the 12-ring has 13 members; with a bound of 5 it must go to Weyl: 0.27 - 2 < 0
    with pytest.raises(GraphError, match=r"C\(12, j\) = 13 graphs.*is vacuous") as e:
        link_failure_family(family("ring", 12), 1, max_members=5)
    assert e.value.field == "design.tolerate_link_failures"
    # the connectivity check still comes first
    with pytest.raises(GraphError, match="edge connectivity is 2"):
        link_failure_family(family("ring", 12), 2, max_members=5)


@pytest.mark.parametrize("bad", [-1, 1.5, True, "1"])
def test_bad_k(bad):
    with pytest.raises(GraphError, match="integer >= 0"):
        link_failure_family(family("ring", 5), bad)

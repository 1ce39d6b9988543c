"""Spectra of large graphs (issue 15): closed forms, the inertia proof, the lobpcg tier.

Every figure is checked against an independent computation: LAPACK's dense ``eigh`` on
small graphs, mpmath at 50 digits for the closed forms at a million agents, and a dense
eigenvalue count for the inertia counts.
"""

from __future__ import annotations

import math

import mpmath
import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

import zihdesign.graph._spectrum as spectrum_mod
from zihdesign import certify
from zihdesign.errors import GraphError
from zihdesign.graph import Graph, Spectrum, family, laplacian_spectrum
from zihdesign.parameters import ProtocolParameters


def _dense_eigs(g: Graph) -> np.ndarray:
    return np.linalg.eigvalsh(g.laplacian.toarray())


def _weighted(g: Graph, w: float) -> Graph:
    return Graph.from_adjacency(g.adjacency * w)


CASES = [
    family("ring", 7), family("ring", 12), family("path", 9), family("star", 11),
    family("complete", 6), family("grid", [3, 5]), family("grid", [6, 2]),
    family("grid", [4, 4]),
]


@pytest.mark.parametrize("g", CASES, ids=lambda g: g.name)
@pytest.mark.parametrize("w", [1.0, 0.3])
def test_closed_forms_enclose_lapack(g, w):
    g = _weighted(g, w)
    s = laplacian_spectrum(g, method="closed-form")
    ev = _dense_eigs(g)
    assert s.method == "closed-form" and s.proven
    for (lo, hi), v in ((s.lambda2_bounds, ev[1]), (s.lambda_max_bounds, ev[-1])):
        # LAPACK's own error is ~N eps ||L||; the closed form's enclosure is 32 eps relative
        tol = 64 * np.finfo(float).eps * ev[-1]
        assert lo - tol <= v <= hi + tol
        assert hi - lo <= 66 * np.finfo(float).eps * abs(v)  # 2 x 32 eps, not vacuous


def _mp_sin2(x):
    return mpmath.sin(x) ** 2


@mpmath.workdps(50)
def test_million_agent_ring_and_megagrid_against_mpmath():
    n = 10**6
    s = family("ring", n).spectrum()
    assert s.method == "closed-form"
    l2 = 4 * _mp_sin2(mpmath.pi / n)
    assert s.lambda2_bounds[0] <= l2 <= s.lambda2_bounds[1]
    assert s.lambda_max_bounds[0] <= 4 <= s.lambda_max_bounds[1]
    assert (s.lambda2_bounds[1] - s.lambda2_bounds[0]) / float(l2) < 1e-13
    assert s.lambda_max_bounds[1] - s.lambda_max_bounds[0] < 1e-13
    s = family("grid", [1000, 1000]).spectrum()
    assert s.method == "closed-form"
    l2 = 4 * _mp_sin2(mpmath.pi / 2000)
    ln = 8 * _mp_sin2(mpmath.pi * 999 / 2000)
    assert s.lambda2_bounds[0] <= l2 <= s.lambda2_bounds[1]
    assert s.lambda_max_bounds[0] <= ln <= s.lambda_max_bounds[1]
    # relative widths: 32 eps each side (not a vacuous enclosure)
    assert (s.lambda2_bounds[1] - s.lambda2_bounds[0]) / float(l2) < 1e-13


def test_recognition_is_by_pattern_not_by_name():
    rng = np.random.default_rng(0)
    ring = family("ring", 40)
    perm = rng.permutation(40)
    relabelled = Graph.from_adjacency(ring.adjacency[perm][:, perm])
    assert laplacian_spectrum(relabelled, method="closed-form").lambda2 == pytest.approx(
        4 * math.sin(math.pi / 40) ** 2, rel=1e-15)
    grid = Graph.from_networkx(nx.grid_2d_graph(5, 7))
    s = laplacian_spectrum(grid, method="closed-form")
    assert s.lambda2 == pytest.approx(_dense_eigs(grid)[1], rel=1e-12)
    # one different weight, or one extra edge: not the family any more
    a = ring.adjacency.tolil()
    a[0, 1] = a[1, 0] = 2.0
    with pytest.raises(GraphError, match="not a recognised family"):
        laplacian_spectrum(Graph.from_adjacency(a.tocsr()), method="closed-form")
    b = family("grid", [5, 7]).adjacency.tolil()
    b[0, 8] = b[8, 0] = 1.0
    g = Graph.from_adjacency(b.tocsr())
    with pytest.raises(GraphError, match="not a recognised family"):
        laplacian_spectrum(g, method="closed-form")
    assert laplacian_spectrum(g, dense_max=10).method == "sparse"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(5, 40), frac=st.floats(0.05, 1.5))
def test_inertia_count_matches_a_dense_count(seed, n, frac):
    rng = np.random.default_rng(seed)
    g = family("random-geometric", n, seed=seed, radius=0.6) if n > 5 else family("ring", n)
    w = rng.uniform(0.5, 2.0, g.adjacency.nnz)
    a = sp.csr_array((w, g.adjacency.indices, g.adjacency.indptr), shape=g.adjacency.shape)
    g = Graph.from_adjacency((a + a.T) / 2)
    ev = _dense_eigs(g)
    sigma = frac * ev[1] if frac < 1 else ev[1] + (frac - 1) * (ev[-1] - ev[1])
    if np.min(np.abs(ev - sigma)) < 1e-9 * ev[-1]:
        return  # on an eigenvalue: the count is undefined
    count, err = spectrum_mod._inertia_below(g.laplacian.tocsr(), sigma, g.max_degree)
    if count < 0:
        return  # a row interchange: no proof (allowed, never wrong)
    assert count == int(np.count_nonzero(ev < sigma))
    assert 0 <= err < 1e-6 * ev[-1]


def test_proven_lower_end_is_below_lambda2_and_tight():
    g = family("random-geometric", 400, seed=5, radius=0.12)
    s = g.spectrum(method="sparse")
    ev = _dense_eigs(g)
    assert s.method == "sparse" and s.proven
    assert s.lambda2_bounds[0] <= ev[1] <= s.lambda2_bounds[1]
    assert ev[1] - s.lambda2_bounds[0] < 3e-5 * ev[1]
    assert s.lambda_max_bounds[0] <= ev[-1] <= s.lambda_max_bounds[1]


def test_a_missed_lambda2_is_caught_by_the_inertia_count(monkeypatch):
    # Lanczos "converging" to lambda3: the inertia count at sigma < lambda3 finds two
    # eigenvalues below it and refuses, instead of enclosing the wrong eigenvalue
    g = family("random-geometric", 300, seed=2, radius=0.15)
    ev = _dense_eigs(g)
    monkeypatch.setattr(spectrum_mod, "_lambda2_shift_invert",
                        lambda lap, n, rng: (float(ev[2]), 1e-12))
    with pytest.raises(GraphError, match="not the second eigenvalue"):
        g.spectrum(method="sparse")


def test_lobpcg_tier_encloses_but_is_never_certified():
    g = family("random-geometric", 3000, seed=1, radius=0.05)
    s = laplacian_spectrum(g, method="sparse", inertia_max_nnz=0)
    proven = laplacian_spectrum(g, method="sparse")
    assert s.method == "lobpcg" and not s.proven and proven.proven
    assert s.lambda2_bounds[0] <= proven.lambda2 <= s.lambda2_bounds[1]
    assert s.lambda2 == pytest.approx(proven.lambda2, rel=1e-6)
    assert Spectrum.from_dict(s.to_dict()) == s
    p = ProtocolParameters(T=0.05, K=200, c=0.8 / (0.05 * proven.lambda_max_bounds[1]),
                           one_minus_gamma1=1e-4, beta0=1e6, C_h=1.0)
    good = certify(p, proven, theorem="3")
    bad = certify(p, s, theorem="3")
    unproven = [c for c in bad.conditions if c.name.startswith("lambda2 enclosure proven")]
    assert len(unproven) == 1 and not unproven[0].holds
    assert not bad.certified
    assert not any(c.name.startswith("lambda2 enclosure") for c in good.conditions)


def test_closed_form_method_refuses_other_graphs():
    with pytest.raises(GraphError, match="not a recognised family"):
        family("petersen").spectrum(method="closed-form")


def test_repeated_stored_entries_are_one_edge_not_a_complete_graph():
    # K4 minus {3,4} with the edge {1,2} stored twice (weights 1 + 1): counting stored
    # entries would call it K4 (lambda = 4, 4) while its Laplacian has lambda2 = 2, lambda_N = 6
    indptr = [0, 4, 8, 10, 12]
    indices = [1, 1, 2, 3, 0, 0, 2, 3, 0, 1, 0, 1]
    g = Graph.from_adjacency(sp.csr_array((np.ones(12), indices, indptr), shape=(4, 4)))
    # by hand: L = [[4,-2,-1,-1],[-2,4,-1,-1],[-1,-1,2,0],[-1,-1,0,2]] has 0, 2, 4, 6
    ev = np.array([0.0, 2.0, 4.0, 6.0])
    assert g.n_edges == 5 and g.adjacency[0, 1] == 2.0
    s = laplacian_spectrum(g, dense_max=3)
    assert s.method != "closed-form"
    assert s.lambda2_bounds[0] <= ev[1] <= s.lambda2_bounds[1]
    assert s.lambda2_bounds[1] - s.lambda2_bounds[0] < 1e-4
    assert s.lambda_max_bounds[0] <= ev[-1] <= s.lambda_max_bounds[1]


@mpmath.workdps(50)
def test_gershgorin_cap_covers_the_exact_degree_not_its_rounded_sum():
    # C4 with weights 0.1, 0.7: fl(0.1 + 0.7) rounds down, and lambda_N = 2 (0.1 + 0.7)
    # exactly (bipartite, 2-regular in weight); the cap must be above the exact value
    g = Graph.from_edges([[1, 2, 0.1], [2, 3, 0.7], [3, 4, 0.1], [4, 1, 0.7]])
    exact = 2 * (mpmath.mpf(0.1) + mpmath.mpf(0.7))
    for method in ("dense", "sparse"):
        hi = laplacian_spectrum(g, method=method).lambda_max_bounds[1]
        assert mpmath.mpf(hi) >= exact, method


def test_a_forged_proven_method_is_caught_when_the_graph_is_rechecked():
    from zihdesign.workflow._trust import check_spectrum

    g = family("random-geometric", 3000, seed=1, radius=0.05)
    fresh = laplacian_spectrum(g, method="sparse", inertia_max_nnz=0)
    forged = Spectrum.from_dict({**fresh.to_dict(), "method": "sparse"})
    assert any("claims a proven lambda2" in m for m in check_spectrum(forged, fresh))
    assert check_spectrum(fresh, fresh) == []


def test_synthesis_on_an_unproven_spectrum_returns_an_uncertified_design(monkeypatch):
    # a graph above the inertia budget still gets its design, marked not certified with
    # the reason, instead of a solver error with the wrong advice
    from zihdesign.synthesis import synthesize

    monkeypatch.setattr(spectrum_mod, "INERTIA_MAX_NNZ", 0)
    g = family("random-geometric", 3000, seed=1, radius=0.05)
    s = g.spectrum()
    assert s.method == "lobpcg"
    d = synthesize(s, theorem="1", T=1.0, C_h=1.0, K=1)
    assert not d.certificate.certified
    assert [c.equation for c in d.certificate.failed] == ["A1"]
    proven = synthesize(laplacian_spectrum(g, method="sparse", inertia_max_nnz=10**9),
                        theorem="1", T=1.0, C_h=1.0, K=1)
    assert proven.certificate.certified


def test_tiny_graphs_are_never_sent_to_lobpcg():
    # LOBPCG cannot take the constraint 1 below 10 agents: the proven path runs instead
    s = laplacian_spectrum(family("petersen"), method="sparse", inertia_max_nnz=0)
    assert s.method == "sparse" and s.proven
    assert s.lambda2_bounds[0] <= 2.0 <= s.lambda2_bounds[1]

"""The fused one-pass kernel and its ring/grid stencil against the numpy loop: bit for bit.

Three compiled paths run the same protocol: the per-run kernel (``path="loop"``), the
fused kernel with the CSR product (``"fused-csr"``) and the fused kernel with the
matrix-free stencil it recognises in the CSR arrays of a ring or a grid (``"fused"``).
Each is compared with the numpy reference (``sim._linear_loop._zih_loop``) on every
output array with ``np.testing.assert_array_equal``: a stencil row summed in another
order than CSR's (columns ascending from 0.0), or an encoder of attempt j+1 reading a
neighbour's chi(j+1) instead of chi(j), changes last bits and fails.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_data import A_AUV_COEF, K_AUV_GAINS

from zihdesign.graph import Graph, family, validate_laplacian
from zihdesign.protocol import coupling_operator, log_zoom_rate
from zihdesign.sim import SimOptions, simulate_zih_canonical

pytest.importorskip("numba")

from zihdesign.sim._kernel import _CSR, _GRID, _RING, stencil_of, zih_kernel_final
from zihdesign.sim._linear_loop import _resolution_nmax, _zih_loop

KG = np.asarray(K_AUV_GAINS, dtype=float)
PATHS = ("loop", "fused-csr", "fused")


def detect(g: Graph | sp.csr_array, cT: float = 0.3) -> tuple[int, int]:
    M = coupling_operator(validate_laplacian(g).matrix, cT)
    kind, cols, _ = stencil_of(M.indptr, M.indices, M.data, M.shape[0])
    return kind, cols


def run_all(lap, S, X0, *, rec=None, ideal=False, threshold=1e150, K=3, beta0=200.0,
            omg=0.01, kg=KG, cT=0.3) -> dict[str, dict]:  # fmt: skip
    """The numpy loop's output and each compiled path's, from the same inputs."""
    L = validate_laplacian(lap).matrix
    lg = log_zoom_rate(omg)
    nmax = _resolution_nmax((X0 @ np.r_[kg, 1.0]).T, beta0, lg, K, ideal)
    outs = {"numpy": _zih_loop(kg, L, cT, lg, beta0, K, np.ascontiguousarray(S.T), X0, rec,
                               ideal, nmax, threshold, keep_attempt_stats=rec is not None)}
    for path in PATHS:
        outs[path] = zih_kernel_final(kg, L, cT, lg, beta0, K, S, X0, ideal, nmax, threshold,
                                      rec, path=path)  # fmt: skip
    return outs


def assert_all_same(outs: dict[str, dict]) -> None:
    ref = outs["numpy"]
    for path in PATHS:
        out = outs[path]
        assert set(out) == set(ref), path
        for key, val in ref.items():
            assert out[key].dtype == val.dtype, (path, key)
            np.testing.assert_array_equal(out[key], val, err_msg=f"{path}: {key}")


def patterns(rng: np.random.Generator, runs: int, steps: int, p_loss: float) -> np.ndarray:
    S = rng.random((runs, steps + 1)) > p_loss
    S[:, 0] = True
    return S


# ------------------------------------------------------------------- structure detection
@pytest.mark.parametrize("n", [3, 4, 7, 8, 1025])
def test_rings_are_recognised_however_built(n):
    i = np.arange(n)
    built = [
        family("ring", n),
        Graph.from_edges([(k + 1, (k + 1) % n + 1) for k in range(n)]),
        Graph.from_adjacency(sp.csr_array((np.ones(2 * n), (np.r_[i, (i + 1) % n],
                                                            np.r_[(i + 1) % n, i])), (n, n))),
    ]  # fmt: skip
    nx = pytest.importorskip("networkx")
    built.append(Graph.from_networkx(nx.cycle_graph(n)))
    for g in built:
        kind, _ = detect(g)
        # a 4-ring is the 2 x 2 grid: either stencil reproduces its CSR pattern
        assert kind == _RING or (n == 4 and kind == _GRID), g.name


@pytest.mark.parametrize(("rows", "cols"), [(3, 5), (4, 4), (5, 3), (1, 6), (6, 1), (37, 41)])
def test_grids_and_paths_are_recognised(rows, cols):
    kind, found = detect(family("grid", [rows, cols]))
    assert kind == _GRID
    # the lattice's width, or the transposed reading of a path (one column of n)
    assert found == cols or (min(rows, cols) == 1 and found in (1, rows * cols))


def test_other_graphs_take_the_csr_product():
    n = 12
    perm = np.random.default_rng(3).permutation(n)
    relabelled = Graph.from_edges([(perm[k] + 1, perm[(k + 1) % n] + 1) for k in range(n)])
    weighted = Graph.from_edges([(k + 1, (k + 1) % n + 1, 1.0 + (k == 0)) for k in range(n)])
    torus = Graph.from_edges([(a * 4 + b + 1, a * 4 + (b + 1) % 4 + 1) for a in range(3)
                              for b in range(4)]
                             + [(a * 4 + b + 1, ((a + 1) % 3) * 4 + b + 1) for a in range(3)
                                for b in range(4)])  # fmt: skip
    for g in (family("star", n), family("complete", 6), family("petersen"), relabelled,
              weighted, torus):  # fmt: skip
        assert detect(g)[0] == _CSR, g.name


# ----------------------------------------------------------------------- bit identity
@pytest.mark.parametrize(
    "graph",
    [family("ring", 3), family("ring", 7), family("ring", 8), family("ring", 2051),
     family("grid", [3, 5]), family("grid", [4, 4]), family("grid", [37, 41]),
     family("path", 9), family("star", 6)],
    ids=lambda g: g.name,
)  # fmt: skip
def test_fused_paths_match_the_numpy_loop(graph):
    # "fused" is the stencil for all but the star (else it would silently be CSR again)
    assert (detect(graph)[0] == _CSR) == graph.name.startswith("star")
    rng = np.random.default_rng(graph.n)
    runs, steps = 3, 40
    S = patterns(rng, runs, steps, 0.3)  # random DoS: coupling skipped at lost attempts
    X0 = rng.uniform(-100.0, 100.0, (runs, graph.n, 3))
    rec = np.r_[np.arange(0, steps, 6), steps]
    # beta0 = 20 against |h(0)| up to ~125: K = 3 saturates, so the counts are checked
    outs = run_all(graph, S, X0, rec=rec, beta0=20.0)
    assert outs["numpy"]["sat_count"].sum() > 0
    assert_all_same(outs)
    assert_all_same(run_all(graph, S, X0, beta0=20.0))  # final values only
    assert_all_same(run_all(graph, S, X0, ideal=True, rec=rec))


def test_divergence_and_the_resolution_floor_match():
    g = family("ring", 1500)
    rng = np.random.default_rng(11)
    runs, steps = 4, 80
    S = patterns(rng, runs, steps, 0.2)
    S[3, 1:] = False  # a run that holds throughout: it never grows
    X0 = rng.uniform(-100.0, 100.0, (runs, g.n, 3))
    rec = np.r_[np.arange(0, steps, 5), steps]
    # cT lambda_N = 4 > 2: the alternating mode grows at every executed attempt,
    # so the runs diverge mid-way, each at its own attempt (its losses differ)
    outs = run_all(g, S, X0, rec=rec, threshold=1e6, cT=1.0, K=1600)
    div = outs["numpy"]["diverged_at"]
    assert np.all(div[:3] > 1) and len(set(div[:3].tolist())) > 1 and div[3] == -1
    assert_all_same(outs)
    assert_all_same(run_all(g, S, X0, threshold=1e6, cT=1.0, K=1600))
    # a fast zoom (gamma1 = 0.25) reaches the resolution floor within ~30 updates
    outs = run_all(g, S, X0, rec=rec, omg=0.75, K=1600)
    assert np.all(outs["numpy"]["halted_at"][:3] > 0)
    assert_all_same(outs)


def test_a_fourth_order_plant_with_two_gains_on_a_grid():
    g = family("grid", [33, 40])
    rng = np.random.default_rng(5)
    kg = np.array([0.3, -0.2, 0.1])
    S = patterns(rng, 2, 30, 0.1)
    X0 = rng.uniform(-10.0, 10.0, (2, g.n, 4))
    assert_all_same(run_all(g, S, X0, kg=kg, rec=np.arange(31)))


@settings(max_examples=20, deadline=None)
@given(
    shape=st.one_of(st.integers(3, 40).map(lambda n: ("ring", n)),
                    st.tuples(st.integers(1, 9), st.integers(2, 9)).map(lambda s: ("grid", s))),
    seed=st.integers(0, 2**32 - 1),
    p_loss=st.sampled_from([0.0, 0.3, 0.9]),
)  # fmt: skip
def test_stencil_matches_csr_and_numpy_on_random_lattices(shape, seed, p_loss):
    name, size = shape
    g = family(name, list(size) if name == "grid" else size)
    rng = np.random.default_rng(seed)
    S = patterns(rng, 2, 25, p_loss)
    X0 = rng.uniform(-50.0, 50.0, (2, g.n, 3))
    assert detect(g)[0] != _CSR
    assert_all_same(run_all(g, S, X0, rec=np.r_[0, 7, 25]))


# --------------------------------------------------------------------------- selection
def test_auto_runs_the_fused_kernel_on_big_graphs_whatever_the_record(monkeypatch):
    assert SimOptions(record="full", backend="auto").use_kernel(256)
    assert SimOptions(record=5, backend="auto").use_kernel(10_000)
    assert not SimOptions(record="full", backend="auto").use_kernel(255)
    assert not SimOptions(record="summary", backend="numpy").use_kernel(10_000)
    g = family("ring", 300)
    rng = np.random.default_rng(2)
    x0 = rng.uniform(0.0, 200.0, (g.n, 3))
    S = patterns(rng, 1, 50, 0.2)[0]
    kw = dict(T=1.0, c=0.2, gamma1=0.99, beta0=200.0, K=1600, success=S, x0=x0, record=7)
    import zihdesign.sim._kernel as kernel

    calls = []
    fused = kernel._fused_final
    monkeypatch.setattr(kernel, "_fused_final",
                        lambda *a, **k: calls.append(k["stencil"]) or fused(*a, **k))  # fmt: skip
    auto = simulate_zih_canonical(A_AUV_COEF, KG, g, backend="auto", **kw)
    assert calls == [True]  # the fused kernel ran, with the stencil allowed
    ref = simulate_zih_canonical(A_AUV_COEF, KG, g, backend="numpy", **kw)
    for name in ("final_state", "x", "h", "chi", "argument", "codes", "final_beta"):
        np.testing.assert_array_equal(getattr(auto, name), getattr(ref, name), err_msg=name)
    # below 256 agents, or tracking the consensus error: the per-run kernel, not the fused one
    simulate_zih_canonical(A_AUV_COEF, KG, g, backend="numba", track_consensus=True, **kw)
    small = family("ring", 255)
    simulate_zih_canonical(A_AUV_COEF, KG, small, backend="numba", **{**kw, "x0": x0[:255]})
    assert calls == [True]

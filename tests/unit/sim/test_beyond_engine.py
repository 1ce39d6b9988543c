"""Per-link DoS and switching topologies (zihdesign.sim.simulate_zih_beyond, docs/beyond.md).

Checked against the paper's protocol (simulate_zih_linear) where the extensions reduce
to it, and against literal per-agent, per-link Python loops written here.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from paper_data import A_AUV_COEF, K_AUV_GAINS

from zihdesign.errors import SimulationError
from zihdesign.graph import Graph
from zihdesign.sim import BeyondSimulation, simulate_zih_beyond, simulate_zih_linear, union_links

CANON = SimpleNamespace(a=A_AUV_COEF, P=np.eye(3), P_inv=np.eye(3))
PAR = dict(T=1.0, c=0.2, gamma1=0.9, beta0=100.0)
STAR = Graph.from_edges([[1, 2], [1, 3], [1, 4], [1, 5]])


def _x0(rng, runs, n, hi=200.0):
    return rng.uniform(0.0, hi, size=(runs, n, 3))


def _pattern(rng, shape, p_fail):
    s = rng.random(shape) >= p_fail
    s[:, 0, ...] = True
    return s


# ------------------------------------------------------------------ reductions
@pytest.mark.parametrize("K", [1, 4, 1600])
def test_switching_with_one_graph_is_the_paper_protocol_bit_for_bit(K):
    rng = np.random.default_rng(11)
    x0 = _x0(rng, 12, 5)
    S = _pattern(rng, (12, 301), 0.4)
    kw = dict(x0_user=x0, K=K, success=S, record="full", **PAR)
    ref = simulate_zih_linear(CANON, K_AUV_GAINS, STAR.laplacian, **kw)
    sw = simulate_zih_beyond(CANON, K_AUV_GAINS, [STAR.laplacian], **kw)
    for name in ("final_state", "x", "h", "final_h", "final_chi", "final_beta",
                 "quantizer_saturations", "first_saturation", "halted_at", "diverged_at",
                 "successful_transmissions", "max_consecutive_losses"):
        assert np.array_equal(getattr(ref, name), getattr(sw, name)), name
    assert np.array_equal(ref.max_quantizer_argument, sw.max_quantizer_argument, equal_nan=True)
    assert sw.variant == "switching" and sw.covered_by_theorems is False


def test_switching_one_graph_down_to_the_resolution_floor():
    # long enough for the encoder to stop at its floor: halted_at must agree too
    rng = np.random.default_rng(5)
    x0 = _x0(rng, 3, 5)
    S = _pattern(rng, (3, 700), 0.2)
    kw = dict(x0_user=x0, K=1600, success=S, record="summary", **PAR)
    ref = simulate_zih_linear(CANON, K_AUV_GAINS, STAR, **kw)
    sw = simulate_zih_beyond(CANON, K_AUV_GAINS, STAR, **kw)
    assert (ref.halted_at > 0).all()
    assert np.array_equal(ref.halted_at, sw.halted_at)
    assert np.array_equal(ref.final_state, sw.final_state)


@pytest.mark.parametrize("K", [1, 1600])
def test_per_link_with_one_shared_pattern_is_the_paper_protocol(K):
    # every link fails together: each agent's per-link encoders coincide with its
    # broadcast encoder; the coupling is summed per link instead of in the Laplacian's
    # row order, hence agreement to rounding (1e-12 relative), not bit for bit
    rng = np.random.default_rng(3)
    G = Graph.from_edges([[1, 2, 0.7], [2, 3, 1.3], [3, 4, 0.4], [4, 1, 1.0], [1, 3, 0.5]])
    x0 = _x0(rng, 10, 4)
    S = _pattern(rng, (10, 301), 0.5)
    E = union_links([G.laplacian])[0].size
    kw = dict(x0_user=x0, K=K, record="full", **PAR)
    ref = simulate_zih_linear(CANON, K_AUV_GAINS, G, success=S, **kw)
    pl = simulate_zih_beyond(CANON, K_AUV_GAINS, G, per_link=True,
                             success=np.repeat(S[:, :, None], E, axis=2), **kw)
    scale = np.abs(ref.x).max()
    assert np.abs(ref.x - pl.x).max() <= 1e-12 * scale
    assert np.abs(ref.final_state - pl.final_state).max() <= 1e-12 * scale
    # saturations are counted per symbol: one per link instead of one per agent
    assert np.array_equal(ref.quantizer_saturations > 0, pl.quantizer_saturations > 0)
    assert np.array_equal(ref.first_saturation, pl.first_saturation)
    assert np.array_equal(ref.success, pl.success)
    assert np.allclose(pl.link_success_fraction, ref.successful_transmissions / 300, rtol=0,
                       atol=1e-15)
    assert pl.bits_per_agent_per_attempt == 3 * ref.bits_per_link_per_attempt  # max degree 3


# ------------------------------------------------------------------ literal loops
def _q(nu, K):
    return math.copysign(min(math.floor(abs(nu) + 0.5), K), nu)


def _step_plant(x, h, k):
    shifted = x[1:]
    return [*shifted, h - sum(k[m] * shifted[m] for m in range(len(k)))]


def _h0(x, k):
    return x[-1] + sum(k[m] * x[m] for m in range(len(k)))


def literal_per_link(edges, k, T, c, g1, beta0, K, S, x0):
    """Each agent, each link, each attempt in plain Python (undirected link attempts)."""
    N = len(x0)
    x = [list(map(float, xi)) for xi in x0]
    h = [_h0(xi, k) for xi in x]
    est = {}
    n = [0] * len(edges)
    for i, j, _ in edges:
        est[(i, j)] = est[(j, i)] = 0.0  # est[(i, j)]: i's copy of j's encoder for link ij
    for t in range(S.shape[0]):
        delivered = []
        if t >= 1:
            for e, (i, j, _) in enumerate(edges):
                if S[t, e]:
                    beta = beta0 * g1 ** n[e]
                    for rcv, snd in ((i, j), (j, i)):
                        est[(rcv, snd)] += beta * _q((h[snd] - est[(rcv, snd)]) / beta, K)
                    n[e] += 1
                    delivered.append(e)
        if t == S.shape[0] - 1:
            break
        new = list(h)
        for e in delivered:
            i, j, w = edges[e]
            new[i] -= c * T * w * (est[(j, i)] - est[(i, j)])
            new[j] -= c * T * w * (est[(i, j)] - est[(j, i)])
        h = new
        x = [_step_plant(x[i], h[i], k) for i in range(N)]
    return np.array(x)


def literal_switching(graphs, gidx, k, T, c, g1, beta0, K, S, x0):
    """The paper's broadcast protocol, agent by agent, with the attempt's graph."""
    N = len(x0)
    x = [list(map(float, xi)) for xi in x0]
    h = [_h0(xi, k) for xi in x]
    chi = [0.0] * N
    n = 0
    for t in range(S.shape[0]):
        ok = t >= 1 and S[t]
        if ok:
            beta = beta0 * g1 ** n
            chi = [chi[i] + beta * _q((h[i] - chi[i]) / beta, K) for i in range(N)]
            n += 1
        if t == S.shape[0] - 1:
            break
        if ok:
            h = [h[i] - c * T * sum(w * (chi[i] - chi[j]) for (a, b, w) in graphs[gidx[t]]
                                    for (ii, j) in ((a, b), (b, a)) if ii == i)
                 for i in range(N)]
        x = [_step_plant(x[i], h[i], k) for i in range(N)]
    return np.array(x)


def test_per_link_against_a_literal_loop():
    rng = np.random.default_rng(7)
    edges1 = [[1, 2, 1.0], [2, 3, 0.6], [3, 4, 1.4], [1, 4, 0.8]]
    G = Graph.from_edges(edges1)
    ea, eb, W = union_links([G.laplacian])
    edges = [(int(a), int(b), float(w)) for a, b, w in zip(ea, eb, W[0], strict=True)]
    x0 = rng.uniform(0.0, 60.0, size=(4, 3))
    S = _pattern(rng, (1, 51, len(edges)), 0.35)[0]
    K = 3
    res = simulate_zih_beyond(CANON, K_AUV_GAINS, G, per_link=True, x0_user=x0, success=S,
                              K=K, **PAR)
    lit = literal_per_link(edges, list(K_AUV_GAINS), 1.0, 0.2, 0.9, 100.0, K, S, x0)
    assert not np.all(S)  # the links really fail on their own
    assert np.allclose(res.final_state[0], lit, rtol=1e-9, atol=1e-9)
    # and it differs from the paper's protocol on the "any link" pattern
    ref = simulate_zih_linear(CANON, K_AUV_GAINS, G, x0_user=x0, success=res.success[0], K=K,
                              **PAR)
    assert np.abs(ref.final_state - res.final_state).max() > 1e-6


def test_switching_against_a_literal_loop():
    rng = np.random.default_rng(8)
    g_a = [(0, 1, 1.0), (1, 2, 1.0)]
    g_b = [(0, 2, 0.5), (0, 1, 2.0)]
    laps = [Graph.from_edges([[a + 1, b + 1, w] for a, b, w in g], 3).laplacian
            for g in (g_a, g_b)]
    x0 = rng.uniform(0.0, 60.0, size=(3, 3))
    S = _pattern(rng, (1, 51), 0.3)[0]
    gidx = rng.integers(0, 2, size=51)
    K = 2
    res = simulate_zih_beyond(CANON, K_AUV_GAINS, laps, graph_index=gidx, x0_user=x0,
                              success=S, K=K, **PAR)
    lit = literal_switching([g_a, g_b], gidx, list(K_AUV_GAINS), 1.0, 0.2, 0.9, 100.0, K, S, x0)
    assert np.allclose(res.final_state[0], lit, rtol=1e-9, atol=1e-9)
    one = simulate_zih_beyond(CANON, K_AUV_GAINS, laps[0], x0_user=x0, success=S, K=K, **PAR)
    assert np.abs(one.final_state - res.final_state).max() > 1e-6  # the switch matters


def test_per_link_with_switching_against_a_literal_loop():
    # a link absent from the attempt's graph carries nothing, as a failed one
    rng = np.random.default_rng(9)
    g_a = [[1, 2], [2, 3], [3, 4]]
    g_b = [[1, 3], [2, 4], [1, 2]]
    laps = [Graph.from_edges(g, 4).laplacian for g in (g_a, g_b)]
    ea, eb, W = union_links(laps)
    x0 = rng.uniform(0.0, 60.0, size=(4, 3))
    S = _pattern(rng, (1, 51, ea.size), 0.3)[0]
    gidx = np.arange(51) % 2
    res = simulate_zih_beyond(CANON, K_AUV_GAINS, laps, per_link=True, graph_index=gidx,
                              x0_user=x0, success=S, K=3, **PAR)
    # literal: the per-link loop on the union graph with a link's attempt delivered iff it
    # succeeded and belongs to the attempt's graph, at that graph's weight
    N = 4
    x = [list(map(float, xi)) for xi in x0]
    k = list(K_AUV_GAINS)
    h = [_h0(xi, k) for xi in x]
    est = {(int(a), int(b)): 0.0 for a, b in zip(ea, eb, strict=True)}
    est.update({(b, a): 0.0 for a, b in list(est)})
    n = [0] * ea.size
    for t in range(51):
        dl = []
        if t >= 1:
            for e in range(ea.size):
                if S[t, e] and W[gidx[t], e] > 0:
                    i, j = int(ea[e]), int(eb[e])
                    beta = 100.0 * 0.9 ** n[e]
                    for rcv, snd in ((i, j), (j, i)):
                        est[(rcv, snd)] += beta * _q((h[snd] - est[(rcv, snd)]) / beta, 3)
                    n[e] += 1
                    dl.append(e)
        if t == 50:
            break
        new = list(h)
        for e in dl:
            i, j, w = int(ea[e]), int(eb[e]), W[gidx[t], e]
            new[i] -= 0.2 * w * (est[(j, i)] - est[(i, j)])
            new[j] -= 0.2 * w * (est[(i, j)] - est[(j, i)])
        h = new
        x = [_step_plant(x[i], h[i], k) for i in range(N)]
    assert np.allclose(res.final_state[0], np.array(x), rtol=1e-9, atol=1e-9)
    assert res.variant == "per-link+switching"


def test_per_link_keeps_the_average_of_h_and_the_prediction():
    rng = np.random.default_rng(2)
    x0 = _x0(rng, 6, 5)
    E = 4
    S = _pattern(rng, (6, 500, E), 0.3)
    res = simulate_zih_beyond(CANON, K_AUV_GAINS, STAR, per_link=True, x0_user=x0, success=S,
                              K=1600, **PAR)
    h0 = x0[:, :, 2] + x0[:, :, :2] @ K_AUV_GAINS
    assert np.allclose(res.final_h.mean(axis=1), h0.mean(axis=1), rtol=1e-12, atol=0)
    assert res.consensus_reached.all()
    assert res.prediction_agrees.all()


# ------------------------------------------------------------------ result and inputs
def test_the_result_says_it_is_not_covered_everywhere():
    rng = np.random.default_rng(1)
    S = _pattern(rng, (2, 41, 4), 0.3)
    res = simulate_zih_beyond(CANON, K_AUV_GAINS, STAR, per_link=True, x0_user=_x0(rng, 2, 5),
                              success=S, K=1600, **PAR)
    s = res.summary()
    assert s["covered_by_theorems"] is False and "per-link DoS" in s["not_covered_reason"]
    assert str(s).splitlines()[1].startswith("NOT covered by Theorems 1-3 (per-link)")
    one = res.run(1).summary()
    assert one["covered_by_theorems"] is False and isinstance(one["link_success_fraction"], float)
    back = BeyondSimulation.from_dict(res.to_dict())
    assert back.covered_by_theorems is False and back.variant == "per-link"
    assert np.array_equal(back.link_success_fraction, res.link_success_fraction)
    assert np.array_equal(back.final_state, res.final_state)
    assert "NOT covered by Theorems 1-3" in repr(res)


def test_bad_inputs_are_typed_errors_naming_the_argument():
    rng = np.random.default_rng(0)
    x0 = _x0(rng, 1, 5)
    S = _pattern(rng, (1, 11, 4), 0.3)
    kw = dict(x0_user=x0, K=3, **PAR)
    with pytest.raises(SimulationError, match="E = 4") as e:
        simulate_zih_beyond(CANON, K_AUV_GAINS, STAR, per_link=True, success=S[:, :, :3], **kw)
    assert e.value.field.endswith("success")
    bad0 = S.copy()
    bad0[0, 0, 1] = False
    with pytest.raises(SimulationError, match="attempt 0"):
        simulate_zih_beyond(CANON, K_AUV_GAINS, STAR, per_link=True, success=bad0, **kw)
    with pytest.raises(SimulationError, match=r"0\.\.1") as e:
        simulate_zih_beyond(CANON, K_AUV_GAINS, [STAR, STAR], success=S[:, :, 0],
                            graph_index=np.full(11, 2), **kw)
    assert e.value.field.endswith("graph_index")
    path = Graph.from_edges([[1, 2], [2, 3]])
    with pytest.raises(SimulationError, match="share their agents"):
        simulate_zih_beyond(CANON, K_AUV_GAINS, [STAR, path], success=S[:, :, 0], **kw)


def test_switching_batch_with_a_graph_per_run_and_attempt():
    # several runs, each with its own random graph sequence: every run equals the
    # literal loop of its own sequence (the batch's products are split per graph)
    rng = np.random.default_rng(12)
    g_a = [(0, 1, 1.0), (1, 2, 1.0), (2, 3, 0.5)]
    g_b = [(0, 2, 0.5), (0, 1, 2.0), (1, 3, 1.0)]
    g_c = [(0, 3, 1.0), (3, 2, 1.0), (2, 1, 1.0)]
    graphs = [g_a, g_b, g_c]
    laps = [Graph.from_edges([[a + 1, b + 1, w] for a, b, w in g], 4).laplacian for g in graphs]
    runs = 4
    x0 = rng.uniform(0.0, 60.0, size=(runs, 4, 3))
    S = _pattern(rng, (runs, 51), 0.3)
    gidx = rng.integers(0, 3, size=(runs, 51))
    res = simulate_zih_beyond(CANON, K_AUV_GAINS, laps, graph_index=gidx, x0_user=x0,
                              success=S, K=2, **PAR)
    for i in range(runs):
        lit = literal_switching(graphs, gidx[i], list(K_AUV_GAINS), 1.0, 0.2, 0.9, 100.0, 2,
                                S[i], x0[i])
        assert np.allclose(res.final_state[i], lit, rtol=1e-9, atol=1e-9), i

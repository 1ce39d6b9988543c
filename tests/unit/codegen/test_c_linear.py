"""The exported C library of linear designs against the Python simulator (issue 13, item 2).

Each design is exported, compiled with the system C compiler and run through its host
program ``zih_sim`` over 10,000 attempts under a bounded and a sustained DoS pattern
(seeded); the symbols of every executed attempt must be the Python run's ``codes`` and
the final states must agree to 1e-12 relative. The designs: the AUV of Section V-B with
K = 1 and K = 1600, and a fourth-order plant given in non-canonical coordinates on a
12-agent ring made through the native-input API (networkx graph, python-control plant).
"""

from __future__ import annotations

import ctypes
import re
import subprocess

import numpy as np
import pytest
from conftest import TIMEOUT, executed, make, run_sim, sim_input
from paper_data import EXAMPLES
from ring_data import fourth_order_ring

import zihdesign as z
from zihdesign.codegen import write_c_library
from zihdesign.dos import BoundedLosses, SustainedAttack
from zihdesign.protocol import log_zoom_rate, scaling
from zihdesign.sim import simulate_zih_linear

STEPS = 10_000


def _fourth_order_ring():
    return fourth_order_ring()


def _design(name: str):
    if name == "auv-k1":
        d = z.design(EXAMPLES / "auv_k1.toml")
    elif name == "auv-k1600":
        d = z.design(EXAMPLES / "design_vb_k1600.toml")
    else:
        d, x0 = _fourth_order_ring()
        return d, x0
    return d, np.asarray(d.problem.initial.states, dtype=float)


@pytest.fixture(scope="module", params=["auv-k1", "auv-k1600", "ring12-order4"])
def built(request, tmp_path_factory):
    design, x0 = _design(request.param)
    assert design.certified
    folder = tmp_path_factory.mktemp(request.param)
    design.export_c(folder)
    make(folder, "zih_sim", "libzih_agent.so")
    return request.param, design, x0, folder


def _python_run(design, x0, success):
    p = design.parameters
    pr = design.problem
    return simulate_zih_linear(pr.canonical, p.k, pr.graph.laplacian, x0_user=x0, T=p.T,
                               c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
                               beta0=p.beta0, K=p.K, success=success, record="full")


def _pattern(kind: str, T: float, seed: int) -> np.ndarray:
    if kind == "bounded":
        model = BoundedLosses(max_consecutive=4, mode="random", p=0.5)
    else:
        model = SustainedAttack(attack=(0.0, 95.0), free=(0.0, 5.0))
    return model.sample_run(STEPS + 1, T=T, rng=np.random.default_rng(seed))


def _compare(sim, sym, states, enc, exact=False):
    ex = executed(sim)
    n_lines = STEPS if sim.diverged_at[0] < 0 else int(sim.diverged_at[0]) - 1
    assert sym.shape[0] == n_lines
    codes = np.asarray(sim.codes)[:, 0, :]  # (steps+1, N), attempt 0 first
    rows = np.flatnonzero(ex[1 : n_lines + 1]) + 1
    assert rows.size > 0
    np.testing.assert_array_equal(sym[rows - 1], codes[rows])
    ref = np.asarray(sim.final_state)[0]
    scale = float(np.max(np.abs(ref)))
    np.testing.assert_allclose(states, ref, rtol=1e-12, atol=1e-12 * scale)
    # the encoder's state is canonical (no coordinate change): equal bit for bit, and
    # beta(n) says how many updates were executed (the resolution floor)
    np.testing.assert_array_equal(enc[:, 0], np.full(enc.shape[0], sim.final_beta[0]))
    np.testing.assert_array_equal(enc[:, 1], np.asarray(sim.final_chi)[0])
    if exact:  # P = I: the coordinate change is exact too
        np.testing.assert_array_equal(states, ref)


@pytest.mark.parametrize("dos", ["bounded", "sustained"])
def test_symbols_and_final_states_equal_the_simulator(built, dos):
    name, design, x0, folder = built
    success = _pattern(dos, design.parameters.T, seed=11)
    sim = _python_run(design, x0, success)
    sym, states, enc = run_sim(folder / "zih_sim", x0, success)
    _compare(sim, sym, states, enc, exact=design.problem.canonical.is_identity)
    if name == "auv-k1" and dos == "bounded":
        # ~5,000 successes pass this design's resolution floor (nmax ~ 4,000): the floor
        # is part of what is compared
        assert sim.halted_at[0] > 0


def test_divergence_guard_stops_where_the_simulator_does(tmp_path):
    """Gains k with A~ of (132) unstable (eigenvalues +-sqrt(3)): x grows past 1e150 while h
    converges; the C agent stops at the simulator's attempt with its state."""
    d = z.design(EXAMPLES / "auv_k1.toml")
    pr = d.problem
    params = d.parameters.replace(k=(-3.0, 0.0))
    write_c_library(tmp_path, params, pr.graph.laplacian, canonical=pr.canonical)
    make(tmp_path, "zih_sim")
    x0 = np.asarray(pr.initial.states, dtype=float)
    success = np.ones(STEPS + 1, dtype=bool)
    p = params
    with pytest.warns(UserWarning, match="not Schur stable"):
        sim = simulate_zih_linear(pr.canonical, p.k, pr.graph.laplacian, x0_user=x0, T=p.T,
                                  c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
                                  beta0=p.beta0, K=p.K, success=success, record="full")
    assert 0 < sim.diverged_at[0] < STEPS
    sym, states, enc = run_sim(tmp_path / "zih_sim", x0, success)
    _compare(sim, sym, states, enc, exact=True)


def test_beta_table_is_numpys_scaling_exactly(tmp_path):
    """The hex literals of the table read back to numpy's beta(n), bit for bit."""
    d = z.design(EXAMPLES / "auv_k1.toml")
    d.export_c(tmp_path)
    src = (tmp_path / "zih_agent.c").read_text()
    body = re.search(r"ZIH_BETA_TAB\[ZIH_BETA_TABLE_LEN\] = \{(.*?)\};", src, re.S).group(1)
    tab = np.array([float.fromhex(t) for t in body.replace("\n", " ").split(",")])
    p = d.parameters
    ref = scaling(p.beta0, log_zoom_rate(p.one_minus_gamma1), np.arange(tab.shape[0]))
    np.testing.assert_array_equal(tab, ref)
    # the table ends one past the last beta(n) >= 1e-290 (the engine's lowest floor)
    assert tab[-2] >= 1e-290 > tab[-1]


def _lib(folder):
    lib = ctypes.CDLL(str(folder / "libzih_agent.so"))
    lib.zih_agent_size.restype = ctypes.c_size_t
    lib.zih_agent_init.argtypes = [ctypes.c_void_p, ctypes.c_int,
                                   ctypes.POINTER(ctypes.c_double), ctypes.c_long]
    lib.zih_agent_symbol.argtypes = [ctypes.c_void_p]
    lib.zih_agent_symbol.restype = ctypes.c_long
    lib.zih_agent_attempt.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_long)]
    lib.zih_agent_state.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
    lib.zih_h_of_user.argtypes = [ctypes.POINTER(ctypes.c_double)]
    lib.zih_h_of_user.restype = ctypes.c_double
    lib.zih_resolution_nmax.argtypes = [ctypes.c_double]
    lib.zih_resolution_nmax.restype = ctypes.c_long
    lib.zih_pack.argtypes = [ctypes.c_char_p, ctypes.c_ulong, ctypes.c_int, ctypes.c_long]
    lib.zih_pack.restype = ctypes.c_size_t
    lib.zih_unpack.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.POINTER(ctypes.c_ulong),
                               ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_long)]
    return lib


def test_ctypes_agents_exchanging_datagrams_equal_the_simulator(built):
    """The contract API through ctypes, each symbol sent through zih_pack/zih_unpack."""
    _, design, x0, folder = built
    lib = _lib(folder)
    n, r = x0.shape
    steps = 600
    success = _pattern("bounded", design.parameters.T, seed=5)[: steps + 1]
    xs = [(ctypes.c_double * r)(*row) for row in x0]
    nmax = lib.zih_resolution_nmax(max(abs(lib.zih_h_of_user(x)) for x in xs))
    size = lib.zih_agent_size()
    agents = [(ctypes.c_double * (size // 8 + 1))() for _ in range(n)]  # 8-byte aligned
    for i in range(n):
        assert lib.zih_agent_init(agents[i], i, xs[i], nmax) == 0
    nb = [[lib.zih_agent_neighbour(i, j) for j in range(lib.zih_agent_degree(i))]
          for i in range(n)]
    L = np.asarray(design.problem.graph.laplacian.toarray() if hasattr(
        design.problem.graph.laplacian, "toarray") else design.problem.graph.laplacian)
    assert nb == [sorted(np.flatnonzero((L[i] != 0) & (np.arange(n) != i)).tolist())
                  for i in range(n)]
    dgram = int(re.search(r"#define ZIH_DATAGRAM_BYTES (\d+)",
                          (folder / "zih_agent.h").read_text()).group(1))
    assert dgram == 6 + (design.parameters.bits + 7) // 8
    sym = np.zeros((steps, n), dtype=np.int64)
    buf = ctypes.create_string_buffer(dgram)
    for k in range(1, steps + 1):
        wire = {}
        for i in range(n):
            q = lib.zih_agent_symbol(agents[i])
            sym[k - 1, i] = q
            assert lib.zih_pack(buf, k, i, q) == dgram
            at, snd, got = ctypes.c_ulong(), ctypes.c_int(), ctypes.c_long()
            assert lib.zih_unpack(buf.raw, dgram, ctypes.byref(at), ctypes.byref(snd),
                                  ctypes.byref(got)) == 0
            assert (at.value, snd.value) == (k, i)
            wire[i] = got.value
        if k == steps:
            break
        for i in range(n):
            recv = (ctypes.c_long * max(1, len(nb[i])))(*[wire[j] for j in nb[i]])
            lib.zih_agent_attempt(agents[i], int(success[k]), recv)
    out = np.zeros((n, r))
    for i in range(n):
        x = (ctypes.c_double * r)()
        lib.zih_agent_state(agents[i], x)
        out[i] = list(x)
    sim = _python_run(design, x0, success)
    ex = executed(sim)
    rows = np.flatnonzero(ex[1:]) + 1
    np.testing.assert_array_equal(sym[rows - 1], np.asarray(sim.codes)[rows, 0, :])
    ref = np.asarray(sim.final_state)[0]
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(ref))))


def test_make_check_and_the_sanitized_host(tmp_path):
    """``make check`` (strict warnings as errors, ASan + UBSan, the C round-trip test) and
    zih_sim built with the sanitizers reproduce the simulator too."""
    d = z.design(EXAMPLES / "auv_k1.toml")
    d.export_c(tmp_path)
    proc = make(tmp_path, "check")
    assert proc.stdout.count("zih_test: ok") == 2
    x0 = np.asarray(d.problem.initial.states, dtype=float)
    success = _pattern("sustained", d.parameters.T, seed=2)[:2001]
    sim = _python_run(d, x0, success)
    proc = subprocess.run([str(tmp_path / "zih_sim_san")],
                          input=sim_input(x0, success), capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert proc.returncode == 0 and "runtime error" not in proc.stderr, proc.stderr
    got = np.array([[float(v) for v in ln.split()] for ln in proc.stdout.splitlines()])
    ref = np.asarray(sim.final_state)[0]
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(ref))))


def test_gamma1_one_has_no_floor(tmp_path):
    """gamma1 = 1 (uncertified: beta never zooms): no resolution floor, as in the engine."""
    d = z.design(EXAMPLES / "auv_k1.toml")
    pr = d.problem
    params = d.parameters.replace(one_minus_gamma1=0.0)
    write_c_library(tmp_path, params, pr.graph.laplacian, canonical=pr.canonical)
    header = (tmp_path / "zih_agent.h").read_text()
    assert "#define ZIH_HAS_FLOOR 0" in header and "#define ZIH_BETA_TABLE_LEN 2" in header
    make(tmp_path, "zih_sim")
    x0 = np.asarray(pr.initial.states, dtype=float)
    success = _pattern("bounded", params.T, seed=3)[:2001]
    p = params
    sim = simulate_zih_linear(pr.canonical, p.k, pr.graph.laplacian, x0_user=x0, T=p.T, c=p.c,
                              gamma1=1.0, beta0=p.beta0, K=p.K,
                              success=success, record="full")
    assert sim.halted_at[0] < 0
    sym, states, enc = run_sim(tmp_path / "zih_sim", x0, success)
    ex = executed(sim)
    rows = np.flatnonzero(ex[1:]) + 1
    np.testing.assert_array_equal(sym[rows - 1], np.asarray(sim.codes)[rows, 0, :])
    np.testing.assert_array_equal(states, np.asarray(sim.final_state)[0])
    np.testing.assert_array_equal(enc[:, 1], np.asarray(sim.final_chi)[0])


def test_the_wire_format_examples_of_the_docs(built):
    """docs/wire-format.md's datagrams (and a 3-bit one), packed and unpacked."""
    name, _, _, folder = built
    lib = _lib(folder)
    cases = {"auv-k1": [(1, 0, 0, "00000001000000"), (2, 3, 1, "00000002000301"),
                        (258, 4, -1, "00000102000403")],
             "auv-k1600": [(258, 4, -1600, "000001020004" + "09c0")],
             "ring12-order4": [(258, 11, -1, "00000102000b07"), (7, 2, 3, "00000007000203")]}[name]
    for attempt, sender, symbol, hexa in cases:
        buf = ctypes.create_string_buffer(len(hexa) // 2)
        assert lib.zih_pack(buf, attempt, sender, symbol) == len(hexa) // 2
        assert buf.raw.hex() == hexa
        at, snd, got = ctypes.c_ulong(), ctypes.c_int(), ctypes.c_long()
        assert lib.zih_unpack(bytes.fromhex(hexa), len(hexa) // 2, ctypes.byref(at),
                              ctypes.byref(snd), ctypes.byref(got)) == 0
        assert (at.value, snd.value, got.value) == (attempt, sender, symbol)
    # the most negative two's complement code is never a symbol: refused
    bits = {"auv-k1": 2, "auv-k1600": 12, "ring12-order4": 3}[name]
    code = 1 << (bits - 1)
    raw = bytes.fromhex("000000010000") + code.to_bytes((bits + 7) // 8, "big")
    at, snd, got = ctypes.c_ulong(), ctypes.c_int(), ctypes.c_long()
    assert lib.zih_unpack(raw, len(raw), ctypes.byref(at), ctypes.byref(snd),
                          ctypes.byref(got)) == -6  # ZIH_ESYMBOL


def test_init_and_table_lookups_refuse_bad_arguments(built):
    """The negative codes of zih_agent.h: bad id, nmax < -1, a non-finite state."""
    _, _, x0, folder = built
    lib = _lib(folder)
    n, r = x0.shape
    a = (ctypes.c_double * (lib.zih_agent_size() // 8 + 1))()
    x = (ctypes.c_double * r)(*x0[0])
    assert lib.zih_agent_init(a, n, x, 10) == -1  # ZIH_EID
    assert lib.zih_agent_init(a, -1, x, 10) == -1
    assert lib.zih_agent_init(a, 0, x, -2) == -2  # ZIH_ENMAX
    bad = (ctypes.c_double * r)(*([float("nan")] + [0.0] * (r - 1)))
    assert lib.zih_agent_init(a, 0, bad, 10) == -3  # ZIH_ESTATE
    assert lib.zih_agent_init(a, 0, x, -1) == 0  # nmax = -1: no update is ever executed
    assert lib.zih_agent_degree(n) == -1 and lib.zih_agent_neighbour(0, n) == -1
    assert lib.zih_pack(ctypes.create_string_buffer(16), 1 << 32, 0, 0) == 0


def test_the_makefile_undoes_fast_math_and_fma_given_in_cflags(tmp_path):
    """``make CFLAGS="-O3 -ffast-math -march=native"`` still reproduces the simulator bit for
    bit: ZIHFLAGS (-ffp-contract=off -fno-fast-math) come after CFLAGS."""
    d = z.design(EXAMPLES / "auv_k1.toml")
    d.export_c(tmp_path)
    make(tmp_path, "zih_sim", "CFLAGS=-O3 -ffast-math -march=native")
    x0 = np.asarray(d.problem.initial.states, dtype=float)
    success = _pattern("bounded", d.parameters.T, seed=11)
    sim = _python_run(d, x0, success)
    sym, states, enc = run_sim(tmp_path / "zih_sim", x0, success)
    _compare(sim, sym, states, enc, exact=True)


class _Canonical:
    """A canonical form given by hand: ``x_c = P x``."""

    def __init__(self, a, P):
        self.a = np.asarray(a, dtype=float)
        self.P = np.asarray(P, dtype=float)
        self.P_inv = np.linalg.inv(self.P)


@pytest.mark.parametrize("seed", range(6))
def test_random_networks_plants_and_parameters(tmp_path, seed):
    """Seeded random cases (weighted random graphs, orders 1-5 with zero gains, K up to
    10^6, coordinate changes), uncertified on purpose: the C must follow the engine
    wherever it goes over 3,000 attempts (cases 0 and 2 reach the resolution floor).

    The initial states are given in canonical coordinates (``zih_sim -c``): numpy's
    ``x @ P.T`` (BLAS) and the C's index-order sum may differ in the last bit, which an
    unstable closed loop like these amplifies into other symbols (docs/deploy.md)."""
    import warnings

    import scipy.sparse as sp

    from zihdesign.parameters import ProtocolParameters
    from zihdesign.sim import simulate_zih_canonical

    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(3, 9))
    r = [1, 2, 3, 4, 5, 3][seed]
    W = np.triu(rng.uniform(0.2, 2.0, (n, n)) * (rng.random((n, n)) < 0.5), 1)
    W[np.arange(n - 1), np.arange(1, n)] = rng.uniform(0.5, 1.5, n - 1)  # a path: connected
    W = W + W.T
    L = sp.csr_array(np.diag(W.sum(axis=1)) - W)
    k = rng.uniform(-0.6, 0.6, r - 1)
    k[rng.random(r - 1) < 0.3] = 0.0
    a = rng.uniform(-0.5, 0.5, r)
    P = np.eye(r) + (0.0 if seed == 0 else 0.4) * rng.standard_normal((r, r))
    canon = _Canonical(a, P)
    K = int([1, 3, 1600, 10**6, 7, 2][seed])
    params = ProtocolParameters(T=float(rng.uniform(0.1, 1.0)), K=K,
                                c=float(rng.uniform(0.01, 0.3)),
                                one_minus_gamma1=float(rng.uniform(0.005, 0.05)),
                                beta0=float(rng.uniform(1.0, 50.0)), C_h=1.0, k=tuple(k))
    write_c_library(tmp_path, params, L, canonical=canon)
    make(tmp_path, "zih_sim")
    xc0 = rng.uniform(-20.0, 20.0, (n, r))
    success = BoundedLosses(max_consecutive=6, mode="random", p=0.6).sample_run(
        3001, T=params.T, rng=np.random.default_rng(seed))
    p = params
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an unstable A~ is warned about; it is the point
        sim = simulate_zih_canonical(a, p.k, L, x0=xc0, T=p.T, c=p.c, gamma1=p.gamma1,
                                     one_minus_gamma1=p.one_minus_gamma1, beta0=p.beta0,
                                     K=p.K, success=success, record="full")
    sym, states, enc = run_sim(tmp_path / "zih_sim", xc0, success, "-c")
    ex = executed(sim)
    last = 3000 if sim.diverged_at[0] < 0 else int(sim.diverged_at[0]) - 1
    assert sym.shape[0] == last
    rows = np.flatnonzero(ex[1 : last + 1]) + 1
    np.testing.assert_array_equal(sym[rows - 1], np.asarray(sim.codes)[rows, 0, :])
    np.testing.assert_array_equal(enc[:, 1], np.asarray(sim.final_chi)[0])
    np.testing.assert_array_equal(enc[:, 0], np.full(n, sim.final_beta[0]))
    ref = np.asarray(sim.final_state)[0] @ canon.P_inv.T  # canonical -> user
    np.testing.assert_allclose(states, ref, rtol=1e-12, atol=1e-12 * float(np.abs(ref).max()))

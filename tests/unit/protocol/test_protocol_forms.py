"""The protocol's pieces against independent references: the numpy and CasADi quantizers
against each other and against (20) case by case, the bit count against the smallest
power of two, the scaling function against exact rational arithmetic, the consensus law
against the double sum of (16) and the limit (127) against iterating (128)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zihdesign import ProtocolParameters
from zihdesign.errors import SimulationError
from zihdesign.protocol import (
    beta_sequence,
    bits_per_sample,
    consensus_limit,
    consensus_term,
    consensus_term_casadi,
    coupling_operator,
    limit_direction,
    log_zoom_rate,
    quantize,
    quantize_casadi,
    scaling,
    scaling_casadi,
    zoom_count,
)

ULP = 2.0**-52


def _rel(a: float, exact: Fraction) -> float:
    return float(abs(Fraction(a) - exact) / exact)


# ------------------------------------------------------------------------ quantizer (20)
def _grid(K: int) -> np.ndarray:
    """Every half-integer up to +-(K + 3/2), its two float neighbours, and a few points
    in between: the boundaries where a rounding slip would show."""
    halves = np.arange(-(K + 1), K + 2) + 0.5
    pts = [halves, np.nextafter(halves, np.inf), np.nextafter(halves, -np.inf)]
    pts.append(np.linspace(-(K + 2), K + 2, 97))
    pts.append(np.array([0.0, -0.0, np.nextafter(0.5, 0.0), -np.nextafter(0.5, 0.0), 1e-300]))
    return np.concatenate(pts)


@pytest.mark.parametrize("K", [1, 2, 7, 1600])
def test_casadi_quantizer_equals_numpy_quantizer_on_the_boundaries(K):
    ca = pytest.importorskip("casadi")
    nu = _grid(K)
    x = ca.SX.sym("x", nu.size)
    kk = ca.SX.sym("K")
    sym_K = ca.Function("q", [x, kk], [quantize_casadi(x, kk)])  # K a run-time input
    fix_K = ca.Function("q", [x], [quantize_casadi(x, K)])
    want = quantize(nu, K)
    np.testing.assert_array_equal(np.asarray(sym_K(nu, K)).ravel(), want)
    np.testing.assert_array_equal(np.asarray(fix_K(nu)).ravel(), want)
    # and both are (20): |nu| = K + 1/2 is still K, the half-integers round away from 0
    edge = K + 0.5
    assert quantize([edge, -edge, np.nextafter(edge, np.inf)], K).tolist() == [K, -K, K]
    assert quantize([0.5, -0.5, np.nextafter(0.5, 0.0)], K).tolist() == [1.0, -1.0, 0.0]


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 40), st.fractions(-50, 50))
def test_quantizer_matches_20_in_exact_arithmetic(K, nu_exact):
    nu = float(nu_exact)
    x = Fraction(nu)  # the double actually quantized, exactly
    level = math.floor(abs(x) + Fraction(1, 2))
    want = math.copysign(min(K, level), nu) if level else 0.0
    assert float(quantize(nu, K)) == want


# ------------------------------------------------------------------------ bit count
def _bits_by_search(levels: int) -> int:
    b = 1
    while 2**b < levels:
        b += 1
    return b


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.integers(1, 2**20), st.integers(1, 2**52)))
def test_bits_per_sample_is_the_smallest_power_of_two_holding_2K_plus_1_levels(K):
    assert bits_per_sample(K) == _bits_by_search(2 * K + 1)


def test_every_bit_count_is_the_one_bit_count():
    for K in (1, 2, 3, 4, 1600, 2**31, 2**52):
        p = ProtocolParameters(T=1.0, K=K, c=0.1, one_minus_gamma1=0.1, beta0=1.0, C_h=1.0)
        assert p.bits == bits_per_sample(K) == p.to_dict()["bits"]
    # 2K + 1 = 2^b + 1 needs b + 1 bits; the float formula ceil(log2(.)) rounds it to b
    K = 2**52
    assert bits_per_sample(K) == 54 and math.ceil(math.log2(2.0 * K + 1)) == 53
    with pytest.raises(SimulationError):
        bits_per_sample(0)


# ------------------------------------------------------------------------ scaling (82)
def _exact_beta(beta0: float, omg: float, n: int) -> Fraction:
    return Fraction(beta0) * (1 - Fraction(omg)) ** n


def test_log_zoom_rate_keeps_one_minus_gamma1_below_double_resolution():
    assert 1.0 - 1e-17 == 1.0  # gamma1 itself is lost
    assert log_zoom_rate(1e-17) == -1e-17
    assert log_zoom_rate(gamma1=0.5) == math.log(0.5)
    assert log_zoom_rate(0.25) == math.log1p(-0.25)
    with pytest.raises(TypeError, match="one_minus_gamma1 or gamma1"):
        log_zoom_rate()


def test_scaling_at_1e_17_is_exact_where_the_running_product_does_not_move():
    beta0, omg, n = 10.0, 1e-17, 20_000
    success = np.ones(n + 1, dtype=bool)
    beta = beta_sequence(beta0, omg, success)
    exact = _exact_beta(beta0, omg, n)
    # the float recursion of the old nonlinear engine: beta <- (1 - omg) * beta
    product = beta0
    for _ in range(n):
        product *= 1.0 - omg
    assert product == beta0  # it never zooms: 1 - 1e-17 rounds to 1.0
    assert _rel(product, exact) > 500 * ULP  # 2e-13 off
    assert _rel(float(beta[-1]), exact) <= 2 * ULP
    assert _rel(float(beta[n // 2]), _exact_beta(beta0, omg, n // 2)) <= 2 * ULP


@pytest.mark.parametrize("omg", [0.3, 0.01, 1e-6, 2.0**-40])
def test_scaling_is_within_its_documented_error_of_the_exact_product(omg):
    rng = np.random.default_rng(5)
    success = rng.random(3001) < 0.6
    success[0] = True
    beta0 = 35.0
    beta = beta_sequence(beta0, omg, success)
    n = np.cumsum(success) - 1
    lg = log_zoom_rate(omg)
    for k in (1, 10, 500, 3000):
        exact = _exact_beta(beta0, omg, int(n[k]))
        if exact < Fraction(2.0**-1000):
            continue
        # a few ulps plus the rounding of the exponent n log gamma1
        assert _rel(float(beta[k]), exact) <= (4 + abs(n[k] * lg)) * ULP


def test_scaling_holds_on_failure_and_respects_the_floor():
    s = np.array([True, True, False, False, True, True, True])
    close = dict(rtol=4 * ULP, atol=0)  # exp(n log 1/2) is a correctly rounded 2^-n or a neighbour
    beta = beta_sequence(8.0, 0.5, s)
    np.testing.assert_allclose(beta, [8.0, 4.0, 4.0, 4.0, 2.0, 1.0, 0.5], **close)
    assert beta[2] == beta[3] == beta[1]  # held exactly while blocked
    floored = beta_sequence(8.0, 0.5, s, floor=1.5)
    np.testing.assert_allclose(floored, [8.0, 4.0, 4.0, 4.0, 2.0, 1.5, 1.5], **close)
    # batched patterns: one row per run, each counted on its own
    both = beta_sequence(8.0, 0.5, np.stack([s, ~s | np.eye(1, 7, 0, dtype=bool)[0]]))
    np.testing.assert_allclose(both[1], [8.0, 8.0, 4.0, 2.0, 2.0, 2.0, 2.0], **close)
    # one step of the update: the count moves only on success
    assert zoom_count(np.array([3, 3]), np.array([True, False])).tolist() == [4, 3]
    np.testing.assert_allclose(scaling(8.0, log_zoom_rate(0.5), 3), 1.0, **close)


@pytest.mark.parametrize("omg", [0.04, 1e-17])
def test_casadi_scaling_equals_numpy_scaling(omg):
    ca = pytest.importorskip("casadi")
    n = np.arange(0, 5000, 7, dtype=float)
    sym = ca.SX.sym("n", n.size)
    b0, lg, fl = ca.SX.sym("b0"), ca.SX.sym("lg"), ca.SX.sym("fl")
    fn = ca.Function("beta", [sym, b0, lg, fl], [scaling_casadi(b0, lg, sym, fl)])
    lr = log_zoom_rate(omg)
    for floor in (0.0, 0.3):
        got = np.asarray(fn(n, 10.0, lr, floor)).ravel()
        want = scaling(10.0, lr, n, floor=floor)
        # both are beta0 exp(n lg) rounded once more by exp: at most an ulp apart
        np.testing.assert_allclose(got, want, rtol=2 * ULP, atol=0)
        assert np.all(got >= floor)
    # the default floor is none (0), as the numpy form's: beta0 exp(n lg) far below 1
    deep = ca.Function("beta", [sym, b0, lg], [scaling_casadi(b0, lg, sym)])
    got = np.asarray(deep(n, 1e-3, lr)).ravel()
    np.testing.assert_allclose(got, scaling(1e-3, lr, n), rtol=2 * ULP, atol=0)
    assert got.max() <= 1e-3


def test_casadi_consensus_term_equals_numpy_consensus_term():
    ca = pytest.importorskip("casadi")
    rng = np.random.default_rng(2)
    adj = np.triu(rng.random((6, 6)), 1)
    lap = np.diag((adj + adj.T).sum(axis=1)) - (adj + adj.T)
    chi = rng.normal(size=(6, 2))
    L_s, chi_s, c_s = ca.SX.sym("L", 6, 6), ca.SX.sym("chi", 6, 2), ca.SX.sym("c")
    fn = ca.Function("u", [L_s, chi_s, c_s], [consensus_term_casadi(L_s, chi_s, c_s)])
    np.testing.assert_allclose(
        np.asarray(fn(lap, chi, 0.7)), consensus_term(lap, chi, 0.7), rtol=0, atol=1e-14
    )


# ------------------------------------------------------------------------ consensus law
def test_consensus_term_is_the_double_sum_of_16():
    rng = np.random.default_rng(11)
    n = 7
    adj = np.triu(rng.random((n, n)) * (rng.random((n, n)) < 0.6), 1)
    adj = adj + adj.T
    lap = np.diag(adj.sum(axis=1)) - adj
    chi = rng.normal(size=(n, 3))
    c = 0.37
    want = np.array([[c * sum(adj[i, j] * (chi[j, m] - chi[i, m]) for j in range(n))
                      for m in range(3)] for i in range(n)])  # fmt: skip
    np.testing.assert_allclose(consensus_term(lap, chi, c), want, rtol=0, atol=1e-13)
    import scipy.sparse as sp

    op = coupling_operator(sp.csr_array(lap), c)
    assert sp.issparse(op)
    np.testing.assert_allclose(-(op @ chi), want, rtol=0, atol=1e-13)
    np.testing.assert_allclose(-(coupling_operator(lap, c) @ chi), want, rtol=0, atol=1e-13)


def _literal_limit(k: np.ndarray, x0: np.ndarray, steps: int = 4000) -> np.ndarray:
    """Iterate (128) with h held at h* (the limit of h), A~ written out by hand."""
    m = k.size
    hstar = float(np.mean(x0 @ np.r_[k, 1.0]))
    xt = x0[0, :m].astype(float).copy()
    for _ in range(steps):
        new_last = hstar - float(np.dot(k, xt))  # x_r = h - sum_l k_l x_l, shifted in
        xt = np.r_[xt[1:], new_last] if m else xt
    x_r = hstar - float(np.dot(k, xt))
    return np.r_[xt, x_r]


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(-0.8, 0.8), min_size=1, max_size=4),
    st.integers(0, 2**31 - 1),
)
def test_consensus_limit_is_the_limit_of_128(poles, seed):
    k = np.poly(poles)[1:][::-1].real  # lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1
    rng = np.random.default_rng(seed)
    x0 = rng.normal(size=(4, k.size + 1)) * 10
    want = _literal_limit(k, x0)
    np.testing.assert_allclose(consensus_limit(k, x0), want, rtol=1e-9, atol=1e-9)


def test_consensus_limit_refuses_an_unstable_A_tilde():
    assert limit_direction([-2.0, 0.0]) is None  # lambda^2 - 2: roots +-sqrt(2)
    with pytest.raises(SimulationError) as err:
        consensus_limit([-2.0, 0.0], np.zeros((3, 3)))
    assert err.value.field == "simulate.k"
    with pytest.raises(SimulationError) as err:
        consensus_limit([0.5], np.zeros((3, 3)))
    assert err.value.field == "simulate.x0"
    assert limit_direction([]).tolist() == [1.0]  # r = 1: x = h

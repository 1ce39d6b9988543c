"""Tests of the linear simulators: zooming-in-and-holding (Section IV) and Feng-Ishii.

Reference implementations below follow the paper literally -- per agent, per link, with
one decoder state per directed edge and the control input (101) applied to (99) -- so
that the vectorized simulator is checked against the equations, not against itself.
"""

from __future__ import annotations

import itertools
import json
import math
import warnings
from fractions import Fraction
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from paper_data import (
    A_AUV,
    B_AUV,
    FI_AUV,
    X0_AUV,
    ZIH_AUV,
)
from paper_data import A_AUV_COEF as A_COEF
from paper_data import FAILURES_V_B as _FAILURES_V_B
from paper_data import K_AUV_GAINS as K_AUV

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import SimulationError
from zihdesign.protocol import quantize_into
from zihdesign.sim import (
    SUMMARY_KEYS,
    LinearSimulation,
    bits_per_sample,
    consensus_limit,
    quantize,
    simulate_feng_ishii,
    simulate_zih_canonical,
    simulate_zih_linear,
)

# ----------------------------------------------------------------------------- fixtures
FAILURES_V_B = list(_FAILURES_V_B)
HYP = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def star_laplacian(n: int = 5) -> np.ndarray:
    """Agent 1 linked to agents 2..n (for n = 5: lambda_2 = 1, lambda_N = 5)."""
    lap = np.zeros((n, n))
    lap[0, 1:] = lap[1:, 0] = -1.0
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return lap


def random_connected_laplacian(rng: np.random.Generator, n: int) -> np.ndarray:
    adj = np.zeros((n, n))
    perm = rng.permutation(n)
    for a, b in itertools.pairwise(perm):  # a random spanning path
        adj[a, b] = adj[b, a] = 1.0
    extra = rng.random((n, n)) < 0.3
    adj = np.maximum(adj, np.triu(extra, 1) + np.triu(extra, 1).T)
    np.fill_diagonal(adj, 0.0)
    return np.diag(adj.sum(axis=1)) - adj


def auv_pattern(steps: int = 400) -> np.ndarray:
    succ = np.ones(steps + 1, dtype=bool)
    succ[[f for f in FAILURES_V_B if f <= steps]] = False
    return succ


def companion(a: np.ndarray) -> np.ndarray:
    r = a.shape[0]
    ac = np.zeros((r, r))
    ac[:-1, 1:] = np.eye(r - 1)
    ac[-1] = -a
    return ac


def stable_k(rng: np.random.Generator, r: int) -> np.ndarray:
    """k with A~ of (132) having real, distinct eigenvalues inside the unit circle."""
    if r == 1:
        return np.zeros(0)
    while True:
        roots = rng.uniform(-0.8, 0.8, size=r - 1)
        if r - 1 < 2 or np.min(np.diff(np.sort(roots))) > 0.05:
            break
    poly = np.poly(roots)  # lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1
    return poly[1:][::-1].copy()


def q_exact(nu: float, K: int) -> int:
    """(20) in exact rational arithmetic."""
    f = Fraction(nu)
    mag = math.floor(abs(f) + Fraction(1, 2))
    return int(math.copysign(min(K, mag), nu)) if mag else 0


# --------------------------------------------------------------- literal references
def reference_zih(
    A, B, P, a, k, lap, *, T, c, gamma1, beta0, K, success, x0_user
) -> tuple[np.ndarray, np.ndarray]:
    """(99) with u of (101), the encoder and one decoder per directed link, per agent."""
    n, r = x0_user.shape
    kfull = np.r_[k, 1.0]
    adj = -lap.copy()
    np.fill_diagonal(adj, 0.0)
    x = [x0_user[i].astype(float).copy() for i in range(n)]
    chi = [0.0] * n
    hhat = {(j, i): 0.0 for i in range(n) for j in range(n) if adj[i, j] != 0}
    beta = beta0
    steps = len(success) - 1
    xs = [np.array(x)]
    codes = np.zeros((steps + 1, n), dtype=int)
    for kk in range(steps):
        u = []
        for i in range(n):
            z = P @ x[i]
            ui = -sum(k[m] * z[m + 1] for m in range(r - 1))
            ui += sum(a[m] * z[m] for m in range(r)) + float(kfull @ z)
            if success[kk]:  # N_i^DoS(kT) = N_i on success, empty otherwise
                nbrs = [j for j in range(n) if adj[i, j]]
                ui += c * T * sum(adj[i, j] * (hhat[(j, i)] - chi[i]) for j in nbrs)
            u.append(ui)
        x = [A @ x[i] + B * u[i] for i in range(n)]
        if success[kk + 1]:
            deltas = [q_exact((float(kfull @ (P @ x[i])) - chi[i]) / beta, K) for i in range(n)]
            for i in range(n):
                chi[i] += beta * deltas[i]
            for j, i in hhat:
                hhat[(j, i)] += beta * deltas[j]
            codes[kk + 1] = deltas
            beta *= gamma1
        xs.append(np.array(x))
    return np.array(xs), codes


def reference_feng_ishii(
    A, B, lap, *, Kc, gamma1, gamma2, beta0, K, success, x0
) -> tuple[np.ndarray, np.ndarray]:
    """(124), (125), (130) per agent, with the NOTES reading of the innovation."""
    n, r = x0.shape
    adj = -lap.copy()
    np.fill_diagonal(adj, 0.0)
    x = x0.astype(float).copy()
    xhat = np.zeros_like(x)
    beta = beta0
    xs = [x.copy()]
    codes = np.zeros((len(success), n, r), dtype=int)
    for kk in range(len(success) - 1):
        u = [float(Kc @ sum(adj[i, j] * (xhat[j] - xhat[i]) for j in range(n))) for i in range(n)]
        x = np.array([A @ x[i] + B * u[i] for i in range(n)])
        for i in range(n):
            pred = A @ xhat[i]
            if success[kk + 1]:
                d = [q_exact(v, K) for v in (x[i] - pred) / beta]
                codes[kk + 1, i] = d
                xhat[i] = pred + beta * np.array(d, dtype=float)
            else:
                xhat[i] = pred
        beta *= gamma1 if success[kk + 1] else gamma2
        xs.append(x.copy())
    return np.array(xs), codes


def auv_zih(**over) -> LinearSimulation:
    kw = dict(ZIH_AUV, success=auv_pattern(), x0=X0_AUV, k=K_AUV, laplacian=star_laplacian())
    kw.update(over)
    return simulate_zih_canonical(A_COEF, kw.pop("k"), kw.pop("laplacian"), **kw)


# ----------------------------------------------------------------------------- quantizer
def test_quantizer_boundaries_of_eq_20():
    K = 3
    below_half = np.nextafter(0.5, 0.0)
    cases = {
        0.0: 0,
        0.5: 1,
        -0.5: -1,
        below_half: 0,  # floor(|nu| + 0.5) in float64 would wrongly give 1 here
        -below_half: 0,
        0.25: 0,
        1.4999999: 1,
        1.5: 2,
        np.nextafter(1.5, 0.0): 1,
        -1.5: -2,
        2.5: 3,  # half away from zero, not to even
        -2.5: -3,
        K - 0.5: K,  # (2K - 1)/2 is the first input coded K
        K + 0.5: K,
        1e9: K,
        -1e9: -K,
    }
    got = quantize(list(cases), K)
    assert got.tolist() == [float(v) for v in cases.values()]
    assert quantize([0.5, -0.5, 0.49], 1).tolist() == [1.0, -1.0, 0.0]


def test_bits_per_sample():
    assert [bits_per_sample(K) for K in (1, 2, 3, 4, 1600, 1355)] == [2, 3, 3, 4, 12, 12]
    for K in range(1, 300):
        assert bits_per_sample(K) == math.ceil(math.log2(2 * K + 1))


half_integers = st.integers(-(2**30), 2**30).map(lambda n: n + 0.5)
near_half = st.tuples(half_integers, st.integers(-3, 3)).map(
    lambda t: float(np.nextafter(t[0], math.copysign(np.inf, t[1])) if t[1] else t[0])
)


@HYP
@given(
    nu=st.lists(
        st.one_of(near_half, st.floats(-1e12, 1e12, allow_nan=False)), min_size=1, max_size=40
    ),
    K=st.integers(1, 2**20),
)
def test_quantizer_matches_exact_rational_reference(nu, K):
    got = quantize(nu, K)
    assert got.tolist() == [float(q_exact(v, K)) for v in nu]
    arr = np.array(nu).reshape(-1, 1)
    out = np.empty_like(arr)
    max_abs, sat = quantize_into(arr, K, out, axis=0)
    assert max_abs[0] == np.max(np.abs(arr))
    n_sat = int(np.count_nonzero(np.abs(arr) > K + 0.5))
    assert (0 if sat is None else int(sat[0])) == n_sat


# ----------------------------------------------------------------------------- holding
@HYP
@given(
    flags=st.lists(st.lists(st.booleans(), min_size=60, max_size=60), min_size=1, max_size=3),
    ideal=st.booleans(),
)
def test_failed_attempts_hold_h_chi_beta_exactly(flags, ideal):
    succ = np.array([[True, *f] for f in flags])
    res = simulate_zih_canonical(
        A_COEF, K_AUV, star_laplacian(), success=succ, x0=X0_AUV, ideal=ideal, **ZIH_AUV
    )
    for run in range(succ.shape[0]):
        for k in range(1, succ.shape[1]):
            if not succ[run, k]:  # attempt k failed: encoder, decoders and beta hold
                assert np.array_equal(res.chi[k, run], res.chi[k - 1, run])
                assert res.beta_record[k, run] == res.beta_record[k - 1, run]
                assert np.all(np.isnan(res.argument[k, run])) if not ideal else True
            else:
                assert res.beta_record[k, run] == pytest.approx(res.beta_record[k - 1, run] * 0.9, rel=1e-13)
                if ideal:  # unquantized reference: chi = h exactly at successful attempts
                    assert np.array_equal(res.chi[k, run], res.h[k, run])
            if k < succ.shape[1] - 1 and not succ[run, k]:  # no consensus term in u(k)
                assert np.array_equal(res.h[k + 1, run], res.h[k, run])


def test_batch_equals_individual_runs():
    rng = np.random.default_rng(3)
    succ = rng.random((4, 121)) > 0.4
    succ[:, 0] = True
    x0 = X0_AUV[None] + rng.normal(0.0, 20.0, size=(4, 5, 3))
    batch = simulate_zih_canonical(A_COEF, K_AUV, star_laplacian(), success=succ, x0=x0, **ZIH_AUV)
    assert batch.batched and batch.runs == 4
    for run in range(4):
        one = simulate_zih_canonical(
            A_COEF, K_AUV, star_laplacian(), success=succ[run], x0=x0[run], **ZIH_AUV
        )
        assert not one.batched
        np.testing.assert_allclose(batch.x[:, run], one.x[:, 0], rtol=1e-12, atol=1e-10)
        np.testing.assert_array_equal(batch.codes[:, run], one.codes[:, 0])
        assert (
            batch.summary()["successful_transmissions"][run]
            == one.summary()["successful_transmissions"]
        )


# ----------------------------------------------------------------------- Section V-B
def test_auv_final_state_is_eq_127_value_133_40():
    res = auv_zih()
    assert np.round(res.final_state[0], 2).tolist() == [[133.40] * 3] * 5
    assert np.round(res.predicted_consensus_state[0], 2).tolist() == [133.40] * 3
    assert res.prediction_agrees[0] and res.consensus_reached[0]
    assert res.prediction_error[0] < 1e-10
    np.testing.assert_allclose(consensus_limit(K_AUV, X0_AUV), [133.40] * 3, rtol=1e-12)
    s = res.summary()
    assert set(s) == set(SUMMARY_KEYS)
    assert s["attempts"] == 400 and s["successful_transmissions"] == 390
    assert s["dos_fraction"] == pytest.approx(10 / 400)
    assert s["max_consecutive_losses"] == 1
    assert s["quantizer_saturations"] == 0 and s["max_quantizer_argument"] < 1600.5
    assert s["bits_per_link_per_attempt"] == 12  # ceil(log2(3201))
    assert s["final_consensus_error"] < 1e-10
    json.dumps(s.to_dict())


def test_auv_baseline_diverges_in_state_and_is_worse():
    ours = auv_zih()
    base = simulate_feng_ishii(
        A_AUV, B_AUV, star_laplacian(), success=auv_pattern(), x0=X0_AUV, **FI_AUV
    )
    assert base.scheme == "feng-ishii" and base.predicted_consensus_state is None
    assert base.bits_per_link_per_attempt == 3 * 12
    # A has the eigenvalue 1.087: the common mode, hence the state norm, grows without bound.
    norms = np.abs(base.x[:, 0]).max(axis=(1, 2))
    assert norms[-1] > 1e12 * norms[0]
    assert np.all(np.diff(norms[200:]) > 0)
    assert not np.any(base.diverged)  # 1e17 is still far from the 1e150 guard
    # Consensus error under the same DoS pattern exceeds ours at every attempt k >= 1.
    err = lambda res: np.ptp(res.delta()[:, 0], axis=1).max(axis=1)  # noqa: E731
    e_base, e_ours = err(base), err(ours)
    assert np.all(e_base[1:] > e_ours[1:])
    assert base.final_consensus_error[0] > 1e3 * ours.final_consensus_error[0]
    assert np.all(np.isfinite(base.x)) and base.summary()["predicted_consensus_state"] is None


def test_beta0_too_small_saturates_at_the_first_transmission():
    res = auv_zih(K=1, gamma1=0.9925, c=0.015, beta0=60.0)
    h0 = X0_AUV @ np.r_[K_AUV, 1.0]
    assert abs(h0[2]) / 60.0 > 1.5  # h_3(0) = 190.97: beyond K + 1/2 for K = 1
    assert np.array_equal(res.argument[1, 0], h0 / 60.0)  # chi(0) = 0, h(1) = h(0)
    assert res.codes[1, 0].tolist() == [q_exact(v, 1) for v in h0 / 60.0]
    assert res.first_saturation[0] == 1
    assert res.saturations_per_attempt[1, 0] == np.count_nonzero(np.abs(h0 / 60.0) > 1.5)
    assert res.summary()["quantizer_saturations"] >= 1
    assert res.summary()["bits_per_link_per_attempt"] == 2
    ok = auv_zih(K=1, gamma1=0.9925, c=0.015, beta0=130.0)  # > 190.97 / 1.5
    assert ok.first_saturation[0] == -1 and ok.max_argument_per_attempt[1, 0] <= 1.5


# ---------------------------------------------------------- against literal references
def test_vectorized_matches_literal_protocol_in_user_coordinates():
    rng = np.random.default_rng(11)
    n, r = 5, 3
    lap = random_connected_laplacian(rng, n)
    a = rng.uniform(-2.0, 2.0, size=r)  # A_c is typically unstable
    k = stable_k(rng, r)
    P = rng.normal(size=(r, r)) + 2.0 * np.eye(r)
    P_inv = np.linalg.inv(P)
    A_user = P_inv @ companion(a) @ P
    B_user = P_inv @ np.eye(r)[-1]
    x0 = rng.uniform(-50.0, 50.0, size=(n, r))
    succ = np.r_[True, rng.random(120) > 0.3]
    kw = dict(T=0.5, c=0.25, gamma1=0.92, beta0=200.0, K=4)
    ref_x, ref_codes = reference_zih(A_user, B_user, P, a, k, lap, success=succ, x0_user=x0, **kw)
    canon = SimpleNamespace(a=a, P=P, P_inv=P_inv)
    res = simulate_zih_linear(canon, k, lap, x0_user=x0, success=succ, **kw)
    assert res.coordinates == "user"
    scale = np.abs(ref_x).max()
    np.testing.assert_allclose(res.x[:, 0], ref_x, rtol=0, atol=1e-9 * scale)
    np.testing.assert_array_equal(res.codes[:, 0], ref_codes)


def test_baseline_matches_literal_encoder_124():
    succ = auv_pattern(80)
    ref_x, ref_codes = reference_feng_ishii(
        A_AUV, B_AUV, star_laplacian(), success=succ, x0=X0_AUV, **FI_AUV
    )
    res = simulate_feng_ishii(A_AUV, B_AUV, star_laplacian(), success=succ, x0=X0_AUV, **FI_AUV)
    np.testing.assert_allclose(res.x[:, 0], ref_x, rtol=1e-10, atol=1e-9)
    np.testing.assert_array_equal(res.codes[:, 0], ref_codes)
    delta_ref = ref_x - ref_x.mean(axis=1, keepdims=True)
    # The literal reference subtracts the mean from states of size ~1e5: its own
    # rounding sets the tolerance.
    np.testing.assert_allclose(res.delta()[:, 0], delta_ref, atol=1e-12 * np.abs(ref_x).max())


@HYP
@given(seed=st.integers(0, 2**32 - 1), r=st.integers(1, 4), n=st.integers(2, 6))
def test_final_state_matches_eq_127_in_non_canonical_coordinates(seed, r, n):
    rng = np.random.default_rng(seed)
    lap = random_connected_laplacian(rng, n)
    lam = np.linalg.eigvalsh(lap)
    lam2, lamn = lam[1], lam[-1]
    T = 1.0
    c = 1.0 / (T * (lam2 + lamn))  # inside (0, 2/(T(lambda_2 + lambda_N))) of Theorem 2
    gamma1 = 1.0 - 0.5 * c * T * lam2  # eps0 = 0.5
    a = rng.uniform(-3.0, 3.0, size=r)
    k = stable_k(rng, r)
    P = rng.normal(size=(r, r)) + 3.0 * np.eye(r)
    P_inv = np.linalg.inv(P)
    x0 = rng.uniform(-100.0, 100.0, size=(n, r))
    c_h = float(np.abs((x0 @ P.T) @ np.r_[k, 1.0]).max())
    succ = np.r_[True, rng.random(700) > 0.3]
    canon = SimpleNamespace(a=a, P=P, P_inv=P_inv)
    res = simulate_zih_linear(
        canon, k, lap, x0_user=x0, T=T, c=c, gamma1=gamma1, beta0=4.0 * c_h + 1.0, K=50,
        success=succ, record="summary",
    )  # fmt: skip
    assert res.quantizer_saturations[0] == 0
    # (127) computed independently: every canonical component tends to h*/(1 + sum k).
    hstar = np.mean((x0 @ P.T) @ np.r_[k, 1.0])
    expected = P_inv @ np.full(r, hstar / (1.0 + k.sum()))
    np.testing.assert_allclose(res.predicted_consensus_state[0], expected, rtol=1e-9, atol=1e-9)
    tol = 1e-6 * max(1.0, np.abs(x0).max())
    assert np.abs(res.final_state[0] - expected).max() < tol
    assert res.prediction_agrees[0] and res.consensus_reached[0]


def test_identity_transform_equals_canonical_run():
    canon = SimpleNamespace(a=A_COEF, P=np.eye(3), P_inv=np.eye(3))
    user = simulate_zih_linear(canon, K_AUV, star_laplacian(), x0_user=X0_AUV,
                               success=auv_pattern(), **ZIH_AUV)  # fmt: skip
    can = auv_zih()
    np.testing.assert_array_equal(user.x, can.x)
    assert user.summary() == can.summary()


# ----------------------------------------------------------------------------- options
def test_tiny_one_minus_gamma1_is_kept_exact():
    succ = np.ones(301, dtype=bool)
    res = auv_zih(gamma1=1.0, one_minus_gamma1=1e-20, success=succ, record="summary")
    assert res.final_beta[0] == 100.0 and res.params["one_minus_gamma1"] == 1e-20
    omg = 1e-12
    res = auv_zih(gamma1=1.0 - omg, one_minus_gamma1=omg, success=succ)
    n = np.arange(301)
    np.testing.assert_array_equal(res.beta_record[:, 0], 100.0 * np.exp(n * np.log1p(-omg)))
    with pytest.raises(SimulationError) as err:
        auv_zih(gamma1=0.9, one_minus_gamma1=1e-3)
    assert err.value.field == "simulate.one_minus_gamma1"


def test_ideal_reference_reaches_eq_127():
    res = auv_zih(ideal=True)
    assert res.scheme == "zih-ideal" and res.bits_per_link_per_attempt is None
    assert res.argument is None and np.isnan(res.max_quantizer_argument[0])
    assert res.prediction_agrees[0]
    assert res.summary()["bits_per_link_per_attempt"] is None


def test_resolution_floor_stops_the_encoder_cleanly():
    res = auv_zih(success=np.ones(2001, dtype=bool), record="summary")
    # beta = 100 * 0.9^n reaches float64 resolution of h (~1e-16) after ~380 updates.
    assert 300 < res.halted_at[0] < 500
    assert res.quantizer_saturations[0] == 0 and res.consensus_reached[0]
    assert np.all(np.isfinite(res.final_state)) and res.final_beta[0] > 0


def test_record_modes_and_decimation():
    summ = auv_zih(record="summary")
    assert summ.x is None and summ.h is None and summ.max_argument_per_attempt is None
    full = auv_zih()
    np.testing.assert_array_equal(summ.final_state, full.final_state)
    assert summ.summary() == full.summary()
    dec = auv_zih(record=7)
    assert dec.record_steps.tolist() == [*range(0, 400, 7), 400]
    assert dec.x.shape == (59, 1, 5, 3) and dec.h.shape == (59, 1, 5)
    np.testing.assert_array_equal(dec.x, full.x[dec.record_steps])
    np.testing.assert_array_equal(dec.beta_record, full.beta_record[dec.record_steps])
    assert full.x.shape == (401, 1, 5, 3) and full.beta_record.shape == (401, 1)
    assert full.max_argument_per_attempt.shape == (401, 1)


def test_dos_statistics():
    rng = np.random.default_rng(5)
    succ = rng.random((6, 301)) > 0.7
    succ[:, 0] = True
    res = simulate_zih_canonical(
        A_COEF, K_AUV, star_laplacian(), success=succ, x0=X0_AUV, record="summary", **ZIH_AUV
    )
    for run in range(6):
        longest = cur = 0
        for s in succ[run]:
            cur = 0 if s else cur + 1
            longest = max(longest, cur)
        assert res.max_consecutive_losses[run] == longest
        assert res.successful_transmissions[run] == succ[run, 1:].sum()
    s = res.summary()
    assert s["runs"] == 6 and len(s["dos_fraction"]) == 6 and s["attempts"] == 300
    assert s["aggregate"]["max_consecutive_losses"] == res.max_consecutive_losses.max()
    links = 8  # star of 5: 4 undirected edges
    assert res.directed_links == links
    np.testing.assert_array_equal(
        res.total_bits_delivered, res.successful_transmissions * links * 12
    )
    assert res.total_bits_sent[0] == 300 * links * 12


def test_monte_carlo_under_95_percent_dos_without_saturation():
    rng = np.random.default_rng(7)
    runs, steps = 40, 600
    succ = np.zeros((runs, steps + 1), dtype=bool)
    for run in range(runs):  # attacks U{0..95} alternating with free stretches U{0..5}
        t, attack = 0, True
        while t <= steps:
            d = int(rng.integers(0, 96 if attack else 6))
            succ[run, t : t + d] = not attack
            t, attack = t + d, not attack
    succ[:, 0] = True
    res = simulate_zih_canonical(
        A_COEF, K_AUV, star_laplacian(), success=succ, x0=X0_AUV, record="summary",
        T=1.0, c=0.015, gamma1=0.9925, beta0=130.0, K=1,
    )  # fmt: skip
    assert res.summary()["aggregate"]["runs_with_saturation"] == 0
    assert 0.85 < float(np.mean(res.dos_fraction)) < 0.99
    assert np.all(res.max_quantizer_argument <= 1.5)
    np.testing.assert_allclose(res.final_mean_state, 133.40, atol=0.01)  # mean h is invariant


# ----------------------------------------------------------------------------- divergence
def test_divergence_is_flagged_without_inf_or_nan():
    # cT lambda_N = 15 >> 2: h(k+1) = (I - cTL) h(k) grows like 14^k without quantization
    # (with it, chi can move by at most beta K per attempt and the growth is tame).
    res = auv_zih(c=3.0, ideal=True, record="full")
    assert res.diverged[0] and 0 < res.diverged_at[0] < 200
    for arr in (res.final_state, res.x, res.h, res.chi, res.beta_record):
        assert np.all(np.isfinite(arr))
    assert not res.consensus_reached[0]
    json.dumps(res.summary().to_dict())
    long_dos = np.ones(401, dtype=bool)
    long_dos[5:300] = False  # beta grows by 4.8 per failed attempt: 4.8^295 > 1e150
    base = simulate_feng_ishii(A_AUV, B_AUV, star_laplacian(), success=long_dos, x0=X0_AUV,
                               **FI_AUV)  # fmt: skip
    assert base.diverged[0] and base.diverged_at[0] < 300
    assert np.all(np.isfinite(base.x)) and np.all(np.isfinite(base.beta_record))
    assert np.all(base.x[base.record_steps >= base.diverged_at[0], 0] == base.final_state[0])


def test_non_schur_k_warns_and_has_no_prediction():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = auv_zih(k=[-2.0, 0.0], record="summary", success=auv_pattern(60))
    assert any(issubclass(w.category, ZihWarning) for w in caught)
    assert res.predicted_consensus_state is None
    assert res.summary()["predicted_consensus_state"] is None
    with pytest.raises(SimulationError):
        consensus_limit([-2.0, 0.0], X0_AUV)


# ----------------------------------------------------------------------------- results
def test_to_dict_from_dict_and_npz_round_trip(tmp_path):
    res = simulate_zih_canonical(
        A_COEF, K_AUV, star_laplacian(), success=np.stack([auv_pattern(50)] * 2),
        x0=X0_AUV, **ZIH_AUV,
    )  # fmt: skip
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)  # JSON-ready: no numpy types, no NaN
    back = LinearSimulation.from_dict(json.loads(text))
    for name in ("x", "h", "chi", "beta", "argument", "codes", "success", "final_state"):
        np.testing.assert_array_equal(getattr(back, name), getattr(res, name))
    assert back.summary() == res.summary()
    slim = LinearSimulation.from_dict(res.to_dict(trajectories=False))
    assert slim.x is None and slim.summary() == res.summary()
    path = res.save_npz(tmp_path / "sim.npz")
    loaded = LinearSimulation.load_npz(path)
    np.testing.assert_array_equal(loaded.x, res.x)
    assert loaded.summary() == res.summary()
    assert "scheme='zih'" in repr(res) and "runs=2" in repr(res)
    assert set(res.summary()) == {*SUMMARY_KEYS, "runs", "aggregate"}


def test_plot_fig5_style(tmp_path):
    ours = auv_zih()
    base = simulate_feng_ishii(A_AUV, B_AUV, star_laplacian(), success=auv_pattern(),
                               x0=X0_AUV, **FI_AUV)  # fmt: skip
    fig = ours.plot(base)
    assert fig.axes.shape == (1, 2)
    assert "Feng" in fig.axes[0, 0].get_title() and "holding" in fig.axes[0, 1].get_title()
    fig.savefig(tmp_path / "fig5.png")
    fig.close()
    decimated = auv_zih(record=5).plot()
    assert decimated.axes.shape == (1, 1)
    decimated.close()
    with pytest.raises(SimulationError) as err:
        auv_zih(record="summary").plot()
    assert err.value.field == "simulate.record"


# ----------------------------------------------------------------------------- validation
BAD_INPUTS = [
    ({"x0": np.zeros((5, 2))}, "simulate.x0"),
    ({"x0": np.zeros((4, 3))}, "simulate.x0"),
    ({"x0": np.full((5, 3), np.nan)}, "simulate.x0"),
    ({"x0": "abc"}, "simulate.x0"),
    ({"success": np.r_[False, np.ones(10, bool)]}, "simulate.success"),
    ({"success": np.full(11, 0.5)}, "simulate.success"),
    ({"success": np.ones((2, 2, 2), bool)}, "simulate.success"),
    ({"success": [True]}, "simulate.success"),
    ({"success": np.ones((3, 11), bool), "x0": np.zeros((2, 5, 3))}, "simulate.success"),
    ({"K": 0}, "simulate.K"),
    ({"K": 1.5}, "simulate.K"),
    ({"K": True}, "simulate.K"),
    ({"gamma1": 1.5}, "simulate.gamma1"),
    ({"gamma1": 0.0}, "simulate.gamma1"),
    ({"beta0": -1.0}, "simulate.beta0"),
    ({"T": "1"}, "simulate.T"),
    ({"c": float("nan")}, "simulate.c"),
    ({"k": [0.1]}, "simulate.k"),
    ({"a": [[1, 2], [3, 4]]}, "simulate.a"),
    ({"record": "bogus"}, "simulate.record"),
    ({"record": 0}, "simulate.record"),
    ({"record": True}, "simulate.record"),
    ({"laplacian": np.ones((5, 4))}, "simulate.laplacian"),
    ({"laplacian": np.triu(star_laplacian())}, "simulate.laplacian"),
    ({"laplacian": star_laplacian() + np.eye(5)}, "simulate.laplacian"),
    ({"laplacian": -star_laplacian()}, "simulate.laplacian"),
    ({"ideal": "yes"}, "simulate.ideal"),
]


@pytest.mark.parametrize(("over", "field"), BAD_INPUTS)
def test_malformed_input_names_the_field(over, field):
    kw = dict(a=A_COEF, k=K_AUV, laplacian=star_laplacian(), success=np.ones(11, bool),
              x0=X0_AUV, **ZIH_AUV)  # fmt: skip
    kw.update(over)
    a, k, lap = kw.pop("a"), kw.pop("k"), kw.pop("laplacian")
    with pytest.raises(SimulationError) as err:
        simulate_zih_canonical(a, k, lap, **kw)
    assert err.value.field == field
    assert isinstance(err.value, ValueError)


def test_malformed_wrapper_and_baseline_inputs_name_the_field():
    lap, succ = star_laplacian(), np.ones(11, bool)
    cases = [
        (lambda: simulate_zih_linear(SimpleNamespace(a=A_COEF), K_AUV, lap, x0_user=X0_AUV,
                                     success=succ, **ZIH_AUV), "simulate.canonical"),
        (lambda: simulate_zih_linear(SimpleNamespace(a=A_COEF, P=np.eye(3), P_inv=2 * np.eye(3)),
                                     K_AUV, lap, x0_user=X0_AUV, success=succ, **ZIH_AUV),
         "simulate.canonical.P_inv"),
        (lambda: simulate_zih_linear(SimpleNamespace(a=A_COEF, P=np.eye(3), P_inv=np.eye(3)),
                                     K_AUV, lap, x0_user=X0_AUV[:, :2], success=succ, **ZIH_AUV),
         "simulate.x0_user"),
        (lambda: simulate_feng_ishii(A_AUV[:2], B_AUV, lap, success=succ, x0=X0_AUV, **FI_AUV),
         "simulate.A"),
        (lambda: simulate_feng_ishii(A_AUV, B_AUV, lap, success=succ, x0=X0_AUV,
                                     **{**FI_AUV, "Kc": [1.0, 2.0]}), "simulate.Kc"),
        (lambda: simulate_feng_ishii(A_AUV, B_AUV, lap, success=succ, x0=X0_AUV,
                                     **{**FI_AUV, "gamma2": 0.5}), "simulate.gamma2"),
        (lambda: simulate_feng_ishii(A_AUV, [0, 1], lap, success=succ, x0=X0_AUV, **FI_AUV),
         "simulate.B"),
    ]  # fmt: skip
    for call, field in cases:
        with pytest.raises(SimulationError) as err:
            call()
        assert err.value.field == field


def test_sparse_and_graph_like_laplacians_agree_with_dense():
    import scipy.sparse as sp

    dense = auv_zih(record="summary")
    sparse = auv_zih(laplacian=sp.csr_array(star_laplacian()), record="summary")
    graph_like = auv_zih(laplacian=SimpleNamespace(laplacian=star_laplacian()), record="summary")
    assert sparse.summary() == dense.summary() == graph_like.summary()
    # N > 256 takes the CSR path: one run uses scipy's 1-D kernel, a batch the 2-D one.
    n = 300
    i = np.arange(n)
    rows, cols = np.r_[i, i, i], np.r_[i, (i + 1) % n, (i - 1) % n]
    ring = sp.csr_array((np.r_[np.full(n, 2.0), -np.ones(2 * n)], (rows, cols)), shape=(n, n))
    x0 = np.random.default_rng(0).uniform(0, 200, size=(n, 3))
    kw = dict(ZIH_AUV, success=np.r_[True, np.arange(60) % 4 != 0], record="summary")
    one = simulate_zih_canonical(A_COEF, K_AUV, ring, x0=x0, **kw)
    two = simulate_zih_canonical(A_COEF, K_AUV, ring.toarray(), x0=np.stack([x0, x0]), **kw)
    np.testing.assert_allclose(two.final_state, np.stack([one.final_state[0]] * 2), rtol=1e-12)

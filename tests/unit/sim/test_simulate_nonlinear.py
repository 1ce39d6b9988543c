"""Tests of the compiled nonlinear closed-loop simulator (zihdesign.sim.simulate_zih_nonlinear).

The closed loop is Section III of the paper: plant (1), ESO (10) with L(eps), saturations
rho-bar and h-bar (36), encoder (37) / decoder (38) with the quantizer (20), scaling
(40)/(82) and protocol (39).  The reference solutions below are written independently in
plain numpy (ESO integrated in its own coordinates rho_hat, as (10) is written) and
integrated with scipy's Radau at rtol 1e-10, interval by interval, with the encoder
updates applied between the intervals.
"""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.sparse import csr_array

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import SimulationError
from zihdesign.protocol import quantize
from zihdesign.sim import (
    NonlinearModel,
    NonlinearSimulationResult,
    simulate_zih_nonlinear,
    simulate_zih_nonlinear_batch,
)
from zihdesign.sim import _nl_compile as nl  # the compiled-code cache (no public name)

# --------------------------------------------------------------------------------------
# models built by hand with casadi SX (what the equation parser will deliver)
# --------------------------------------------------------------------------------------


def paper_model(N: int = 5) -> NonlinearModel:
    """Example (18) of Section V-A with p1 = -1.1 - 0.2i, p2 = 1 + 0.2i, p3 = 0.4 + 0.1i."""
    x = ca.SX.sym("x", 3)
    z = ca.SX.sym("z", 1)
    w = ca.SX.sym("w", 1)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 3)
    t = ca.SX.sym("t")
    i = ca.SX.sym("i")
    x1, x2, x3 = x[0], x[1], x[2]
    xdot = ca.vertcat(x1 + x2, x3, -p[2] * x3 - p[0] * x2 - p[1] * x2**3 + u + z + w)
    zdot = -(x3**2 + w**2) * z
    f = ca.Function("f", [x, z, w, u, p], [xdot, zdot])
    rho = ca.Function("rho", [x, p], [ca.vertcat(x1, x1 + x2, x1 + x2 + x3)])
    F = ca.Function(
        "F", [x, z, w, p], [x1 + x2 + x3 - p[2] * x3 - p[0] * x2 - p[1] * x2**3 + z + w]
    )
    wf = ca.Function("w", [t, i, p], [ca.sin(i * t) / (2 * i)])
    ii = np.arange(1, N + 1)
    params = np.stack([-1.1 - 0.2 * ii, 1 + 0.2 * ii, 0.4 + 0.1 * ii], axis=1)
    return NonlinearModel(f, rho, F, wf, params, name="paper (18)")


def r2_model() -> NonlinearModel:
    """A small r = 2 plant: x1' = p1 sin x1 + x2, x2' = -p2 x2 + cos(x1) z + w + u,
    z' = -z + x1, w = 0.3 sin(t + i)."""
    x = ca.SX.sym("x", 2)
    z = ca.SX.sym("z", 1)
    w = ca.SX.sym("w", 1)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 2)
    t = ca.SX.sym("t")
    i = ca.SX.sym("i")
    x1, x2 = x[0], x[1]
    xdot = ca.vertcat(p[0] * ca.sin(x1) + x2, -p[1] * x2 + ca.cos(x1) * z + w + u)
    f = ca.Function("f", [x, z, w, u, p], [xdot, -z + x1])
    rho = ca.Function("rho", [x, p], [ca.vertcat(x1, p[0] * ca.sin(x1) + x2)])
    Fx = p[0] * ca.cos(x1) * (p[0] * ca.sin(x1) + x2) - p[1] * x2 + ca.cos(x1) * z + w
    F = ca.Function("F", [x, z, w, p], [Fx])
    wf = ca.Function("w", [t, i, p], [0.3 * ca.sin(t + i)])
    ii = np.arange(1, 4)
    return NonlinearModel(f, rho, F, wf, np.stack([0.5 + 0.1 * ii, 1 + 0.1 * ii], 1), "r2")


def star_laplacian(N: int = 5) -> np.ndarray:
    A = np.zeros((N, N))
    A[0, 1:] = A[1:, 0] = 1
    return np.diag(A.sum(1)) - A


PATH3 = np.array([[1.0, -1, 0], [-1, 2, -1], [0, -1, 1]])

PAPER = dict(
    T=0.05, c=1.0, gamma1=0.96, beta0=10.0, K=10, k=(4, 4), l=[4, 6, 4, 1], M=(10, 10, 10, 100)
)
R2 = dict(T=0.05, c=1.0, gamma1=0.95, beta0=5.0, K=3, k=(2,), l=[3, 3, 1], M=(20, 20, 50))


def paper_initial(model: NonlinearModel, seed: int):
    """rho_i(0), z_i(0) uniform in [0, 5] (Section V-A), mapped to the user's x."""
    rng = np.random.default_rng(seed)
    rho0 = rng.uniform(0, 5, (5, 3))
    z0 = rng.uniform(0, 5, (5, 1))
    return model.x_from_rho(rho0), z0


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    """One compiled-library cache for the session (compilation dominates test time)."""
    return str(tmp_path_factory.mktemp("zih_casadi_cache"))


@pytest.fixture(scope="session")
def paper():
    return paper_model()


@pytest.fixture(scope="session")
def r2():
    return r2_model()


# --------------------------------------------------------------------------------------
# an independent reference: numpy right-hand side + solve_ivp(Radau)
# --------------------------------------------------------------------------------------


def reference_closed_loop(
    plant,
    N,
    r,
    n_z,
    *,
    laplacian,
    T,
    c,
    gamma1,
    beta0,
    K,
    eps,
    k,
    l,  # noqa: E741
    M,
    success,
    x0,
    z0,
    rtol=1e-10,
    atol=1e-10,
):
    """plant(t, x (r, N), z (n_z, N), u (N,)) -> (xdot, zdot).  ESO (10) in rho_hat."""
    k_full = np.append(np.asarray(k, float), 1.0)  # k_r = 1
    lv = np.asarray(l, float)
    Mv = np.asarray(M, float)[:, None]
    Lgain = lv / eps ** np.arange(1, r + 2)
    n_s = r + n_z + r + 1

    def unpack(Y):
        Y = Y.reshape(n_s, N)
        return Y[:r], Y[r : r + n_z], Y[r + n_z :]

    def rhs(t, Y, v):
        x, z, rh = unpack(Y)
        rb = np.clip(rh, -Mv, Mv)
        u = -(k_full[:-1, None] * rb[1:r]).sum(axis=0) - rb[r] + v
        xdot, zdot = plant(t, x, z, u)
        innov = x[0] - rh[0]
        rhdot = np.empty_like(rh)
        rhdot[:r] = rh[1:] + Lgain[:r, None] * innov
        rhdot[r - 1] += u
        rhdot[r] = Lgain[r] * innov
        return np.concatenate([xdot, zdot, rhdot]).ravel()

    def h_bar(Y):
        rb = np.clip(unpack(Y)[2], -Mv, Mv)
        return (k_full[:, None] * rb[:r]).sum(axis=0)

    # agents are decoupled within an interval (the consensus term is held)
    sparsity = np.kron(np.ones((n_s, n_s)), np.eye(N))
    Y = np.concatenate([x0.T, z0.T, np.zeros((r + 1, N))]).ravel()
    chi = np.zeros(N)
    beta = beta0
    Ys, chis, betas = [Y.copy()], [chi.copy()], [beta]
    for kk in range(len(success) - 1):
        v = -c * (laplacian @ chi) if success[kk] else np.zeros(N)
        sol = solve_ivp(
            rhs,
            (kk * T, (kk + 1) * T),
            Y,
            method="Radau",
            rtol=rtol,
            atol=atol,
            args=(v,),
            jac_sparsity=sparsity,
        )
        assert sol.success
        Y = sol.y[:, -1]
        if success[kk + 1]:
            nu = (h_bar(Y) - chi) / beta
            chi = chi + beta * np.sign(nu) * np.minimum(K, np.floor(np.abs(nu) + 0.5))
            beta = max(gamma1 * beta, math.sqrt(eps))
        else:
            beta = max(beta, math.sqrt(eps))
        Ys.append(Y.copy())
        chis.append(chi.copy())
        betas.append(beta)
    Ys = np.array(Ys).reshape(-1, n_s, N)
    return {
        "x": np.moveaxis(Ys[:, :r], 1, 2),
        "z": np.moveaxis(Ys[:, r : r + n_z], 1, 2),
        "rho_hat": np.moveaxis(Ys[:, r + n_z :], 1, 2),
        "chi": np.array(chis),
        "beta": np.array(betas),
    }


def paper_plant_numpy(params):
    p1, p2, p3 = params.T
    idx = np.arange(1, params.shape[0] + 1)

    def plant(t, x, z, u):
        w = np.sin(idx * t) / (2 * idx)
        x1, x2, x3 = x
        xdot = np.array([x1 + x2, x3, -p3 * x3 - p1 * x2 - p2 * x2**3 + u + z[0] + w])
        return xdot, (-(x3**2 + w**2) * z[0])[None]

    return plant


def r2_plant_numpy(params):
    p1, p2 = params.T
    idx = np.arange(1, params.shape[0] + 1)

    def plant(t, x, z, u):
        w = 0.3 * np.sin(t + idx)
        x1, x2 = x
        xdot = np.array([p1 * np.sin(x1) + x2, -p2 * x2 + np.cos(x1) * z[0] + w + u])
        return xdot, (-z[0] + x1)[None]

    return plant


# --------------------------------------------------------------------------------------
# quantizer and input validation
# --------------------------------------------------------------------------------------


def q_by_definition(nu: float, K: int) -> float:
    """(20), case by case."""
    if nu <= -0.5:
        return -q_by_definition(-nu, K)
    if -0.5 < nu < 0.5:
        return 0.0
    if nu >= (2 * K - 1) / 2:
        return float(K)
    for i in range(1, K):
        if (2 * i - 1) / 2 <= nu < (2 * i + 1) / 2:
            return float(i)
    raise AssertionError("unreachable")


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(
        st.floats(-40, 40, allow_nan=False),
        st.integers(-30, 30).map(lambda m: m + 0.5),  # the half-integer boundaries
    ),
    st.integers(1, 12),
)
def test_quantizer_is_20(nu, K):
    assert quantize(nu, K) == q_by_definition(nu, K)


def test_model_validation(paper):
    with pytest.raises(SimulationError, match="params"):
        NonlinearModel(paper.f, paper.rho, paper.F, paper.w, np.zeros((5, 2)))
    with pytest.raises(SimulationError, match="rho"):
        NonlinearModel(paper.f, paper.F, paper.F, paper.w, paper.params)
    with pytest.raises(SimulationError, match=r"model\.f"):
        NonlinearModel("f", paper.rho, paper.F, paper.w, paper.params)
    assert paper.r == 3 and paper.n_z == 1 and paper.n_w == 1 and paper.n_p == 3
    assert paper.normal_form_residual() < 1e-12


def test_request_validation(paper, cache):
    x0, z0 = paper_initial(paper, 3)
    ok = np.ones(5, bool)
    kw = dict(PAPER, eps=0.01, x0=x0, z0=z0, cache_dir=cache)
    with pytest.raises(SimulationError, match="success"):
        simulate_zih_nonlinear(paper, star_laplacian(), success=np.r_[False, ok], **kw)
    with pytest.raises(SimulationError, match="laplacian"):
        simulate_zih_nonlinear(paper, PATH3, success=ok, **kw)
    with pytest.raises(SimulationError, match="k"):
        simulate_zih_nonlinear(paper, star_laplacian(), success=ok, **dict(kw, k=(1, 2, 3)))
    with pytest.raises(SimulationError, match="method"):
        simulate_zih_nonlinear(paper, star_laplacian(), success=ok, method="euler", **kw)


def test_wrong_normal_form_is_refused_by_etd_but_direct_runs(r2, cache):
    """method='etd' integrates the ESO error, so rho and F must be the exact normal form;
    'direct' integrates the ESO (10) itself and uses F only for the records."""
    x = ca.SX.sym("x", 2)
    p = ca.SX.sym("p", 2)
    wrong_rho = ca.Function("rho", [x, p], [ca.vertcat(x[0], x[1])])  # misses p1 sin x1
    bad = NonlinearModel(r2.f, wrong_rho, r2.F, r2.w, r2.params)
    assert bad.normal_form_residual() > 1e-3
    kw = dict(
        R2,
        eps=0.01,
        success=np.ones(5, bool),
        x0=np.ones((3, 2)),
        z0=np.zeros((3, 1)),
        cache_dir=cache,
    )
    with pytest.raises(SimulationError, match="normal form"):
        simulate_zih_nonlinear(bad, PATH3, **kw)
    res = simulate_zih_nonlinear(bad, PATH3, method="direct", **kw)
    assert res.status == "ok"


# --------------------------------------------------------------------------------------
# accuracy against the Radau reference
# --------------------------------------------------------------------------------------


def test_paper_example_matches_radau(paper, cache):
    """1 s of (18), eps = 0.01, no DoS, K large.  The run includes the peaking transient
    with saturation switches and later saturation of rho_hat_4 at M_4 = 100.

    Tolerances (max over the 21 sampling instants and the 5 agents): |y - y_ref| <= 1e-6,
    |x - x_ref| <= 2e-5, |z - z_ref| <= 1e-6, |rho_hat - ref| <= 2e-5 (1 + |ref|), chi
    and beta equal to 1e-9 (same quantization decisions).  Measured: about 1e-7, 4e-6,
    3e-8, 2e-6 and 0.
    """
    x0, z0 = paper_initial(paper, 0)
    design = dict(PAPER, K=10**6, eps=0.01)
    success = np.ones(21, bool)
    ref = reference_closed_loop(
        paper_plant_numpy(paper.params),
        5,
        3,
        1,
        laplacian=star_laplacian(),
        success=success,
        x0=x0,
        z0=z0,
        **design,
    )
    res = simulate_zih_nonlinear(
        paper, star_laplacian(), success=success, x0=x0, z0=z0, cache_dir=cache, **design
    )
    assert res.status == "ok"
    assert res.metadata["backend"] == "c"
    assert np.max(np.abs(res.y - ref["x"][:, :, 0])) <= 1e-6
    assert np.max(np.abs(res.x - ref["x"])) <= 2e-5
    assert np.max(np.abs(res.z - ref["z"])) <= 1e-6
    assert np.max(np.abs(res.rho_hat - ref["rho_hat"]) / (1 + np.abs(ref["rho_hat"]))) <= 2e-5
    assert np.max(np.abs(res.chi - ref["chi"])) <= 1e-9
    assert np.max(np.abs(res.beta - ref["beta"])) <= 1e-12
    # the ESO error record is rho_ext - rho_hat, i.e. rho_hat + eso_error = [rho; F]
    rho_ext = res.rho_hat + res.eso_error
    np.testing.assert_allclose(rho_ext[:, :, :3], res.rho, atol=1e-9)


def test_r2_plant_with_dos_matches_radau_both_methods(r2, cache):
    """r = 2, N = 3 on a path, with failed attempts (the consensus term is held at zero
    and the encoder holds): both integration methods against the reference."""
    rng = np.random.default_rng(7)
    x0 = rng.uniform(-2, 2, (3, 2))
    z0 = rng.uniform(-1, 1, (3, 1))
    success = np.ones(25, bool)
    success[[3, 4, 5, 9, 14, 15]] = False
    design = dict(R2, K=10**6, eps=0.01)
    ref = reference_closed_loop(
        r2_plant_numpy(r2.params), 3, 2, 1, laplacian=PATH3, success=success, x0=x0, z0=z0, **design
    )
    for method in ("etd", "direct"):
        res = simulate_zih_nonlinear(
            r2, PATH3, success=success, x0=x0, z0=z0, method=method, cache_dir=cache, **design
        )
        assert res.status == "ok"
        assert np.max(np.abs(res.x - ref["x"])) <= 2e-5, method
        assert np.max(np.abs(res.z - ref["z"])) <= 2e-5, method
        err = np.abs(res.rho_hat - ref["rho_hat"]) / (1 + np.abs(ref["rho_hat"]))
        assert np.max(err) <= 2e-5, method
        assert np.max(np.abs(res.chi - ref["chi"])) <= 1e-9, method
        np.testing.assert_array_equal(res.dos, ~success)


# --------------------------------------------------------------------------------------
# properties of the closed loop
# --------------------------------------------------------------------------------------


def test_eso_error_after_transient_is_order_eps(r2, cache):
    """max |[rho; F] - rho_hat| over t in [1, 10] s for eps = 0.01 and 0.001.  The
    extended state's error is O(eps): we assert a ratio between 5 and 20 (measured about
    12); the other components are O(eps^(r+2-j)) and we assert a ratio >= 5 (measured
    about 120 and 1200).  The residual consensus error (max over the last 2 s of
    max |y_i - y_j|) is smaller for the smaller eps (measured 0.016 and 0.008)."""
    x0 = np.array([[1.0, 0.0], [-1.0, 0.5], [2.0, -1.0]])
    z0 = np.zeros((3, 1))
    success = np.ones(201, bool)
    out = {}
    for eps in (0.01, 0.001):
        res = simulate_zih_nonlinear(
            r2, PATH3, success=success, x0=x0, z0=z0, tau0=1.0, cache_dir=cache, **dict(R2, eps=eps)
        )
        assert res.status == "ok"
        s = res.summary()
        assert not s["eso_saturation_after_transient"]
        tail = res.y[res.t >= 8.0]
        out[eps] = (
            np.array(s["eso_error_after_transient_by_state"]),
            float(np.max(tail.max(axis=1) - tail.min(axis=1))),
        )
    ratio = out[0.01][0] / out[0.001][0]
    assert np.all(ratio >= 5), ratio
    assert 5 <= ratio[-1] <= 20, ratio
    assert out[0.01][0][-1] <= 1.0 and out[0.001][0][-1] <= 0.1
    assert out[0.001][1] < out[0.01][1] < 0.1


def test_holding_during_failed_attempts(paper, cache):
    """During failed attempts chi and beta are held bit for bit (beta >= sqrt(eps))."""
    x0, z0 = paper_initial(paper, 3)
    rng = np.random.default_rng(1)
    success = rng.random(121) < 0.4
    success[0] = True
    res = simulate_zih_nonlinear(
        paper,
        star_laplacian(),
        success=success,
        x0=x0,
        z0=z0,
        cache_dir=cache,
        **dict(PAPER, eps=0.01),
    )
    assert res.status == "ok"
    failed = np.flatnonzero(~success[1:]) + 1
    assert failed.size > 30
    np.testing.assert_array_equal(res.chi[failed], res.chi[failed - 1])
    np.testing.assert_array_equal(res.beta[failed], res.beta[failed - 1])
    ok = np.flatnonzero(success[1:]) + 1
    np.testing.assert_allclose(res.beta[ok], np.maximum(0.96 * res.beta[ok - 1], 0.1), rtol=1e-15)
    # chi moves by beta((k-1)T) q(arg) on successes, exactly as (37) says
    dq = (res.chi[ok] - res.chi[ok - 1]) / res.beta[ok - 1][:, None]
    np.testing.assert_allclose(dq, quantize(res.q_arg[ok], 10), atol=1e-9)
    s = res.summary()
    assert s["attempts"] == 120
    assert s["successful_transmissions"] == int(success[1:].sum())
    assert s["max_consecutive_losses"] >= 3


def test_divergence_is_reported_without_nan(paper, cache):
    """An absurd design (c T lambda_N = 12.5) diverges: status, time, finite records."""
    x0, z0 = paper_initial(paper, 3)
    res = simulate_zih_nonlinear(
        paper,
        star_laplacian(),
        success=np.ones(201, bool),
        x0=x0,
        z0=z0,
        cache_dir=cache,
        divergence_threshold=1e4,
        **dict(PAPER, c=50.0, K=10**6, eps=0.01),
    )
    assert res.status == "diverged"
    assert 0 < res.diverged_at < 10.0
    assert res.t[-1] < res.diverged_at
    s = res.summary()
    assert s["status"] == "diverged" and s["diverged_at"] == res.diverged_at
    assert not s["consensus_reached"]
    for name in (
        "t",
        "y",
        "x",
        "z",
        "rho",
        "rho_hat",
        "eso_error",
        "h",
        "h_bar",
        "chi",
        "beta",
        "q_arg",
    ):
        arr = getattr(res, name)
        assert np.all(np.isfinite(arr)), name
        assert arr.shape[0] == res.t.shape[0]
    json.dumps(res.to_dict())  # no NaN or inf anywhere


def test_paper_section_VA_K10_practical_consensus(paper, cache):
    """Section V-A, K = 10: c = 1, gamma1 = 0.96, beta0 = 10, T = 0.05, eps = 0.01,
    k = (4, 4), l = (4, 6, 4, 1), M = (10, 10, 10, 100), star graph, no DoS, 20 s.

    rho(0), z(0) uniform in [0, 5] with seed 3.  Caveat found with this simulator: at a
    consensus point y* the extended state is F = p1 y* + p2 y*^3 + z + w, so M_4 = 100 is
    a valid bound (Remark 3) only for |y*| below about 3.8; many draws from [0, 5] settle
    higher (mean h(0) = 22.5, y* = h*/4) and then diverge (test below).  Seed 3 is a draw
    that stays inside.  Measured: max |y_i - y_j| at 20 s is about 0.015."""
    x0, z0 = paper_initial(paper, 3)
    res = simulate_zih_nonlinear(
        paper,
        star_laplacian(),
        success=np.ones(401, bool),
        x0=x0,
        z0=z0,
        cache_dir=cache,
        **dict(PAPER, eps=0.01),
    )
    s = res.summary()
    assert s["status"] == "ok"
    assert s["final_consensus_error"] < 0.1
    assert s["consensus_reached"] and s["consensus_tolerance"] == 0.1
    assert s["quantizer_saturations"] == 0 and s["max_quantizer_argument"] <= 10.5
    assert s["bits_per_link_per_attempt"] == 5
    assert s["predicted_consensus_state"] is None
    assert s["dos_fraction"] == 0 and s["attempts"] == 400


def test_paper_section_VA_M4_is_not_a_valid_bound_for_most_draws(paper, cache):
    """The same design with seed 0: y* settles where |F| > M_4 = 100, rho_hat_4 stays
    saturated after the transient and the loop diverges (a slip of the paper's example,
    documented in docs/simulation_nonlinear.md)."""
    x0, z0 = paper_initial(paper, 0)
    res = simulate_zih_nonlinear(
        paper,
        star_laplacian(),
        success=np.ones(401, bool),
        x0=x0,
        z0=z0,
        cache_dir=cache,
        **dict(PAPER, eps=0.01),
    )
    s = res.summary()
    assert s["status"] == "diverged"
    assert s["eso_saturation_after_transient"]
    sat4 = res.eso_saturated[:, :, 3]
    assert sat4[res.t > 5].all(axis=0).any()  # some agent's F estimate is stuck at M_4


# --------------------------------------------------------------------------------------
# records, serialization, batches, backends, plots
# --------------------------------------------------------------------------------------


def test_decimation_records_and_roundtrip(paper, cache):
    x0, z0 = paper_initial(paper, 3)
    success = np.ones(61, bool)
    success[20:40] = False
    kw = dict(PAPER, eps=0.01, success=success, x0=x0, z0=z0, cache_dir=cache)
    full = simulate_zih_nonlinear(paper, star_laplacian(), **kw)
    dec = simulate_zih_nonlinear(
        paper, star_laplacian(), decimate=7, record=("rho_hat", "eso_error"), **kw
    )
    np.testing.assert_array_equal(dec.k, np.r_[np.arange(0, 61, 7), 60])
    np.testing.assert_array_equal(dec.y, full.y[dec.k])
    np.testing.assert_array_equal(dec.rho_hat, full.rho_hat[dec.k])
    assert dec.chi is None and dec.x is None
    assert dec.summary() == full.summary()  # statistics use every sampling instant
    back = NonlinearSimulationResult.from_dict(json.loads(json.dumps(full.to_dict())))
    for name in (
        "t",
        "k",
        "y",
        "rho",
        "rho_hat",
        "eso_error",
        "chi",
        "beta",
        "q_arg",
        "eso_saturated",
        "dos",
        "success",
    ):
        a, b = getattr(full, name), getattr(back, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b)
    assert back.summary() == full.summary()
    assert back.status == full.status and back.metadata == json.loads(json.dumps(full.metadata))
    expected = {
        "attempts",
        "successful_transmissions",
        "dos_fraction",
        "max_consecutive_losses",
        "quantizer_saturations",
        "max_quantizer_argument",
        "final_consensus_error",
        "final_mean_state",
        "predicted_consensus_state",
        "bits_per_link_per_attempt",
        "consensus_reached",
        "eso_saturation_after_transient",
        "eso_error_after_transient",
        "status",
        "diverged_at",
    }
    assert expected <= set(full.summary())
    assert full.summary()["max_consecutive_losses"] == 20


def test_batch_equals_single_runs(r2, cache):
    """Runs of a batch agree with single runs to integration accuracy (not bit for bit:
    an interval refined for one run of a batch is refined for all)."""
    rng = np.random.default_rng(11)
    x0 = rng.uniform(-2, 2, (2, 3, 2))
    z0 = rng.uniform(-1, 1, (2, 3, 1))
    success = np.ones((2, 41), bool)
    success[1, 10:25] = False
    kw = dict(R2, eps=0.005, cache_dir=cache)
    batch = simulate_zih_nonlinear_batch(r2, PATH3, success=success, x0=x0, z0=z0, **kw)
    assert len(batch) == 2
    for j in range(2):
        one = simulate_zih_nonlinear(r2, PATH3, success=success[j], x0=x0[j], z0=z0[j], **kw)
        np.testing.assert_allclose(batch[j].y, one.y, rtol=0, atol=1e-8)
        np.testing.assert_allclose(batch[j].chi, one.chi, rtol=0, atol=1e-8)
        assert batch[j].summary()["successful_transmissions"] == int(success[j, 1:].sum())


def test_compiled_library_is_cached_and_laplacian_types(r2, cache):
    kw = dict(
        R2,
        eps=0.01,
        success=np.ones(11, bool),
        x0=np.ones((3, 2)),
        z0=np.zeros((3, 1)),
        cache_dir=cache,
    )
    first = simulate_zih_nonlinear(r2, PATH3, **kw)
    nl._PROCESS_CACHE.clear()
    second = simulate_zih_nonlinear(r2, csr_array(PATH3), **kw)
    assert second.metadata["backend"] == "c" and second.metadata["cache_hit"] is True
    assert second.metadata["cache_path"] == first.metadata["cache_path"]
    np.testing.assert_array_equal(first.y, second.y)


def test_virtual_machine_fallback_is_announced(r2, cache, monkeypatch):
    kw = dict(R2, eps=0.01, success=np.ones(4, bool), x0=np.ones((3, 2)), z0=np.zeros((3, 1)))
    ref = simulate_zih_nonlinear(r2, PATH3, cache_dir=cache, **kw)
    nl._PROCESS_CACHE.clear()
    monkeypatch.setattr(nl, "_find_compiler", lambda: None)
    with pytest.warns(ZihWarning, match="virtual machine"):
        res = simulate_zih_nonlinear(r2, PATH3, cache_dir=cache, chunk=4, **kw)
    assert res.metadata["backend"] == "casadi-vm"
    assert "no C compiler" in res.metadata["backend_reason"]
    np.testing.assert_allclose(res.y, ref.y, rtol=0, atol=1e-12)
    nl._PROCESS_CACHE.clear()


def test_plots(paper, cache):
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    x0, z0 = paper_initial(paper, 3)
    success = np.ones(41, bool)
    success[10:30] = False
    res = simulate_zih_nonlinear(
        paper,
        star_laplacian(),
        success=success,
        x0=x0,
        z0=z0,
        cache_dir=cache,
        **dict(PAPER, eps=0.01),
    )
    import matplotlib.pyplot as plt

    assert res.failed_intervals() == [(0.5, 1.5)]
    fig = res.plot()
    assert len(fig.lines[0, 0]) == 5
    ax = fig.axes[0, 0]
    assert ax.get_xlim() == (0.0, 40 * PAPER["T"])  # seconds, the whole horizon
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == ["DoS (failed attempts)"] + [f"$y_{{{i}}}$" for i in range(1, 6)]
    assert fig.figure.number in plt.get_fignums()
    fig2 = res.plot("eso", agent=1)
    assert fig2.axes.shape == (4, 1)
    # the true and estimated rho_1j of agent 1, each with the DoS shading once overall
    np.testing.assert_allclose(fig2.lines[0, 0][0].get_ydata(),
                               res.rho_hat[:, 0, 0] + res.eso_error[:, 0, 0])
    dos = [t.get_text() for a in fig2.axes.flat for t in a.get_legend().get_texts()]
    assert dos.count("DoS (failed attempts)") == 1
    with pytest.raises(SimulationError):
        res.plot("phase")
    plt.close("all")


def test_model_without_zero_dynamics_disturbance_or_parameters():
    """n_z = n_w = n_p = 0 (a controlled Duffing-like chain), on the CasADi VM."""
    x = ca.SX.sym("x", 2)
    e = ca.SX.sym("e", 0)
    u = ca.SX.sym("u")
    t = ca.SX.sym("t")
    i = ca.SX.sym("i")
    f = ca.Function("f", [x, e, e, u, e], [ca.vertcat(x[1], -(x[0] ** 3) + u), ca.SX(0, 1)])
    rho = ca.Function("rho", [x, e], [x])
    F = ca.Function("F", [x, e, e, e], [-(x[0] ** 3)])
    w = ca.Function("w", [t, i, e], [ca.SX(0, 1)])
    model = NonlinearModel(f, rho, F, w, np.zeros((3, 0)))
    x0 = np.array([[1.0, 0.0], [-1.0, 0.0], [0.5, 0.0]])
    res = simulate_zih_nonlinear(
        model, PATH3, success=np.ones(41, bool), x0=x0, backend="vm", **dict(R2, eps=0.01)
    )
    assert res.metadata["backend"] == "casadi-vm"
    assert res.status == "ok" and res.z.shape == (41, 3, 0)
    assert res.summary()["final_consensus_error"] < 1.0


def test_scaling_zooms_exactly_when_one_minus_gamma1_is_below_double_resolution(r2, cache):
    """1 - gamma1 = 1e-17: gamma1 is 1.0 in double, so the old running product
    beta <- gamma1 beta never moved; the closed form beta0 (1 - 1e-17)^n must match exact
    rational arithmetic to a few ulps (and chi must be built from that beta)."""
    from fractions import Fraction

    steps, omg = 300, 1e-17
    success = np.ones(steps + 1, bool)
    success[100:120] = False  # held while blocked
    kw = dict(R2, eps=0.01)
    kw.update(gamma1=1.0, one_minus_gamma1=omg)
    res = simulate_zih_nonlinear(
        r2, PATH3, success=success, x0=np.ones((3, 2)), z0=np.zeros((3, 1)), cache_dir=cache, **kw
    )
    assert res.status == "ok"
    n = np.cumsum(success) - 1  # successful attempts 1..k
    beta0 = Fraction(kw["beta0"])
    exact = [beta0 * (1 - Fraction(omg)) ** int(m) for m in n]
    rel = [float(abs(Fraction(float(b)) - e) / e) for b, e in zip(res.beta, exact, strict=True)]
    assert max(rel) <= 4 * 2.0**-52
    # the old product would have stayed at beta0: 280 zooms of 1e-17 are 12 ulps of beta0
    assert float(abs(beta0 - exact[-1]) / exact[-1]) > 10 * 2.0**-52
    assert res.beta[-1] < res.beta[0] and res.beta[119] == res.beta[100]
    # chi moves by beta(k-1) q(arg) at successful attempts k, with that beta
    ok = success[1:]
    dchi = np.diff(res.chi, axis=0)[ok] / res.beta[:-1, None][ok]
    np.testing.assert_allclose(dchi, quantize(res.q_arg[1:][ok], kw["K"]), atol=1e-9)
    with pytest.raises(SimulationError, match="one_minus_gamma1"):
        simulate_zih_nonlinear(
            r2, PATH3, success=success, x0=np.ones((3, 2)), cache_dir=cache,
            **dict(kw, one_minus_gamma1=0.1),
        )  # fmt: skip

"""The compiled kernel (backend="numba") against the numpy reference: bit for bit.

Every comparison is ``np.testing.assert_array_equal`` on every output field of
:class:`~zihdesign.sim.LinearSimulation`: the kernel performs the same float64 operations
in the same order as the numpy loop, so any reordering (a BLAS product, libm's ``exp``
instead of numpy's, a fused multiply-add) shows up as a last-bit difference and fails.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
from paper_data import (
    A_AUV,
    A_AUV_COEF,
    B_AUV,
    FAILURES_V_B,
    FI_AUV,
    K_AUV_GAINS,
    X0_AUV,
    ZIH_AUV,
)

from zihdesign.dos import BoundedLosses, SustainedAttack
from zihdesign.errors import SimulationError
from zihdesign.sim import LinearSimulation, SimOptions, simulate_feng_ishii, simulate_zih_canonical

pytest.importorskip("numba")

#: Fields that are not per-run results (the pattern itself, parameters) or are None here.
_SKIP = {"params"}


def star(n: int = 5) -> np.ndarray:
    lap = np.zeros((n, n))
    lap[0, 1:] = lap[1:, 0] = -1.0
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return lap


def ring(n: int) -> sp.csr_array:
    i = np.arange(n)
    adj = sp.coo_array((np.ones(2 * n), (np.r_[i, i], np.r_[(i + 1) % n, (i - 1) % n])), (n, n))
    return (sp.diags_array(np.full(n, 2.0)) - adj).tocsr()


def assert_same(a: LinearSimulation, b: LinearSimulation) -> None:
    """Every field equal (exactly; NaN equal to NaN, None to None)."""
    for f in dataclasses.fields(LinearSimulation):
        if f.name in _SKIP:
            continue
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if va is None or vb is None:
            assert va is None and vb is None, f.name
        elif isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype, f.name
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        else:
            assert va == vb, f.name
    assert a.params == b.params


def both(record="summary", **kw) -> tuple[LinearSimulation, LinearSimulation]:
    ref = simulate_zih_canonical(record=record, backend="numpy", **kw)
    ker = simulate_zih_canonical(record=record, backend="numba", **kw)
    return ref, ker


def auv_pattern(steps: int, runs: int = 1) -> np.ndarray:
    succ = np.ones((runs, steps + 1), dtype=bool)
    succ[:, [f for f in FAILURES_V_B if f <= steps]] = False
    return succ


def auv_states(runs: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return X0_AUV[None] + rng.normal(0.0, 30.0, size=(runs, 5, 3))


@pytest.mark.parametrize("K", [1, 1600])
def test_auv_paper_failures(K):
    """The paper's Section V-B scenario, one run and a perturbed batch, K = 1 and 1600."""
    kw = dict(ZIH_AUV, K=K)
    for x0, succ in ((X0_AUV, auv_pattern(400)[0]), (auv_states(12, 1), auv_pattern(400, 12))):
        ref, ker = both(a=A_AUV_COEF, k=K_AUV_GAINS, laplacian=star(), success=succ, x0=x0, **kw)
        assert_same(ref, ker)
    if K == 1:  # K = 1 saturates: the counts the kernel must reproduce are not all zero
        assert ref.quantizer_saturations.sum() > 0


@pytest.mark.parametrize(
    "model",
    [BoundedLosses(max_consecutive=6, p=0.6), SustainedAttack(attack=(0.0, 9.0), free=(0.0, 1.0))],
    ids=["bounded", "sustained"],
)
def test_auv_random_dos(model):
    succ = model.sample_batch(20, 1500, T=0.5, rng=7)
    ref, ker = both(
        a=A_AUV_COEF, k=K_AUV_GAINS, laplacian=star(), success=succ, x0=auv_states(20, 2),
        **ZIH_AUV,
    )  # fmt: skip
    assert_same(ref, ker)
    assert np.unique(ref.final_beta).size > 1  # the runs really saw different patterns


def test_higher_order_plant_on_a_sparse_ring():
    """r = 4 agents on a ring of 300 (CSR path with many rows), non-zero gains."""
    rng = np.random.default_rng(3)
    n, runs = 300, 3
    a = np.array([0.05, -0.3, 0.9, -1.6])
    k = np.array([0.1, -0.2, 0.3])
    succ = BoundedLosses(max_consecutive=3, p=0.3).sample_batch(runs, 600, T=0.5, rng=5)
    x0 = rng.uniform(-10.0, 10.0, size=(runs, n, 4))
    ref, ker = both(a=a, k=k, laplacian=ring(n), success=succ, x0=x0, T=0.5, c=0.3,
                    gamma1=0.97, beta0=50.0, K=200)  # fmt: skip
    assert_same(ref, ker)


@pytest.mark.filterwarnings("ignore:A~ of \\(132\\)")
def test_divergence_and_resolution_floor():
    """Unstable A~ (k_1 = -3) diverges (snapshot values); a long stable run hits the floor."""
    succ = np.ones((3, 3001), dtype=bool)
    succ[1, 1::3] = False
    x0 = auv_states(3, 4)
    kw = dict(a=A_AUV_COEF, laplacian=star(), success=succ, x0=x0, **ZIH_AUV)
    ref, ker = both(k=np.array([-3.0, 0.0]), divergence_threshold=1e12, **kw)
    assert (ref.diverged_at > 0).all() and (ref.halted_at < 0).all()
    assert_same(ref, ker)
    ref, ker = both(k=K_AUV_GAINS, **kw)
    assert (ref.halted_at > 0).all() and (ref.diverged_at < 0).all()
    assert_same(ref, ker)


def test_mixed_batch_one_diverges_one_halts():
    """Runs that die early and runs that go on share a batch (numpy keeps stepping)."""
    succ = np.ones((2, 2001), dtype=bool)
    x0 = auv_states(2, 5)
    x0[0] *= 1e148  # exceeds the divergence threshold almost at once
    ref, ker = both(a=A_AUV_COEF, k=K_AUV_GAINS, laplacian=star(), success=succ, x0=x0,
                    **ZIH_AUV)  # fmt: skip
    assert ref.diverged_at[0] > 0 and ref.diverged_at[1] < 0 and ref.halted_at[1] > 0
    assert_same(ref, ker)


def test_ideal_and_auto():
    succ = auv_pattern(300, 4)
    kw = dict(a=A_AUV_COEF, k=K_AUV_GAINS, laplacian=star(), success=succ, x0=auv_states(4, 6),
              **ZIH_AUV)  # fmt: skip
    ref, ker = both(ideal=True, **kw)
    assert_same(ref, ker)
    auto = simulate_zih_canonical(record="summary", backend="auto", **kw)
    assert_same(simulate_zih_canonical(record="summary", **kw), auto)


def test_kernel_matches_a_literal_loop():
    """Independent check: a plain Python loop of (106), (110), (128) and the quantizer."""
    succ = auv_pattern(60)[0]
    res = simulate_zih_canonical(A_AUV_COEF, K_AUV_GAINS, star(), success=succ, x0=X0_AUV,
                                 record="summary", backend="numba", **ZIH_AUV)  # fmt: skip
    L = star()
    cT = ZIH_AUV["c"] * ZIH_AUV["T"]
    x = X0_AUV.copy()
    h = x[:, 2] + K_AUV_GAINS[0] * x[:, 0]
    chi = np.zeros(5)
    beta, n = ZIH_AUV["beta0"], 0
    for j in range(1, 61):
        # x(j) from h(j-1) ... the recursion of (128) with k = (-0.25, 0)
        x = np.c_[x[:, 1], x[:, 2], h - (-0.25) * x[:, 1]]
        if succ[j]:
            nu = (h - chi) / beta
            chi = chi + np.sign(nu) * np.minimum(np.floor(np.abs(nu) + 0.5), 1600) * beta
            n += 1
            beta = ZIH_AUV["beta0"] * 0.9**n
            h = h - cT * (L @ chi)
    # x(60) is built from h(59); the engine's h at the end is h(60) (after attempt 60 if
    # it executed); compare the states and the encoder with a tolerance (own rounding).
    np.testing.assert_allclose(res.final_chi[0], chi, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(res.final_beta[0], beta, rtol=1e-12)


@pytest.mark.filterwarnings("ignore:A~ of \\(132\\)")
@pytest.mark.parametrize("record", ["full", 7])
def test_recording_full_and_decimated(record):
    """Recorded trajectories, arguments, codes and per-attempt statistics, bit for bit,
    including a diverged run's frozen records and a run halted at the floor."""
    succ = np.ones((3, 1201), dtype=bool)
    succ[1] = BoundedLosses(max_consecutive=3, p=0.5).sample_batch(1, 1201, T=1.0, rng=2)[0]
    kw = dict(a=A_AUV_COEF, laplacian=star(), success=succ, x0=auv_states(3, 9), **ZIH_AUV)
    ref, ker = both(record=record, k=K_AUV_GAINS, **kw)
    assert ref.x is not None and (ref.halted_at[[0, 2]] > 0).all()
    assert_same(ref, ker)
    ref, ker = both(record=record, k=np.array([-3.0, 0.0]), divergence_threshold=1e12, **kw)
    assert (ref.diverged_at > 0).all()
    assert_same(ref, ker)
    ref, ker = both(record=record, k=K_AUV_GAINS, ideal=True, **kw)
    assert_same(ref, ker)


def test_backend_option_is_validated():
    with pytest.raises(SimulationError, match="numpy"):
        SimOptions(record="summary", backend="fortran")
    assert SimOptions(record="full", backend="numba").use_kernel()
    assert not SimOptions(record="full", backend="auto").use_kernel()
    assert SimOptions(record="summary", backend="auto").use_kernel()
    assert not SimOptions(record="summary", backend="numpy").use_kernel()
    with pytest.raises(SimulationError) as err:  # the baseline's kernel does not record
        simulate_feng_ishii(A_AUV, B_AUV, star(), success=auv_pattern(20)[0], x0=X0_AUV,
                            record="full", backend="numba", **FI_AUV)  # fmt: skip
    assert err.value.field == "simulate.backend"


# ----------------------------------------------------------------------------- baseline
def both_fi(**kw) -> tuple[LinearSimulation, LinearSimulation]:
    ref = simulate_feng_ishii(record="summary", backend="numpy", **kw)
    ker = simulate_feng_ishii(record="summary", backend="numba", **kw)
    return ref, ker


@pytest.mark.parametrize("K", [1, 1600])
def test_baseline_auv_paper_failures(K):
    kw = dict(FI_AUV, K=K)
    for x0, succ in ((X0_AUV, auv_pattern(400)[0]), (auv_states(12, 1), auv_pattern(400, 12))):
        ref, ker = both_fi(A=A_AUV, B=B_AUV, laplacian=star(), success=succ, x0=x0, **kw)
        assert_same(ref, ker)
    if K == 1:
        assert ref.quantizer_saturations.sum() > 0


@pytest.mark.parametrize(
    "model",
    [BoundedLosses(max_consecutive=6, p=0.6), SustainedAttack(attack=(0.0, 9.0), free=(0.0, 1.0))],
    ids=["bounded", "sustained"],
)
def test_baseline_random_dos_diverges(model):
    """Under this much DoS the baseline's zoom-out diverges: the stop snapshot must agree."""
    succ = model.sample_batch(20, 800, T=0.5, rng=7)
    ref, ker = both_fi(A=A_AUV, B=B_AUV, laplacian=star(), success=succ, x0=auv_states(20, 2),
                       **FI_AUV)  # fmt: skip
    assert (ref.diverged_at > 0).all()
    assert_same(ref, ker)


def test_baseline_higher_order_on_a_sparse_ring():
    rng = np.random.default_rng(8)
    n, r = 300, 4
    A = np.eye(r, k=1)
    A[-1] = [0.02, -0.1, 0.3, 0.9]
    B = np.r_[np.zeros(r - 1), 1.0]
    succ = BoundedLosses(max_consecutive=2, p=0.2).sample_batch(3, 300, T=0.5, rng=9)
    x0 = rng.uniform(-5.0, 5.0, size=(3, n, r))
    ref, ker = both_fi(A=A, B=B, laplacian=ring(n), success=succ, x0=x0,
                       Kc=np.array([0.01, -0.05, 0.1, 0.2]), gamma1=0.95, gamma2=1.5,
                       beta0=20.0, K=100)  # fmt: skip
    assert_same(ref, ker)


def test_baseline_single_run_first_order_and_underflow():
    """r = 1, one run (numpy's own mean would sum pairwise here) and a beta that underflows."""
    succ = np.ones(3000, dtype=bool)
    x0 = np.linspace(-1.0, 1.0, 9)[:, None]
    ref, ker = both_fi(A=[[1.0]], B=[1.0], laplacian=star(9), success=succ, x0=x0, Kc=[0.1],
                       gamma1=0.5, gamma2=2.0, beta0=1.0, K=5)  # fmt: skip
    assert ref.halted_at[0] > 0
    assert_same(ref, ker)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_run_does_not_depend_on_its_batch(backend):
    """Run i of a batch equals run i simulated alone, bit for bit, on both engines and for
    both schemes: what lets a campaign chunk its runs freely."""
    succ = SustainedAttack(attack=(0.0, 9.0), free=(0.0, 1.0)).sample_batch(6, 500, T=0.5, rng=4)
    x0 = auv_states(6, 3)
    common = dict(success=succ, x0=x0, record="summary", backend=backend)
    batch = simulate_zih_canonical(A_AUV_COEF, K_AUV_GAINS, star(), **common, **ZIH_AUV)
    base = simulate_feng_ishii(A_AUV, B_AUV, star(), **common, **FI_AUV)
    for i in (0, 3, 5):
        alone = dict(success=succ[i : i + 1], x0=x0[i : i + 1], record="summary", backend=backend)
        one = simulate_zih_canonical(A_AUV_COEF, K_AUV_GAINS, star(), **alone, **ZIH_AUV)
        fi = simulate_feng_ishii(A_AUV, B_AUV, star(), **alone, **FI_AUV)
        for res, ref in ((one, batch), (fi, base)):
            for name in ("final_state", "final_beta", "max_quantizer_argument", "diverged_at",
                         "halted_at", "quantizer_saturations"):  # fmt: skip
                np.testing.assert_array_equal(getattr(res, name)[0], getattr(ref, name)[i])

"""``track_consensus``: the attempt from which a run's consensus error stays within
tolerance, against a literal scan of the fully recorded trajectory, on both backends."""

from __future__ import annotations

import numpy as np
import pytest
from paper_data import A_AUV, A_AUV_COEF, B_AUV, K_AUV_GAINS, X0_AUV, ZIH_AUV

from zihdesign.dos import Bernoulli
from zihdesign.errors import SimulationError
from zihdesign.plant import LinearPlant
from zihdesign.sim import SimOptions, simulate_zih_canonical, simulate_zih_linear

pytest.importorskip("numba")

STAR = np.array([[4, -1, -1, -1, -1], [-1, 1, 0, 0, 0], [-1, 0, 1, 0, 0],
                 [-1, 0, 0, 1, 0], [-1, 0, 0, 0, 1]], dtype=float)


def literal(full, tol) -> list[int]:
    """Scan the recorded states (every attempt) from the end for the last error above tol."""
    out = []
    for run in range(full.runs):
        x = full.x[:, run]  # (steps + 1, N, r), attempt k at index k
        last = -1
        for k in range(x.shape[0]):
            spread = max(float(x[k, :, m].max() - x[k, :, m].min()) for m in range(x.shape[2]))
            if spread > tol:
                last = k
        reached = full.diverged_at[run] < 0 and full.final_consensus_error[run] <= tol
        out.append(min(last + 1, full.steps) if reached else -1)
    return out


def states(runs, seed):
    rng = np.random.default_rng(seed)
    return X0_AUV[None] + rng.normal(0.0, 30.0, size=(runs, 5, 3))


#: A change of coordinates: the AUV in user coordinates where P is far from the identity.
S = np.array([[2.0, 0.5, -1.0], [0.0, 1.5, 0.3], [0.7, -0.2, 1.0]])


@pytest.mark.parametrize("coords", ["user", "transformed", "canonical"])
def test_consensus_attempt_is_the_last_attempt_above_tolerance_plus_one(coords):
    runs, steps, tol = 8, 900, 0.5
    succ = Bernoulli(p=0.3).sample_batch(runs, steps + 1, T=1.0, rng=11)
    succ[3, 50:] = False  # one run stops communicating: it never reaches consensus
    x0 = states(runs, 4)
    kw = dict(success=succ, consensus_tolerance=tol, **ZIH_AUV)
    if coords == "transformed":  # x' = S x: P = P_auv S^-1 is not the identity
        x0 = x0 @ S.T
        canon = LinearPlant(S @ A_AUV @ np.linalg.inv(S), S @ B_AUV, T=1.0).canonical()
        assert not np.allclose(canon.P, np.eye(3))
        call = lambda **o: simulate_zih_linear(canon, K_AUV_GAINS, STAR, x0_user=x0, **kw, **o)  # noqa: E731
    elif coords == "user":
        canon = LinearPlant(A_AUV, B_AUV, T=1.0).canonical()
        call = lambda **o: simulate_zih_linear(canon, K_AUV_GAINS, STAR, x0_user=x0, **kw, **o)  # noqa: E731
    else:
        call = lambda **o: simulate_zih_canonical(A_AUV_COEF, K_AUV_GAINS, STAR, x0=x0, **kw, **o)  # noqa: E731
    full = call(record="full")
    want = literal(full, tol)
    assert full.consensus_attempt is None  # not asked for
    for backend in ("numpy", "numba"):
        got = call(record="summary", backend=backend, track_consensus=True)
        assert got.consensus_attempt.tolist() == want, backend
    assert want[3] == -1 and sum(w > 0 for w in want) >= 5  # the scan saw real crossings


def test_a_diverged_run_has_no_consensus_attempt():
    succ = np.ones((2, 301), dtype=bool)
    x0 = states(2, 1)
    for backend in ("numpy", "numba"):
        with pytest.warns(UserWarning, match="Schur"):
            res = simulate_zih_canonical(A_AUV_COEF, [-3.0, 0.0], STAR, x0=x0, success=succ,
                                         record="summary", backend=backend,
                                         divergence_threshold=1e12, track_consensus=True,
                                         **ZIH_AUV)
        assert (res.diverged_at >= 0).all()
        assert res.consensus_attempt.tolist() == [-1, -1]


def test_track_consensus_is_validated():
    with pytest.raises(SimulationError, match=r"simulate\.track_consensus"):
        SimOptions(track_consensus="yes")


def test_the_kernels_bounds_never_overrule_the_exact_error_for_an_inexact_inverse():
    """P_inv a validated but inexact inverse (P P_inv != I): the canonical lower bound
    alone would call an attempt above tolerance that the exact error (the numpy
    reference's) puts below it; the residual term in the bound keeps them equal."""
    from zihdesign.sim._kernel import _above, _inverse_defect, _spread

    P = np.diag([1.0, 3.0])
    P_inv = np.diag([1.0, 0.3333333333])
    tol = 1e-3
    rng = np.random.default_rng(0)
    pabs = np.abs(P_inv)
    pnorm = float(pabs.sum(axis=1).max())
    prow_inv = 1.0 / np.abs(P).sum(axis=1)
    dabs = _inverse_defect(P, P_inv)
    hits = 0
    for trial in range(200):
        n_ag = 5
        xb = rng.normal(0.0, 1.0, size=(2, n_ag)) * 1e-4
        # canonical spread 3 tol (1 + d): the user spread 0.9999999999 (1 + d) tol sits
        # right at tol for d up to ~1e-10
        xb[1] *= 3 * tol * (1 + rng.uniform(-2e-10, 2e-10)) / np.ptp(xb[1])
        xb[0] *= 0.5 * tol / np.ptp(xb[0])
        sspread = np.ptp(xb, axis=1).astype(float)
        samax = np.abs(xb).max(axis=1)
        for p in (0, 1):
            exact = _spread(xb, p, P_inv, n_ag, 2) > tol
            # sspread and samax are per ring-buffer slot, whatever p is
            fast = _above(xb, p, P_inv, pabs, pnorm, prow_inv, dabs, tol, n_ag, 2, sspread,
                          samax)
            assert fast == exact, trial
            hits += _above(xb, p, P_inv, pabs, pnorm, prow_inv, 0 * dabs, tol, n_ag, 2,
                           sspread, samax) != exact
    assert hits > 0  # without the residual term the bound does overrule the exact error

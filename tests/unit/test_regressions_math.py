"""Regression values for one-line bugs in the core mathematics that the suite once missed
(issue 8): each test asserts a specific value computed by hand, not only a verdict.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from zihdesign.dos import Periodic, SustainedAttack
from zihdesign.graph import Spectrum, family
from zihdesign.parameters import ProtocolParameters as P
from zihdesign.plant import h_from_rho
from zihdesign.protocol import quantize, quantize_into
from zihdesign.theorems import certify
from zihdesign.theorems import quantities as q

PAPER = Spectrum.exact(5, 1.0, 5.0, 4.0)  # lambda2 = 1, lambda_N = 5, d* = 4
K4 = Spectrum.exact(4, 4.0, 4.0, 3.0)  # complete graph K4, exact in binary


def _cond(cert, equation, contains=""):
    hits = [c for c in cert.conditions if c.equation == equation and contains in c.name]
    assert len(hits) == 1, [c.name for c in cert.conditions]
    return hits[0]


# ------------------------------------------------------------ rho_h (51), lambda_N branch
def test_rho_h_uses_the_lambda_N_branch():
    # cT = 0.39 on the paper graph: |1 - 0.39| = 0.61 (lambda2), |1 - 0.39*5| = 0.95 (lambda_N)
    assert q.rho_h(q.FLOAT, 0.39, 1.0, 5.0) == pytest.approx(0.95, abs=1e-15)
    # the lambda_N branch must also be the one that binds when x lambda_N < 1:
    # x = 0.1: |1 - 0.1| = 0.9 vs |1 - 0.5| = 0.5
    assert q.rho_h(q.FLOAT, 0.1, 1.0, 5.0) == pytest.approx(0.9, abs=1e-15)
    # (51) for c < 0: max(|1 + 0.1|, |1 + 0.5|) = 1.5, again from lambda_N
    assert q.rho_h(q.FLOAT, -0.1, 1.0, 5.0) == pytest.approx(1.5, abs=1e-15)
    cert = certify(P(T=0.05, K=10, c=7.8, one_minus_gamma1=0.1, beta0=1e3, C_h=1.0), PAPER,
                   theorem="1")
    c24 = _cond(cert, "(24)", "rho_h")
    assert c24.bound == pytest.approx(0.95, abs=1e-12)
    assert c24.margin == pytest.approx(0.9 - 0.95, abs=1e-12)
    assert not c24.holds and not cert.certified
    # gamma1 = 0.96 > 0.95: K1 of (27) with gamma1 - rho_h = 0.01
    k1 = (1 + 2 * 0.39 * 4) / (2 * 0.96) + math.sqrt(5) * 0.39**2 * 25 / (2 * 0.96 * 0.01)
    cert = certify(P(T=0.05, K=10, c=7.8, one_minus_gamma1=0.04, beta0=1e3, C_h=1.0), PAPER,
                   theorem="1")
    assert _cond(cert, "(25)").margin == pytest.approx(10.5 - k1, rel=1e-9)
    # Theorem 3's (134) second term with gamma1 - rho_h = 0.01:
    # 2 C_h (0.01)(1.95 + 1.92)/1.95
    p3 = P(T=0.05, K=10, c=7.8, one_minus_gamma1=0.04, beta0=1e3, C_h=1.0)
    b = max(1 / 10.5, 2 * 0.01 * (1.95 + 2 * 0.96) / 1.95)
    assert _cond(certify(p3, PAPER, theorem="3"), "(134)").bound == pytest.approx(b, rel=1e-9)


# ---------------------------------------------------------------- strict inequalities
@pytest.mark.parametrize(
    "c,holds", [(1.0, False), (1.0 - 2.0**-40, True)]  # 2/(T lambda_N) = 2/(0.5*4) = 1 exactly
)
def test_strict_c_bound_on_K4(c, holds):
    cert = certify(P(T=0.5, K=3, c=c, one_minus_gamma1=0.25, beta0=10, C_h=1), K4, theorem="1")
    c23 = _cond(cert, "(23)", "lambda_N")
    assert c23.bound == 1.0
    assert c23.margin == 1.0 - c
    assert c23.holds is holds


def test_strict_beta0_bounds_on_K4():
    # (37), k=0: C_h/(K + 1/2) = 3.5/3.5 = 1 exactly; (28): with x = 1/8, rho_h = 1/2,
    # gamma1 = 3/4: max{2(1/2)(2)/((3/4)(7/2)), 4(2)(3/4)(1/4)/(1/2)} = max{16/21, 3} = 3.
    cert = certify(P(T=0.5, K=3, c=0.25, one_minus_gamma1=0.25, beta0=1.0, C_h=3.5), K4,
                   theorem="1")
    c37 = _cond(cert, "(37), k=0")
    assert (c37.bound, c37.margin, c37.holds) == (1.0, 0.0, False)
    cert = certify(P(T=0.5, K=3, c=0.25, one_minus_gamma1=0.25, beta0=3.0, C_h=2.0), K4,
                   theorem="1")
    c28 = _cond(cert, "(28)")
    assert (c28.bound, c28.margin, c28.holds) == (3.0, 0.0, False)
    # (25): K1 = 7/6 + 4/3 = 5/2 = K + 1/2 with K = 2 -- a tie whose terms are not binary
    cert = certify(P(T=0.5, K=2, c=0.25, one_minus_gamma1=0.25, beta0=10.0, C_h=1.0), K4,
                   theorem="1")
    c25 = _cond(cert, "(25)")
    assert c25.bound == 3 and not c25.holds
    assert abs(c25.margin) < 1e-40  # decided in high precision, on the bound


# ----------------------------------------------------------------- the quantizer (20)
@pytest.mark.parametrize("K", [1, 2, 10, 1600])
def test_quantizer_clips_exactly_at_K_plus_half(K):
    # nu = K + 1/2 is the largest argument: (20) gives q = K (the top level), never K + 1.
    nu = np.array([K + 0.5, -(K + 0.5), K + 0.25, 0.5, -0.5, 0.49])
    want = [K, -K, K, 1, -1, 0]
    assert quantize(nu, K).tolist() == want
    out = np.empty_like(nu)
    max_abs, sat = quantize_into(nu, K, out)
    assert out.tolist() == want
    assert max_abs == K + 0.5
    assert sat is None  # |nu| = K + 1/2 is quantized with error 1/2: not a saturation
    nu2 = np.array([K + 0.5, np.nextafter(K + 0.5, np.inf), -(K + 3.0)])
    out2 = np.empty_like(nu2)
    _, sat2 = quantize_into(nu2, K, out2)
    assert out2.tolist() == [K, K, -K]
    assert int(sat2) == 2


# --------------------------------------------------------------------- DoS: Omega
def test_sustained_attack_omega_rounds_up():
    # attacks of at most 0.13 s at T = 0.05 s last 2.6 periods: an attack starting 0.1 T
    # before attempt k ends at k + 2.5 and kills attempts k, k+1, k+2 -> Omega = 3 (not 2).
    assert SustainedAttack((0, 0.13), (0, 1)).omega(0.05) == 3
    assert SustainedAttack((0, 0.13), (0.05, 1), free_covers_attempt=False).omega(0.05) == 3
    # exactly 9 s = 180 periods (float 9/0.05 = 180.00000000000003): still 180
    assert SustainedAttack((0, 9), (0, 1)).omega(0.05) == 180
    assert Periodic(1.0, 0.13).omega(0.05) == 3
    # and the patterns never exceed it (the attack can start just before an attempt)
    pat = SustainedAttack((0.13, 0.13), (0.01, 0.01)).sample_batch(50, 400, T=0.05, rng=1)
    runs = _max_run_of_losses(pat)
    assert runs == 3


def _max_run_of_losses(success: np.ndarray) -> int:
    best = 0
    for row in np.atleast_2d(np.asarray(getattr(success, "success", success))):
        cur = 0
        for ok in row:
            cur = 0 if ok else cur + 1
            best = max(best, cur)
    return best


# --------------------------------------------------------------------- spectrum
def _path_lamN(n: int) -> float:
    return 2 - 2 * math.cos(math.pi * (n - 1) / n)


@pytest.mark.parametrize("n", [4, 5, 12, 30, 60, 81])
def test_sparse_path_lambda_N_closed_form(n):
    s = family("path", n).spectrum(method="sparse")
    assert s.method == "sparse"
    assert s.lambda_max == pytest.approx(_path_lamN(n), abs=1e-9)
    lo, hi = s.lambda_max_bounds
    assert lo <= _path_lamN(n) + 1e-12 and hi == 4.0  # Gershgorin 2 d* = 4


def test_dense_enclosure_keeps_its_floor():
    # complete graph K10: eigenvectors are so accurate that the residual is below the
    # documented backward-error floor 8 sqrt(N) eps ||L|| (||L|| = lambda_N = 10).
    s = family("complete", 10).spectrum(method="dense")
    floor = 8 * math.sqrt(10) * np.finfo(float).eps * 10
    # the residuals are 3.6e-15 and 8.2e-15, the floor 5.6e-14; (hi - lo)/2 carries the
    # rounding of 10 +- half (an ulp of 10 is 1.8e-15), hence 0.9
    for lo, hi in (s.lambda2_bounds, s.lambda_max_bounds):
        assert 0.9 * floor <= (hi - lo) / 2 <= 1.1 * floor
        assert lo <= 10.0 <= hi


def test_dense_spectrum_rejects_a_lambda2_lost_in_rounding():
    # two K5 joined by an edge of weight 1e-17: lambda2 ~ 4e-18, below the enclosure floor
    # 8 sqrt(10) eps 10 = 5.6e-14, so the lower end of its enclosure is <= 0 (eigh returns
    # a positive lambda2 of ~8e-15 here, which alone must not pass)
    from zihdesign.errors import GraphError
    from zihdesign.graph import Graph

    a = np.zeros((10, 10))
    for block in (range(5), range(5, 10)):
        for i in block:
            for j in block:
                a[i, j] = float(i != j)
    a[4, 5] = a[5, 4] = 1e-17
    with pytest.raises(GraphError, match="too weakly connected"):
        Graph.from_adjacency(a).spectrum(method="dense")


def test_sparse_enclosure_is_a_rayleigh_bound_above_and_an_inertia_proof_below():
    # sparse lambda2: the upper end is the Rayleigh quotient plus the worst-case rounding
    # (d* = 2 on a path), the lower end sigma - err from an inertia count (not the floor)
    n = 50
    s = family("path", n).spectrum(method="sparse")
    floor = (n + 3 + 2) * np.finfo(float).eps * 4  # worst-case gamma_(N + k + 2) 2 d*, k = 3
    lam2 = 4 * math.sin(math.pi / (2 * n)) ** 2
    lo, hi = s.lambda2_bounds
    assert lo <= lam2 <= hi
    assert hi - s.lambda2 == pytest.approx(floor, rel=1e-3)
    assert 0 < lam2 - lo <= 3e-5 * lam2  # proven to ~1e-5 relative (the first step)
    assert lam2 - lo > floor  # the lower end is not the symmetric floor any more


# --------------------------------------------------------------------- h of (2)
def test_h_from_rho_order_of_k():
    # h = k1 rho1 + k2 rho2 + rho3 = 2*1 + 5*10 + 100 = 152 (reversed k would give 125)
    assert h_from_rho((2.0, 5.0), [1.0, 10.0, 100.0]) == 152.0
    assert h_from_rho((2.0, 5.0, 1.0), [[1.0, 10.0, 100.0], [0.0, 1.0, 0.0]]).tolist() == [
        152.0, 5.0]


def test_spectrum_method_selection():
    from zihdesign.errors import GraphError
    from zihdesign.graph import laplacian_spectrum

    g = family("path", 10)
    with pytest.raises(GraphError):
        laplacian_spectrum(g, method="lanczos")
    assert laplacian_spectrum(g, dense_max=10).method == "dense"  # N <= dense_max
    assert laplacian_spectrum(g, dense_max=9).method == "closed-form"  # a recognised path
    assert laplacian_spectrum(g, method="sparse").method == "sparse"
    assert laplacian_spectrum(family("path", 3), method="sparse").method == "dense"  # N < 4


def test_dense_spectrum_upper_end_capped_by_gershgorin():
    # the even ring C12 is bipartite and 2-regular: lambda_N = 4 = 2 d* exactly, so the
    # enclosure's upper end (4 + half-width) is cut back to Gershgorin's 2 d* = 4
    s = family("ring", 12).spectrum(method="dense")
    lo, hi = s.lambda_max_bounds
    assert hi == 4.0 and lo < 4.0
    assert s.lambda2 == pytest.approx(2 - 2 * math.cos(2 * math.pi / 12), abs=1e-14)


def test_periodic_attack_end_snaps_to_the_grid():
    # an attack of 3 + 1e-9 periods (float noise around 3, within GRID_EPS) ends at the
    # grid: it kills 3 attempts, as Omega = 3 says, not 4. (3 + 1e-9) - 1e-9 == 3.0 exactly,
    # so this also pins the strict `<` of the phase test.
    m = Periodic(10.0, 3 + 1e-9, offset=1.0)
    pat = m.sample(16, T=1.0)
    assert np.flatnonzero(~pat.success).tolist() == [1, 2, 3, 11, 12, 13]
    assert m.omega(1.0) == 3


def test_batch_summary_over_many_runs_matches_a_plain_loop():
    # more runs than one chunk of 256: every run's longest loss streak, failed fraction and
    # successful transmissions against a plain per-run count
    from zihdesign.dos import batch_summary

    rng = np.random.default_rng(8)
    batch = rng.random((600, 40)) < 0.6
    batch[:, 0] = True
    got = batch_summary(batch)
    want = [_max_run_of_losses(row[None, :]) for row in batch]
    assert got["max_consecutive_losses"].tolist() == want
    assert got["successful_transmissions"].tolist() == batch.sum(axis=1).tolist()
    assert np.allclose(got["failed_fraction"], 1 - batch.mean(axis=1), rtol=0, atol=1e-15)


def test_sparse_lambda2_enclosure_widens_for_an_inaccurate_ritz_vector(monkeypatch):
    # an unconverged eigsh (simulated: the Ritz vector perturbed by 1e-4) must widen the
    # enclosure by the residual, so that it still contains the true lambda2
    import zihdesign.graph._spectrum as sp

    real = sp.spla.eigsh

    def sloppy(*a, **kw):
        theta, vec = real(*a, **kw)
        noise = np.random.default_rng(1).standard_normal(vec.shape)
        noise -= noise.mean(axis=0)
        return theta, vec + 1e-4 * noise / np.linalg.norm(noise)

    monkeypatch.setattr(sp.spla, "eigsh", sloppy)
    s = family("path", 50).spectrum(method="sparse")
    lo, hi = s.lambda2_bounds
    lam2 = 2 - 2 * math.cos(math.pi / 50)
    assert lo <= lam2 <= hi
    assert (hi - lo) / 2 > 1e-9  # the residual, not the 5e-14 floor


# ------------------------------------------------------------ certificate bookkeeping
def test_C_h_not_a_bound_is_a_note_of_the_certificate():
    p = P(T=0.05, K=10, c=1.0, one_minus_gamma1=0.04, beta0=1e3, C_h=45.0)
    cert = certify(p, PAPER, theorem="1", C_h_true=50.0, C_h_source="the initial set")
    bad = _cond(cert, "Sec. III-B")
    assert not bad.holds and cert.notes == (bad.note,)
    assert "not a bound" in bad.note and "the initial set" in bad.note
    assert certify(p, PAPER, theorem="1", C_h_true=45.0).notes == ()


def test_given_eps0_must_match_98_to_1e9_relative():
    # c T lambda2 = 1, so (98) gives 1 - gamma1 = 1 - eps0; gamma1 = 1/2 needs eps0 = 1/2.
    # eps0 = 1/2 - 0.75e-9 leaves a gap of 0.75e-9 = 1.5e-9 relative to 1 - gamma1 = 1/2.
    def eq98(eps0):
        p = P(T=1.0, K=5, c=1.0, one_minus_gamma1=0.5, beta0=1e3, C_h=1.0, eps0=eps0)
        return _cond(certify(p, Spectrum.exact(4, 1.0, 1.5, 1.0), theorem="3"), "(98)",
                     "given eps0")

    assert eq98(0.5).holds and eq98(0.5).margin == pytest.approx(0.5e-9, rel=1e-12)
    assert eq98(0.5 - 0.4e-9).holds
    assert not eq98(0.5 - 0.75e-9).holds


def test_K1_note_uses_the_worst_corner():
    # K1 of (27) grows as lambda2 shrinks and lambda_N grows: the note reports it at
    # (lambda2 lower end, lambda_N upper end) = (0.9, 5.1). x = 0.05, gamma1 = 0.96:
    # rho_h = max(1 - 0.045, |1 - 0.255|) = 0.955
    s = Spectrum(5, 1.0, 5.0, 4.0, (0.9, 1.1), (4.9, 5.1), "given")
    cert = certify(P(T=0.05, K=10, c=1.0, one_minus_gamma1=0.04, beta0=1e3, C_h=1.0), s,
                   theorem="1")
    k1 = 1.4 / 1.92 + math.sqrt(5) * 0.05**2 * 5.1**2 / (2 * 0.96 * (0.96 - 0.955))
    assert f"K1 = {k1:.10g}" in _cond(cert, "(25)").note

"""Synthesis: frontier against independent closed forms, paper regressions, invariants."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zihdesign.errors import InfeasibleError, SolverError
from zihdesign.graph import Spectrum, family
from zihdesign.synthesis import (
    ClosedForm1,
    Recipe23,
    Theorem1Frontier,
    pareto_table,
    synthesize,
)
from zihdesign.theorems import certify

PAPER = Spectrum.exact(5, 1.0, 5.0, 4.0)


def uncapped_closed_form(n, l2, ln, ds, K, margin=0.0):
    """1 - gamma1 on the Theorem 1 frontier when c T stays below 2/(lambda2 + lambda_N).

    Written out from (27) here, independently of zihdesign: with A = 2 d* l2/(sqrt(N) ln^2),
    q = l2/ln and M = (2K+1)(1 - margin), minimizing K_1 over c gives
    tau (1 + sqrt(1 + A))^2 = M - 1 - M (1 - gamma1), 1 - gamma1 = tau q^2/sqrt(N).
    """
    A = 2 * ds * l2 / (math.sqrt(n) * ln**2)
    q2 = (l2 / ln) ** 2
    M = (2 * K + 1) * (1 - margin)
    return (M - 1) * q2 / math.sqrt(n) / ((1 + math.sqrt(1 + A)) ** 2 + M * q2 / math.sqrt(n))


def brute_force_delta(n, l2, ln, ds, T, K, grid=200_001):
    """Largest 1 - gamma1 over a dense c grid, each by bisection on (25) (independent check)."""
    best = 0.0
    xs = np.linspace(1e-6, 2 / ln, grid)[1:-1]
    omr = np.minimum(np.minimum(xs * l2, 2 - xs * l2), np.minimum(xs * ln, 2 - xs * ln))
    # (25) with gamma1 = 1 - d: 1 + 2 x d* + S x^2 lnN^2 / (omr - d) < (2K + 1)(1 - d)
    lo = np.zeros_like(xs)
    hi = omr.copy()
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        ok = 1 + 2 * xs * ds + math.sqrt(n) * xs**2 * ln**2 / (omr - mid) < (2 * K + 1) * (1 - mid)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    best = lo.max()
    return best


@pytest.mark.parametrize("K, kink", [(1, False), (2, False), (10, False), (100, True)])
def test_theorem1_frontier_matches_closed_form_and_grid(K, kink):
    cf = ClosedForm1(5, 1.0, 5.0, 4.0, 0.05)
    x, d = cf.frontier(K)
    assert d == pytest.approx(brute_force_delta(5, 1.0, 5.0, 4.0, 0.05, K), rel=1e-5)
    if kink:
        # for large K the optimum sits where |1 - cT lambda2| = |1 - cT lambda_N|, and the
        # uncapped formula (which ignores the second branch of rho_h) overestimates
        assert x * 1.0 == pytest.approx(2 - x * 5.0, rel=1e-12)
        assert d < uncapped_closed_form(5, 1.0, 5.0, 4.0, K)
    else:
        assert d == pytest.approx(uncapped_closed_form(5, 1.0, 5.0, 4.0, K), rel=1e-14)


@pytest.mark.parametrize(
    "n, l2, ln, ds, T",
    [
        (5, 1.0, 5.0, 4.0, 0.05),
        (100, 0.0394, 4.0, 2.0, 0.1),
        (1000, 3.9e-5, 4.0, 2.0, 1.0),
        (50, 0.3, 12.0, 7.0, 0.2),
    ],
)
@pytest.mark.parametrize("K", [1, 10, 100, 1600])
def test_closed_form_frontier_equals_the_convex_program(n, l2, ln, ds, T, K):
    # the cvxpy/Clarabel bisection is the independent cross-check of the closed form
    x, d = Theorem1Frontier(n, l2, ln, ds, T).min_gamma1(K, rtol=1e-14)
    xc, dc = ClosedForm1(n, l2, ln, ds, T).frontier(K)
    assert d == pytest.approx(dc, rel=1e-12)
    assert x == pytest.approx(xc, rel=1e-5)  # K_1 is flat in c at its minimum


@pytest.mark.parametrize("K", [1, 3, 10, 100, 1600])
def test_theorem1_frontier_equals_the_theorem2_supremum(K):
    # (97)-(98) were derived from (25): the best Theorem 2 recipe reaches the same frontier
    for n, l2, ln, ds, T in [(5, 1.0, 5.0, 4.0, 0.05), (100, 0.0394, 4.0, 2.0, 0.1)]:
        rec = Recipe23(n, l2, l2, ln, ds, T)
        assert rec.sup_delta(K) == pytest.approx(
            ClosedForm1(n, l2, ln, ds, T).frontier(K)[1], rel=1e-12
        )


def test_recipe_matches_theorem1_when_cap_is_slack():
    rec = Recipe23(5, 1.0, 1.0, 5.0, 4.0, 1.0)
    assert rec.best(1).one_minus_gamma1 == pytest.approx(
        uncapped_closed_form(5, 1.0, 5.0, 4.0, 1), rel=1e-7
    )
    # eps_u = 1/(1 + sqrt(1 + B/A)), A = sqrt(5)*25, B = 2*4
    assert rec.best(1).eps0 == pytest.approx(
        1 / (1 + math.sqrt(1 + 8 / (25 * math.sqrt(5)))), rel=1e-12
    )


def test_theorem2_recipe_reproduces_paper_gamma1():
    # Section V-A: eps0 = 0.9, c = 0.5, T = 0.05 gives gamma1 = 0.9975 by (98).
    s = synthesize(PAPER, theorem="2", T=0.05, C_h=45, K=1, c=0.5, eps0=0.9, k=(4, 4))
    assert s.parameters.gamma1 == pytest.approx(0.9975, abs=1e-15)
    assert s.certificate.certified
    assert s.synthesized == ("gamma1", "beta0")


def test_synthesis_beats_the_papers_hand_picked_parameters():
    # Theorem 1, K = 10 (paper: gamma1 = 0.96) and Theorem 2/3, K = 1 (paper: 0.9975, 0.9925).
    s10 = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=10)
    assert s10.certificate.certified and s10.parameters.gamma1 < 0.96
    s1 = synthesize(PAPER, theorem="2", T=0.05, C_h=45, K=1)
    assert s1.certificate.certified and s1.parameters.gamma1 < 0.9975
    s3 = synthesize(PAPER, theorem="3", T=1.0, C_h=190.97, K=1)
    assert s3.certificate.certified and s3.parameters.gamma1 < 0.9925


def test_min_K_for_gamma1():
    s = synthesize(PAPER, theorem="1", T=0.05, C_h=45, one_minus_gamma1=0.04)
    K = s.parameters.K
    assert s.certificate.certified
    # K - 1 cannot certify gamma1 = 0.96: its frontier is above 0.96
    # with the default margin 1e-3 on (25): M = (2K + 1)(1 - 1e-3)
    assert uncapped_closed_form(5, 1.0, 5.0, 4.0, K - 1, 1e-3) < 0.04
    assert uncapped_closed_form(5, 1.0, 5.0, 4.0, K, 1e-3) >= 0.04
    s3 = synthesize(PAPER, theorem="3", T=1.0, C_h=150, one_minus_gamma1=0.0075)
    assert s3.parameters.K == 1 and s3.certificate.certified


def test_infeasible_gamma1_states_best_value():
    with pytest.raises(InfeasibleError, match="smallest certified gamma1 for K = 1") as info:
        synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=1, one_minus_gamma1=0.02)
    # the best value is the K = 1 frontier, checked against its independent closed form
    closed = uncapped_closed_form(5, 1.0, 5.0, 4.0, 1, margin=1e-3)
    assert info.value.best["one_minus_gamma1"] == pytest.approx(closed, rel=1e-4)
    with pytest.raises(InfeasibleError, match="not above rho_h for any c"):
        synthesize(PAPER, theorem="1", T=0.05, C_h=45, one_minus_gamma1=0.5)
    with pytest.raises(InfeasibleError, match="need gamma1 >"):
        synthesize(PAPER, theorem="3", T=1.0, C_h=45, K=1, one_minus_gamma1=0.02)


@given(
    st.sampled_from(["ring", "path", "star", "complete"]),
    st.integers(3, 40),
    st.integers(1, 12),
    st.sampled_from([0.05, 0.5, 1.0]),
    st.sampled_from(["1", "2", "3"]),
)
def test_every_synthesized_design_certifies(fam, n, K, T, theorem):
    s = synthesize(family(fam, n).spectrum(), theorem=theorem, T=T, C_h=10.0, K=K)
    assert s.certificate.certified
    assert 0 < s.parameters.one_minus_gamma1 < 1


@given(st.sampled_from(["ring", "path", "grid", "complete"]), st.integers(4, 30))
def test_gamma1_star_never_increases_with_K(fam, n):
    g = family(fam, [2, n] if fam == "grid" else n)
    table = pareto_table(g.spectrum(), theorem="1", T=1.0, C_h=1.0, K_max=8)
    d = [r.one_minus_gamma1 for r in table.rows]
    assert all(b >= a * (1 - 1e-6) for a, b in itertools.pairwise(d))


def test_large_ring_keeps_one_minus_gamma1_accurate():
    g = family("ring", 20_000)
    spec = g.spectrum()
    s = synthesize(spec, theorem="1", T=1.0, C_h=1.0, K=1, margin=0)
    d = s.parameters.one_minus_gamma1
    assert d < 1e-14  # far below the double spacing near 1
    closed = uncapped_closed_form(spec.n, spec.lambda2_bounds[0], spec.lambda_max_bounds[1], 2.0, 1)
    assert d == pytest.approx(closed, rel=1e-6)
    assert s.certificate.certified


def test_solver_failure_falls_back_and_is_logged(monkeypatch):
    import cvxpy as cp

    def broken(self, *a, **k):
        raise cp.SolverError("simulated failure")

    monkeypatch.setattr(cp.Problem, "solve", broken)
    fr = Theorem1Frontier(5, 1.0, 5.0, 4.0, 0.05)
    _, d = fr.min_gamma1(3)
    assert d == pytest.approx(ClosedForm1(5, 1.0, 5.0, 4.0, 0.05).frontier(3)[1], rel=1e-6)
    log = fr.log.to_dict()
    assert log["fallbacks"] > 0 and log["statuses"].get("solver_error", 0) > 0


def test_total_solver_failure_is_unknown_not_infeasible(monkeypatch):
    import cvxpy as cp
    import scipy.optimize

    from zihdesign.synthesis import _theorem1

    monkeypatch.setattr(
        cp.Problem, "solve", lambda self, *a, **k: (_ for _ in ()).throw(cp.SolverError("x"))
    )

    class Bad:
        success = False
        fun = math.inf
        x = 0.0

    monkeypatch.setattr(_theorem1, "minimize_scalar", lambda *a, **k: Bad())
    with pytest.raises(SolverError, match="status unknown"):
        Theorem1Frontier(5, 1.0, 5.0, 4.0, 0.05).min_gamma1(3)
    assert scipy.optimize  # the real module is untouched


def test_beta0_margin():
    s = synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=10, beta0_margin=1.5)
    beta_bounds = [c.bound for c in s.certificate.conditions if c.value == s.parameters.beta0]
    # 1.5 x the largest beta0 bound, rounded up to 6 significant digits
    assert 1.5 * max(beta_bounds) <= s.parameters.beta0 <= 1.5 * max(beta_bounds) * (1 + 1e-5)
    with pytest.raises(ValueError, match="beta0_margin"):
        synthesize(PAPER, theorem="1", T=0.05, C_h=45, K=10, beta0_margin=1.0)


def test_pareto_columns():
    t = pareto_table(PAPER, theorem="1", T=0.05, C_h=45, K_max=4)
    r = t.rows[0]
    assert (r.K, r.levels, r.bits) == (1, 3, 2)
    assert r.transmissions == math.ceil(math.log(1e3) / -math.log1p(-r.one_minus_gamma1))
    assert [row.pareto for row in t.rows] == [True, False, True, True]  # K=2 and 3 share 3 bits
    assert "K,levels,bits" in t.to_csv().splitlines()[0]
    for row in t.rows:
        assert certify(
            __import__("zihdesign").ProtocolParameters(
                T=0.05,
                K=row.K,
                c=row.c,
                one_minus_gamma1=row.one_minus_gamma1,
                beta0=row.beta0,
                C_h=45,
            ),
            PAPER,
            theorem="1",
        ).certified


def test_pareto_table_plot_marks_the_front_and_the_chosen_design():
    from matplotlib.figure import Figure

    t = pareto_table(family("star", 5).spectrum(), theorem="1", T=0.05, C_h=45, K_max=4)
    fig = Figure()
    axes = list(fig.subplots(1, 2))
    row = t.rows[1]
    chosen = (row.bits, row.one_minus_gamma1, row.transmissions, "design")
    drawn = t.plot(ax=axes, chosen=chosen)
    assert drawn.figure is fig and list(drawn.axes[0]) == axes
    left = axes[0].get_lines()
    assert [tuple(ln.get_ydata()) for ln in left[:1]] == [tuple(float(r.bits) for r in t.rows)]
    star = left[-1]
    assert star.get_marker() == "*"
    assert (star.get_xdata()[0], star.get_ydata()[0]) == (row.one_minus_gamma1, row.bits)
    assert fig.texts[0].get_text() == "Theorem 1, N = 5"

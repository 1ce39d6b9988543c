"""The first interval of Theorems 1-2 (docs/proofs.md): derived conditions, checked numerically.

In the ideal-ESO limit the closed loop of Theorems 1-2 is the linear recursion of
Section IV started with chi(0) = 0: on the successful instants v_1, v_2, ...

    Psi_m = (H - chi) / beta,   chi <- chi + beta q(Psi_m),   beta <- gamma1 beta,
    H <- H - cT L chi,

(failed attempts hold everything, so the attack pattern does not matter). The test
runs this recursion with its own quantizer (20), independently of the simulators,
from every vertex and 10^4 random points of the box |h_i(0)| <= C_h, and checks that the
largest quantizer argument stays <= K + 1/2 for every synthesized example design, as
the derived conditions promise.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters
from zihdesign.synthesis import synthesize
from zihdesign.theorems import beta0_infimum, certify
from zihdesign.workflow import build_problem
from zihdesign.workflow._api import _fixed

DESIGNS = [
    "design_va_k1.toml",
    "design_va_k10.toml",
    "design_va_nonlinear_k1.toml",
    "design_va_nonlinear_k10.toml",
    "design_vb_k1600.toml",
    "auv_k1.toml",
]


def q20(nu: np.ndarray, K: int) -> np.ndarray:
    """The quantizer (20), written from the paper: 0 on (-1/2, 1/2), i on [i-1/2, i+1/2), K above."""
    return np.sign(nu) * np.minimum(np.floor(np.abs(nu) + 0.5), K)


def ideal_limit_max_argument(L, x, gamma1, K, beta0, H0, *, shrink=1e-9):
    """Largest |Psi| over every quantized sample of the ideal-ESO-limit recursion."""
    H = np.array(H0, dtype=float)
    chi = np.zeros_like(H)
    beta = beta0
    worst = np.zeros(H.shape[0])
    while beta > shrink * beta0:
        psi = (H - chi) / beta
        worst = np.maximum(worst, np.abs(psi).max(axis=1))
        chi = chi + beta * q20(psi, K)
        beta *= gamma1
        H = H - x * chi @ L
    return worst


def box_points(n, C_h, n_random, seed):
    rng = np.random.default_rng(seed)
    vertices = np.array(list(itertools.product((-C_h, C_h), repeat=n)))
    return np.vstack([vertices, rng.uniform(-C_h, C_h, size=(n_random, n))])


def synthesized(name):
    """The example's synthesized parameters (no ESO tuning: only c, gamma1, beta0 matter here)."""
    problem = build_problem(EXAMPLES / name)
    syn = synthesize(
        problem.spectrum,
        theorem=problem.theorem,
        T=float(problem.spec.network.T),
        C_h=problem.C_h,
        k=problem.k,
        C_h_true=problem.C_h_true,
        C_h_source=problem.C_h_source,
        **_fixed(problem),
    )
    return problem, syn


@pytest.mark.parametrize("name", DESIGNS)
def test_quantizer_stays_unsaturated_in_the_ideal_eso_limit(name):
    problem, syn = synthesized(name)
    p = syn.parameters
    assert syn.certificate.certified
    L = problem.graph.laplacian.toarray()
    pts = box_points(problem.graph.n, p.C_h, 10_000, seed=20221216)
    worst = ideal_limit_max_argument(L, p.c * p.T, p.gamma1, p.K, p.beta0, pts)
    assert worst.max() <= p.K + 0.5, (name, worst.max())
    # the first sample is C_h/beta0 at a vertex: the bound is attained, not only respected
    assert worst.max() >= p.C_h / p.beta0 * (1 - 1e-12)


def test_the_papers_conditions_alone_saturate_the_quantizer():
    """A counterexample to Theorem 1 with only (28) and the first-sample patch.

    Complete graph K6 (lambda2 = lambda_N = 6, d* = 5), T = 1, K = 21, c = 0.151,
    gamma1 = 0.3, C_h = 1: (23)-(25) hold, and (28) with (37), k=0 ask only
    beta0 > 0.28093 (the first term of (28), 2 cT lambda_N C_h/(gamma1 (K + 1/2)) =
    1.812/6.45). With beta0 = 0.281 the ideal-ESO-limit loop started at the box vertex
    h(0) = (-1, -1, -1, -1, -1, 1) drives the quantizer argument to 21.6 > K + 1/2 = 21.5.
    The derived conditions ask beta0 > 0.2907 ((95), m=1) and beta0 > 0.3771
    ((136), m>=2); at the latter the argument stays at 16.3 over all 64 vertices. (For gamma1 >= 1/2 the derived conditions follow from (28): docs/proofs.md.)
    """
    g = z.graph.family("complete", 6)
    spec = Spectrum.exact(6, 6.0, 6.0, 5.0)
    L = g.laplacian.toarray()
    x, K, delta = 0.151, 21, 0.7
    paper = ProtocolParameters(T=1.0, K=K, c=x, one_minus_gamma1=delta, beta0=0.281, C_h=1.0)
    eqs = {c.equation: c for c in certify(paper, spec, theorem="1").conditions}
    assert all(eqs[e].holds for e in ("(23)", "(24)", "(25)", "(28)", "(37), k=0"))
    # (28): first term 2 x lamN C_h / (gamma1 (K + 1/2)), written out
    assert eqs["(28)"].bound == pytest.approx(2 * 0.151 * 6 / (0.3 * 21.5), rel=1e-12)
    assert not eqs["(95), m=1"].holds and not eqs["(136), m>=2"].holds
    # (95), m=1 written out: S = K + 1/2 - (1 + 2 x d*)/(2 gamma1), min(2d*, sqrt(N) lamN) = 10
    S = 21.5 - (1 + 2 * 0.151 * 5) / (2 * 0.3)
    b95 = 0.151 * 10 * 1.0 / (0.3 * S)
    assert eqs["(95), m=1"].bound == pytest.approx(b95, rel=1e-12)
    # (136), m>=2: rho_h = |1 - 0.906| = 0.094, r = rho_h/gamma1, P = sqrt(6) (x lamN)^2/(2 gamma1 (gamma1 - rho_h))
    rho = 1 - 0.151 * 6
    r = rho / 0.3
    P = math.sqrt(6) * (0.151 * 6) ** 2 / (2 * 0.3 * (0.3 - rho))
    b136 = r * math.sqrt(6) * 0.151 * 6 / (0.3 * (S - (1 - r) * P))
    assert eqs["(136), m>=2"].bound == pytest.approx(b136, rel=1e-12)
    assert (b95, b136) == pytest.approx((0.290664, 0.377104), abs=1e-6)
    H0 = np.array([[-1.0, -1, -1, -1, -1, 1]])
    assert ideal_limit_max_argument(L, x, 0.3, K, 0.281, H0).max() > K + 0.5
    ours = paper.replace(beta0=max(b95, b136) * 1.0001)
    assert certify(ours, spec, theorem="1").certified
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=6)))
    assert ideal_limit_max_argument(L, x, 0.3, K, ours.beta0, corners).max() <= K + 0.5


@pytest.mark.parametrize("theorem", ["1", "2"])
def test_first_interval_conditions_are_weaker_than_the_simple_bound(theorem):
    """a_1 < A_2 with ||delta(0)|| <= sqrt(N) C_h implies (95), m=1 and (136), m>=2.

    The simple sufficient bound is beta0 > 2 C_h (gamma1 - rho_h)/(cT lambda_N) (half of
    4 C_h (gamma1 - rho_h)/(cT lambda_N), which uses the paper's ||delta(0)|| <= 2 sqrt(N) C_h);
    docs/proofs.md, step 6, shows the chain.
    """
    spec = Spectrum.exact(5, 1.0, 5.0, 4.0)
    for K in (1, 2, 10, 100):
        s = synthesize(spec, theorem=theorem, T=0.05, C_h=45.0, K=K)
        p = s.parameters
        x = p.c * p.T
        rho = max(abs(1 - x * 1.0), abs(1 - x * 5.0))
        simple = 2 * p.C_h * (p.gamma1 - rho) / (x * 5.0)
        p_simple = p.replace(beta0=simple * (1 + 1e-9))
        cert = certify(p_simple, spec, theorem=theorem)
        fi = {c.equation: c for c in cert.conditions}
        assert fi["(95), m=1"].holds and fi["(136), m>=2"].holds, K


def test_design_va_k10_satisfies_the_derived_conditions_and_shows_them():
    d = z.design(EXAMPLES / "design_va_k10.toml")
    eqs = {c.equation: c for c in d.certificate.conditions}
    for eq in ("(37), k=0", "(95), m=1", "(136), m>=2"):
        assert eqs[eq].holds and eqs[eq].origin.startswith("zihdesign: docs/proofs.md")
        assert d.parameters.beta0 > eqs[eq].bound
    assert d.parameters.beta0 > beta0_infimum(d.parameters, d.spectrum, theorem="1")
    assert "(95), m=1" in d.certificate.table()


def test_28_can_imply_the_first_sample_through_its_second_term():
    """(28) covers (37), k=0 iff 2 cT lamN >= gamma1 or 4 gamma1 (gamma1 - rho_h)(K + 1/2) >= cT lamN.

    lambda = (1, 5), d* = 4, T = 1, c = 0.04, gamma1 = 0.99, K = 2: cT lamN = 0.2 < gamma1/2,
    yet (28)'s second term 4 C_h gamma1 (gamma1 - rho_h)/(cT lamN) = 4 * 0.99 * 0.03 / 0.2
    = 0.594 exceeds C_h/(K + 1/2) = 0.4 (C_h = 1).
    """
    spec = Spectrum.exact(5, 1.0, 5.0, 4.0)
    p = ProtocolParameters(T=1.0, K=2, c=0.04, one_minus_gamma1=0.01, beta0=1.0, C_h=1.0)
    eqs = {c.equation: c for c in certify(p, spec, theorem="1").conditions}
    assert eqs["(28)"].bound == pytest.approx(4 * 0.99 * (0.99 - 0.96) / 0.2, rel=1e-12)
    assert eqs["(37), k=0"].bound == pytest.approx(0.4, rel=1e-15)
    assert eqs["(28)"].bound > eqs["(37), k=0"].bound


def test_eso_headroom_does_not_depend_on_28():
    """The corrected induction does not use (28): V-A K = 10 with beta0 = 10 fails (28)
    but keeps a positive slack, and the ideal-limit loop stays unsaturated."""
    spec = Spectrum.exact(5, 1.0, 5.0, 4.0)
    p = ProtocolParameters(T=0.05, K=10, c=2.97049, one_minus_gamma1=0.0767445, beta0=10.0, C_h=45)
    cert = certify(p, spec, theorem="1")
    failed = {c.equation for c in cert.failed}
    assert failed == {"(28)"}
    # slack of docs/proofs.md step 5, written out: min(first, second, later sample)
    x, g1, K, C_h, b0 = p.c * p.T, p.gamma1, 10, 45.0, 10.0
    rho = max(abs(1 - x), abs(1 - 5 * x))
    S = K + 0.5 - (1 + 2 * x * 4) / (2 * g1)
    P = math.sqrt(5) * (5 * x) ** 2 / (2 * g1 * (g1 - rho))
    a1 = math.sqrt(5) * C_h / (g1 * b0)
    r = rho / g1
    slack = min(
        K + 0.5 - C_h / b0,
        S - x * min(8, math.sqrt(5) * 5) * C_h / (g1 * b0),
        S - max(P, r * 5 * x * a1 + (1 - r) * P),
    )
    assert slack > 0
    assert cert.eso_headroom.slack == pytest.approx(slack, rel=1e-12)
    L = z.graph.family("star", 5).laplacian.toarray()
    pts = box_points(5, 45.0, 3000, seed=7)
    assert ideal_limit_max_argument(L, p.c * p.T, p.gamma1, 10, 10.0, pts).max() < 10.5


def test_beta0_infimum_where_the_second_sample_binds():
    """Complete graph K8 (lambda = 8, d* = 7), T = 1, K = 39, c = 0.12, gamma1 = 0.235:
    (95), m=1 is the largest beta0 bound, so beta0_infimum must be it, written out here:
    x min(2 d*, sqrt(N) lamN) C_h / (gamma1 S) with min(14, 8 sqrt(8)) = 14."""
    spec = Spectrum.exact(8, 8.0, 8.0, 7.0)
    p = ProtocolParameters(T=1.0, K=39, c=0.12, one_minus_gamma1=0.765, beta0=1.0, C_h=1.0)
    g1 = 1 - 0.765
    S = 39.5 - (1 + 2 * 0.12 * 7) / (2 * g1)
    b95 = 0.12 * 14 * 1.0 / (g1 * S)
    eqs = {c.equation: c for c in certify(p, spec, theorem="1").conditions}
    assert all(eqs[e].holds for e in ("(23)", "(24)", "(25)"))
    assert b95 > max(eqs[e].bound for e in ("(28)", "(37), k=0", "(136), m>=2"))
    assert beta0_infimum(p, spec, theorem="1") == pytest.approx(b95, rel=1e-13)
    assert b95 == pytest.approx(0.211520, abs=1e-6)


def test_beta0_infimum_takes_the_worst_corner_of_the_enclosures():
    """With lambda2 in [0.99, 1.01] and lambda_N in [4.99, 5.01], the beta0 infimum is the
    largest bound over the four corners; here (28)'s second term, written out per corner:
    4 C_h gamma1 (gamma1 - rho_h)/(x lamN) with rho_h = max(|1 - x l2|, |1 - x lamN|)."""
    spec = Spectrum(5, 1.0, 5.0, 4.0, (0.99, 1.01), (4.99, 5.01), "given")
    p = ProtocolParameters(T=0.05, K=10, c=2.97049, one_minus_gamma1=0.0767445, beta0=1.0, C_h=45)
    x, g1 = p.c * p.T, p.gamma1

    def second_term(l2, ln):
        rho = max(abs(1 - x * l2), abs(1 - x * ln))
        return 4 * 45 * g1 * (g1 - rho) / (x * ln)

    corners = [second_term(a, b) for a in (0.99, 1.01) for b in (4.99, 5.01)]
    assert max(corners) > min(corners) * 1.01  # the corners really differ
    assert beta0_infimum(p, spec, theorem="1") == pytest.approx(max(corners), rel=1e-12)

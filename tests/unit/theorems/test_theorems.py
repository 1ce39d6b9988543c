"""Theorem 1-3 conditions against the paper's own parameter sets (Section V)."""

import math

import pytest

from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters as P
from zihdesign.theorems import certify
from zihdesign.theorems import quantities as q

# The paper's 5-agent graph: lambda2 = 1, lambda_N = 5, d* = 4 (NOTES.md).
PAPER = Spectrum.exact(5, 1.0, 5.0, 4.0)


def cond(cert, equation, contains=""):
    found = [c for c in cert.conditions if c.equation == equation and contains in c.name]
    assert found, (equation, contains, [c.name for c in cert.conditions])
    return found[0]


def test_va_k10_theorem1_certified_and_K1():
    # Section V-A, K = 10: c = 1, gamma1 = 0.96, beta0 = 10, T = 0.05, C_h = 45.
    cert = certify(
        P(T=0.05, K=10, c=1.0, one_minus_gamma1=1 - 0.96, beta0=10, C_h=45, k=(4, 4)),
        PAPER,
        theorem="1",
    )
    assert cert.certified
    # (51): rho_h = max(|1 - 0.05|, |1 - 0.25|) = 0.95
    assert cond(cert, "(24)", "rho_h").bound == pytest.approx(0.95, abs=1e-15)
    # (27): K1 = 1.4/1.92 + sqrt(5)*0.0025*25/(2*0.96*0.01); (25) needs K >= 8
    k1 = 1.4 / 1.92 + math.sqrt(5) * 0.0625 / 0.0192
    assert k1 == pytest.approx(8.00803378, rel=1e-8)
    c25 = cond(cert, "(25)")
    assert c25.bound == 8
    assert c25.margin == pytest.approx(10.5 - k1, rel=1e-12)
    # (28): max{2*0.25*45/(0.96*10.5), 4*45*0.96*0.01/0.25} = 6.912
    assert cond(cert, "(28)").bound == pytest.approx(6.912, rel=1e-12)


def test_va_k1_theorem2_certified():
    # Section V-A, K = 1: eps0 = 0.9, c = 0.5, gamma1 = 0.9975, beta0 = 35 (Theorem 2).
    cert = certify(
        P(T=0.05, K=1, c=0.5, one_minus_gamma1=0.0025, beta0=35, C_h=45, k=(4, 4), eps0=0.9),
        PAPER,
        theorem="2",
    )
    assert cert.certified
    # c_m = 2*0.9/0.05 / (sqrt(5)*25 + 2*0.9*4 + 3*0.1*0.9)
    cm = 36 / (math.sqrt(5) * 25 + 7.2 + 0.27)
    assert cond(cert, "(97)", "c_m").bound == pytest.approx(cm, rel=1e-12)
    assert cond(cert, "(97)", "lambda2 + lambda_N").bound == pytest.approx(2 / 0.3, rel=1e-15)
    assert cond(cert, "(98)", "> 0").value == pytest.approx(0.9, rel=1e-12)


def test_vb_k1600_not_certified_because_C_h_is_not_a_bound():
    # Section V-B, K = 1600: c = 0.2, gamma1 = 0.9, beta0 = 100, C_h = 150, eps0 = 0.5.
    # The given initial states have max |h_i(0)| = |-0.25*26.76 + 197.66| = 190.97 > 150.
    true = abs(-0.25 * 26.76 + 197.66)
    p = P(T=1.0, K=1600, c=0.2, one_minus_gamma1=0.1, beta0=100, C_h=150, k=(-0.25, 0), eps0=0.5)
    cert = certify(p, PAPER, theorem="3", C_h_true=true, C_h_source="the initial states")
    assert not cert.certified
    bad = cert.failed
    assert [c.equation for c in bad] == ["Sec. III-B"]
    assert "190.97" in bad[0].note and "not a bound" in bad[0].note
    # (134) with C_h = 150: 2*150*(0.9-0.8)*(0.2*5+1.8)/(0.2*5) = 84 < 100
    assert cond(cert, "(134)").bound == pytest.approx(84.0, rel=1e-12)
    # with the true bound, beta0 = 100 would not satisfy (134) either
    assert q.beta0_bound_thm3(q.FLOAT, 0.2, 0.1, 1600, true, 1.0, 5.0) > 100


def test_vb_k1_beta0_60_not_certified():
    # Section V-B, K = 1: gamma1 = 0.9925, beta0 = 60 (c = 0.015 with eps0 = 0.5 in (98)).
    p = P(T=1.0, K=1, c=0.015, one_minus_gamma1=0.0075, beta0=60, C_h=150, k=(-0.25, 0))
    cert = certify(p, PAPER, theorem="3")
    assert not cert.certified
    c134 = cond(cert, "(134)")
    assert not c134.holds
    assert c134.bound == pytest.approx(150 / 1.5, rel=1e-12)  # C_h/(K + 1/2) dominates
    assert cond(cert, "(98)", "> 0").value == pytest.approx(0.5, rel=1e-12)


def test_strict_inequality_at_float_equality_is_decided_in_high_precision():
    # c = 2/(T lambda_N) exactly: (23) is strict, so this must fail.
    p = P(T=1.0, K=50, c=0.4, one_minus_gamma1=0.01, beta0=1e6, C_h=1.0)
    c23 = cond(certify(p, PAPER, theorem="1"), "(23)", "lambda_N")
    assert not c23.holds
    assert c23.decided_by.startswith("mpmath")


def test_borderline_beta0_is_rechecked():
    # beta0 one ulp above the float bound of (28) is re-decided exactly.
    x, d = 0.05, 0.04
    bound = q.beta0_bound_thm1(q.FLOAT, x, d, 10, 45.0, 1.0, 5.0)
    exact = q.beta0_bound_thm1(q.mp_backend(60), x, d, 10, 45.0, 1.0, 5.0)
    for beta0 in (math.nextafter(bound, 0), bound, math.nextafter(bound, math.inf)):
        c = cond(
            certify(
                P(T=0.05, K=10, c=1.0, one_minus_gamma1=d, beta0=beta0, C_h=45), PAPER, theorem="1"
            ),
            "(28)",
        )
        assert c.decided_by.startswith("mpmath")
        assert c.holds == (beta0 > exact)


def test_eigenvalue_enclosure_is_respected():
    # A spectrum whose lambda_N could be as large as 5.1 must not certify c just below 2/5.
    s = Spectrum(5, 1.0, 5.0, 4.0, (1.0, 1.0), (4.9, 5.1), "given")
    p = P(T=1.0, K=10**6, c=0.399, one_minus_gamma1=0.001, beta0=1e9, C_h=1.0)
    assert not cond(certify(p, s, theorem="1"), "(23)", "lambda_N").holds
    assert cond(certify(p, PAPER, theorem="1"), "(23)", "lambda_N").holds


def test_inconsistent_eps0_is_reported():
    p = P(T=0.05, K=1, c=0.5, one_minus_gamma1=0.0025, beta0=35, C_h=45, eps0=0.8)
    c = cond(certify(p, PAPER, theorem="2"), "(98)", "given eps0")
    assert not c.holds and "imply eps0 = 0.9" in c.note


def test_unknown_theorem():
    with pytest.raises(ValueError, match="valid: 1, 2, 3"):
        certify(P(T=1, K=1, c=0.1, one_minus_gamma1=0.1, beta0=1, C_h=1), PAPER, theorem="4")


def test_round_trip():
    from zihdesign.theorems import Certificate

    p = P(T=0.05, K=10, c=1.0, one_minus_gamma1=0.04, beta0=10, C_h=45, k=(4, 4))
    cert = certify(p, PAPER, theorem="1")
    back = Certificate.from_dict(
        cert.to_dict(), parameters=P.from_dict(p.to_dict()), spectrum=PAPER
    )
    assert back.to_dict() == cert.to_dict()
    assert P.from_dict(p.to_dict()) == p


def test_first_quantized_sample_condition_for_nonlinear_theorems():
    """(37) at k = 0 quantizes h-bar(T)/beta0 ~ h(0)/beta0: beta0 > C_h/(K + 1/2) is needed.

    (28) alone allows beta0 = 17.255 for K = 1 on the V-A graph (cT lambda_N < gamma1/2), which
    would saturate the 2-bit quantizer at the first transmission; zihdesign adds the
    condition (docs/paper-notes.md). The paper's own V-A choices satisfy it.
    """
    p = P(T=0.05, K=1, c=0.319438, one_minus_gamma1=0.00825, beta0=20.0, C_h=45)
    cert = certify(p, PAPER, theorem="1")
    c37 = cond(cert, "(37), k=0")
    assert c37.bound == pytest.approx(45 / 1.5, rel=1e-15) and not c37.holds
    assert cond(cert, "(28)").holds  # (28) alone would have let it through
    assert not cert.certified
    paper_k1 = P(T=0.05, K=1, c=0.5, one_minus_gamma1=0.0025, beta0=35, C_h=45, eps0=0.9)
    assert cond(certify(paper_k1, PAPER, theorem="2"), "(37), k=0").holds

"""The certificate against the exact oracle: every condition of Theorems 1-3, strictness
included, on rational spectra and parameters that are exact binary fractions (so the
float certificate sees exactly the oracle's numbers), with many points exactly on a bound.
"""

from __future__ import annotations

import math
from fractions import Fraction

import _exact
import pytest
import sympy
from _exact import (
    INF,
    K1,
    N_B95,
    QS,
    beta0_terms,
    conditions,
    eso_headroom,
    rho_h,
    sides,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from zihdesign.graph import Spectrum
from zihdesign.parameters import ProtocolParameters
from zihdesign.theorems import beta0_infimum, certify

# Perfect squares keep sqrt(N) rational; the others exercise the exact Q(sqrt(N)) sign test.
NS = (4, 9, 16, 25, 36, 49, 64, 100, 5, 7, 10, 50)
# Conditions that are not exact inequalities: the consistency of a *given* eps0 with (98)
# is a 1e-9 relative tolerance test, and "Sec. III-B" compares with a measured C_h.
_NOT_EXACT = {("(98)", "gamma1 = 1 - (1 - eps0) c T lambda2 (given eps0)")}


def _f(v: Fraction) -> float:
    f = float(v)
    assert Fraction(f) == v, f"{v} is not exact in binary; the comparison would be unfair"
    return f


def run_both(theorem, *, T, K, c, delta, beta0, C_h, n, lam2, lamN, dstar, lam2_b=None,
             lamN_b=None):
    """Certificate and oracle on the same numbers; returns both condition maps."""
    lam2_b = lam2_b or (lam2, lam2)
    lamN_b = lamN_b or (lamN, lamN)
    spec = Spectrum(n, _f(lam2), _f(lamN), _f(dstar), tuple(map(_f, lam2_b)),
                    tuple(map(_f, lamN_b)), "given")
    params = ProtocolParameters(T=_f(T), K=K, c=_f(c), one_minus_gamma1=_f(delta),
                                beta0=_f(beta0), C_h=_f(C_h))
    # the float certificate must see x = cT exactly
    assert Fraction(params.c * params.T) == Fraction(c) * Fraction(T)
    cert = certify(params, spec, theorem=theorem)
    got = {(cd.equation, cd.name): cd.holds for cd in cert.conditions
           if (cd.equation, cd.name) not in _NOT_EXACT}
    want = conditions(theorem, T=T, K=K, c=c, delta=delta, beta0=beta0, C_h=C_h, n=n,
                      lam2_bounds=lam2_b, lamN_bounds=lamN_b, dstar=dstar)
    return got, want, cert


def assert_agree(theorem, **kw):
    got, want, cert = run_both(theorem, **kw)
    assert set(got) == set(want), (sorted(set(got) ^ set(want)), kw)
    bad = {k: (got[k], want[k]) for k in want if got[k] != want[k]}
    assert not bad, f"certificate vs oracle (cert, exact): {bad}\n{cert.table()}\n{kw}"
    return want


# ------------------------------------------------------------------ the oracle itself
def test_qs_sign_agrees_with_sympy():
    # The Q(sqrt N) sign test against sympy's exact algebraic comparison.
    import random

    rnd = random.Random(8)
    for _ in range(300):
        n = rnd.choice((2, 3, 5, 7, 10, 50))
        a = Fraction(rnd.randint(-10**6, 10**6), rnd.randint(1, 10**4))
        b = Fraction(rnd.randint(-10**6, 10**6), rnd.randint(1, 10**4))
        v = QS(a, b, n)
        e = sympy.Rational(a.numerator, a.denominator) + sympy.Rational(
            b.numerator, b.denominator) * sympy.sqrt(n)
        assert v.sign() == sympy.sign(e)
        assert v.floor() == sympy.floor(e)


def test_oracle_hand_values_on_K4():
    # Complete graph K4: lambda2 = lambda_N = 4, d* = 3, N = 4 (sqrt N = 2).
    # x = cT = 1/8: x lambda = 1/2, so rho_h = 1/2.
    x = Fraction(1, 8)
    assert rho_h(x, 4, 4) == Fraction(1, 2)
    # gamma1 = 3/4: K1 = (1 + 6/8)/(3/2) + 2 (1/64) 16 / (2 (3/4)(1/4)) = 7/6 + 4/3 = 5/2
    assert K1(x, Fraction(1, 4), 4, 4, 4, 3) == Fraction(5, 2)
    assert K1(x, Fraction(1, 2), 4, 4, 4, 3) is INF  # gamma1 = rho_h


# --------------------------------------------------------- points exactly on a bound
# K4 with T = 1/2: 2/(T lambda_N) = 1, 2/(T(lambda2 + lambda_N)) = 1/2, both exact.
K4 = dict(n=4, lam2=Fraction(4), lamN=Fraction(4), dstar=Fraction(3))
H = Fraction(1, 2)
TIES = [
    # (theorem, parameters, the condition that sits exactly on its bound)
    ("1", dict(T=H, K=3, c=Fraction(1), delta=Fraction(1, 4), beta0=10, C_h=1), ("(23)", "c < 2/(T lambda_N)")),
    ("1", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(0), beta0=10, C_h=1), ("(24)", "gamma1 < 1")),
    # x = 1/8, rho_h = 1/2 = gamma1
    ("1", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(1, 2), beta0=10, C_h=1), ("(24)", "gamma1 > rho_h (51)")),
    # K1 = 5/2 = K + 1/2 with K = 2 (hand value above); K = 3 holds
    ("1", dict(T=H, K=2, c=Fraction(1, 4), delta=Fraction(1, 4), beta0=10, C_h=1), ("(25)", "K >= floor(K1 - 1/2) + 1, K1 of (27)")),
    ("1", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(1, 4), beta0=10, C_h=1), None),
    # (37), k=0: C_h/(K + 1/2) = (7/2)/(7/2) = 1 with K = 3
    ("1", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(1, 4), beta0=1, C_h=Fraction(7, 2)), ("(37), k=0", "")),
    # (28) second term: 4 C_h gamma1 (gamma1 - rho_h)/(x lamN) = 4 (3/4)(1/4)/(1/2) C_h = 3/2 C_h;
    # first term 2 (1/2) C_h/((3/4)(7/2)) = 8/21 C_h. C_h = 2 -> bound 3 exactly.
    ("1", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(1, 4), beta0=3, C_h=2), ("(28)", "")),
    # (28) first term binding: x = 1/2 (c = 1, on (23) too? no: c < 1 needed) -> use c = 3/4,
    # x = 3/8, x lam = 3/2, rho_h = 1/2; gamma1 = 3/4: first 2(3/2)C_h/((3/4)(K+1/2)),
    # K = 1: = 3 C_h/(9/8) = 8/3 C_h; second 4(3/4)(1/4)C_h/(3/2) = C_h/2. C_h = 3 -> 8.
    ("1", dict(T=H, K=1, c=Fraction(3, 4), delta=Fraction(1, 4), beta0=8, C_h=3), ("(28)", "")),
    # Theorem 2: c = 1/2 = 2/(T(lambda2 + lambda_N))
    ("2", dict(T=H, K=3, c=Fraction(1, 2), delta=Fraction(1, 8), beta0=10, C_h=1), ("(97)", "c < 2/(T(lambda2 + lambda_N))")),
    # eps0 = 1 - delta/(x lambda2) = 0: x = 1/8, x lambda2 = 1/2 = delta
    ("2", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(1, 2), beta0=10, C_h=1), ("(98)", "eps0 = 1 - (1-gamma1)/(c T lambda2) > 0")),
    # eps0 = 1 exactly: delta = 0
    ("2", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(0), beta0=10, C_h=1), ("(98)", "eps0 = 1 - (1-gamma1)/(c T lambda2) < 1")),
    # Theorem 3, (134) first term: C_h/(K + 1/2) = 1 with C_h = 7/2, K = 3; second term
    # 2 C_h (1/4)(1/2 + 3/2)/(1/2) = 2 C_h = 7 -> take the second: C_h = 1 gives 2.
    ("3", dict(T=H, K=3, c=Fraction(1, 4), delta=Fraction(1, 4), beta0=2, C_h=1), ("(134)", "")),
]


def _cm_tie():
    """A Theorem 2 point with c = c_m(eps0) exactly, found on a small grid by the oracle's
    own c_m (K4, T = 1/2): c_m = 2 K e lam2/(T [2 lamN^2 + 2 e lam2 d* + (2K+1)(1-e) e lam2^2])."""
    T, l2, ln, d = H, Fraction(4), Fraction(4), Fraction(3)
    for K in range(1, 40):
        for num in range(1, 64):
            e = Fraction(num, 64)
            cm = 2 * K * e * l2 / (T * (2 * ln**2 + 2 * e * l2 * d + (2 * K + 1) * (1 - e) * e * l2**2))
            if cm.denominator & (cm.denominator - 1) == 0 and cm < Fraction(1, 2):
                delta = (1 - e) * cm * T * l2  # (98)
                return ("2", dict(T=T, K=K, c=cm, delta=delta, beta0=100, C_h=1),
                        ("(97)", "c < c_m(eps0)"))
    raise AssertionError("no dyadic c_m on the grid")  # pragma: no cover


@pytest.mark.parametrize("theorem,kw,tie", [*TIES, _cm_tie()])
def test_exactly_on_a_bound(theorem, kw, tie):
    kw = {k: Fraction(v) if not isinstance(v, int) or k != "K" else v for k, v in kw.items()}
    want = assert_agree(theorem, **kw, **K4)
    assert_sides(theorem, {**kw, **K4})  # e.g. c = 1: rho_h = 1, 1 - rho_h = 0 is no scale
    if tie is not None:
        hits = [k for k in want if k[0] == tie[0] and tie[1] in k[1]]
        assert len(hits) == 1, hits
        assert want[hits[0]] is False  # strict: equality fails


def test_cm_tie_is_a_tie():
    _, kw, _ = _cm_tie()
    # eps0 recovered from (98) and c_m recomputed: c is exactly on the bound
    e = 1 - kw["delta"] / (kw["c"] * kw["T"] * 4)
    K = kw["K"]
    assert 0 < e < 1
    cm = 2 * K * e * 4 / (kw["T"] * (32 + 24 * e + (2 * K + 1) * (1 - e) * e * 16))
    assert cm == kw["c"]


# ------------------------------------------------------------------ hypothesis
def dyadic(lo: Fraction, hi: Fraction, bits: int):
    a, b = math.ceil(lo * 2**bits), math.floor(hi * 2**bits)
    return st.integers(a, b).map(lambda k: Fraction(k, 2**bits))


@st.composite
def problems(draw, theorem: str, tie: bool = False):
    n = draw(st.sampled_from(NS))
    lam2 = draw(dyadic(Fraction(1, 16), Fraction(8), 5))
    # lamN = lam2 (complete graphs) is a case of its own: rho_h's two branches coincide
    lamN = lam2 + draw(st.just(Fraction(0)) | dyadic(Fraction(0), Fraction(8), 5))
    dstar = lamN / 2 + draw(dyadic(Fraction(0), Fraction(1), 3)) * lamN / 2
    if draw(st.integers(0, 7)) == 0:
        # d* > lambda_N no graph has (lambda_N >= N d*/(N-1)), but it is the only way to
        # reach the sqrt(N) lambda_N branch of min(2d*, sqrt(N) lambda_N) in (95)
        dstar = lamN * draw(dyadic(Fraction(1), Fraction(4), 3))
    T = draw(st.sampled_from([Fraction(1, 2**k) for k in range(0, 6)]) | dyadic(
        Fraction(1, 32), Fraction(2), 5))
    K = draw(st.integers(1, 60))
    if theorem != "1" and draw(st.booleans()):
        # Theorem 2/3 interior: eps0 in (0, 1), c around c_m(eps0) (exactly on it when c_m
        # is a binary fraction), gamma1 from (98) -- which is exact in binary.
        eps0 = draw(dyadic(Fraction(1, 64), Fraction(63, 64), 6))
        den = (QS.sqrt(n) * lamN**2 + 2 * eps0 * lam2 * dstar
               + (2 * K + 1) * (1 - eps0) * eps0 * lam2**2)
        cm = 2 * K * eps0 * lam2 / (T * den)
        if cm.b == 0 and cm.a.denominator & (cm.a.denominator - 1) == 0 and draw(st.booleans()):
            c = cm.a
        else:
            c = Fraction(round(float(cm) * draw(dyadic(Fraction(1, 2), Fraction(3, 2), 6))
                               * 2**24), 2**24) or Fraction(1, 2**24)
        x = c * T
        delta = (1 - eps0) * x * lam2
    else:
        # x lamN in (0, 2.5]: both sides of (23)'s 2 and of (97)'s 2 lamN/(lam2 + lamN)
        cmax = Fraction(5, 2) / (T * lamN)
        c = draw(dyadic(Fraction(1, 1024), cmax, 10).filter(lambda v: v > 0))
        if draw(st.integers(0, 15)) == 0:
            c = -c  # c < 0: (23)/(97) fail, but every other condition is still decided
        x = c * T
        rho = rho_h(x, lam2, lamN).a
        if c > 0 and rho < 1 and draw(st.integers(0, 3)):
            # around gamma1 = rho_h, exactly on it when u = 1
            u = draw(st.just(Fraction(1)) | dyadic(Fraction(1, 64), Fraction(9, 8), 6))
            delta = (1 - rho) * u
        else:
            delta = draw(dyadic(Fraction(1, 256), Fraction(255, 256), 8))
        if delta >= 1:
            delta = Fraction(255, 256)
        k1 = K1(x, delta, n, lam2, lamN, dstar)
        if k1 is not INF and float(k1) < 200 and draw(st.integers(0, 3)):
            K = max(1, (k1 - Fraction(1, 2)).floor() + draw(st.integers(0, 2)))  # around (25)
    terms = beta0_terms(theorem, T=T, K=K, c=c, delta=delta, n=n, lam2=lam2, lamN=lamN,
                        dstar=dstar)
    top = max(terms)
    C_h = draw(dyadic(Fraction(1, 16), Fraction(256), 4))
    if tie and top > 0:
        # C_h makes C_h * top a binary fraction: beta0 exactly on the binding beta0 bound
        odd = top.denominator
        while odd % 2 == 0:
            odd //= 2
        C_h = Fraction(odd * draw(st.integers(1, 64)), 2 ** draw(st.integers(0, 6)))
        beta0 = C_h * top
    else:
        beta0 = C_h * top * draw(dyadic(Fraction(1, 2), Fraction(2), 6))
        beta0 = Fraction(round(beta0 * 2**20), 2**20) or Fraction(1, 2**20)
    return dict(T=T, K=K, c=c, delta=delta, beta0=beta0, C_h=C_h, n=n, lam2=lam2,
                lamN=lamN, dstar=dstar)


def _exact_floats(kw) -> bool:
    return all(Fraction(float(v)) == v for k, v in kw.items() if isinstance(v, Fraction))


@pytest.mark.parametrize("theorem", ["1", "2", "3"])
@settings(max_examples=150, deadline=None, derandomize=True)
@given(data=st.data())
def test_certificate_agrees_with_oracle(theorem, data):
    kw = data.draw(problems(theorem))
    if _exact_floats(kw):
        assert_agree(theorem, **kw)


@pytest.mark.parametrize("theorem", ["1", "2", "3"])
@settings(max_examples=100, deadline=None, derandomize=True)
@given(data=st.data())
def test_values_bounds_and_relative_margins_agree_with_oracle(theorem, data):
    # the reported sides and relative margins (what [design] margin is measured on), and
    # beta0_infimum, against the oracle's exact values rounded once
    kw = data.draw(problems(theorem))
    if _exact_floats(kw):
        assert_sides(theorem, kw)


def assert_sides(theorem, kw):
    _, _, cert = run_both(theorem, **kw)
    want = sides(theorem, **kw)
    for cd in cert.conditions:
        key = (cd.equation, cd.name)
        if key not in want:
            continue
        for got, exp in zip((cd.value, cd.bound, cd.rel_margin), want[key], strict=True):
            if math.isinf(exp):
                assert got == exp, (key, got, exp)
            else:
                assert got == pytest.approx(exp, rel=1e-9, abs=1e-12), (key, cd, want[key])
    assert set(want) <= {(cd.equation, cd.name) for cd in cert.conditions}
    p = cert.parameters
    got = beta0_infimum(p, cert.spectrum, theorem=theorem)
    exp = _exact.beta0_infimum(theorem, **kw)
    assert got == exp if math.isinf(exp) else got == pytest.approx(exp, rel=1e-9)


@pytest.mark.parametrize("theorem", ["1", "2"])
@settings(max_examples=100, deadline=None, derandomize=True)
@given(data=st.data())
def test_eso_headroom_agrees_with_oracle(theorem, data):
    # docs/proofs.md step 5: slack and gain are floats in the certificate, so compare values
    kw = data.draw(problems(theorem))
    if not _exact_floats(kw):
        return
    _, _, cert = run_both(theorem, **kw)
    head = cert.eso_headroom
    slack, gain = eso_headroom(**kw)
    if slack is None:
        assert head.slack == -math.inf and head.gain == math.inf
        return
    for got, want in ((head.slack, slack), (head.gain, gain)):
        assert got == pytest.approx(float(want), rel=1e-9, abs=1e-9 * float(gain))
    assert head.tolerance == pytest.approx(head.slack / head.gain, rel=1e-12)


@pytest.mark.parametrize("theorem", ["1", "2", "3"])
@settings(max_examples=100, deadline=None, derandomize=True)
@given(data=st.data())
def test_certificate_agrees_with_oracle_on_beta0_bound(theorem, data):
    kw = data.draw(problems(theorem, tie=True))
    if _exact_floats(kw):
        want = assert_agree(theorem, **kw)
        eq = "(134)" if theorem == "3" else ("(28)", "(37), k=0", "(95), m=1", "(136), m>=2")
        assert not all(v for k, v in want.items() if k[0] in eq)  # on the bound: fails


@pytest.mark.parametrize("theorem", ["1", "2", "3"])
@settings(max_examples=60, deadline=None, derandomize=True)
@given(data=st.data())
def test_certificate_agrees_with_oracle_with_enclosures(theorem, data):
    # Enclosures of lambda2 and lambda_N: every condition must hold at every corner.
    kw = data.draw(problems(theorem))
    # enclosures on both sides of each estimate; for lam2 = lamN they overlap, so some
    # corners have lambda2 > lambda_N (unrealizable, but the certificate must stay sound)
    w = [data.draw(dyadic(Fraction(0), Fraction(1, 8), 8)) for _ in range(4)]
    kw["lam2_b"] = (kw["lam2"] * (1 - w[0]), kw["lam2"] * (1 + w[1]))
    kw["lamN_b"] = (kw["lamN"] * (1 - w[2]), kw["lamN"] * (1 + w[3]))
    if _exact_floats(kw) and all(
        Fraction(float(v)) == v for v in (*kw["lam2_b"], *kw["lamN_b"])
    ):
        assert_agree(theorem, **kw)


def test_enclosure_corner_decides():
    # c = 1/2, T = 1: 2/(T lambda_N) is 8/7 at the estimate 7/4 but 1 at the upper end 2 of
    # the enclosure; (23) must use the worst corner, and c = 1 sits exactly on it.
    kw = dict(T=Fraction(1), K=3, c=Fraction(1), delta=Fraction(1, 4), beta0=Fraction(10),
              C_h=Fraction(1), n=4, lam2=Fraction(1), lamN=Fraction(7, 4), dstar=Fraction(1),
              lam2_b=(Fraction(1), Fraction(1)), lamN_b=(Fraction(7, 4), Fraction(2)))
    want = assert_agree("1", **kw)
    assert want[("(23)", "c < 2/(T lambda_N)")] is False
    kw["lamN_b"] = (Fraction(7, 4), Fraction(7, 4))
    assert assert_agree("1", **kw)[("(23)", "c < 2/(T lambda_N)")] is True


# certify() used to divide by cT in (28)/(134) and by gamma1 in (28): c = 0 or gamma1 = 0
# raised ZeroDivisionError instead of failing (23)/(24); now the beta0 bounds are +inf there.
@pytest.mark.parametrize("c,delta", [(Fraction(0), Fraction(1, 4)), (Fraction(1, 4), Fraction(1))])
def test_degenerate_c_or_gamma1_fail_instead_of_crashing(c, delta):
    want = assert_agree("1", T=H, K=3, c=c, delta=delta, beta0=Fraction(10), C_h=Fraction(1), **K4)
    assert not all(want.values())


# Found by the beta0-tie property before certify() treated strict ties within 1e-45 (at 60
# digits) as on the bound: mpmath's rounding of non-binary intermediates had decided it.
def test_tie_with_inexact_intermediates_fails_strictly():
    # found by test_certificate_agrees_with_oracle_on_beta0_bound. N = 4 (sqrt N = 2),
    # x = 147/1024, gamma1 = 85/256, d* = 135/256, lamN = 15/16, K = 2, C_h = 66683:
    kw = dict(T=Fraction(1), K=2, c=Fraction(147, 1024), delta=Fraction(171, 256),
              beta0=Fraction(39690), C_h=Fraction(66683), n=4, lam2=Fraction(1, 16),
              lamN=Fraction(15, 16), dstar=Fraction(135, 256))
    x, g1, d = kw["c"], 1 - kw["delta"], kw["dstar"]
    S = Fraction(5, 2) - (1 + 2 * x * d) / (2 * g1)
    bound = x * min(2 * d, 2 * kw["lamN"]) * kw["C_h"] / (g1 * S)
    assert bound == 39690  # beta0 sits exactly on the (95) bound
    want = assert_agree("1", **kw)
    assert want[("(95), m=1", N_B95)] is False


def test_eso_headroom_second_sample_binds_on_K4():
    # K4, T = 1/2, c = 1/2: x lambda = 1, rho_h = 0 (r = 0); gamma1 = 3/4, K = 3, C_h = 1,
    # beta0 = 1/2. S = 7/2 - (5/2)/(3/2) = 11/6; first = 7/2 - 2 = 3/2;
    # second = S - (1/4) min(6, 8) / ((3/4)(1/2)) = 11/6 - 4 = -13/6;
    # P = 2 (1/16) 16 / (2 (3/4)(3/4)) = 16/9, later = S - P = 1/18;
    # gain = 3 + 2 (1/4) 3 + 2 (1/4) 4 (1 + 1)/(3/4) = 59/6
    kw = dict(T=H, K=3, c=H, delta=Fraction(1, 4), beta0=H, C_h=Fraction(1), **K4)
    slack, gain = eso_headroom(**kw)
    assert (slack, gain) == (Fraction(-13, 6), Fraction(59, 6))
    _, _, cert = run_both("1", **kw)
    assert cert.eso_headroom.slack == pytest.approx(-13 / 6, rel=1e-14)
    assert cert.eso_headroom.gain == pytest.approx(59 / 6, rel=1e-14)


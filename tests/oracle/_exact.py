"""An exact oracle for the conditions of Theorems 1-3 (Ran, Feng, Li, Xie, arXiv 2207.08332).

A second implementation, for the tests only, written from the paper and not from
``zihdesign.theorems`` (nothing is imported from there): every quantity is an exact
element of the field Q(sqrt(N)), so every comparison -- including points exactly on a
bound -- is decided without rounding. sqrt(N) is the only irrational number any
condition involves (it enters K1 of (27), c_m of Theorem 2 and the zihdesign
conditions (95)/(136)); every other input is a rational (a float converts exactly).

Notation: x = cT, delta = 1 - gamma1, lam2 = lambda_2, lamN = lambda_N, d* the largest
weighted degree, N the number of agents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

__all__ = ["INF", "QS", "conditions", "frac", "rho_h"]


def frac(v) -> Fraction:
    """A float, int or Fraction as an exact Fraction (floats are binary fractions)."""
    return v if isinstance(v, Fraction) else Fraction(v)


class _Inf:
    """+infinity for bounds that the paper leaves undefined (then every `<` bound fails)."""

    def __repr__(self) -> str:
        return "INF"


INF = _Inf()


@dataclass(frozen=True)
class QS:
    """a + b sqrt(n) with rational a, b: exact arithmetic and exact comparisons."""

    a: Fraction
    b: Fraction
    n: int

    @staticmethod
    def of(v, n: int) -> QS:
        if isinstance(v, QS):
            return v
        return QS(frac(v), Fraction(0), n)

    @staticmethod
    def sqrt(n: int) -> QS:
        r = math.isqrt(n)
        if r * r == n:  # keep perfect squares rational, so products stay in Q
            return QS(Fraction(r), Fraction(0), n)
        return QS(Fraction(0), Fraction(1), n)

    def _o(self, other) -> QS:
        o = QS.of(other, self.n)
        assert o.n == self.n
        return o

    def __add__(self, other):
        o = self._o(other)
        return QS(self.a + o.a, self.b + o.b, self.n)

    __radd__ = __add__

    def __neg__(self):
        return QS(-self.a, -self.b, self.n)

    def __sub__(self, other):
        return self + (-self._o(other))

    def __rsub__(self, other):
        return self._o(other) - self

    def __mul__(self, other):
        o = self._o(other)
        return QS(self.a * o.a + self.b * o.b * self.n, self.a * o.b + self.b * o.a, self.n)

    __rmul__ = __mul__

    def __truediv__(self, other):
        o = self._o(other)
        # 1/(a + b s) = (a - b s)/(a^2 - b^2 n); a^2 - b^2 n != 0 unless a = b = 0
        # (sqrt(n) is irrational whenever b can be nonzero).
        den = o.a * o.a - o.b * o.b * self.n
        if den == 0:
            raise ZeroDivisionError("division by zero in Q(sqrt(n))")
        return self * QS(o.a / den, -o.b / den, self.n)

    def __rtruediv__(self, other):
        return self._o(other) / self

    def sign(self) -> int:
        """The exact sign of a + b sqrt(n)."""
        sa = (self.a > 0) - (self.a < 0)
        sb = (self.b > 0) - (self.b < 0)
        if sb == 0 or sa == sb:
            return sa if sa else sb
        if sa == 0:
            return sb
        # opposite signs: compare a^2 with b^2 n
        d = self.a * self.a - self.b * self.b * self.n
        return sa if d > 0 else -sa  # d == 0 impossible (irrational sqrt)

    def __lt__(self, other):
        return (self - other).sign() < 0

    def __le__(self, other):
        return (self - other).sign() <= 0

    def __gt__(self, other):
        return (self - other).sign() > 0

    def __ge__(self, other):
        return (self - other).sign() >= 0

    def __eq__(self, other):
        if isinstance(other, (QS, int, Fraction)):
            return (self - other).sign() == 0
        return NotImplemented

    def __hash__(self):
        return hash((self.a, self.b, self.n))

    def __abs__(self):
        return -self if self.sign() < 0 else self

    def __float__(self):
        return float(self.a) + float(self.b) * math.sqrt(self.n)

    def floor(self) -> int:
        """floor(a + b sqrt(n)), exactly (a float guess corrected by exact comparisons)."""
        f = math.floor(float(self))
        while QS.of(f, self.n) > self:
            f -= 1
        while QS.of(f + 1, self.n) <= self:
            f += 1
        return f


def _max(*v: QS) -> QS:
    m = v[0]
    for w in v[1:]:
        if w > m:
            m = w
    return m


def _min(*v: QS) -> QS:
    m = v[0]
    for w in v[1:]:
        if w < m:
            m = w
    return m


def rho_h(x, lam2, lamN, n: int = 1) -> QS:
    """(51), Lemma 2: rho_h = max_{i >= 2} |1 - cT lambda_i|, attained at lambda_2 or lambda_N
    because |1 - x lambda| is convex in lambda."""
    one = QS.of(1, n)
    return _max(abs(one - QS.of(x, n) * lam2), abs(one - QS.of(x, n) * lamN))


def _gt(v, b) -> bool:
    return False if b is INF else v > b


def _lt(v, b) -> bool:
    return True if b is INF else v < b


# Names as the certificate prints them; the tests match conditions by (equation, name).
N_GAMMA_LT_1 = "gamma1 < 1"
N_C_POS = "c > 0"
N_C_23 = "c < 2/(T lambda_N)"
N_RHO = "gamma1 > rho_h (51)"
N_K25 = "K >= floor(K1 - 1/2) + 1, K1 of (27)"
N_B28 = "beta0 > max{2cT lamN C_h/(gamma1(K+1/2)), 4 C_h gamma1(gamma1-rho_h)/(cT lamN)}"
N_B37 = "beta0 > C_h/(K+1/2) (first quantized sample, v_1)"
N_B95 = "beta0 > cT min(2d*, sqrt(N) lamN) C_h/(gamma1 S) (second sample, v_2)"
N_B136 = "beta0 > r sqrt(N) cT lamN C_h/(gamma1 (S - (1-r) P)) (samples v_3, v_4, ...)"
N_C_97 = "c < 2/(T(lambda2 + lambda_N))"
N_EPS_POS = "eps0 = 1 - (1-gamma1)/(c T lambda2) > 0"
N_EPS_LT1 = "eps0 = 1 - (1-gamma1)/(c T lambda2) < 1"
N_CM = "c < c_m(eps0)"
N_B134 = "beta0 > max{C_h/(K+1/2), 2 C_h(gamma1-rho_h)(cT lamN+2 gamma1)/(cT lamN)}"


def K1(x, delta, n, lam2, lamN, dstar) -> QS | _Inf:
    """(27): K1 = (1 + 2 x d*)/(2 gamma1) + sqrt(N) x^2 lamN^2/(2 gamma1 (gamma1 - rho_h));
    undefined (INF) unless gamma1 > rho_h."""
    g1 = QS.of(1 - frac(delta), n)
    rho = rho_h(x, lam2, lamN, n)
    if not g1 > rho:
        return INF
    x = frac(x)
    return (1 + 2 * x * frac(dstar)) / (2 * g1) + QS.sqrt(n) * x * x * frac(lamN) ** 2 / (
        2 * g1 * (g1 - rho)
    )


def _corner(theorem, T, K, c, delta, beta0, C_h, n, lam2, lamN, dstar, extra):
    """{(equation, name): holds} at one eigenvalue pair; ``extra`` adds zihdesign's own
    first-interval conditions (a dict of callables, see tests)."""
    T, c, delta, beta0, C_h = map(frac, (T, c, delta, beta0, C_h))
    lam2, lamN, dstar = map(frac, (lam2, lamN, dstar))
    x = c * T
    g1 = 1 - delta
    S = QS.sqrt(n)
    rho = rho_h(x, lam2, lamN, n)
    Kh = Fraction(2 * K + 1, 2)  # K + 1/2
    out = {}
    if theorem == "1":
        out[("(24)", N_GAMMA_LT_1)] = g1 < 1
        out[("(23)", N_C_POS)] = c > 0
        out[("(23)", N_C_23)] = c < 2 / (T * lamN)
        out[("(24)", N_RHO)] = QS.of(g1, n) > rho
        k1 = K1(x, delta, n, lam2, lamN, dstar)
        if k1 is INF:
            out[("(25)", N_K25)] = False
        else:
            ok = K >= (k1 - Fraction(1, 2)).floor() + 1
            assert ok == (k1 < Kh), "(25) and K1 < K + 1/2 must agree for integer K"
            out[("(25)", N_K25)] = ok
    else:
        out[("(98)", N_GAMMA_LT_1)] = g1 < 1
        out[("(97)", N_C_POS)] = c > 0
        out[("(97)", N_C_97)] = c < 2 / (T * (lam2 + lamN))
        if c > 0:
            # (98): gamma1 = 1 - (1 - eps0) x lam2  <=>  eps0 = 1 - delta/(x lam2)
            eps0 = 1 - delta / (x * lam2)
            out[("(98)", N_EPS_POS)] = eps0 > 0
            out[("(98)", N_EPS_LT1)] = eps0 < 1
            den = S * lamN**2 + 2 * eps0 * lam2 * dstar + (2 * K + 1) * (1 - eps0) * eps0 * lam2**2
            cm = 2 * K * eps0 * lam2 / (T * den)
            out[("(97)", N_CM)] = QS.of(c, n) < cm
    # a bound that divides by c T = 0 or gamma1 = 0 is undefined: no beta0 satisfies it
    if theorem in ("1", "2"):
        if x == 0 or g1 == 0:
            out[("(28)", N_B28)] = False
        else:
            b28 = _max(
                QS.of(2 * x * lamN * C_h / (g1 * Kh), n),
                4 * C_h * g1 * (g1 - rho) / (x * lamN),
            )
            out[("(28)", N_B28)] = QS.of(beta0, n) > b28
        out[("(37), k=0", N_B37)] = beta0 > C_h / Kh
    elif x == 0:
        out[("(134)", N_B134)] = False
    else:
        b134 = _max(
            QS.of(C_h / Kh, n),
            2 * C_h * (g1 - rho) * (x * lamN + 2 * g1) / (x * lamN),
        )
        out[("(134)", N_B134)] = QS.of(beta0, n) > b134
    for key, fn in (extra or {}).items():
        if theorem in fn.theorems:
            out[key] = fn(T=T, K=K, x=x, g1=g1, beta0=beta0, C_h=C_h, n=n, lam2=lam2,
                          lamN=lamN, dstar=dstar, rho=rho)
    return out


def conditions(
    theorem: str,
    *,
    T,
    K: int,
    c,
    delta,
    beta0,
    C_h,
    n: int,
    lam2_bounds,
    lamN_bounds,
    dstar,
    extra=True,
) -> dict[tuple[str, str], bool]:
    """Every condition of ``theorem`` as {(equation, name): holds}, decided exactly.

    With eigenvalue enclosures, a condition holds iff it holds for every pair
    (lambda2, lambda_N) of enclosure endpoints: each condition is monotone in each
    eigenvalue on the region where it can hold, so the corners are the worst cases
    (this is also how the certificate decides). The (98) consistency check of a *given*
    eps0 is a 1e-9 tolerance test by design and is not an exact condition; it is left out.
    """
    if extra is True:
        extra = first_interval_conditions()
    res: dict[tuple[str, str], bool] = {}
    for l2 in sorted(set(map(frac, lam2_bounds))):
        for ln in sorted(set(map(frac, lamN_bounds))):
            for k, v in _corner(
                str(theorem), T, K, c, delta, beta0, C_h, n, l2, ln, dstar, extra
            ).items():
                res[k] = res.get(k, True) and v
    return res


def first_interval_conditions():
    """zihdesign's own first-interval conditions of Theorems 1-2 (issue 8; docs/proofs.md).

    With S = K + 1/2 - (1 + 2 x d*)/(2 gamma1), P = sqrt(N) x^2 lamN^2/(2 gamma1 (gamma1 -
    rho_h)) and r = rho_h/gamma1:
      (95), m=1:   beta0 > x min(2 d*, sqrt(N) lamN) C_h/(gamma1 S)        (+inf if S <= 0)
      (136), m>=2: beta0 > r sqrt(N) x lamN C_h/(gamma1 (S - (1 - r) P))
                   (+inf if gamma1 <= rho_h or S - (1 - r) P <= 0)
    Returned as {(equation, name): callable}.
    """

    def _S(K, x, g1, dstar):
        return Fraction(2 * K + 1, 2) - (1 + 2 * x * dstar) / (2 * g1)

    def m1(*, K, x, g1, beta0, C_h, n, lamN, dstar, **_):
        if g1 == 0:  # S divides by gamma1: undefined, no beta0 satisfies it
            return False
        s = _S(K, x, g1, dstar)
        if s <= 0:
            return False
        bound = x * _min(QS.of(2 * dstar, n), QS.sqrt(n) * lamN) * C_h / (g1 * s)
        return QS.of(beta0, n) > bound

    def m2(*, K, x, g1, beta0, C_h, n, lamN, dstar, rho, **_):
        if not QS.of(g1, n) > rho:
            return False
        s = _S(K, x, g1, dstar)
        P = QS.sqrt(n) * x * x * lamN**2 / (2 * g1 * (g1 - rho))
        r = rho / g1
        den = s - (1 - r) * P
        if not den > 0:
            return False
        return QS.of(beta0, n) > r * QS.sqrt(n) * x * lamN * C_h / (g1 * den)

    m1.theorems = m2.theorems = ("1", "2")
    return {("(95), m=1", N_B95): m1, ("(136), m>=2", N_B136): m2}


def beta0_terms(theorem: str, *, T, K: int, c, delta, n: int, lam2, lamN, dstar
                ) -> list[Fraction]:
    """The terms of the beta0 lower bounds of (28), (37), (95), (136) or (134) for C_h = 1
    (all linear in C_h; the rational ones), used to build points exactly on a beta0 bound."""
    T, c, delta, lam2, lamN = map(frac, (T, c, delta, lam2, lamN))
    x, g1 = c * T, 1 - delta
    rho = rho_h(x, lam2, lamN, n)
    assert rho.b == 0
    rho = rho.a
    Kh = Fraction(2 * K + 1, 2)
    if theorem == "3":
        return [1 / Kh, 2 * (g1 - rho) * (x * lamN + 2 * g1) / (x * lamN)]
    terms = [2 * x * lamN / (g1 * Kh), 4 * g1 * (g1 - rho) / (x * lamN), 1 / Kh]
    r2 = math.isqrt(n)
    if r2 * r2 == n:  # (95) and (136) are rational when sqrt(N) is
        S = Kh - (1 + 2 * x * frac(dstar)) / (2 * g1)
        if S > 0:
            terms.append(x * min(2 * frac(dstar), r2 * lamN) / (g1 * S))
            if g1 > rho:
                P = r2 * x * x * lamN**2 / (2 * g1 * (g1 - rho))
                r = rho / g1
                if S - (1 - r) * P > 0:
                    terms.append(r * r2 * x * lamN / (g1 * (S - (1 - r) * P)))
    return terms


def eso_headroom(*, T, K: int, c, delta, beta0, C_h, n: int, lam2, lamN, dstar):
    """(slack, gain) of docs/proofs.md step 5, exactly; (None, None) when gamma1 <= rho_h.

      gain  = 3 + 2 x d* + sqrt(N) x lamN (1 + x lamN)/(gamma1 - rho_h)
      slack = min{K + 1/2 - C_h/beta0, S - x min(2d*, sqrt(N) lamN) C_h/(gamma1 beta0),
                  S - max(P, r x lamN a_1 + (1 - r) P)},  a_1 = sqrt(N) C_h/(gamma1 beta0)
    """
    T, c, delta, beta0, C_h, lam2, lamN, dstar = map(
        frac, (T, c, delta, beta0, C_h, lam2, lamN, dstar))
    x, g1 = c * T, 1 - delta
    rho = rho_h(x, lam2, lamN, n)
    if not QS.of(g1, n) > rho:
        return None, None
    s_n = QS.sqrt(n)
    Kh = Fraction(2 * K + 1, 2)
    S = Kh - (1 + 2 * x * dstar) / (2 * g1)
    P = s_n * x * x * lamN**2 / (2 * g1 * (g1 - rho))
    r = rho / g1
    a1 = s_n * C_h / (g1 * beta0)
    first = QS.of(Kh - C_h / beta0, n)
    second = S - x * _min(QS.of(2 * dstar, n), s_n * lamN) * C_h / (g1 * beta0)
    later = S - _max(P, r * x * lamN * a1 + (1 - r) * P)
    gain = 3 + 2 * x * dstar + s_n * x * lamN * (1 + x * lamN) / (g1 - rho)
    return _min(first, second, later), gain


def _beta0_bounds(theorem, *, x, g1, K, C_h, n, lamN, dstar, rho):
    """{equation: exact lower bound on beta0 (QS or INF)} at one eigenvalue pair."""
    Kh = Fraction(2 * K + 1, 2)
    # a bound the paper's formula leaves undefined (a division by c T = 0 or gamma1 = 0)
    # admits no beta0: INF
    if theorem == "3":
        if x == 0:
            return {"(134)": INF}
        return {"(134)": _max(QS.of(C_h / Kh, n),
                              2 * C_h * (g1 - rho) * (x * lamN + 2 * g1) / (x * lamN))}
    if g1 == 0:
        return {"(28)": INF, "(37), k=0": QS.of(C_h / Kh, n), "(95), m=1": INF,
                "(136), m>=2": INF}
    s_n = QS.sqrt(n)
    S = Kh - (1 + 2 * x * dstar) / (2 * g1)
    out = {"(28)": INF if x == 0 else _max(QS.of(2 * x * lamN * C_h / (g1 * Kh), n),
                                           4 * C_h * g1 * (g1 - rho) / (x * lamN)),
           "(37), k=0": QS.of(C_h / Kh, n),
           "(95), m=1": INF if S <= 0 else x * _min(QS.of(2 * dstar, n), s_n * lamN) * C_h / (g1 * S)}
    if not QS.of(g1, n) > rho:
        out["(136), m>=2"] = INF
    else:
        P = s_n * x * x * lamN**2 / (2 * g1 * (g1 - rho))
        r = rho / g1
        den = S - (1 - r) * P
        out["(136), m>=2"] = INF if not den > 0 else r * s_n * x * lamN * C_h / (g1 * den)
    return out


def beta0_infimum(theorem, *, T, K, c, delta, C_h, n, lam2, lamN, dstar, **_):
    """The largest of the theorem's beta0 bounds at one eigenvalue pair (float)."""
    T, c, delta, C_h, lam2, lamN, dstar = map(frac, (T, c, delta, C_h, lam2, lamN, dstar))
    x, g1 = c * T, 1 - delta
    b = _beta0_bounds(str(theorem), x=x, g1=g1, K=K, C_h=C_h, n=n, lamN=lamN, dstar=dstar,
                      rho=rho_h(x, lam2, lamN, n))
    return math.inf if any(v is INF for v in b.values()) else max(float(v) for v in b.values())


def sides(theorem, *, T, K, c, delta, beta0, C_h, n, lam2, lamN, dstar, **_):
    """{equation: (value, bound, relative margin)} as floats, at one eigenvalue pair.

    The relative margin is the margin over the condition's natural scale (docs/theorems.md):
    |bound| (|value| when the bound is 0, 1 when it is infinite), 1 - rho_h for both sides of
    gamma1 in (rho_h, 1), 1 for eps0, K + 1/2 for (25). Keys are equations, plus the name
    for the equations that hold several conditions.
    """
    T, c, delta, beta0, C_h, lam2, lamN, dstar = map(
        frac, (T, c, delta, beta0, C_h, lam2, lamN, dstar))
    x, g1 = c * T, 1 - delta
    rho = rho_h(x, lam2, lamN, n)
    w = 1 - rho
    w = w if w > 0 else QS.of(1, n)

    def dflt(value, bound, larger: bool):
        if bound is INF:
            return float(value), math.inf, -math.inf
        mg = (QS.of(value, n) - bound) if larger else (bound - QS.of(value, n))
        sc = abs(QS.of(bound, n))
        if sc == 0:
            sc = abs(QS.of(value, n))
        return float(value), float(bound), float(mg / sc) if sc != 0 else 0.0

    out = {}
    two = "(24)" if theorem == "1" else "(98)"
    out[(two, N_GAMMA_LT_1)] = (float(g1), 1.0, float(QS.of(delta, n) / w))
    if theorem == "1":
        out[("(23)", N_C_POS)] = dflt(c, QS.of(0, n), True)
        out[("(23)", N_C_23)] = dflt(c, QS.of(2 / (T * lamN), n), False)
        out[("(24)", N_RHO)] = (float(g1), float(rho), float((g1 - rho) / w))
        k1 = K1(x, delta, n, lam2, lamN, dstar)
        Kh = Fraction(2 * K + 1, 2)
        out[("(25)", N_K25)] = (float(K), math.inf if k1 is INF else
                                float((k1 - Fraction(1, 2)).floor() + 1),
                                -math.inf if k1 is INF else float((Kh - k1) / Kh))
    else:
        out[("(97)", N_C_POS)] = dflt(c, QS.of(0, n), True)
        out[("(97)", N_C_97)] = dflt(c, QS.of(2 / (T * (lam2 + lamN)), n), False)
        if c > 0:
            eps0 = 1 - delta / (x * lam2)
            out[("(98)", N_EPS_POS)] = (float(eps0), 0.0, float(eps0))
            out[("(98)", N_EPS_LT1)] = (float(eps0), 1.0, float(1 - eps0))
            den = (QS.sqrt(n) * lamN**2 + 2 * eps0 * lam2 * dstar
                   + (2 * K + 1) * (1 - eps0) * eps0 * lam2**2)
            out[("(97)", N_CM)] = dflt(c, 2 * K * eps0 * lam2 / (T * den), False)
    names = {"(28)": N_B28, "(37), k=0": N_B37, "(95), m=1": N_B95, "(136), m>=2": N_B136,
             "(134)": N_B134}
    for eq, b in _beta0_bounds(theorem, x=x, g1=g1, K=K, C_h=C_h, n=n, lamN=lamN,
                               dstar=dstar, rho=rho).items():
        out[(eq, names[eq])] = dflt(beta0, b, True)
    return out

"""The scalar quantities of Theorems 1-3, written once for float and for mpmath.

Every function takes a numeric backend ``m`` (:data:`FLOAT` or :func:`mp_backend`)
so the certificate can re-decide a borderline condition in high precision with the
same formula. Quantities that involve ``gamma1`` take ``delta = 1 - gamma1`` instead:
on large sparse graphs delta can be far below the spacing of doubles near 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mpmath

__all__ = [
    "FLOAT",
    "K1",
    "Backend",
    "beta0_bound_thm1",
    "beta0_bound_thm3",
    "beta0_first_sample",
    "c_bar_thm2",
    "c_m",
    "gamma_minus_rho",
    "mp_backend",
    "one_minus_rho_h",
    "rho_h",
]


@dataclass(frozen=True)
class Backend:
    """Arithmetic used to evaluate a formula."""

    num: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    floor: Callable[[Any], Any]
    name: str


FLOAT = Backend(float, math.sqrt, math.floor, "float64")


def mp_backend(dps: int = 60) -> Backend:
    """An mpmath backend with ``dps`` decimal digits; floats convert exactly."""
    ctx = mpmath.MPContext()
    ctx.dps = dps
    return Backend(ctx.mpf, ctx.sqrt, ctx.floor, f"mpmath({dps} digits)")


def one_minus_rho_h(m: Backend, x, lam2, lamn):
    """1 - rho_h of (51) for x = cT: min over a in {x lam2, x lamN} of min(a, 2 - a).

    ``rho_h = max_i |1 - cT lambda_i|`` is attained at lambda2 or lambda_N, and
    ``1 - |1 - a| = min(a, 2 - a)``; computing 1 - rho_h this way avoids the
    cancellation of ``1 - (1 - x lam2)`` when x lam2 is tiny.
    """
    a2 = m.num(x) * m.num(lam2)
    an = m.num(x) * m.num(lamn)
    return min(a2, 2 - a2, an, 2 - an)


def rho_h(m: Backend, x, lam2, lamn):
    """rho_h of (51), Lemma 2: max_{2<=i<=N} |1 - cT lambda_i| with x = cT."""
    return 1 - one_minus_rho_h(m, x, lam2, lamn)


def gamma_minus_rho(m: Backend, x, delta, lam2, lamn):
    """gamma1 - rho_h = (1 - rho_h) - (1 - gamma1), computed without cancellation."""
    return one_minus_rho_h(m, x, lam2, lamn) - m.num(delta)


def K1(m: Backend, x, delta, n, lam2, lamn, dstar):
    """K_1(c, gamma1) of (27) with x = cT and delta = 1 - gamma1.

    Returns +inf when gamma1 <= rho_h (the formula has no meaning there).
    """
    g = gamma_minus_rho(m, x, delta, lam2, lamn)
    if g <= 0:
        return m.num(math.inf)
    gamma1 = 1 - m.num(delta)
    x = m.num(x)
    lamn = m.num(lamn)
    return (1 + 2 * x * m.num(dstar)) / (2 * gamma1) + m.sqrt(m.num(n)) * x**2 * lamn**2 / (
        2 * gamma1 * g
    )


def beta0_bound_thm1(m: Backend, x, delta, K, c_h, lam2, lamn):
    """Right-hand side of (28).

    max{2cT lamN C_h / (gamma1 (K + 1/2)), 4 C_h gamma1 (gamma1 - rho_h) / (cT lamN)}.
    """
    gamma1 = 1 - m.num(delta)
    x = m.num(x)
    lamn_ = m.num(lamn)
    c_h = m.num(c_h)
    g = gamma_minus_rho(m, x, delta, lam2, lamn)
    first = 2 * x * lamn_ * c_h / (gamma1 * (m.num(K) + m.num(0.5)))
    second = 4 * c_h * gamma1 * g / (x * lamn_)
    return max(first, second)


def beta0_bound_thm3(m: Backend, x, delta, K, c_h, lam2, lamn):
    """Right-hand side of (134).

    max{C_h / (K + 1/2), 2 C_h (gamma1 - rho_h)(cT lamN + 2 gamma1) / (cT lamN)}.
    """
    gamma1 = 1 - m.num(delta)
    x = m.num(x)
    lamn_ = m.num(lamn)
    c_h = m.num(c_h)
    g = gamma_minus_rho(m, x, delta, lam2, lamn)
    first = c_h / (m.num(K) + m.num(0.5))
    second = 2 * c_h * g * (x * lamn_ + 2 * gamma1) / (x * lamn_)
    return max(first, second)


def beta0_first_sample(m: Backend, K, c_h):
    """C_h / (K + 1/2): keeps the first quantized sample unsaturated.

    At the first successful attempt the encoder quantizes (h-bar_i(T) - chi_i(0)) / beta0
    with chi_i(0) = 0, and once the ESO has converged h-bar_i(T) ~ h_i(0), so
    |h_i(0)| / beta0 <= K + 1/2 is needed. (28) does not imply it when cT lambda_N < 1/2
    (docs/paper-notes.md); (134)'s first term is the same bound for linear agents.
    """
    return m.num(c_h) / (m.num(K) + m.num(0.5))


def c_bar_thm2(m: Backend, T, lam2, lamn):
    """2 / (T (lambda2 + lambda_N)), the first bound of (97)."""
    return 2 / (m.num(T) * (m.num(lam2) + m.num(lamn)))


def c_m(m: Backend, K, eps0, T, n, lam2, lamn, dstar):
    """c_m of Theorem 2:
    2 K eps0 lam2 / (T [sqrt(N) lamN^2 + 2 eps0 lam2 d* + (2K+1)(1-eps0) eps0 lam2^2])."""
    e = m.num(eps0)
    l2 = m.num(lam2)
    K = m.num(K)
    den = (
        m.sqrt(m.num(n)) * m.num(lamn) ** 2
        + 2 * e * l2 * m.num(dstar)
        + (2 * K + 1) * (1 - e) * e * l2**2
    )
    return 2 * K * e * l2 / (m.num(T) * den)

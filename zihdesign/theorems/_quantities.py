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
    "beta0_later_samples",
    "beta0_second_sample",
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
    if x == 0 or gamma1 == 0:  # (23)/(24) fail; the formula would divide by zero
        return m.num(math.inf)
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
    if x == 0:  # (97) fails; the formula would divide by zero
        return m.num(math.inf)
    g = gamma_minus_rho(m, x, delta, lam2, lamn)
    first = c_h / (m.num(K) + m.num(0.5))
    second = 2 * c_h * g * (x * lamn_ + 2 * gamma1) / (x * lamn_)
    return max(first, second)


def beta0_first_sample(m: Backend, K, c_h):
    """C_h / (K + 1/2): keeps the first quantized sample unsaturated.

    At the first successful attempt the encoder quantizes (h-bar_i(T) - chi_i(0)) / beta0
    with chi_i(0) = 0, and once the ESO has converged h-bar_i(T) ~ h_i(0), so
    |h_i(0)| / beta0 <= K + 1/2 is needed. (28) implies it only when 2 cT lambda_N >= gamma1
    or 4 gamma1 (gamma1 - rho_h)(K + 1/2) >= cT lambda_N (docs/proofs.md, step 2); (134)'s
    first term is the same bound for linear agents.
    """
    return m.num(c_h) / (m.num(K) + m.num(0.5))


def quantizer_room(m: Backend, x, delta, K, dstar):
    """S = K + 1/2 - (1 + 2 cT d*)/(2 gamma1): room the quantizer leaves for the alpha term.

    The induction bounds ``||Psi||_inf <= (1 + 2cTd*)/(2 gamma1) + cT ||L alpha||_inf``;
    S is what K + 1/2 leaves after the first (quantization-error) term (docs/proofs.md).
    """
    gamma1 = 1 - m.num(delta)
    if gamma1 == 0:  # gamma1 <= rho_h fails; the formula would divide by zero
        return m.num(-math.inf)
    return m.num(K) + m.num(0.5) - (1 + 2 * m.num(x) * m.num(dstar)) / (2 * gamma1)


def beta0_second_sample(m: Backend, x, delta, K, c_h, n, lam2, lamn, dstar):
    """Bound on beta0 that keeps the second quantized sample (at v_2) unsaturated.

    With chi(0) = 0 and the ESO starting at 0 the first interval carries no consensus
    action, so in the ideal-ESO limit alpha(v_1) = delta(0)/(gamma1 beta0) and
    ``Psi(v_1) = (I + cTL) zeta(v_1) - cT L H(0)/(gamma1 beta0)``. With
    ``||zeta(v_1)||_inf <= 1/(2 gamma1)`` and ``||L H(0)||_inf <= min(2 d*, sqrt(N) lambda_N) C_h``
    this bound is at most K + 1/2 iff
    ``beta0 > cT min(2d*, sqrt(N) lambda_N) C_h / (gamma1 S)``, S of :func:`quantizer_room`.
    Returns +inf when S <= 0 (no beta0 helps; (25) fails then too). docs/proofs.md, step 3.
    """
    s = quantizer_room(m, x, delta, K, dstar)
    if not s > 0:
        return m.num(math.inf)
    gamma1 = 1 - m.num(delta)
    spread = min(2 * m.num(dstar), m.sqrt(m.num(n)) * m.num(lamn))
    return m.num(x) * spread * m.num(c_h) / (gamma1 * s)


def beta0_later_samples(m: Backend, x, delta, K, c_h, n, lam2, lamn, dstar):
    """Bound on beta0 that keeps every quantized sample from v_3 on unsaturated.

    From v_1 on the paper's recursion holds: ``a_j <= r a_{j-1} + (1 - r) A2`` with
    ``r = rho_h/gamma1``, ``A2 = cT sqrt(N) lambda_N / (2 gamma1 (gamma1 - rho_h))`` and
    ``a_1 <= sqrt(N) C_h / (gamma1 beta0)`` (``||(I - J_N) H(0)|| <= ||H(0)||``). The
    samples need ``cT lambda_N a_j < S`` for j >= 2; the worst is j = 2, whose bound holds iff
    ``beta0 > r sqrt(N) cT lambda_N C_h / (gamma1 (S - (1 - r) P))`` with
    ``P = cT lambda_N A2``. Returns +inf when gamma1 <= rho_h or S <= (1 - r) P.
    docs/proofs.md, step 4.
    """
    g = gamma_minus_rho(m, x, delta, lam2, lamn)
    if not g > 0:
        return m.num(math.inf)
    gamma1 = 1 - m.num(delta)
    x_ = m.num(x)
    lamn_ = m.num(lamn)
    sq = m.sqrt(m.num(n))
    r = (gamma1 - g) / gamma1  # rho_h / gamma1, with rho_h = gamma1 - g
    P = sq * x_**2 * lamn_**2 / (2 * gamma1 * g)
    room = quantizer_room(m, x, delta, K, dstar) - (1 - r) * P
    if not room > 0:
        return m.num(math.inf)
    return r * sq * x_ * lamn_ * m.num(c_h) / (gamma1 * room)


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


def eso_headroom(m: Backend, x, delta, K, c_h, beta0, n, lam2, lamn, dstar):
    """The room a Theorem 1/2 design leaves for ESO error, in quantizer-argument units.

    Returns ``(slack, gain)``. ``slack`` is the smallest gap between K + 1/2 and the
    ideal-ESO bound on the quantizer argument over the first sample, the second sample,
    and every later one (docs/proofs.md, step 5); ``gain`` bounds how much one unit of
    normalized ESO error (the sampled ``|h - h-bar|`` and the accumulated integral of
    the ESO error over an inter-success period, each divided by ``sqrt(eps)``) can add
    to the quantizer argument:
    ``gain = 3 + 2 cT d* + sqrt(N) cT lambda_N (1 + cT lambda_N) / (gamma1 - rho_h)``.
    The induction of Proposition 2 goes through whenever those errors stay below
    ``slack / gain * sqrt(eps)``; Proposition 1 makes them o(sqrt(eps)), so ``slack > 0``
    (equivalent to (23)-(25) and the three first-interval conditions holding strictly)
    is sufficient for some eps-dagger > 0, and eps-dagger grows with the slack.
    """
    g = gamma_minus_rho(m, x, delta, lam2, lamn)
    if not g > 0:
        return m.num(-math.inf), m.num(math.inf)
    gamma1 = 1 - m.num(delta)
    x_, lamn_, c_h_, b0 = m.num(x), m.num(lamn), m.num(c_h), m.num(beta0)
    sq = m.sqrt(m.num(n))
    s = quantizer_room(m, x, delta, K, dstar)
    r = (gamma1 - g) / gamma1
    P = sq * x_**2 * lamn_**2 / (2 * gamma1 * g)
    a1 = sq * c_h_ / (gamma1 * b0)
    spread = min(2 * m.num(dstar), sq * lamn_)
    first = m.num(K) + m.num(0.5) - c_h_ / b0
    second = s - x_ * spread * c_h_ / (gamma1 * b0)
    later = s - max(P, r * x_ * lamn_ * a1 + (1 - r) * P)
    gain = 3 + 2 * x_ * m.num(dstar) + sq * x_ * lamn_ * (1 + x_ * lamn_) / g
    return min(first, second, later), gain

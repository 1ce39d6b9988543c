"""Theorem 1 frontier: the smallest gamma1 a given K certifies.

:class:`ClosedForm1` is what synthesis uses: the frontier has a closed form (below).
:class:`Theorem1Frontier` finds the same frontier by bisection over cvxpy + Clarabel
subproblems; it is kept as the independent cross-check of the closed form (the tests
require the two to agree to 1e-12 relative) and for later multi-variable problems.

Closed form. With ``A = 2 d* lambda2 / (sqrt(N) lambda_N^2)``, ``q = lambda2/lambda_N``,
``M = (2K + 1)(1 - m)`` for a design margin m, minimizing K_1 over c at fixed gamma1 on
the first branch of rho_h gives ``c T = (1 - gamma1)(1 + 1/sqrt(1 + A)) / lambda2`` and
``1 - gamma1 = (M - 1) q^2 / sqrt(N) / ((1 + sqrt(1 + A))^2 + M q^2 / sqrt(N))``; when that
c T exceeds the cap ``min{2/(lambda2 + lambda_N), 2(1 - m)/lambda_N}`` the optimum sits on
the cap and ``1 - gamma1`` is the smaller root of a quadratic (``_cap_delta``).

For fixed gamma1, condition (25) (``K_1(c, gamma1) < K + 1/2`` with (27)) is convex
in c: K_1 is an affine term plus ``c^2`` over the concave ``gamma1 - rho_h(c)`` (a
quad-over-lin). Feasibility is monotone in gamma1, so a bisection over gamma1, with
an explicit bracket, over convex subproblems finds the frontier.

The subproblem is solved in normalized variables so every coefficient is O(1) even
when 1 - gamma1 ~ 1e-20 (a 10^5-agent ring): with ``q = lambda2 / lambda_N``,
``S = sqrt(N)`` and ``s = c T lambda_N = sigma q / S``, ``1 - gamma1 = tau q^2 / S``,
condition (25) reads

    A sigma + sigma^2 / ghat < 2K - (2K + 1)(1 - gamma1),
    ghat <= sigma - tau,   ghat <= 2 S / q^2 - sigma / q - tau,

with ``A = 2 d* lambda2 / (S lambda_N^2)`` and ``ghat = S (gamma1 - rho_h) / q^2``.
The optimizer only proposes c; feasibility at each bisection step is decided by
evaluating (27) directly at the proposed c, so the bisection brackets what
:func:`zihdesign.certify` will accept.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

from zihdesign._core.budget import MAX_BISECTION_STEPS
from zihdesign.errors import SolverError
from zihdesign.theorems import quantities as qt

__all__ = ["ClosedForm1", "SolverLog", "Theorem1Frontier"]


def minimize_scalar(*args, **kwargs):
    """scipy.optimize.minimize_scalar, imported on first use (the cross-check only)."""
    from scipy.optimize import minimize_scalar as scalar

    return scalar(*args, **kwargs)

# Above this the second rho_h branch cannot bind at any useful point, and keeping its
# 1e20-sized constant in the conic problem would only hurt the solver's scaling.
_BIG = 1e8


@dataclass
class SolverLog:
    """What the solvers did (kept in the synthesis report; never silent)."""

    calls: int = 0
    statuses: dict = field(default_factory=dict)
    fallbacks: int = 0
    retries: int = 0

    def record(self, status: str) -> None:
        self.calls += 1
        self.statuses[status] = self.statuses.get(status, 0) + 1

    def to_dict(self) -> dict:
        return {
            "calls": self.calls,
            "statuses": dict(self.statuses),
            "retries": self.retries,
            "fallbacks": self.fallbacks,
        }


class Theorem1Frontier:
    """Solver for the Theorem 1 trade-off between K, c and gamma1 on one graph.

    Parameters
    ----------
    n : int
        Number of agents N.
    lambda2, lambda_max : float
        The worst-case eigenvalues for (23)-(25): the lower end of lambda2's enclosure
        and the upper end of lambda_N's.
    max_degree : float
        d*.
    T : float
        Sampling period.
    """

    def __init__(
        self,
        n: int,
        lambda2: float,
        lambda_max: float,
        max_degree: float,
        T: float,
        *,
        log: SolverLog | None = None,
    ) -> None:
        self.n, self.l2, self.ln, self.ds, self.T = n, lambda2, lambda_max, max_degree, T
        self.S = math.sqrt(n)
        self.qr = lambda2 / lambda_max
        self.A = 2.0 * max_degree * lambda2 / (self.S * lambda_max**2)
        self.B2 = 2.0 * self.S / self.qr**2
        self.log = log or SolverLog()
        import cvxpy as cp  # the cross-check only: synthesis itself never loads cvxpy

        self._cp = cp
        self._sigma = cp.Variable(nonneg=True)
        self._ghat = cp.Variable(nonneg=True)
        self._tau = cp.Parameter(nonneg=True)
        cons = [self._ghat <= self._sigma - self._tau]
        self._second = self.B2 < _BIG
        if self._second:
            cons.append(self._ghat <= self.B2 - self._sigma / self.qr - self._tau)
        obj = self.A * self._sigma + cp.quad_over_lin(self._sigma, self._ghat)
        self._prob = cp.Problem(cp.Minimize(obj), cons)

    # ------------------------------------------------------------ conversions
    def delta_of_tau(self, tau: float) -> float:
        """1 - gamma1 from the normalized tau."""
        return tau * self.qr**2 / self.S

    def tau_of_delta(self, delta: float) -> float:
        """Normalized tau from 1 - gamma1."""
        return delta * self.S / self.qr**2

    def x_of_sigma(self, sigma: float) -> float:
        """c T from the normalized sigma."""
        return sigma * self.qr / (self.S * self.ln)

    # ------------------------------------------------------------ condition (25)
    def k1(self, x: float, delta: float) -> float:
        """K_1 of (27) at c T = x and 1 - gamma1 = delta (float)."""
        return qt.K1(qt.FLOAT, x, delta, self.n, self.l2, self.ln, self.ds)

    def admissible(self, x: float, delta: float, K: int) -> bool:
        """(23), (24) and (25) at c T = x, in float (the certificate re-decides exactly)."""
        if not (0 < x < 2 / self.ln and 0 < delta < 1):
            return False
        if qt.gamma_minus_rho(qt.FLOAT, x, delta, self.l2, self.ln) <= 0:
            return False
        return self.k1(x, delta) < K + 0.5

    # ------------------------------------------------------------ subproblem
    def best_x(self, delta: float) -> float | None:
        """The c T minimizing K_1 at 1 - gamma1 = delta (None if no c has gamma1 > rho_h).

        Solved with cvxpy + Clarabel; an inaccurate or failed status is retried with
        tighter settings, then the same convex problem is solved by a bounded scalar
        search (logged as a fallback). Raises :class:`SolverError` if all fail.
        """
        cp = self._cp
        tau = self.tau_of_delta(delta)
        sig_hi = 2.0 * self.S / (self.qr * (1 + self.qr))  # where the two rho_h branches meet
        if tau >= sig_hi:
            return None
        self._tau.value = tau
        for attempt, opts in enumerate(
            ({}, {"max_iter": 500, "tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12})
        ):
            if attempt:
                self.log.retries += 1
            try:
                with warnings.catch_warnings():
                    # an inaccurate status is handled below (retry, then fallback)
                    warnings.simplefilter("ignore", UserWarning)
                    self._prob.solve(solver=cp.CLARABEL, **opts)
                status = self._prob.status
            except cp.SolverError:
                status = "solver_error"
            self.log.record(status)
            if status == cp.OPTIMAL and self._sigma.value is not None:
                sigma = float(self._sigma.value)
                if tau < sigma <= sig_hi:
                    return self.x_of_sigma(self._polish(sigma, tau, sig_hi))
            if status in (cp.INFEASIBLE,):
                return None
        # fallback: the same 1-D convex problem by a bounded scalar search
        self.log.fallbacks += 1

        lo = tau * (1 + 1e-12)
        res = minimize_scalar(
            lambda s: self._phi(s, tau),
            bounds=(lo, sig_hi),
            method="bounded",
            options={"xatol": 1e-12 * max(tau, 1e-300)},
        )
        if not res.success or not math.isfinite(res.fun):
            raise SolverError(
                "Clarabel and the scalar fallback both failed on the Theorem 1 subproblem "
                f"at 1 - gamma1 = {delta:.3e}; status unknown (not infeasible). Try another "
                "K or give design.c explicitly."
            )
        return self.x_of_sigma(self._polish(float(res.x), tau, sig_hi))

    def _phi(self, s: float, tau: float) -> float:
        g = min(s, self.B2 - s / self.qr) - tau
        return self.A * s + s * s / g if g > 0 else math.inf

    def _polish(self, sigma: float, tau: float, sig_hi: float) -> float:
        # Clarabel's optimum is accurate to ~1e-6 on flat objectives; a golden-section
        # search on the same convex objective in a 1e-3 neighbourhood brings c to full
        # precision, a boundary optimum (the cap) included.
        a = max(tau * (1 + 1e-15), sigma * (1 - 1e-3))
        b = min(sig_hi, sigma * (1 + 1e-3))
        inv = (math.sqrt(5) - 1) / 2
        for _ in range(200):
            if b - a <= 1e-16 * b:
                break
            c1, c2 = b - inv * (b - a), a + inv * (b - a)
            if self._phi(c1, tau) <= self._phi(c2, tau):
                b = c2
            else:
                a = c1
        cands = (sigma, 0.5 * (a + b), sig_hi if b >= sig_hi else b)
        return min(cands, key=lambda s: self._phi(s, tau))

    # ------------------------------------------------------------ frontier
    def min_gamma1(self, K: int, *, rtol: float = 1e-7) -> tuple[float, float]:
        """The smallest 1 - ... i.e. the largest certified 1 - gamma1 for K.

        Returns ``(x, delta)`` = (c T, 1 - gamma1) on the feasible side of the
        frontier, within relative tolerance ``rtol`` of it.
        """
        # explicit bracket: any feasible tau satisfies sigma^2/(sigma - tau) >= 4 tau,
        # so 4 tau < 2K; tau = 0+ is always feasible (c -> 0 gives K_1 -> 1/2).
        hi = self.tau_of_delta(min(1.0, self.delta_of_tau(K / 2.0)))
        lo = 0.0
        best: tuple[float, float] | None = None
        # first feasible point: shrink from hi
        t = hi / 2
        for _ in range(200):
            d = self.delta_of_tau(t)
            x = self.best_x(d)
            if x is not None and self.admissible(x, d, K):
                lo, best = t, (x, d)
                break
            hi = t
            t /= 4
        if best is None:
            raise SolverError(f"no certified gamma1 found for K = {K} (status unknown)")
        for _ in range(MAX_BISECTION_STEPS):
            if not hi - lo > rtol * lo:
                break
            t = 0.5 * (lo + hi)
            d = self.delta_of_tau(t)
            x = self.best_x(d)
            if x is not None and self.admissible(x, d, K):
                lo, best = t, (x, d)
            else:
                hi = t
        return best


def rho_h_floor(lambda2: float, lambda_max: float) -> float:
    """inf over c of rho_h: (lambda_N - lambda2)/(lambda_N + lambda2), at c T = 2/(lambda2 + lambda_N)."""
    return (lambda_max - lambda2) / (lambda_max + lambda2)


def one_minus_rho_h_sup(lambda2: float, lambda_max: float) -> float:
    """sup over c of 1 - rho_h = 2 lambda2 / (lambda2 + lambda_N)."""
    return 2 * lambda2 / (lambda2 + lambda_max)


@dataclass(frozen=True)
class ClosedForm1:
    """The Theorem 1 trade-off in closed form on one graph (worst spectrum corner).

    Parameters
    ----------
    n : int
    lambda2, lambda_max : float
        The lower end of lambda2's enclosure and the upper end of lambda_N's (every
        condition of (23)-(25) is worst there).
    max_degree : float
    T : float
    """

    n: int
    lambda2: float
    lambda_max: float
    max_degree: float
    T: float

    @property
    def A(self) -> float:
        """2 d* lambda2 / (sqrt(N) lambda_N^2)."""
        return 2.0 * self.max_degree * self.lambda2 / (math.sqrt(self.n) * self.lambda_max**2)

    def x_cap(self, margin: float = 0.0) -> float:
        """The largest c T to consider: the rho_h branch point, inside (23) with margin."""
        return min(2.0 / (self.lambda2 + self.lambda_max), 2.0 * (1 - margin) / self.lambda_max)

    def k1(self, x: float, delta: float) -> float:
        """K_1 of (27)."""
        return qt.K1(qt.FLOAT, x, delta, self.n, self.lambda2, self.lambda_max, self.max_degree)

    def best_x(self, delta: float, margin: float = 0.0) -> float:
        """The c T that minimizes K_1 at 1 - gamma1 = delta (convex on the first branch)."""
        return min(delta * (1 + 1 / math.sqrt(1 + self.A)) / self.lambda2, self.x_cap(margin))

    def admissible(self, x: float, delta: float, K: int, margin: float = 0.0) -> bool:
        """(23)-(25) with relative margin ``margin`` (float; the certificate re-decides)."""
        if not (0 < x <= 2 * (1 - margin) / self.lambda_max and 0 < delta < 1):
            return False
        w = qt.one_minus_rho_h(qt.FLOAT, x, self.lambda2, self.lambda_max)
        g = qt.gamma_minus_rho(qt.FLOAT, x, delta, self.lambda2, self.lambda_max)
        if not (g > 0 and g >= margin * w):
            return False
        return self.k1(x, delta) <= (1 - margin) * (K + 0.5) and (
            margin > 0 or self.k1(x, delta) < K + 0.5
        )

    def frontier(self, K: int, margin: float = 0.0) -> tuple[float, float]:
        """The supremum ``(c T, 1 - gamma1)`` of the certified 1 - gamma1 for this K."""
        M = (2 * K + 1) * (1 - margin)
        if not M > 1:
            raise ValueError(f"margin {margin} leaves no room for K = {K}")
        S, q2 = math.sqrt(self.n), (self.lambda2 / self.lambda_max) ** 2
        root = 1 + math.sqrt(1 + self.A)
        delta = (M - 1) * q2 / S / (root**2 + M * q2 / S)
        x = delta * (1 + 1 / math.sqrt(1 + self.A)) / self.lambda2
        cap = self.x_cap(margin)
        if x <= cap:
            return x, delta
        return cap, self.delta_for_x(cap, K, margin)

    def delta_for_x(self, x: float, K: int, margin: float = 0.0) -> float:
        """The supremum of the certified 1 - gamma1 at a fixed c T (0 if none).

        (25) at fixed c T is ``b (w - delta) + C <= M (1 - delta)(w - delta)`` with
        ``w = 1 - rho_h``, ``b = 1 + 2 cT d*``, ``C = sqrt(N) (cT lambda_N)^2``: a quadratic
        in delta whose smaller root is the frontier; (24) with margin adds
        ``delta <= (1 - m) w``.
        """
        w = qt.one_minus_rho_h(qt.FLOAT, x, self.lambda2, self.lambda_max)
        if not (w > 0 and 0 < x <= 2 * (1 - margin) / self.lambda_max):
            return 0.0
        M = (2 * K + 1) * (1 - margin)
        b = 1 + 2 * x * self.max_degree
        C = math.sqrt(self.n) * (x * self.lambda_max) ** 2
        B = M + M * w - b
        c0 = M * w - w * b - C
        if not c0 > 0:
            return 0.0
        disc = max(B * B - 4 * M * c0, 0.0)
        d1 = 2 * c0 / (B + math.sqrt(disc))  # the smaller root, without cancellation
        return min(d1, (1 - margin) * w)

    def min_K(self, delta: float, margin: float = 0.0, x: float | None = None) -> tuple[int, float]:
        """The smallest K (and the c T) that certifies 1 - gamma1 = delta."""
        x = self.best_x(delta, margin) if x is None else x
        k1 = self.k1(x, delta)
        if not math.isfinite(k1):
            raise ValueError("gamma1 <= rho_h")
        K = max(1, math.ceil(k1 / (1 - margin) - 0.5))
        # the ceiling is exact up to rounding: a few steps settle it
        for _ in range(64):
            if self.admissible(x, delta, K, margin):
                return K, x
            K += 1
        raise ValueError(f"no K certifies 1 - gamma1 = {delta:g} at c T = {x:g}")

    def x_interval(self, delta: float, K: int, margin: float = 0.0) -> tuple[float, float] | None:
        """The c T interval where (23)-(25) hold with margin at 1 - gamma1 = delta.

        K_1 is convex in c T on the first rho_h branch and increasing on the second, so
        the set is an interval around :meth:`best_x`; its ends are found by bisection.
        """
        x0 = self.best_x(delta, margin)
        if not self.admissible(x0, delta, K, margin):
            return None

        def edge(inside: float, outside: float) -> float:
            for _ in range(200):
                mid = 0.5 * (inside + outside)
                if self.admissible(mid, delta, K, margin):
                    inside = mid
                else:
                    outside = mid
                if abs(outside - inside) <= 1e-15 * abs(inside):
                    break
            return inside

        lo = edge(x0, 0.0)
        hi = edge(x0, 2 * (1 - margin) / self.lambda_max)
        return lo, hi

"""Theorem 1 frontier: the smallest gamma1 a given K certifies, found with cvxpy + Clarabel.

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

import cvxpy as cp
from scipy.optimize import minimize_scalar

from ..errors import SolverError
from ..theorems import quantities as qt

__all__ = ["SolverLog", "Theorem1Frontier"]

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
                if tau < sigma < sig_hi:
                    return self.x_of_sigma(sigma)
            if status in (cp.INFEASIBLE,):
                return None
        # fallback: the same 1-D convex problem by a bounded scalar search
        self.log.fallbacks += 1

        def phi(s: float) -> float:
            g = min(s, self.B2 - s / self.qr) - tau
            return self.A * s + s * s / g if g > 0 else math.inf

        lo = tau * (1 + 1e-12)
        res = minimize_scalar(
            phi, bounds=(lo, sig_hi), method="bounded", options={"xatol": 1e-12 * max(tau, 1e-300)}
        )
        if not res.success or not math.isfinite(res.fun):
            raise SolverError(
                "Clarabel and the scalar fallback both failed on the Theorem 1 subproblem "
                f"at 1 - gamma1 = {delta:.3e}; status unknown (not infeasible). Try another "
                "K or give design.c explicitly."
            )
        return self.x_of_sigma(float(res.x))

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
        while hi - lo > rtol * lo:
            t = 0.5 * (lo + hi)
            d = self.delta_of_tau(t)
            x = self.best_x(d)
            if x is not None and self.admissible(x, d, K):
                lo, best = t, (x, d)
            else:
                hi = t
        return best

    def min_k1(self, delta: float) -> tuple[float, float] | None:
        """(c T, K_1) minimizing K_1 at the given 1 - gamma1; None if gamma1 <= min rho_h."""
        x = self.best_x(delta)
        if x is None:
            return None
        k1 = self.k1(x, delta)
        return (x, k1) if math.isfinite(k1) else None

    def closed_form_delta(self, K: int) -> float:
        """Independent closed form of the frontier when the second rho_h branch is slack.

        Minimizing ``A sigma + sigma^2/(sigma - tau)`` gives ``tau (1 + sqrt(1 + A))^2``,
        so ``tau* = 2K / ((1 + sqrt(1 + A))^2 + (2K + 1) q^2 / S)``. Used by the tests to
        cross-check the optimizer.
        """
        tau = 2 * K / ((1 + math.sqrt(1 + self.A)) ** 2 + (2 * K + 1) * self.qr**2 / self.S)
        return self.delta_of_tau(tau)


def rho_h_floor(lambda2: float, lambda_max: float) -> float:
    """inf over c of rho_h: (lambda_N - lambda2)/(lambda_N + lambda2), at c T = 2/(lambda2 + lambda_N)."""
    return (lambda_max - lambda2) / (lambda_max + lambda2)


def one_minus_rho_h_sup(lambda2: float, lambda_max: float) -> float:
    """sup over c of 1 - rho_h = 2 lambda2 / (lambda2 + lambda_N)."""
    return 2 * lambda2 / (lambda2 + lambda_max)

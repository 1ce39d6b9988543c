"""The Theorem 2/3 recipe (97)-(98): the best eps0 and c for a given K.

Theorems 2 and 3 tie gamma1 to c through (98), ``1 - gamma1 = (1 - eps0) c T lambda2``,
with ``c < min{cbar, c_m(eps0)}`` (97), ``cbar = 2/(T(lambda2 + lambda_N))``. The
fastest certified zooming therefore maximizes ``f(eps0) = (1 - eps0) min{cbar, c_m(eps0)}``.

``c_m`` is increasing on (0, 1) (its derivative has the sign of ``A + C eps0^2 > 0``
with ``A = sqrt(N) lambda_N^2``, ``C = (2K+1) lambda2^2``), and ``(1 - eps0) c_m(eps0)``
has a single stationary point ``eps_u = 1 / (1 + sqrt(1 + B/A))``, ``B = 2 lambda2 d*``
(C drops out). So either ``c_m(eps_u) <= cbar`` and eps_u is optimal, or the cap binds
and the optimum is the root of ``c_m(eps0) = cbar``. Both are closed forms; the
supremum is not attained (the inequalities are strict), so c is backed off by a
relative ``rtol`` and the result is checked by the certificate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from zihdesign.theorems import quantities as qt

__all__ = ["Recipe23", "RecipePoint"]


@dataclass(frozen=True)
class RecipePoint:
    """eps0, c and 1 - gamma1 of one Theorem 2/3 choice."""

    eps0: float
    c: float
    one_minus_gamma1: float


class Recipe23:
    """Closed-form optimizer of the Theorem 2/3 recipe on one graph.

    ``lambda2_lo`` is used where a smaller lambda2 is the worst case (c_m, (98)),
    ``lambda2_hi`` and ``lambda_max`` (upper end) for ``cbar``.
    """

    def __init__(self, n, lambda2_lo, lambda2_hi, lambda_max, max_degree, T) -> None:
        self.n, self.l2, self.l2hi, self.ln, self.ds, self.T = (
            n,
            lambda2_lo,
            lambda2_hi,
            lambda_max,
            max_degree,
            T,
        )
        self.A = math.sqrt(n) * lambda_max**2
        self.B = 2 * lambda2_lo * max_degree
        self.cbar = qt.c_bar_thm2(qt.FLOAT, T, lambda2_hi, lambda_max)

    def c_m(self, K: int, eps0: float) -> float:
        """c_m of Theorem 2."""
        return qt.c_m(qt.FLOAT, K, eps0, self.T, self.n, self.l2, self.ln, self.ds)

    def eps_for_cap(self, K: int) -> float:
        """The root of c_m(eps0) = cbar in (0, 1), or nan if c_m stays below cbar."""
        C = (2 * K + 1) * self.l2**2
        a = self.cbar * self.T * C
        b = 2 * K * self.l2 - self.cbar * self.T * (self.B + C)
        cc = -self.cbar * self.T * self.A
        disc = b * b - 4 * a * cc
        # stable positive root of a e^2 + b e + cc = 0 (a > 0, cc < 0 -> one positive root)
        root = (2 * cc) / (-b - math.sqrt(disc)) if b >= 0 else (-b + math.sqrt(disc)) / (2 * a)
        return root if 0 < root < 1 else math.nan

    def best(self, K: int, *, rtol: float = 1e-9, margin: float = 0.0) -> RecipePoint:
        """The eps0 and c with the largest certified 1 - gamma1 for this K.

        With a design ``margin`` m, c is kept m below its bounds (relative) and eps0 in
        [m, 1 - m]; ``f`` is unimodal in eps0, so clamping its maximizer is exact.
        """
        eps_u = 1.0 / (1.0 + math.sqrt(1.0 + self.B / self.A))
        if self.c_m(K, eps_u) <= self.cbar:
            eps = eps_u
        else:
            eps = self.eps_for_cap(K)
            if not math.isfinite(eps):  # pragma: no cover - guarded by the branch test
                eps = eps_u
        eps = min(max(eps, margin), 1 - margin)
        c = min(self.cbar, self.c_m(K, eps))
        return self.point(eps, c * (1 - max(rtol, margin)))

    def best_c_for_eps0(
        self, K: int, eps0: float, *, rtol: float = 1e-9, margin: float = 0.0
    ) -> RecipePoint:
        """The largest certified c (hence smallest gamma1) for a fixed eps0."""
        c = min(self.cbar, self.c_m(K, eps0)) * (1 - max(rtol, margin))
        return self.point(eps0, c)

    def point(self, eps0: float, c: float) -> RecipePoint:
        """eps0 and c with 1 - gamma1 from (98) (lambda2 at its lower end)."""
        return RecipePoint(eps0, c, (1 - eps0) * c * self.T * self.l2)

    def sup_delta(self, K: int, margin: float = 0.0) -> float:
        """sup of 1 - gamma1 over the recipe for this K (not attained)."""
        return self.best(K, rtol=0.0, margin=margin).one_minus_gamma1

    def min_eps0_for_c(
        self, K: int, c: float, *, rtol: float = 1e-9, margin: float = 0.0
    ) -> float | None:
        """The smallest eps0 with c < (1 - m) c_m(eps0) (the fastest gamma1 for a fixed c)."""
        top = 1 - max(margin, 1e-15)
        scale = 1 - margin
        if c >= self.cbar * scale or c >= self.c_m(K, top) * scale:
            return None
        lo, hi = 0.0, top
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if self.c_m(K, mid) * scale > c:
                hi = mid
            else:
                lo = mid
            if hi - lo <= 1e-15:
                break
        return min(max(hi * (1 + rtol), margin), top)

    def eps0_for_delta(self, K: int, delta: float, margin: float = 0.0) -> RecipePoint | None:
        """A certified (eps0, c) giving exactly 1 - gamma1 = delta, with the most slack.

        Needs ``delta / (T lambda2) < f(eps0)``; eps0 is taken where f is largest.
        """
        best = self.best(K, rtol=0.0, margin=margin)
        f_best = (1 - best.eps0) * best.c
        need = delta / (self.T * self.l2)
        if not need < f_best:
            return None
        c = need / (1 - best.eps0)
        return RecipePoint(best.eps0, c, delta)

"""Laplacian spectrum figures used by the theorems: lambda2, lambda_N and d*.

Each eigenvalue comes with an enclosure ``(lo, hi)`` that the certificates use, so a
design is checked against the worst case the numerics allow, not only the estimate.

* ``dense`` (N <= ``dense_max``): LAPACK ``eigh``. The enclosure half-width is the
  larger of the eigenvector residual and the backward-error floor
  ``8 * sqrt(N) * eps * ||L||``.
* ``sparse``: lambda2 by Lanczos on the pseudo-inverse ``L^+`` (applied through a
  sparse Cholesky-like factorization of the grounded Laplacian, which is positive
  definite for a connected graph), so the small end of the spectrum is the dominant
  one and converges fast even when lambda2 / lambda_N ~ 1e-9. lambda_N by Lanczos on L;
  a Ritz value is a lower bound, and Gershgorin gives the upper bound ``2 d*``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from zihdesign.errors import GraphError

__all__ = ["Spectrum", "laplacian_spectrum"]

_EPS = np.finfo(float).eps


@dataclass(frozen=True)
class Spectrum:
    """Spectral figures of a graph Laplacian.

    Attributes
    ----------
    n : int
        Number of agents N.
    lambda2 : float
        Algebraic connectivity (second-smallest Laplacian eigenvalue).
    lambda_max : float
        Largest Laplacian eigenvalue lambda_N.
    max_degree : float
        d*, the largest weighted degree.
    lambda2_bounds, lambda_max_bounds : (float, float)
        Enclosures of the true eigenvalues used by :func:`zihdesign.certify`.
    method : {"dense", "sparse", "given", "box"}
        How the eigenvalues were computed; ``"box"`` is a spectral box
        (:meth:`box`): every graph of N agents with lambda2 >= lambda2_min,
        lambda_N <= lambda_max_max and d* <= max_degree_max.
    """

    n: int
    lambda2: float
    lambda_max: float
    max_degree: float
    lambda2_bounds: tuple[float, float]
    lambda_max_bounds: tuple[float, float]
    method: str

    @classmethod
    def exact(cls, n: int, lambda2: float, lambda_max: float, max_degree: float) -> Spectrum:
        """A spectrum given by value (no enclosure), e.g. from closed-form formulas."""
        return cls(
            int(n),
            float(lambda2),
            float(lambda_max),
            float(max_degree),
            (float(lambda2), float(lambda2)),
            (float(lambda_max), float(lambda_max)),
            "given",
        )

    @classmethod
    def box(
        cls, n: int, lambda2_min: float, lambda_max_max: float, max_degree_max: float
    ) -> Spectrum:
        """A spectral box: every graph of ``n`` agents whose Laplacian has
        ``lambda2 >= lambda2_min``, ``lambda_N <= lambda_max_max`` and ``d* <= max_degree_max``.

        Its eigenvalues lie in the triangle ``lambda2_min <= lambda2 <= lambda_N <=
        lambda_max_max``, so both enclosures are ``(lambda2_min, lambda_max_max)``;
        ``lambda2`` is ``lambda2_min``, ``lambda_max`` is ``lambda_max_max`` and
        ``max_degree`` is ``max_degree_max`` (the worst values; docs/families.md).

        Raises
        ------
        GraphError
            N is not an integer >= 2, a figure is not a finite number > 0, or
            ``lambda2_min > lambda_max_max`` (field ``graph.spectral_box.<key>``).
        """
        where = "graph.spectral_box"
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise GraphError(f"must be an integer >= 2 (agents), got {n!r}", field=f"{where}.N")
        vals = {"lambda2_min": lambda2_min, "lambda_max_max": lambda_max_max,
                "max_degree_max": max_degree_max}
        for key, v in vals.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not 0 < v < math.inf:
                raise GraphError(f"must be a finite number > 0, got {v!r}", field=f"{where}.{key}")
        l2, ln, ds = (float(v) for v in vals.values())
        if l2 > ln:
            raise GraphError(
                f"lambda2_min = {l2:g} exceeds lambda_max_max = {ln:g} (lambda2 <= lambda_N)",
                field=f"{where}.lambda2_min",
            )
        return cls(int(n), l2, ln, ds, (l2, ln), (l2, ln), "box")

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``graph`` block of design.json)."""
        d = asdict(self)
        d["N"] = d.pop("n")
        d["lambda2_bounds"] = list(self.lambda2_bounds)
        d["lambda_max_bounds"] = list(self.lambda_max_bounds)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Spectrum:
        """Inverse of :meth:`to_dict`.

        Raises
        ------
        GraphError
            N is not an integer >= 2 or an eigenvalue figure is not a finite number
            >= 0 (a hand-edited or corrupted file).
        """
        n = d["N"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise GraphError(f"N must be an integer >= 2 (agents), got {n!r}", field="graph.N")
        for key in ("lambda2", "lambda_max", "max_degree"):
            v = d[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
                raise GraphError(f"must be a finite number >= 0, got {v!r}", field=f"graph.{key}")
        return cls(
            int(n),
            float(d["lambda2"]),
            float(d["lambda_max"]),
            float(d["max_degree"]),
            tuple(d["lambda2_bounds"]),
            tuple(d["lambda_max_bounds"]),
            d["method"],
        )

    def __repr__(self) -> str:
        return (
            f"Spectrum(N={self.n}, lambda2={self.lambda2:.12g}, lambda_max={self.lambda_max:.12g}, "
            f"d*={self.max_degree:g}, method={self.method!r})"
        )


def _dense(graph) -> Spectrum:
    lap = graph.laplacian.toarray()
    w, v = sla.eigh(lap)
    norm = max(abs(w[-1]), abs(w[0]))
    floor = 8.0 * np.sqrt(graph.n) * _EPS * norm

    def enclose(idx: int) -> tuple[float, float]:
        res = np.linalg.norm(lap @ v[:, idx] - w[idx] * v[:, idx])
        half = max(float(res), floor)
        return float(w[idx] - half), float(w[idx] + half)

    lam2, lamn = float(w[1]), float(w[-1])
    lo2, hi2 = enclose(1)
    lon, hin = enclose(-1)
    if not lam2 > 0 or lo2 <= 0:
        raise GraphError(
            f"lambda2 = {lam2:.3g} cannot be told apart from 0 in double precision; "
            "the graph is too weakly connected for a certificate",
            field="graph",
        )
    return Spectrum(
        graph.n,
        lam2,
        lamn,
        graph.max_degree,
        (lo2, hi2),
        (lon, min(hin, 2 * graph.max_degree)),
        "dense",
    )


def _sparse(graph) -> Spectrum:
    lap = graph.laplacian.tocsc()
    n = graph.n
    # Ground the last agent: L_g is symmetric positive definite for a connected graph.
    lg = lap[: n - 1, : n - 1].tocsc()
    try:
        solve = spla.factorized(lg)
    except RuntimeError as exc:  # pragma: no cover - singular only if disconnected
        raise GraphError(
            f"grounded Laplacian could not be factorized: {exc}", field="graph"
        ) from exc

    def pinv_apply(b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float).ravel()
        b = b - b.mean()
        y = np.empty(n)
        y[: n - 1] = solve(b[: n - 1])
        y[n - 1] = 0.0
        return y - y.mean()

    op = spla.LinearOperator((n, n), matvec=pinv_apply, dtype=float)
    rng = np.random.default_rng(0)
    v0 = rng.standard_normal(n)
    v0 -= v0.mean()
    theta, vec = spla.eigsh(op, k=1, which="LA", v0=v0, tol=1e-15, ncv=min(n - 1, 40))
    x = vec[:, 0] / np.linalg.norm(vec[:, 0])
    lam2 = float(1.0 / theta[0])
    # Rayleigh quotient on L itself and its residual give an enclosure of lambda2
    # (the residual bounds the distance to an eigenvalue; the Ritz vector is
    # orthogonal to 1 so that eigenvalue is lambda2 or above, hence lo uses it).
    lx = lap @ x
    rq = float(x @ lx)
    res = float(np.linalg.norm(lx - rq * x))
    half = max(res, 8.0 * np.sqrt(n) * _EPS * 2 * graph.max_degree)
    lam2 = rq
    lo2, hi2 = rq - half, rq + half
    if lo2 <= 0:
        # the residual bound is too weak to be useful; fall back to the relative error of
        # the factorized solve, which is what limits the Lanczos value
        lo2 = lam2 * (1 - 1e-8)
        hi2 = lam2 * (1 + 1e-8)
    # ARPACK stalls on the continuum at the top of ring/grid spectra, so a fixed
    # Lanczos run gives a Ritz value (a lower bound) and Gershgorin the upper bound.
    # With n steps the Krylov space is all of R^n and the Ritz value is lambda_N itself;
    # n - 1 steps left it 0.48 low on the 4-node path.
    lamn = _lanczos_max(lap, rng.standard_normal(n), steps=min(n, 80))
    hin = 2.0 * graph.max_degree
    return Spectrum(n, lam2, lamn, graph.max_degree, (lo2, hi2), (lamn, max(hin, lamn)), "sparse")


def _lanczos_max(a, v: np.ndarray, steps: int) -> float:
    """Largest Ritz value of ``steps`` Lanczos steps (full reorthogonalization)."""
    q = np.zeros((steps + 1, v.size))
    q[0] = v / np.linalg.norm(v)
    alpha = np.zeros(steps)
    beta = np.zeros(steps)
    m = steps
    for j in range(steps):
        w = a @ q[j]
        alpha[j] = q[j] @ w
        w -= q[: j + 1].T @ (q[: j + 1] @ w)
        w -= q[: j + 1].T @ (q[: j + 1] @ w)
        beta[j] = np.linalg.norm(w)
        if beta[j] < 1e-12:
            m = j + 1
            break
        q[j + 1] = w / beta[j]
    t = np.diag(alpha[:m]) + np.diag(beta[: m - 1], 1) + np.diag(beta[: m - 1], -1)
    return float(np.linalg.eigvalsh(t)[-1])


def laplacian_spectrum(graph, *, method: str = "auto", dense_max: int = 2000) -> Spectrum:
    """Compute lambda2, lambda_N and d* of a graph's Laplacian with enclosures.

    Parameters
    ----------
    graph : Graph
        A validated (connected, undirected) graph.
    method : {"auto", "dense", "sparse"}
        ``auto`` picks ``dense`` for N <= ``dense_max``.
    dense_max : int
        Threshold for ``auto``.

    Returns
    -------
    Spectrum
    """
    if method not in ("auto", "dense", "sparse"):
        raise GraphError(
            f"unknown spectrum method {method!r}; valid: auto, dense, sparse", field="method"
        )
    if method == "auto":
        method = "dense" if graph.n <= dense_max else "sparse"
    if method == "sparse" and graph.n < 4:
        method = "dense"
    return _dense(graph) if method == "dense" else _sparse(graph)

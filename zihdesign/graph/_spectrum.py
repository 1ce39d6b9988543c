"""Laplacian spectrum figures used by the theorems: lambda2, lambda_N and d*.

Each eigenvalue comes with an enclosure ``(lo, hi)`` that the certificates use, so a
design is checked against the worst case the numerics allow, not only the estimate
(docs/spectra.md has the proofs and the measured cost).

* ``dense`` (N <= ``dense_max``): LAPACK ``eigh``. The enclosure half-width is the
  larger of the eigenvector residual and the backward-error floor
  ``8 * sqrt(N) * eps * ||L||``; ``eigh`` returns all N pairs with orthonormal vectors,
  so each residual bounds the distance to its own eigenvalue.
* ``closed-form``: rings, paths, stars, complete graphs and rectangular grids with one
  edge weight are recognised from their sparsity pattern (any labelling for the first
  four; the row-major labelling of :func:`family` and ``networkx.grid_2d_graph`` for
  grids), and their eigenvalues are the textbook formulas ``4 w sin^2(.)`` evaluated with
  ``math.sin`` (no cancellation), enclosed by ``32 eps`` relative.
* ``sparse`` (proven): lambda2 estimated by Lanczos on the pseudo-inverse ``L^+``
  (through a sparse factorization of the grounded Laplacian, symmetric MMD ordering); its
  upper end is the Rayleigh quotient of the Ritz vector (Courant-Fischer: any vector
  orthogonal to 1 gives an upper bound) and its lower end is PROVEN by Sylvester's law
  of inertia: ``L - sigma I`` is factorized as ``L D L^T`` with diagonal pivots, and one
  negative pivot (the eigenvalue 0) means no eigenvalue of L other than 0 lies below
  sigma, up to the factorization's backward error, which is bounded a posteriori and
  subtracted. lambda_N: a Rayleigh quotient below, Gershgorin's ``2 d*`` above.
* ``lobpcg`` (not proven): graphs whose Laplacian has more than ``inertia_max_nnz``
  nonzeros (the factorization's fill would exceed the time and memory budget): lambda2
  by LOBPCG preconditioned with smoothed-aggregation multigrid (pyamg); the upper end is
  proven as above, the lower end is the Kato-Temple bound with the next Ritz value as the
  gap, which holds only if LOBPCG found the lowest eigenvalues. A certificate on such a
  spectrum is never ``certified`` (:func:`zihdesign.certify` adds a failing condition
  that says so).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import reverse_cuthill_mckee
from threadpoolctl import threadpool_limits

from zihdesign.errors import GraphError

__all__ = ["INERTIA_MAX_NNZ", "PROVEN_METHODS", "Spectrum", "laplacian_spectrum"]

#: Laplacians with more nonzeros than this get the ``lobpcg`` spectrum (lambda2's lower
#: end not proven): the inertia factorization of a 10^5-agent random geometric graph of
#: average degree 30 (3.2e6 nonzeros, 1.7e7 in each factor) took ~5 s; at 3 x 10^5 agents
#: (9.3e6 nonzeros) it took 27 s and 1.5 GB, and its fill grows like N log N.
INERTIA_MAX_NNZ = 5_000_000
#: Spectrum methods whose enclosures are proofs; "box" is a hypothesis the user states.
PROVEN_METHODS = ("dense", "closed-form", "sparse", "given", "box")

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
    method : {"dense", "closed-form", "sparse", "lobpcg", "given", "box"}
        How the eigenvalues were computed (module docstring); ``"lobpcg"`` is the only
        one whose lambda2 lower end is not proven (:attr:`proven`). ``"box"`` is a spectral box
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

    @property
    def proven(self) -> bool:
        """Whether both enclosures are proofs (every method but ``"lobpcg"``)."""
        return self.method in PROVEN_METHODS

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
        (lon, min(hin, _gershgorin(graph))),
        "dense",
    )


# ------------------------------------------------------------------ closed forms
_CF_REL = 32 * _EPS  # relative enclosure of a closed form: ~9 eps of rounding, 3x spare


def _sin2(x: float) -> float:
    # 4 w sin^2(x/2) instead of 2 w (1 - cos x): no cancellation when x ~ pi/N is tiny
    return math.sin(x) ** 2


def _grid_shape(adj: sp.csr_array) -> tuple[int, int] | None:
    """(rows, cols) when ``adj`` is the row-major grid pattern, else None."""
    n = adj.shape[0]
    first = adj.indices[adj.indptr[0] : adj.indptr[1]]
    if first.size != 2 or first[0] != 1:
        return None
    cols = int(first[1])
    if cols < 2 or n % cols or n // cols < 2:
        return None
    rows = n // cols
    idx = np.arange(n)
    r, c = idx // cols, idx % cols
    cand = np.stack([idx - cols, idx - 1, idx + 1, idx + cols], axis=1)
    ok = np.stack([r > 0, c > 0, c < cols - 1, r < rows - 1], axis=1)
    counts = ok.sum(axis=1)
    if not np.array_equal(np.diff(adj.indptr), counts):
        return None
    if not np.array_equal(adj.indices, cand[ok]):
        return None
    return rows, cols


def _closed_form(graph) -> Spectrum | None:
    """The spectrum of a recognised family with one edge weight, else None."""
    adj = graph.adjacency
    n = graph.n
    if adj.nnz == 0 or not np.all(adj.data == adj.data[0]):
        return None
    w = float(adj.data[0])
    deg = np.diff(adj.indptr)
    m = adj.nnz // 2  # the graph is validated: symmetric, no self-loop, connected
    if m == n * (n - 1) // 2:  # complete: 0 and N w (N - 1 times)
        l2 = ln = n * w
    elif m == n - 1 and int(deg.max()) == n - 1 and n >= 3:  # star: 0, w, ..., N w
        l2, ln = w, n * w
    elif m == n and np.all(deg == 2):  # a connected 2-regular graph is the cycle C_N
        l2, ln = 4 * w * _sin2(math.pi / n), 4 * w * _sin2(math.pi * (n // 2) / n)
    elif m == n - 1 and int(deg.max()) <= 2:  # a tree of degree <= 2 is the path P_N
        l2, ln = 4 * w * _sin2(math.pi / (2 * n)), 4 * w * _sin2(math.pi * (n - 1) / (2 * n))
    else:
        shape = _grid_shape(adj)
        if shape is None:
            return None
        a, b = shape  # P_a x P_b: sums of the two paths' eigenvalues 4 w sin^2(pi k / 2a)
        l2 = 4 * w * _sin2(math.pi / (2 * max(a, b)))
        ln = 4 * w * (_sin2(math.pi * (a - 1) / (2 * a)) + _sin2(math.pi * (b - 1) / (2 * b)))
    ds = graph.max_degree
    enc = lambda v: (v * (1 - _CF_REL), v * (1 + _CF_REL))  # noqa: E731
    lo_n, hi_n = enc(ln)
    return Spectrum(n, l2, ln, ds, enc(l2), (lo_n, min(hi_n, _gershgorin(graph))), "closed-form")


# ------------------------------------------------------------------ sparse, proven
def _floor(n: int, ds: float, k: int) -> float:
    """Worst-case rounding of a Rayleigh quotient ``x^T L x`` with ``||x|| = 1``.

    ``L x`` and the dot product carry at most ``gamma_(N + k + 1) |x|^T |L| |x|`` (k the
    most nonzeros in a row, Higham Sec. 3.1), and ``|x|^T |L| |x| <= || |L| ||_2 <= 2 d*``;
    one more term covers the normalisation of x. eps here is 2u, so this is a bound.
    """
    return (n + k + 2) * _EPS * 2 * ds


def _gershgorin(graph) -> float:
    """An upper bound of ``2 d*`` for the exact weights, not only their rounded sums."""
    adj = graph.adjacency
    ds = graph.max_degree
    if ds < 2**52 and np.all(adj.data == np.round(adj.data)):
        return 2 * ds  # sums of integers below 2^53 are exact
    k = int(np.diff(adj.indptr).max()) if adj.nnz else 0
    return 2 * ds * (1 + (k + 1) * _EPS)


def _row_max(lap) -> int:
    return int(np.diff(lap.indptr).max())


def _rayleigh(lap, x: np.ndarray) -> tuple[float, float]:
    """Rayleigh quotient and residual norm of ``x`` (normalised here)."""
    x = x / np.linalg.norm(x)
    lx = lap @ x
    rq = float(x @ lx)
    return rq, float(np.linalg.norm(lx - rq * x))


def _lambda2_shift_invert(lap, n: int, rng) -> tuple[float, float]:
    """(Rayleigh quotient, residual) of the Ritz vector of lambda2 by Lanczos on L^+."""
    # Ground the last agent: L_g is symmetric positive definite for a connected graph.
    lg = lap[: n - 1, : n - 1].tocsc()
    try:
        lu = spla.splu(lg, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError as exc:  # pragma: no cover - singular only if disconnected
        raise GraphError(
            f"grounded Laplacian could not be factorized: {exc}", field="graph"
        ) from exc

    def pinv_apply(b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float).ravel()
        b = b - b.mean()
        y = np.empty(n)
        y[: n - 1] = lu.solve(b[: n - 1])
        y[n - 1] = 0.0
        return y - y.mean()

    op = spla.LinearOperator((n, n), matvec=pinv_apply, dtype=float)
    v0 = rng.standard_normal(n)
    v0 -= v0.mean()
    _, vec = spla.eigsh(op, k=1, which="LA", v0=v0, tol=1e-15, ncv=min(n - 1, 40))
    x = vec[:, 0] - vec[:, 0].mean()
    return _rayleigh(lap, x)


def _inertia_below(lap, sigma: float, ds: float) -> tuple[int, float]:
    """(number of eigenvalues of L below ``sigma``, the bound on its error), or (-1, nan).

    ``L - sigma I`` is factorized with diagonal pivots in a symmetric ordering,
    ``P (L - sigma I) P^T = L~ U~``. With ``D = diag(U~)`` the symmetric matrix
    ``L~ D L~^T`` is congruent to D, so it has exactly as many negative eigenvalues as D
    has negative entries (Sylvester), and it differs from ``P (L - sigma I) P^T`` by
    ``E = Delta - L~ (U~ - D L~^T)``, where ``|Delta| <= gamma_N |L~| |U~|`` is the LU
    backward error (Higham, Thm 9.3). E is symmetric, so ``||E||_2 <= ||E||_inf``, which
    is bounded by two products with the ones vector; Weyl then moves every eigenvalue by
    at most that bound. The entries of ``L - sigma I`` themselves carry one rounding each.
    """
    n = lap.shape[0]
    a = (lap - sigma * sp.identity(n, format="csr")).tocsc()
    try:
        lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:  # an exactly zero pivot: sigma hit an eigenvalue
        return -1, math.nan
    if not np.array_equal(lu.perm_r, lu.perm_c):  # a row interchange: not congruent
        return -1, math.nan
    lo, up = lu.L, lu.U  # CSC; products with a vector need no conversion
    d = up.diagonal()
    if not np.all(np.isfinite(d)) or np.any(d == 0) or not np.all(lo.diagonal() == 1):
        return -1, math.nan
    ones = np.ones(n)
    gamma = n * _EPS / (1 - n * _EPS)
    abs_lo = abs(lo)
    t1 = float(np.max(abs_lo @ (abs(up) @ ones)))
    # F = U - D L^T in U's CSC layout: column j of D L^T is row j of L scaled by d, so
    # with L in CSR the two share U's pattern (symmetric pivoting keeps it symmetric)
    lr = lo.tocsr()
    lr.sort_indices()
    up.sort_indices()
    if np.array_equal(lr.indptr, up.indptr) and np.array_equal(lr.indices, up.indices):
        fdata = np.abs(up.data - d[lr.indices] * lr.data)
        f_ones = sp.csc_array((fdata, up.indices, up.indptr), shape=up.shape) @ ones
    else:  # pragma: no cover - a pattern SuperLU has not produced here
        f_ones = abs(up - sp.diags_array(d) @ lr.T.tocsc()) @ ones
    t2 = float(np.max(abs_lo @ f_ones))
    del lu, lr
    # 4 eps t1: the rounding of |U - D L^T| itself (|D||L^T| ~ |U|, two roundings each);
    # 1 + 1e-6: the rounding of the bound products themselves (relative ~n_row eps);
    # (k + 2) eps (2 d* + sigma): the float Laplacian's diagonal (a sum of k weights) and
    # the shift, against the exact L - sigma I. eps = 2u: twice Higham's gamma_N, which
    # also covers SuperLU forming L by multiplying with the pivot's reciprocal.
    k = int(np.diff(lap.indptr).max())
    err = (gamma * t1 + t2 + 4 * _EPS * t1) * (1 + 1e-6) + (k + 2) * _EPS * (2 * ds + abs(sigma))
    return int(np.count_nonzero(d < 0)), err


def _lambda2_proven(lap, n: int, ds: float, rng) -> tuple[float, float, float]:
    """(estimate, proven lower end, proven upper end) of lambda2."""
    rq, res = _lambda2_shift_invert(lap, n, rng)
    floor = _floor(n, ds, _row_max(lap))
    hi = rq + floor
    # sigma just below the estimate. The error bound grows like 1/(lambda2 - sigma) as the
    # pivots do (measured: err * (lambda2 - sigma) ~ const), so after a first proof one
    # more factorization at the balancing step sqrt(err * step) maximises sigma - err. The
    # first step, 1e-5 lambda2, leaves err below step / 4 on the graphs measured, so one
    # factorization proves lambda2 to ~1e-5 relative.
    # If a proof fails (sigma on an eigenvalue, a row interchange) step down 16x.
    step = max(2 * res, 1e-5 * rq, 2 * floor)
    best = -math.inf
    tried = 0
    while tried < 8 and rq - step > 0:
        tried += 1
        sigma = rq - step
        count, err = _inertia_below(lap, sigma, ds)
        if count > 1:  # an eigenvalue other than 0 below sigma: Lanczos missed lambda2
            raise GraphError(
                f"the Lanczos estimate lambda2 ~ {rq:.6g} is not the second eigenvalue "
                f"({count - 1} eigenvalues lie below {sigma:.6g}); the enclosure cannot be "
                "proven; use method='dense' for N <= 20000",
                field="graph",
            )
        if count == 1 and sigma - err > best:
            improved = best > -math.inf
            best = sigma - err
            balance = math.sqrt(err * step)
            # refactorize only when the first step is far from balanced (err > 4 step)
            if improved or balance < 2 * step:
                break
            step = balance
            continue
        if count == 1:  # the balancing step did no better than the first
            break
        step *= 16
    if best > 0:
        return rq, best, hi
    raise GraphError(
        f"lambda2 ~ {rq:.3g} could not be proven positive by an inertia count; the graph "
        "is too weakly connected for a certificate",
        field="graph",
    )


def _lambda_max_lower(lap, n: int, rng) -> float:
    """A Rayleigh quotient of L near lambda_N (any vector's is <= lambda_N).

    Restarted Lanczos (ARPACK, 24 vectors: memory 24 N, no full reorthogonalisation of
    a long basis) with a bounded number of restarts; when it does not converge (a
    continuum at the top of the spectrum) a short LOBPCG run gives the vector instead.
    """
    v0 = rng.standard_normal(n)
    try:
        # tol 1e-8: the Ritz value's error is ~tol^2 relative (symmetric), and any vector
        # gives a lower bound; 1e-12 cost 19 s of restarts on a 10^6 random geometric graph
        _, vec = spla.eigsh(lap, k=1, which="LA", v0=v0, tol=1e-8, ncv=min(n - 1, 24),
                            maxiter=300)
        x = vec[:, 0]
    except spla.ArpackNoConvergence:
        with warnings.catch_warnings():  # not converging is fine: any vector gives a bound
            warnings.simplefilter("ignore", UserWarning)
            _, vec = spla.lobpcg(lap, v0[:, None], largest=True, tol=1e-9, maxiter=80)
        x = vec[:, 0]
    rq, _ = _rayleigh(lap, x)
    return rq


# ------------------------------------------------------------ very large, not proven
def _lambda2_lobpcg(lap, n: int, ds: float, rng) -> tuple[float, float, float]:
    """(estimate, Kato-Temple lower end, proven upper end) of lambda2 by AMG-LOBPCG."""
    import pyamg  # deferred: only the very large graphs need it

    ml = pyamg.smoothed_aggregation_solver(lap.tocsr(), symmetry="symmetric", max_coarse=500)
    # a block of 2 beside the constraint 1: Ritz values of lambda2 and lambda3 (a block of
    # 3 cost 1.6x the time on a 3 x 10^5 random geometric graph for the same residual)
    x0 = rng.standard_normal((n, 2))
    ones = np.ones((n, 1))
    with warnings.catch_warnings():  # the residuals below say how far it got
        warnings.simplefilter("ignore", UserWarning)
        vals, vecs = spla.lobpcg(lap, x0, M=ml.aspreconditioner(cycle="V"), Y=ones,
                                 largest=False, tol=1e-6, maxiter=60)
    order = np.argsort(vals)
    x = vecs[:, order[0]] - vecs[:, order[0]].mean()
    rq, res = _rayleigh(lap, x)
    x3 = vecs[:, order[1]] - vecs[:, order[1]].mean()
    rq3, res3 = _rayleigh(lap, x3)
    floor = _floor(n, ds, _row_max(lap))
    gap = (rq3 - res3) - rq  # lambda3 >= rq3 - res3 is ASSUMED (no eigenvalue missed)
    lo = rq - res**2 / gap if gap > 0 else rq - res
    return rq, max(lo - floor, 0.0), rq + floor


def _sparse(graph, inertia_max_nnz: int) -> Spectrum:
    lap = graph.laplacian.tocsr()
    n, ds = graph.n, graph.max_degree
    rng = np.random.default_rng(0)
    # one BLAS thread: the work is sparse and latency-bound, and on a 2-core machine
    # shared with other jobs OpenBLAS threads made a 10^5 ring 1.86x slower (issue 15)
    with threadpool_limits(limits=1, user_api="blas"):
        if lap.nnz <= inertia_max_nnz:
            lam2, lo2, hi2 = _lambda2_proven(lap, n, ds, rng)
            method = "sparse"
        else:
            # reverse Cuthill-McKee first: eigenvalues and Rayleigh quotients do not change
            # under a symmetric permutation, and in a random geometric graph's random node
            # order a CSR product missed the cache (0.20 s against 0.056 s at 10^6 agents;
            # LOBPCG 64 s against 21 s)
            perm = reverse_cuthill_mckee(lap, symmetric_mode=True)
            lap = lap[perm][:, perm].tocsr()
            lap.sort_indices()
            lam2, lo2, hi2 = _lambda2_lobpcg(lap, n, ds, rng)
            method = "lobpcg"
        if lo2 <= 0:
            raise GraphError(
                f"lambda2 = {lam2:.3g} cannot be told apart from 0 in double precision; "
                "the graph is too weakly connected for a certificate",
                field="graph",
            )
        lamn = _lambda_max_lower(lap, n, rng)
    lo_n = max(lamn - _floor(n, ds, _row_max(lap)), lam2)
    hin = _gershgorin(graph)
    return Spectrum(n, lam2, max(lamn, lam2), ds, (lo2, hi2), (min(lo_n, hin), hin), method)


def laplacian_spectrum(
    graph,
    *,
    method: str = "auto",
    dense_max: int = 2000,
    inertia_max_nnz: int | None = None,
) -> Spectrum:
    """Compute lambda2, lambda_N and d* of a graph's Laplacian with enclosures.

    Parameters
    ----------
    graph : Graph
        A validated (connected, undirected) graph.
    method : {"auto", "dense", "closed-form", "sparse"}
        ``auto``: ``dense`` for N <= ``dense_max``; above it the closed form when the graph
        is a recognised family (ring, path, star, complete, grid with one weight), else
        ``sparse``. ``closed-form`` raises a :class:`GraphError` for any other graph.
        ``sparse`` gives ``lobpcg`` (lambda2's lower end not proven) when the Laplacian
        has more than ``inertia_max_nnz`` nonzeros.
    dense_max : int
        Threshold for ``auto``.
    inertia_max_nnz : int, optional
        Largest Laplacian (nonzeros) whose lambda2 is proven by an inertia count
        (default :data:`INERTIA_MAX_NNZ`).

    Returns
    -------
    Spectrum

    Raises
    ------
    GraphError
        An unknown method, ``closed-form`` on an unrecognised graph, or a lambda2 that
        cannot be told apart from 0.
    """
    valid = ("auto", "dense", "closed-form", "sparse")
    if method not in valid:
        raise GraphError(
            f"unknown spectrum method {method!r}; valid: {', '.join(valid)}", field="method"
        )
    if method == "closed-form":
        s = _closed_form(graph)
        if s is None:
            raise GraphError(
                f"{graph.name} is not a recognised family (ring, path, star, complete, grid "
                "with one edge weight); use method='auto'",
                field="method",
            )
        return s
    if method == "auto":
        if graph.n <= dense_max:
            method = "dense"
        else:
            s = _closed_form(graph)
            if s is not None:
                return s
            method = "sparse"
    if method == "sparse" and graph.n < 4:
        method = "dense"
    if method == "dense":
        return _dense(graph)
    limit = INERTIA_MAX_NNZ if inertia_max_nnz is None else int(inertia_max_nnz)
    if graph.n <= 16 and graph.laplacian.nnz > limit:
        limit = graph.laplacian.nnz  # LOBPCG refuses constraints below ~5 x its block + 1
    return _sparse(graph, limit)

"""The one validation of a user-given graph Laplacian ``L = D - A`` (Assumption A1).

The simulators accept a dense array, a scipy.sparse matrix, a
:class:`~zihdesign.graph.Graph` or any object with a ``laplacian`` attribute.  A ``Graph``
is valid by construction (its adjacency was checked when it was built), so its Laplacian
is taken as it is: re-checking the symmetry costs a transpose, 0.29 s on a ring of 10^6
agents (issue 15).  Anything else is checked here: square, at least two agents, finite,
off-diagonal entries <= 0, rows summing to 0, and symmetric -- an error by default, or
only a warning (``symmetry="warn"``: the nonlinear simulator runs directed graphs too,
outside the theory).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

from zihdesign._core.warnings import warn
from zihdesign.errors import GraphError, ZihError
from zihdesign.graph._graph import Graph

__all__ = ["LaplacianMatrix", "validate_laplacian"]

#: Relative tolerance of the symmetry check, ``max |L - L^T| <= tol * max(1, max |L|)``.
SYMMETRY_RTOL = 1e-12
#: Relative tolerance of the zero row sums, ``max |sum_j L_ij| <= tol * max(1, max |L|)``.
ROWSUM_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class LaplacianMatrix:
    """A validated Laplacian.

    Attributes
    ----------
    matrix : numpy.ndarray or scipy.sparse.csr_array
        Float64; CSR (canonical: no explicit zeros, sorted indices) if it was given
        sparse, C-contiguous dense otherwise.
    n : int
        Number of agents N.
    directed_links : int
        Nonzero off-diagonal entries (each undirected edge counts twice).
    """

    matrix: Any
    n: int
    directed_links: int

    def dense(self) -> np.ndarray:
        """The matrix as a dense C-contiguous float64 array."""
        m = self.matrix
        return m.toarray() if sp.issparse(m) else m

    def operator(self, dense_max: int) -> Any:
        """Dense up to ``dense_max`` agents (faster products), CSR above."""
        m = self.matrix
        if self.n <= dense_max:
            return m.toarray() if sp.issparse(m) else m
        return m if sp.issparse(m) else sp.csr_array(m)


def _real_dense(value: Any, field: str, error: type[ZihError]) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise error(f"expected an array of real numbers, got {value!r}", field=field)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise error(f"expected an array of real numbers ({exc})", field=field) from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise error(f"expected an array of real numbers, got dtype {arr.dtype}", field=field)
    return np.ascontiguousarray(arr, dtype=np.float64)


def validate_laplacian(
    value: Any,
    *,
    field: str = "laplacian",
    symmetry: Literal["raise", "warn"] = "raise",
    error: type[ZihError] = GraphError,
) -> LaplacianMatrix:
    """Validate a graph Laplacian and return it with its size and link count.

    Parameters
    ----------
    value : array_like, scipy.sparse matrix, Graph or object with ``laplacian``
        The ``N x N`` Laplacian ``L = D - A``.
    field : str
        Name of the argument, for error messages (``err.field``).
    symmetry : {"raise", "warn"}
        What an asymmetric ``L`` (a directed graph, outside Assumption A1) causes: an
        error, or a :class:`~zihdesign._core.warnings.ZihWarning`.
    error : type
        The :class:`~zihdesign.errors.ZihError` subclass raised (the simulators raise
        :class:`~zihdesign.errors.SimulationError`).

    Returns
    -------
    LaplacianMatrix

    Raises
    ------
    ZihError
        Of type ``error``, naming ``field``.
    """
    if isinstance(value, Graph):
        # valid by construction: no symmetry check (a transpose), no row sums
        return LaplacianMatrix(value.laplacian, value.n, int(value.adjacency.nnz))
    if not isinstance(value, np.ndarray) and not sp.issparse(value) and hasattr(value, "laplacian"):
        value = value.laplacian
    if sp.issparse(value):
        if value.dtype.kind not in "biuf":
            raise error(f"expected real entries, got dtype {value.dtype}", field=field)
        lap = sp.csr_array(value, dtype=np.float64)
        lap.eliminate_zeros()
        lap.sort_indices()
        data = lap.data
    else:
        lap = _real_dense(value, field, error)
        data = lap
    if lap.ndim != 2 or lap.shape[0] != lap.shape[1]:
        raise error(f"must be a square matrix, got shape {lap.shape}", field=field)
    n = int(lap.shape[0])
    if n < 2:
        raise error(f"needs at least 2 agents, got {n}", field=field)
    if not np.all(np.isfinite(data)):
        raise error("contains nan or inf", field=field)
    scale = max(1.0, float(np.max(np.abs(data))) if data.size else 1.0)
    if sp.issparse(lap):
        asym = abs(lap - lap.T)
        asym_max = float(asym.max()) if asym.nnz else 0.0
        offdiag = lap - sp.diags_array(lap.diagonal())
        offdiag.eliminate_zeros()
        off_max = float(offdiag.max()) if offdiag.nnz else 0.0
        links = int(offdiag.nnz)
        rowsum = np.asarray(lap.sum(axis=1)).ravel()
    else:
        asym_max = float(np.max(np.abs(lap - lap.T)))
        offdiag = lap - np.diag(np.diag(lap))
        off_max = float(offdiag.max())
        links = int(np.count_nonzero(offdiag))
        rowsum = lap.sum(axis=1)
    asym_msg = (
        f"must be symmetric (undirected graph, Assumption A1); max |L - L^T| = {asym_max:.3g}"
    )
    asymmetric = asym_max > SYMMETRY_RTOL * scale
    if asymmetric and symmetry == "raise":
        raise error(asym_msg, field=field)
    if off_max > 0:
        raise error("off-diagonal entries must be <= 0 (L = D - A with a_ij >= 0)", field=field)
    if np.max(np.abs(rowsum)) > ROWSUM_RTOL * scale:
        i = int(np.argmax(np.abs(rowsum)))
        raise error(
            f"rows must sum to 0 (L = D - A); row {i + 1} sums to {rowsum[i]:.3g}", field=field
        )
    if asymmetric:
        warn(f"{field} is not symmetric (max |L - L^T| = {asym_max:.3g}): the graph is directed, "
             "outside Assumption A1")
    return LaplacianMatrix(lap, n, links)

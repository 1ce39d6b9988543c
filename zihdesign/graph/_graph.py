"""The communication graph: construction and validation against Assumption A1."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from zihdesign.errors import GraphError
from zihdesign.graph._plot import MAX_DRAWN_AGENTS, plot_graph
from zihdesign.graph._spectrum import Spectrum, laplacian_spectrum

__all__ = ["MAX_WEIGHT", "Graph"]

#: Largest edge weight accepted: for any N that fits in memory every degree (a sum of
#: weights) and Laplacian eigenvalue (<= 2 d*) stays a finite double, with room for the
#: squares and products of them that the certificate and the synthesis form.
MAX_WEIGHT = 1e100


def _validate_adjacency(adj: sp.csr_array, where: str) -> None:
    n = adj.shape[0]
    if adj.shape[0] != adj.shape[1]:
        raise GraphError(f"adjacency matrix must be square, got shape {adj.shape}", field=where)
    if n < 2:
        raise GraphError(f"a consensus problem needs at least 2 agents, got {n}", field=where)
    data = adj.data
    if not np.all(np.isfinite(data)):
        raise GraphError("adjacency matrix has non-finite entries (nan or inf)", field=where)
    if data.size and np.max(np.abs(data)) > MAX_WEIGHT:
        raise GraphError(
            f"weights must be <= {MAX_WEIGHT:g} (so that degrees stay finite), got "
            f"{float(np.max(np.abs(data))):g}; rescale the weights",
            field=where,
        )
    if np.any(data < 0):
        i, j = (int(v) + 1 for v in _first_nonzero(adj.multiply(adj < 0)))
        raise GraphError(
            f"negative weight a[{i},{j}] = {adj[i - 1, j - 1]:g}; weights must be >= 0",
            field=where,
        )
    diff = abs(adj - adj.T)
    if diff.nnz and diff.max() > 0:
        i, j = (int(v) + 1 for v in _first_nonzero(diff))
        raise GraphError(
            f"adjacency matrix is not symmetric (a[{i},{j}] = {adj[i - 1, j - 1]:g} but "
            f"a[{j},{i}] = {adj[j - 1, i - 1]:g}); directed graphs are outside the theory "
            "(Assumption A1 requires an undirected graph)",
            field=where,
        )
    diag = adj.diagonal()
    if np.any(diag != 0):
        i = int(np.flatnonzero(diag)[0]) + 1
        raise GraphError(f"self-loop at agent {i} (a[{i},{i}] = {diag[i - 1]:g})", field=where)
    ncomp, labels = connected_components(adj, directed=False)
    if ncomp > 1:
        sizes = np.sort(np.bincount(labels))[::-1]
        shown = ", ".join(str(int(s)) for s in sizes[:10]) + (", ..." if ncomp > 10 else "")
        raise GraphError(
            f"graph is disconnected: {ncomp} components of sizes {shown}; "
            "Assumption A1 requires a connected graph",
            field=where,
        )


def _first_nonzero(m: Any) -> tuple[int, int]:
    coo = sp.coo_array(m)
    mask = coo.data != 0
    return int(coo.row[mask][0]), int(coo.col[mask][0])


@dataclass(frozen=True, eq=False, repr=False)
class Graph:
    """An undirected, connected, weighted communication graph (Assumption A1).

    Agents are numbered 1..N in every user-facing message and file; internally
    index ``i - 1`` is used.

    Build one with :meth:`from_edges`, :meth:`from_adjacency`, :meth:`from_networkx`
    or :func:`zihdesign.graph.family`.

    Parameters
    ----------
    adjacency : scipy.sparse.csr_array
        Symmetric nonnegative adjacency matrix with zero diagonal.
    name : str
        A short description, e.g. ``"ring(50)"``.
    """

    adjacency: sp.csr_array
    name: str = "graph"
    _where: str = field(default="graph", compare=False)

    def __post_init__(self) -> None:
        adj = sp.csr_array(self.adjacency, dtype=np.float64)
        # a repeated stored entry is one edge whose weight is the sum (what the Laplacian
        # computes); counting stored entries would otherwise see an extra edge
        adj.sum_duplicates()
        adj.eliminate_zeros()
        adj.sort_indices()
        _validate_adjacency(adj, self._where)
        object.__setattr__(self, "adjacency", adj)

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_edges(
        cls,
        edges: Iterable[Sequence[float]],
        n: int | None = None,
        *,
        name: str | None = None,
        where: str = "graph.edges",
    ) -> Graph:
        """Build a graph from an edge list with agents numbered 1..N.

        Parameters
        ----------
        edges : iterable of (i, j) or (i, j, weight)
            Undirected edges; each pair may be listed once.
        n : int, optional
            Number of agents; default the largest index in ``edges``.
        """
        rows, cols, vals = [], [], []
        seen: dict[tuple[int, int], int] = {}
        edges = list(edges)
        # E edges touch at most 2E agents (and a connected graph needs N - 1 <= E), so
        # no agent number can exceed 2E: checking this first keeps a typo such as 10**15
        # from allocating an N x N matrix; smaller gaps get the disconnected-graph message
        top = max(2 * len(edges), 2)
        if n is not None:
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
                raise GraphError(f"n must be an integer >= 2, got {n!r}", field="graph.n")
            if n > top:
                raise GraphError(
                    f"n = {n} agents need at least {n - 1} edges to be connected, got "
                    f"{len(edges)} (Assumption A1)",
                    field="graph.n",
                )
            top = int(n)
        for pos, e in enumerate(edges):
            here = f"{where}[{pos}]"
            if isinstance(e, (str, bytes)) or not hasattr(e, "__len__"):
                raise GraphError(f"an edge is [i, j] or [i, j, weight], got {e!r}", field=here)
            e = list(e)
            if len(e) not in (2, 3):
                raise GraphError(f"an edge is [i, j] or [i, j, weight], got {e!r}", field=here)
            i, j = e[0], e[1]
            for v in (i, j):
                if (
                    isinstance(v, bool)
                    or not isinstance(v, (int, float, np.integer, np.floating))
                    or not np.isfinite(v)
                    or not float(v).is_integer()
                    or v < 1
                ):
                    raise GraphError(
                        f"agents are numbered 1..N with integers, got {v!r}", field=here
                    )
                if v > top:
                    raise GraphError(
                        f"agent {v!r} is out of range: "
                        + (
                            f"graph.n = {top} agents are numbered 1..{top}"
                            if n is not None
                            else f"{len(edges)} edges can connect at most {top} agents, "
                            f"numbered 1..{top}"
                        ),
                        field=here,
                    )
            i, j = int(i), int(j)
            w = e[2] if len(e) == 3 else 1.0
            if isinstance(w, bool) or not isinstance(w, (int, float, np.integer, np.floating)):
                raise GraphError(f"edge weight must be a number, got {w!r}", field=here)
            w = float(w)
            if not np.isfinite(w) or w <= 0 or w > MAX_WEIGHT:
                raise GraphError(
                    f"edge weight must be finite, > 0 and <= {MAX_WEIGHT:g}, got {w!r}",
                    field=here,
                )
            if i == j:
                raise GraphError(f"self-loop at agent {i}", field=here)
            key = (min(i, j), max(i, j))
            if key in seen:
                raise GraphError(
                    f"edge ({i}, {j}) repeats {where}[{seen[key]}]; list each edge once",
                    field=here,
                )
            seen[key] = pos
            rows += [i - 1, j - 1]
            cols += [j - 1, i - 1]
            vals += [w, w]
        if not seen:
            raise GraphError("edge list is empty", field=where)
        nmax = max(max(k) for k in seen)
        if n is None:
            n = nmax
        elif nmax > n:
            raise GraphError(f"edge names agent {nmax} but n = {n}", field=where)
        adj = sp.csr_array((vals, (rows, cols)), shape=(n, n))
        return cls(adj, name or f"edges(N={n})", where)

    @classmethod
    def from_adjacency(
        cls, matrix: Any, *, name: str | None = None, where: str = "graph.adjacency"
    ) -> Graph:
        """Build a graph from a (dense or sparse) symmetric nonnegative adjacency matrix."""
        if sp.issparse(matrix):
            adj = sp.csr_array(matrix, dtype=np.float64)
        else:
            try:
                arr = np.asarray(matrix, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise GraphError(
                    "adjacency must be a square matrix of numbers (a list of equal-length rows)",
                    field=where,
                ) from exc
            if arr.ndim != 2:
                raise GraphError(
                    f"adjacency must be a square matrix, got an array of shape {arr.shape}",
                    field=where,
                )
            if arr.shape[0] != arr.shape[1]:
                raise GraphError(
                    f"adjacency matrix must be square, got shape {arr.shape}", field=where
                )
            if not np.all(np.isfinite(arr)):
                raise GraphError(
                    "adjacency matrix has non-finite entries (nan or inf)", field=where
                )
            adj = sp.csr_array(arr)
        return cls(adj, name or f"adjacency(N={adj.shape[0]})", where)

    @classmethod
    def from_networkx(cls, g: Any, *, weight: str = "weight", name: str | None = None) -> Graph:
        """Build a graph from an undirected :mod:`networkx` graph (nodes in iteration order)."""
        import networkx as nx

        if g.is_directed():
            raise GraphError(
                "networkx graph is directed; directed graphs are outside the theory "
                "(Assumption A1 requires an undirected graph)",
                field="graph",
            )
        if nx.number_of_selfloops(g):
            u = next(iter(nx.selfloop_edges(g)))[0]
            raise GraphError(f"self-loop at node {u!r}", field="graph")
        adj = nx.to_scipy_sparse_array(g, weight=weight, dtype=np.float64, format="csr")
        return cls(adj, name or f"networkx(N={adj.shape[0]})", "graph")

    # ----------------------------------------------------------------- properties
    @property
    def n(self) -> int:
        """Number of agents N."""
        return int(self.adjacency.shape[0])

    @cached_property
    def degrees(self) -> np.ndarray:
        """Weighted degrees deg_i = sum_j a_ij."""
        return np.asarray(self.adjacency.sum(axis=1)).ravel()

    @property
    def max_degree(self) -> float:
        """d* = max_i deg_i, the degree of the graph."""
        return float(self.degrees.max())

    @cached_property
    def laplacian(self) -> sp.csr_array:
        """The Laplacian L = D - A as a sparse matrix."""
        lap = sp.diags_array(self.degrees, format="csr") - self.adjacency
        return sp.csr_array(lap)

    @property
    def n_edges(self) -> int:
        """Number of undirected edges."""
        return int(self.adjacency.nnz // 2)

    def edges(self) -> list[tuple[int, int, float]]:
        """Undirected edges as ``(i, j, weight)`` with 1-based agents and i < j."""
        coo = sp.coo_array(sp.triu(self.adjacency, k=1))
        return [
            (int(i) + 1, int(j) + 1, float(w))
            for i, j, w in zip(coo.row, coo.col, coo.data, strict=True)
        ]

    def to_networkx(self) -> Any:
        """This graph as a :class:`networkx.Graph` with nodes 1..N."""
        import networkx as nx

        g = nx.Graph()
        g.add_nodes_from(range(1, self.n + 1))
        g.add_weighted_edges_from(self.edges())
        return g

    def spectrum(self, *, method: str = "auto", dense_max: int = 2000) -> Spectrum:
        """Laplacian spectrum figures (lambda2, lambda_N, d*); see :func:`laplacian_spectrum`."""
        return laplacian_spectrum(self, method=method, dense_max=dense_max)

    def plot(self, ax=None, *, max_nodes: int = MAX_DRAWN_AGENTS):
        """Draw the graph (networkx layout), or its degree histogram beyond ``max_nodes``.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Draw into these (e.g. a report's figure); default: a new pyplot figure.
        max_nodes : int
            Graphs with more agents are summarized by the histogram of their degrees.

        Returns
        -------
        ResultPlot
            A pyplot figure (Jupyter displays it) and its one axes.
        """
        return plot_graph(self, ax, max_nodes=max_nodes)

    def to_dict(self) -> dict:
        """JSON-ready description: name, N, and the weighted edge list."""
        return {"name": self.name, "N": self.n, "edges": [list(e) for e in self.edges()]}

    @classmethod
    def from_dict(cls, d: dict) -> Graph:
        """Inverse of :meth:`to_dict`."""
        return cls.from_edges(d["edges"], n=d["N"], name=d.get("name"))

    def __repr__(self) -> str:
        return f"Graph({self.name!r}, N={self.n}, edges={self.n_edges}, d*={self.max_degree:g})"

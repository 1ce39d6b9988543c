"""Named graph families, built directly as sparse matrices so N = 10^5 is cheap."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from zihdesign._core.budget import Budget
from zihdesign.errors import GraphError
from zihdesign.graph._graph import Graph

__all__ = ["FAMILIES", "family", "family_size"]

FAMILIES = ("ring", "path", "star", "complete", "grid", "petersen", "random-geometric")


def _from_pairs(i: np.ndarray, j: np.ndarray, n: int, name: str) -> Graph:
    rows = np.concatenate([i, j])
    cols = np.concatenate([j, i])
    adj = sp.csr_array((np.ones(rows.size), (rows, cols)), shape=(n, n))
    return Graph(adj, name, "graph")


def _need_int(n: object, lo: int, fam: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < lo:
        raise GraphError(f"family {fam!r} needs an integer n >= {lo}, got {n!r}", field="graph.n")
    return int(n)


def _default_radius(n: int) -> float:
    return 1.5 * float(np.sqrt(np.log(max(n, 2)) / (np.pi * n)))


def family_size(
    name: str, n: int | Sequence[int] | None, *, radius: float | None = None
) -> tuple[int, float] | None:
    """``(agents, undirected edges)`` a family would have, without building it.

    For ``random-geometric`` the edge count is the expectation ``C(n, 2) min(1, pi r^2)``.
    None when ``name`` or ``n`` is malformed (:func:`family` then says why).
    """
    key = str(name).replace("_", "-").lower()

    def as_int(v) -> int | None:
        ok = isinstance(v, (int, np.integer)) and not isinstance(v, bool)
        return int(v) if ok else None

    if key == "petersen":
        return 10, 15.0
    if key == "grid":
        if not isinstance(n, (list, tuple)) or len(n) != 2:
            return None
        a, b = as_int(n[0]), as_int(n[1])
        if a is None or b is None or a < 1 or b < 1:
            return None
        return a * b, float(a * (b - 1) + b * (a - 1))
    m = as_int(n)
    if m is None or m < 1:
        return None
    pairs = m * (m - 1) / 2
    if key == "ring":
        return m, float(m)
    if key in ("path", "star"):
        return m, float(m - 1)
    if key == "complete":
        return m, float(pairs)
    if key == "random-geometric":
        rad = _default_radius(m) if radius is None else radius
        if not (isinstance(rad, (int, float)) and np.isfinite(rad) and rad > 0):
            return None
        return m, float(pairs * min(1.0, np.pi * float(rad) ** 2))
    return None


def family(
    name: str,
    n: int | Sequence[int] | None = None,
    *,
    seed: int | None = None,
    radius: float | None = None,
    max_memory: Budget | str | int | None = None,
) -> Graph:
    """A graph from a named family.

    Parameters
    ----------
    name : {"ring", "path", "star", "complete", "grid", "petersen", "random-geometric"}
        ``star`` links agent 1 to all others (the preset for the paper's Fig. "Network").
    n : int or (rows, cols)
        Number of agents; for ``grid`` a pair ``[rows, cols]``; not used by ``petersen``.
    seed : int, optional
        Seed of ``random-geometric`` (points uniform in the unit square).
    radius : float, optional
        Connection radius of ``random-geometric``; default ``1.5 * sqrt(log(n) / (pi n))``,
        1.5 times the connectivity threshold.
    max_memory : Budget, size text or bytes, optional
        Memory budget (default 4 GiB); the graph's size is checked against it and
        against the agent and edge budgets before anything is allocated.
    """
    key = name.replace("_", "-").lower()
    size = family_size(key, n, radius=radius)
    if size is not None:
        Budget.of(max_memory).graph(agents=size[0], edges=size[1], field="graph.n")
    if key == "ring":
        n = _need_int(n, 3, key)
        i = np.arange(n)
        return _from_pairs(i, (i + 1) % n, n, f"ring({n})")
    if key == "path":
        n = _need_int(n, 2, key)
        i = np.arange(n - 1)
        return _from_pairs(i, i + 1, n, f"path({n})")
    if key == "star":
        n = _need_int(n, 2, key)
        j = np.arange(1, n)
        return _from_pairs(np.zeros(n - 1, dtype=int), j, n, f"star({n})")
    if key == "complete":
        n = _need_int(n, 2, key)
        i, j = np.triu_indices(n, k=1)
        return _from_pairs(i, j, n, f"complete({n})")
    if key == "grid":
        if not isinstance(n, (list, tuple)) or len(n) != 2:
            raise GraphError(f"family 'grid' needs n = [rows, cols], got {n!r}", field="graph.n")
        rows = _need_int(n[0], 1, key)
        cols = _need_int(n[1], 1, key)
        if rows * cols < 2:
            raise GraphError("grid needs at least 2 agents", field="graph.n")
        idx = np.arange(rows * cols).reshape(rows, cols)
        i = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
        j = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
        return _from_pairs(i, j, rows * cols, f"grid({rows}x{cols})")
    if key == "petersen":
        if n not in (None, 10):
            raise GraphError(f"the Petersen graph has 10 agents, got n = {n!r}", field="graph.n")
        outer = np.arange(5)
        i = np.concatenate([outer, outer, outer + 5])
        j = np.concatenate([(outer + 1) % 5, outer + 5, (outer + 2) % 5 + 5])
        return _from_pairs(i, j, 10, "petersen")
    if key == "random-geometric":
        n = _need_int(n, 2, key)
        if seed is None:
            raise GraphError(
                "family 'random-geometric' needs a seed for reproducibility", field="graph.seed"
            )
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise GraphError(f"seed must be an integer >= 0, got {seed!r}", field="graph.seed")
        if radius is None:
            radius = _default_radius(n)
        if not (np.isfinite(radius) and radius > 0):
            raise GraphError(f"radius must be > 0, got {radius!r}", field="graph.radius")
        from scipy.spatial import cKDTree

        pts = np.random.default_rng(seed).random((n, 2))
        pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
        if pairs.size == 0:
            raise GraphError(
                f"random geometric graph with radius {radius:g} has no edges; raise graph.radius",
                field="graph.radius",
            )
        try:
            return _from_pairs(
                pairs[:, 0], pairs[:, 1], n, f"random-geometric({n}, r={radius:.4g}, seed={seed})"
            )
        except GraphError as exc:
            raise GraphError(
                f"{exc.args[0].split(': ', 1)[-1]}; raise graph.radius or change graph.seed",
                field="graph.radius",
            ) from None
    raise GraphError(
        f"unknown graph family {name!r}; valid: {', '.join(FAMILIES)}", field="graph.family"
    )

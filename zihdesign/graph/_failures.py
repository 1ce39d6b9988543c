"""Link-failure families: every graph left when any k edges (or fewer) of a graph break.

A design "tolerates k link failures" when it is certified for every member of the
family ``{G - S : S a set of at most k edges of G}``. :func:`link_failure_family`
takes one of two routes, and records which:

* ``"enumeration"`` (whenever the family fits :data:`MAX_FAMILY_MEMBERS` and
  :data:`MAX_FAMILY_WORK`, checked before any member is built): after checking that the
  edge connectivity of G exceeds k (otherwise some member is disconnected and no design
  can be certified for it), every member's own spectrum is computed with
  :func:`laplacian_spectrum`; the design is certified against each (no monotonicity of
  the theorems' conditions is assumed).
* ``"weyl-box"`` (over the bound): Weyl's inequality gives ``lambda2(G - S) >=
  lambda2(G) - 2 sum_{e in S} w_e`` (``w_e a_e a_e^T`` has the one nonzero eigenvalue
  ``2 w_e``), so every member lies in the spectral box ``lambda2 >= lambda2_lo(G) - 2
  (sum of the k largest weights)``, ``lambda_N <= lambda_N(G)``, ``d* <= d*(G)``, which
  :func:`~zihdesign.certify` decides soundly (docs/families.md). A positive bound also
  proves every member connected, so it stands in for the edge-connectivity check; a
  bound <= 0 is refused.

Removing edges subtracts positive semidefinite terms ``w_e a_e a_e^T`` from the
Laplacian, so no eigenvalue and no degree can grow: every member has
``lambda2 <= lambda2(G)``, ``lambda_N <= lambda_N(G)`` and ``d* <= d*(G)``. The
family's :attr:`LinkFailureFamily.envelope` is the spectrum box that holds every
member's enclosures; the synthesis designs against it and the design is then certified
against each member's own spectrum (zihdesign.theorems.certify_family).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from zihdesign.errors import GraphError
from zihdesign.graph._graph import Graph
from zihdesign.graph._spectrum import Spectrum, laplacian_spectrum

__all__ = [
    "MAX_FAMILY_MEMBERS",
    "MAX_FAMILY_WORK",
    "LinkFailureFamily",
    "edge_connectivity",
    "family_members",
    "link_failure_family",
    "weyl_lambda2_bound",
]

#: Most members a link-failure family is enumerated for (each one an eigensolve and a
#: certificate, ~1-3 ms for N <= 50; the bound keeps a request under a minute).
MAX_FAMILY_MEMBERS = 20_000
#: Longest estimated enumeration, in seconds: each member costs ~0.9 ms of building,
#: validating and certifying plus its dense eigensolve, ~3e-10 N^3 s (measured: the
#: 18,146 members of complete(20) with k = 2 took 12 s to solve, 16.6 s with certificates).
MAX_FAMILY_WORK = 60.0
_SECONDS_PER_MEMBER = 9e-4
_SECONDS_PER_N3 = 3e-10
#: Largest graph whose edge connectivity is computed (networkx max-flow); every larger
#: graph has more than MAX_FAMILY_MEMBERS one-edge failures, so its family is refused
#: by the member bound anyway.
_CONNECTIVITY_MAX_EDGES = MAX_FAMILY_MEMBERS
_FIELD = "design.tolerate_link_failures"


def family_members(n_edges: int, k: int) -> int:
    """Members of the family: ``sum_{j=0..k} C(E, j)`` (the graph itself is j = 0)."""
    return sum(math.comb(int(n_edges), j) for j in range(int(k) + 1))


def edge_connectivity(graph: Graph) -> int:
    """The fewest edges whose removal disconnects ``graph`` (weights ignored)."""
    import networkx as nx

    return int(nx.edge_connectivity(graph.to_networkx()))


@dataclass(frozen=True)
class LinkFailureFamily:
    """Every graph obtained from ``graph`` by removing at most ``k`` edges.

    Attributes
    ----------
    k : int
        Link failures tolerated.
    edge_connectivity : int or None
        Of the full graph (exceeds ``k``); None when not computed (``"weyl-box"`` on a
        graph of more than 20,000 edges: the positive Weyl bound implies it exceeds k).
    members : int
        ``sum_{j<=k} C(E, j)``, the full graph included.
    method : {"enumeration", "weyl-box"}
        ``"enumeration"``: every member's spectrum was computed. ``"weyl-box"``: the
        members were not enumerated; ``envelope`` is the spectral box that holds them all.
    worst_lambda2 : float
        The smallest member lambda2 (its estimate); for ``"weyl-box"`` Weyl's lower bound.
    worst_member : tuple of (int, int)
        The edges (1-based agents, i < j) whose removal gives it (``"weyl-box"``: the k
        heaviest edges, whose weights set the bound).
    envelope : Spectrum
        lambda2 within [min of the members' lower bounds, the full graph's upper bound],
        lambda_N within [min of the members' lower bounds, the full graph's upper bound],
        d* of the full graph; ``lambda2`` is the worst member's estimate and
        ``lambda_max`` the full graph's.
    spectra : tuple of Spectrum
        Every member's own spectrum, the full graph first (not serialized).
    removed : tuple of tuple of (int, int)
        The edges each member lacks, in the order of ``spectra``.
    """

    k: int
    edge_connectivity: int | None
    members: int
    method: str
    worst_lambda2: float
    worst_member: tuple[tuple[int, int], ...]
    envelope: Spectrum
    spectra: tuple[Spectrum, ...] = field(default=(), repr=False)
    removed: tuple[tuple[tuple[int, int], ...], ...] = field(default=(), repr=False)

    def to_dict(self) -> dict:
        """The family record of design.json (without the member spectra)."""
        return {
            "kind": "link-failures",
            "k": self.k,
            "members": self.members,
            "method": self.method,
            "edge_connectivity": self.edge_connectivity,
            "worst_lambda2": self.worst_lambda2,
            "worst_member": [list(e) for e in self.worst_member],
            "envelope": self.envelope.to_dict(),
        }

    def describe(self) -> str:
        """One line: k, members, the worst lambda2 and the edges that give it."""
        lost = ", ".join(f"({i}, {j})" for i, j in self.worst_member) or "none"
        conn = "" if self.edge_connectivity is None else f" (edge connectivity {self.edge_connectivity})"
        if self.method == "weyl-box":
            return (
                f"link failures: any {self.k} of the edges{conn}; {self.members} graphs in the "
                f"spectral box lambda2 >= {self.worst_lambda2:.10g} (Weyl, the weights of {lost})"
            )
        return (
            f"link failures: any {self.k} of the edges{conn}; {self.members} graphs by "
            f"{self.method}; worst lambda2 = {self.worst_lambda2:.10g} without {lost}"
        )


def _check_k(k: object) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise GraphError(f"must be an integer >= 0 (edges that may fail), got {k!r}", field=_FIELD)
    return int(k)


def weyl_lambda2_bound(graph: Graph, k: int, spectrum: Spectrum | None = None) -> tuple:
    """Weyl's lower bound on lambda2 after any k link failures, and the edges behind it.

    ``lambda2(G - S) >= lambda2(G) - lambda_max(L_S) >= lambda2(G) - 2 sum_{e in S} w_e``
    (Weyl's inequality; ``L_S = sum_{e in S} w_e a_e a_e^T``). The worst S is the k
    heaviest edges; lambda2(G) is taken at the lower end of its enclosure, and the sum is
    rounded up by its worst-case float error so the bound is never above the true one.

    Returns
    -------
    (float, tuple of (int, int))
        The bound (<= 0 when vacuous) and the k heaviest edges.
    """
    full = graph.spectrum() if spectrum is None else spectrum
    heavy = sorted(graph.edges(), key=lambda e: -e[2])[: int(k)]
    total = math.fsum(e[2] for e in heavy)
    bound = full.lambda2_bounds[0] - 2 * total * (1 + 4 * np.finfo(float).eps)
    return float(bound), tuple((e[0], e[1]) for e in heavy)


def link_failure_family(
    graph: Graph,
    k: int,
    *,
    spectrum: Spectrum | None = None,
    max_members: int = MAX_FAMILY_MEMBERS,
) -> LinkFailureFamily:
    """Enumerate the graphs left by at most ``k`` link failures and solve their spectra.

    Parameters
    ----------
    graph : Graph
        The full graph.
    k : int
        Edges that may fail (>= 1; 0 gives the one-member family of ``graph``).
    spectrum : Spectrum, optional
        ``graph``'s spectrum if already solved.
    max_members : int
        Enumeration bound (at most :data:`MAX_FAMILY_MEMBERS`).

    Returns
    -------
    LinkFailureFamily

    Raises
    ------
    GraphError
        ``k`` is not an integer >= 0; the edge connectivity does not exceed ``k`` (some
        member is disconnected); or the family is over the enumeration bound (more
        members than ``max_members``, or an estimated time over :data:`MAX_FAMILY_WORK`
        seconds; checked before any member is built) and Weyl's bound is vacuous (field
        ``design.tolerate_link_failures``).
    """
    k = _check_k(k)
    max_members = min(int(max_members), MAX_FAMILY_MEMBERS)
    full = graph.spectrum() if spectrum is None else spectrum
    edges = graph.edges()
    n_e = len(edges)
    count = family_members(n_e, k)
    over = count > max_members or _seconds(count, graph.n) > MAX_FAMILY_WORK
    lam = None
    if k == 0:
        lam = n_e
    elif n_e <= _CONNECTIVITY_MAX_EDGES:
        lam = edge_connectivity(graph)
        if lam <= k:
            raise GraphError(
                f"the graph's edge connectivity is {lam}: removing {lam} edge(s) can "
                f"disconnect it, so no design tolerates {k} link failure(s); tolerate at most "
                f"{lam - 1} or add links",
                field=_FIELD,
            )
    if over:
        return _weyl_family(graph, k, full, count, lam, max_members)
    # the members are solved as the full graph was (a given spectrum: the default choice)
    method = full.method if full.method in ("dense", "sparse") else "auto"
    spectra = [full]
    removed: list[tuple[tuple[int, int], ...]] = [()]
    iu = np.array([e[0] - 1 for e in edges], dtype=np.int64)
    ju = np.array([e[1] - 1 for e in edges], dtype=np.int64)
    wu = np.array([e[2] for e in edges])
    for j in range(1, k + 1):
        for subset in itertools.combinations(range(n_e), j):
            keep = np.ones(n_e, dtype=bool)
            keep[list(subset)] = False
            i, jj, w = iu[keep], ju[keep], wu[keep]
            a = sp.csr_array(
                (np.concatenate([w, w]), (np.concatenate([i, jj]), np.concatenate([jj, i]))),
                shape=(graph.n, graph.n),
            )
            member = Graph(a, f"{graph.name} minus {j} edge(s)", _FIELD)
            spectra.append(laplacian_spectrum(member, method=method))
            removed.append(tuple((edges[t][0], edges[t][1]) for t in subset))
    worst = min(range(len(spectra)), key=lambda i: spectra[i].lambda2)
    envelope = Spectrum(
        full.n,
        spectra[worst].lambda2,
        full.lambda_max,
        full.max_degree,
        (min(s.lambda2_bounds[0] for s in spectra), max(s.lambda2_bounds[1] for s in spectra)),
        (
            min(s.lambda_max_bounds[0] for s in spectra),
            max(s.lambda_max_bounds[1] for s in spectra),
        ),
        full.method,
    )
    return LinkFailureFamily(
        k,
        int(lam),
        count,
        "enumeration",
        float(spectra[worst].lambda2),
        removed[worst],
        envelope,
        tuple(spectra),
        tuple(removed),
    )


def _weyl_family(graph, k, full, count, lam, bound_members) -> LinkFailureFamily:
    lo, heavy = weyl_lambda2_bound(graph, k, full)
    if not lo > 0:
        raise GraphError(
            f"enumerating {k} link failure(s) needs sum_(j<={k}) C({graph.n_edges}, j) = "
            f"{count:,} graphs of N = {graph.n}, over the enumeration bound ({bound_members:,} "
            f"graphs, {MAX_FAMILY_WORK:g} s; this one ~{_seconds(count, graph.n):.3g} s), and "
            f"Weyl's bound lambda2 >= lambda2(G) - 2 (sum of the {k} largest weights) = "
            f"{lo:.6g} is vacuous; try a smaller k or a smaller graph",
            field=_FIELD,
        )
    top = full.lambda_max_bounds[1]
    if lo > top:  # cannot happen for lambda2 <= lambda_N; guards a corrupt spectrum
        raise GraphError(f"Weyl's bound {lo:g} exceeds lambda_N = {top:g}", field=_FIELD)
    box = Spectrum.box(graph.n, lo, top, full.max_degree)
    return LinkFailureFamily(k, lam, count, "weyl-box", lo, heavy, box)


def _seconds(count: int, n: int) -> float:
    return count * (_SECONDS_PER_MEMBER + _SECONDS_PER_N3 * float(n) ** 3)

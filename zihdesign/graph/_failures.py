"""Link-failure families: every graph left when any k edges (or fewer) of a graph break.

A design "tolerates k link failures" when it is certified for every member of the
family ``{G - S : S a set of at most k edges of G}``. :func:`link_failure_family`
enumerates the family (the only route: no monotonicity of the theorems' conditions is
assumed, each member's own spectrum is computed with :func:`laplacian_spectrum`), after
checking that the edge connectivity of G exceeds k (otherwise some member is
disconnected and no design can be certified for it) and that the enumeration fits its
budget (:data:`MAX_FAMILY_MEMBERS`, :data:`MAX_FAMILY_WORK`) before any member is built.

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
]

#: Most members a link-failure family is enumerated for (each one an eigensolve and a
#: certificate, ~1-3 ms for N <= 50; the bound keeps a request under a minute).
MAX_FAMILY_MEMBERS = 20_000
#: Longest estimated enumeration, in seconds: each member costs ~0.7 ms of building,
#: validating and certifying plus its dense eigensolve, ~3e-10 N^3 s (measured: the
#: 18,146 members of complete(20) with k = 2 took 12 s).
MAX_FAMILY_WORK = 60.0
_SECONDS_PER_MEMBER = 7e-4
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
    edge_connectivity : int
        Of the full graph (exceeds ``k``).
    members : int
        ``sum_{j<=k} C(E, j)``, the full graph included.
    method : str
        ``"enumeration"``: every member's spectrum was computed.
    worst_lambda2 : float
        The smallest member lambda2 (its estimate).
    worst_member : tuple of (int, int)
        The edges (1-based agents, i < j) whose removal gives it.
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
    edge_connectivity: int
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
        return (
            f"link failures: any {self.k} of the edges (edge connectivity "
            f"{self.edge_connectivity}); {self.members} graphs by {self.method}; worst "
            f"lambda2 = {self.worst_lambda2:.10g} without {lost}"
        )


def _check_k(k: object) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise GraphError(f"must be an integer >= 0 (edges that may fail), got {k!r}", field=_FIELD)
    return int(k)


def _weyl_hint(graph: Graph, k: int, spectrum: Spectrum) -> str:
    # lambda2(G - S) >= lambda2(G) - 2 sum_{e in S} w_e (Weyl; ||w_e a_e a_e^T|| = 2 w_e)
    w = sorted((e[2] for e in graph.edges()), reverse=True)[:k]
    bound = spectrum.lambda2_bounds[0] - 2 * sum(w)
    verdict = "vacuous" if bound <= 0 else "positive, but a box certificate is not implemented"
    return f"Weyl's bound lambda2 >= lambda2(G) - 2 (sum of the {k} largest weights) = {bound:.6g} is {verdict}"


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
        member is disconnected); or the family has more members than the bound, or its
        enumeration an estimated time over :data:`MAX_FAMILY_WORK` seconds (field
        ``design.tolerate_link_failures``; checked before any member is built).
    """
    k = _check_k(k)
    max_members = min(int(max_members), MAX_FAMILY_MEMBERS)
    full = graph.spectrum() if spectrum is None else spectrum
    edges = graph.edges()
    n_e = len(edges)
    count = family_members(n_e, k)
    over = count > max_members or _seconds(count, graph.n) > MAX_FAMILY_WORK
    if over and n_e > _CONNECTIVITY_MAX_EDGES:
        raise GraphError(_over(count, max_members, graph, k, full), field=_FIELD)
    lam = edge_connectivity(graph) if k > 0 else n_e
    if k > 0 and lam <= k:
        raise GraphError(
            f"the graph's edge connectivity is {lam}: removing {lam} edge(s) can disconnect "
            f"it, so no design tolerates {k} link failure(s); tolerate at most {lam - 1} or "
            "add links",
            field=_FIELD,
        )
    if over:
        raise GraphError(_over(count, max_members, graph, k, full), field=_FIELD)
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
            spectra.append(laplacian_spectrum(member, method=full.method))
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


def _seconds(count: int, n: int) -> float:
    return count * (_SECONDS_PER_MEMBER + _SECONDS_PER_N3 * float(n) ** 3)


def _over(count: int, bound: int, graph: Graph, k: int, full: Spectrum) -> str:
    return (
        f"enumerating {k} link failure(s) needs sum_(j<={k}) C({graph.n_edges}, j) = {count:,} "
        f"graphs of N = {graph.n}, over the enumeration bound ({bound:,} graphs, "
        f"{MAX_FAMILY_WORK:g} s; this one ~{_seconds(count, graph.n):.3g} s); "
        f"{_weyl_hint(graph, k, full)}; "
        "try a smaller k or a smaller graph"
    )

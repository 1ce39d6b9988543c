"""Native Python objects in a spec: networkx / numpy / scipy graphs, python-control plants, arrays.

A spec dictionary (or the keyword form ``zihdesign.design(graph=G, plant=sys, T=1.0,
...)``) may hold objects a Python user already has; :func:`native_spec` turns them into
the TOML-shaped tables of docs/spec.md once, before the schema sees them, so that the
Spec (and the TOML text :meth:`Design.spec_toml` records) is the same as if the tables
had been written by hand:

- ``graph``: a :class:`networkx.Graph` (edge attribute ``weight``, default 1), a numpy
  or scipy.sparse adjacency matrix, or a :class:`~zihdesign.graph.Graph`, written as a
  weighted edge list. networkx nodes may be any hashable objects: the node at position
  p of ``G.nodes`` (insertion order) becomes agent p + 1, so ``networkx.star_graph(4)``
  (nodes 0..4, centre 0) is the star with centre agent 1, and row p of the initial
  states belongs to that node.
- ``plant``: a discrete-time ``control.StateSpace`` or ``control.TransferFunction``
  (single input, no direct feedthrough, ``dt`` equal to T or ``True``), written as the
  linear plant's A and B.
- ``initial``: an (N, n) array of initial states (the ``states`` key).
- numpy arrays and scalars anywhere (see :func:`zihdesign.spec._load.plain_data`).

Errors name the field (``graph``, ``plant``, ``initial.states``, ...) and are always
:class:`~zihdesign.errors.SpecError`: an object that is not accepted never reaches
networkx, python-control, numpy or pydantic as an exception of theirs.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign.errors import SpecError, ZihError
from zihdesign.graph import Graph
from zihdesign.plant._linear import LinearPlant
from zihdesign.spec import Spec, load_spec
from zihdesign.spec._load import plain_data

__all__ = [
    "NETWORK_KEYWORDS",
    "SPEC_KEYWORDS",
    "native_spec",
    "spec_from_keywords",
    "spec_or_keywords",
    "to_spec",
]

#: The top-level spec keys that are also keyword arguments of the pipeline functions.
SPEC_KEYWORDS = (
    "name",
    "graph",
    "network",
    "plant",
    "initial",
    "design",
    "dos",
    "simulate",
    "baseline",
    "tuning",
)
#: Keys of ``[network]`` that may be given as keywords of their own.
NETWORK_KEYWORDS = ("T", "K", "levels", "bits")


def _loaded(package: str) -> Any:
    """``package`` if it is imported, else None.

    An object of one of its types (or of a subclass) exists only once it is imported, so
    looking it up here never imports networkx or python-control for a spec without them.
    """
    return sys.modules.get(package)


def _kind(value: Any) -> str:
    t = type(value)
    mod = t.__module__
    return t.__qualname__ if mod in (None, "builtins") else f"{mod}.{t.__qualname__}"


# ============================================================================ graph

_GRAPH_KINDS = (
    "a [graph] table (edges, adjacency or family), a networkx.Graph, a numpy or "
    "scipy.sparse adjacency matrix, or a zihdesign Graph"
)


def _edges_table(g: Graph) -> dict[str, Any]:
    return {"edges": [[i, j, w] for i, j, w in g.edges()]}


def _real_dtype(dtype: Any, where: str, what: str) -> None:
    if np.dtype(dtype).kind not in "biuf":
        raise SpecError(f"{what} must hold real numbers, got dtype {dtype}", field=where)


def _from_matrix(value: Any, where: str) -> dict[str, Any]:
    """A numpy or scipy.sparse adjacency matrix, validated (Assumption A1) and as edges."""
    _real_dtype(value.dtype, where, "the adjacency matrix")
    if value.dtype.kind == "b":
        value = value.astype(np.float64)
    try:
        g = Graph.from_adjacency(value, where=where)
    except ZihError as exc:
        raise SpecError(_message(exc), field=where) from None
    return _edges_table(g)


def _message(exc: ZihError) -> str:
    """The message of a zihdesign error without its ``field:`` prefix."""
    text = str(exc)
    prefix = f"{exc.field}: " if exc.field else ""
    return text[len(prefix):] if prefix and text.startswith(prefix) else text


_REAL_TYPES = (int, float, np.integer, np.floating)


def _bad_weight(w: Any) -> str | None:
    """Why ``w`` is not an edge weight (None when it is one)."""
    if isinstance(w, (bool, np.bool_)) or not isinstance(w, _REAL_TYPES):
        return "weights must be real numbers"
    if not (math.isfinite(w) and w > 0):
        return ("weights must be finite and > 0 (Assumption A1: a nonnegative adjacency; "
                "leave out an edge of weight 0)")
    return None


def _from_networkx(g: Any, nx: Any, where: str) -> dict[str, Any]:
    if g.is_directed():
        raise SpecError(
            "the networkx graph is directed; directed graphs are outside the theory "
            "(Assumption A1 requires an undirected graph): use networkx.Graph, or "
            "G.to_undirected() if the links work both ways",
            field=where,
        )
    if g.is_multigraph():
        raise SpecError(
            "the networkx graph is a multigraph; give one edge per pair of agents (add "
            "parallel edges' weights into one weight)",
            field=where,
        )
    for u, _ in nx.selfloop_edges(g):
        raise SpecError(f"self-loop at node {u!r}; the theory has none", field=where)
    # agents 1..N in the order of G.nodes (insertion order, which networkx keeps)
    index = {node: p + 1 for p, node in enumerate(g.nodes)}
    if len(index) < 2:
        raise SpecError(
            f"a consensus problem needs at least 2 agents, got {len(index)}", field=where
        )
    triples = list(g.edges(data="weight", default=1))
    if not triples:
        raise SpecError("the networkx graph has no edges", field=where)
    weights = [w for _, _, w in triples]
    # exact-type fast path: a 10^6-edge graph is checked without a call per edge
    if not {float, int}.issuperset(map(type, weights)) or not all(
        math.isfinite(w) and w > 0 for w in weights
    ):
        for u, v, w in triples:
            why = _bad_weight(w)
            if why is not None:
                raise SpecError(f"edge ({u!r}, {v!r}) has weight {w!r}; {why}", field=where)
    i = np.fromiter((index[u] for u, _, _ in triples), dtype=np.int64, count=len(triples))
    j = np.fromiter((index[v] for _, v, _ in triples), dtype=np.int64, count=len(triples))
    w = np.asarray(weights, dtype=np.float64)
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    n = len(index)
    adj = sp.csr_array(
        (np.concatenate([w, w]), (np.concatenate([lo, hi]) - 1, np.concatenate([hi, lo]) - 1)),
        shape=(n, n),
    )
    try:
        Graph(adj, "networkx", where)  # Assumption A1 (connected, weights bounded), vectorized
    except ZihError as exc:
        raise SpecError(_message(exc), field=where) from None
    return {"edges": list(map(list, zip(lo.tolist(), hi.tolist(), w.tolist(), strict=True)))}


def graph_table(value: Any, where: str = "graph") -> Any:
    """The ``[graph]`` table of a native graph (edges with weights); tables pass through.

    A mapping is left as it is (the schema checks it), except an ``adjacency`` given as
    a numpy or scipy.sparse matrix, which becomes the same edge list.
    """
    if isinstance(value, Mapping):
        adj = value.get("adjacency")
        if sp.issparse(adj) or (isinstance(adj, np.ndarray) and adj.ndim == 2):
            if "n" in value:
                raise SpecError(
                    "n is implied by the adjacency matrix; remove it", field=f"{where}.n"
                )
            rest = {k: v for k, v in value.items() if k != "adjacency"}
            return {**rest, **_from_matrix(adj, f"{where}.adjacency")}
        return value
    if isinstance(value, Graph):
        return _edges_table(value)
    if sp.issparse(value):
        return _from_matrix(value, where)
    if isinstance(value, np.ndarray):
        if value.ndim != 2:
            raise SpecError(
                f"an adjacency matrix must be square, got an array of shape {value.shape}",
                field=where,
            )
        return _from_matrix(value, where)
    nx = _loaded("networkx")
    if nx is not None and isinstance(value, nx.Graph):  # DiGraph and MultiGraph too
        return _from_networkx(value, nx, where)
    raise SpecError(f"must be {_GRAPH_KINDS}, got {_kind(value)}", field=where)


# ============================================================================ plant

_PLANT_KINDS = (
    "a [plant] table, or a discrete-time control.StateSpace or control.TransferFunction "
    "(single input)"
)
#: Relative tolerance of ``dt == T`` (a dt computed as, e.g., 1/10 against T = 0.1).
_DT_RTOL = 1e-12


def _timebase(system: Any, T: Any, where: str) -> float | None:
    """The plant's sampling period (None for ``dt=True``), checked against T."""
    dt = system.dt
    if dt is True:
        return None
    if dt is None:
        raise SpecError(
            "the system has no timebase (dt=None); give it dt equal to [network] T "
            "(e.g. control.ss(A, B, C, D, dt=T))",
            field=f"{where}.dt",
        )
    dt = float(dt)
    if dt == 0:
        raise SpecError(
            "the system is continuous-time (dt = 0); the theory is for sampled agents "
            "x(k+1) = A x(k) + B u(k): discretize it with the protocol's held input, "
            "control.c2d(sys, T, 'zoh'), or build it with dt=T",
            field=f"{where}.dt",
        )
    if isinstance(T, (int, float)) and not isinstance(T, bool):
        if not math.isclose(dt, float(T), rel_tol=_DT_RTOL, abs_tol=0.0):
            raise SpecError(
                f"the system's sampling period dt = {dt!r} differs from network.T = {T!r}; "
                "they must be equal (or give dt=True)",
                field=f"{where}.dt",
            )
    return dt


def _check_linear(table: dict, T: Any, where: str) -> None:
    """Build the linear plant once, so a bad native plant fails here as a SpecError."""
    t = float(T) if isinstance(T, (int, float)) and not isinstance(T, bool) and T > 0 else 1.0
    try:
        LinearPlant(table["A"], table["B"], T=t if math.isfinite(t) else 1.0)
    except ZihError as exc:
        raise SpecError(_message(exc), field=exc.field or where) from None


def _from_statespace(system: Any, T: Any, where: str) -> tuple[dict, float | None]:
    dt = _timebase(system, T, where)
    A, B, D = np.asarray(system.A), np.asarray(system.B), np.asarray(system.D)
    for name, M in (("A", A), ("B", B), ("D", D)):
        if M.dtype.kind not in "biuf":
            raise SpecError(f"{name} must be real, got dtype {M.dtype}", field=f"{where}.{name}")
    if system.ninputs != 1:
        raise SpecError(
            f"the system has {system.ninputs} inputs; the theory is single-input (B one column)",
            field=f"{where}.B",
        )
    if np.any(D != 0):
        raise SpecError(
            f"the system has a direct feedthrough D = {D.tolist()}; the theory excludes it "
            "(the agents are x(k+1) = A x(k) + B u(k), and only the states enter the "
            "protocol)",
            field=f"{where}.D",
        )
    table = {"type": "linear", "A": A.tolist(), "B": B[:, 0].tolist()}
    _check_linear(table, T, where)
    return table, dt


def _from_transfer_function(system: Any, T: Any, where: str) -> tuple[dict, float | None]:
    dt = _timebase(system, T, where)
    if system.ninputs != 1 or system.noutputs != 1:
        raise SpecError(
            f"the transfer function has {system.ninputs} inputs and {system.noutputs} outputs; "
            "give a single-input single-output one",
            field=where,
        )
    num = np.atleast_1d(np.asarray(system.num[0][0]))
    den = np.atleast_1d(np.asarray(system.den[0][0]))
    for name, c in (("numerator", num), ("denominator", den)):
        if c.dtype.kind not in "biuf" or not np.all(np.isfinite(c)):
            raise SpecError(f"the {name} must have real finite coefficients", field=where)
    num = np.trim_zeros(num.astype(np.float64), "f")
    den = np.trim_zeros(den.astype(np.float64), "f")
    if den.size == 0:
        raise SpecError("the denominator is zero", field=where)
    r = den.size - 1
    if num.size - 1 > r:
        raise SpecError(
            "the transfer function is improper (numerator degree above the denominator's)",
            field=where,
        )
    if num.size - 1 == r:
        raise SpecError(
            f"the transfer function has a direct feedthrough D = {num[0] / den[0]:g} "
            "(numerator and denominator of equal degree); the theory excludes it",
            field=where,
        )
    # the controllable canonical form (99) of the denominator: z^r + a_r z^(r-1) + ... + a_1
    # has companion last row [-a_1, ..., -a_r] and B = e_r
    a = (den[1:] / den[0])[::-1]
    try:
        plant = LinearPlant.from_canonical(a, T=1.0)
    except ZihError as exc:
        raise SpecError(_message(exc), field=where) from None
    table = {"type": "linear", "A": plant.A.tolist(), "B": plant.B.tolist()}
    _check_linear(table, T, where)
    return table, dt


def plant_table(value: Any, T: Any = None, where: str = "plant") -> tuple[Any, float | None]:
    """The ``[plant]`` table of a python-control system and its sampling period.

    Returns the table (a mapping passes through, a linear one with numpy A or B is
    checked here) and the system's ``dt`` (None when it has none or is a table).
    """
    if isinstance(value, Mapping):
        native = any(isinstance(v, (np.ndarray, np.generic)) for v in value.values())
        if native and value.get("type") == "linear" and "A" in value and "B" in value:
            table = plain_data(value, where)
            _check_linear(table, T, where)
            return table, None
        return value, None
    control = _loaded("control")
    if control is not None:
        if isinstance(value, control.StateSpace):
            return _from_statespace(value, T, where)
        if isinstance(value, control.TransferFunction):
            return _from_transfer_function(value, T, where)
    raise SpecError(f"must be {_PLANT_KINDS}, got {_kind(value)}", field=where)


# ============================================================================ initial


def initial_table(value: Any, where: str = "initial") -> Any:
    """``{"states": ...}`` of an (N, n) array or list of rows; tables pass through."""
    if isinstance(value, Mapping):
        return value
    if isinstance(value, (np.ndarray, list, tuple)):
        field = f"{where}.states"
        if isinstance(value, np.ndarray):
            arr = value
        else:
            rows = plain_data(value, field)
            try:
                arr = np.array(rows, dtype=np.float64)
            except (TypeError, ValueError, OverflowError):
                raise SpecError(
                    "must be an (N, n) array of real numbers (a list of equal-length rows "
                    "of numbers)",
                    field=field,
                ) from None
            if any(isinstance(v, bool) for row in rows if isinstance(row, list) for v in row):
                raise SpecError("must hold real numbers, got booleans", field=field)
        _real_dtype(arr.dtype, field, "the initial states")
        if arr.ndim != 2:
            raise SpecError(
                f"must be an (N, n) array (a row of n states per agent), got shape {arr.shape}",
                field=field,
            )
        return {"states": plain_data(arr, field)}
    raise SpecError(
        f"must be an [initial] table or an (N, n) array of initial states, got {_kind(value)}",
        field=where,
    )


# ============================================================================ the spec


def native_spec(data: Mapping[str, Any]) -> dict[str, Any]:
    """A spec dictionary with every native object as its TOML-shaped table.

    Parameters
    ----------
    data : mapping
        A spec dictionary whose ``graph``, ``plant``, ``initial`` and any number may be
        native objects (see the module docstring).

    Returns
    -------
    dict
        Plain lists, numbers, strings and tables, ready for :func:`~zihdesign.load_spec`.
        When ``[network] T`` is left out and the plant has a sampling period, T is the
        plant's ``dt``.

    Raises
    ------
    SpecError
        An object of a kind not accepted, or one that the theory excludes; the message
        names the field.
    """
    out = dict(data)
    network = out.get("network")
    T = network.get("T") if isinstance(network, Mapping) else None
    if isinstance(T, (np.integer, np.floating)):
        T = T.item()
    if out.get("graph") is not None:
        out["graph"] = graph_table(out["graph"])
    if out.get("plant") is not None:
        out["plant"], dt = plant_table(out["plant"], T)
        if dt is not None and T is None and (network is None or isinstance(network, Mapping)):
            # the plant knows its sampling period: [network] T may be left out
            out["network"] = {**(network or {}), "T": dt}
    if out.get("initial") is not None:
        out["initial"] = initial_table(out["initial"])
    return plain_data(out, "")


def to_spec(spec: Spec | str | Path | Mapping[str, Any]) -> Spec:
    """A :class:`~zihdesign.spec.Spec` from a Spec, a path, TOML text or a (native) dict."""
    if isinstance(spec, Spec):
        return spec
    if isinstance(spec, Mapping):
        return load_spec(native_spec(spec))
    if isinstance(spec, (str, Path)):
        return load_spec(spec)
    raise SpecError(
        "a spec is a path, TOML text, a dict, a Spec or a Problem (or give the spec as "
        f"keywords: graph=, T=, K=, plant=, initial=, ...), got {_kind(spec)}",
        field="spec",
    )


def spec_from_keywords(**keywords: Any) -> dict[str, Any]:
    """The spec dictionary of the keyword form (keywords that are None are left out).

    ``T``, ``K``, ``levels`` and ``bits`` are keys of the ``[network]`` table (merged
    with a ``network`` keyword); every other keyword is the top-level table of its name.
    """
    unknown = [k for k in keywords if k not in SPEC_KEYWORDS and k not in NETWORK_KEYWORDS]
    if unknown:
        raise SpecError(
            f"unknown spec keyword(s) {', '.join(unknown)}; valid: "
            + ", ".join((*SPEC_KEYWORDS, *NETWORK_KEYWORDS)),
            field="spec",
        )
    out: dict[str, Any] = {k: v for k, v in keywords.items() if k in SPEC_KEYWORDS and v is not None}
    extra = {k: keywords[k] for k in NETWORK_KEYWORDS if keywords.get(k) is not None}
    if extra:
        network = out.get("network", {})
        if not isinstance(network, Mapping):
            raise SpecError(
                f"must be a table (a dict), got {_kind(network)}", field="network"
            )
        twice = [k for k in extra if k in network]
        if twice:
            raise SpecError(
                f"{', '.join(twice)} given both as a keyword and in network=", field="network"
            )
        out["network"] = {**network, **extra}
    return out


def spec_or_keywords(spec: Any, who: str, **keywords: Any) -> Any:
    """``spec``, or the spec dictionary of the keywords; both or neither is an error."""
    given = {k: v for k, v in keywords.items() if v is not None}
    if spec is not None:
        if given:
            raise SpecError(
                f"{who}() takes a spec or spec keywords, not both (got a spec and "
                f"{', '.join(f'{k}=' for k in given)})",
                field="spec",
            )
        return spec
    if not given:
        raise SpecError(
            f"{who}() needs a spec (a path, TOML text, dict, Spec or Problem) or the spec "
            "as keywords (graph=, T=, K=, plant=, initial=, design=, dos=, ...)",
            field="spec",
        )
    return spec_from_keywords(**given)

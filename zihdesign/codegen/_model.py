"""What the exported C agent is made of: the protocol's numbers, checked and tabulated once.

:class:`AgentModel` gathers the plain objects the generator is given (the
:class:`~zihdesign.ProtocolParameters`, the Laplacian, the canonical form of a linear
plant or the ESO settings of a strict-feedback one) and turns them into exactly the
float64 numbers the Python engines use:

- the coupling ``cT L`` as CSR rows, built by the very calls of the linear engine
  (:func:`zihdesign.graph.validate_laplacian`, ``operator``, then
  :func:`zihdesign.protocol.coupling_operator`), so each agent sums its row in the
  order ``L chi`` is summed in Python;
- the scaling ``beta(n) = beta0 exp(n log gamma1)`` tabulated by
  :func:`zihdesign.protocol.scaling` (numpy's ``exp``: libm's may differ in the last
  bit, which is why the compiled kernel tabulates it too) for every update count up to
  the one where ``beta`` falls below the engine's ``BETA_FLOOR``, the lowest resolution
  floor there is, so every floor a host can ask for is inside the table.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from zihdesign.errors import SpecError
from zihdesign.graph import validate_laplacian
from zihdesign.parameters import ProtocolParameters
from zihdesign.protocol import coupling_operator, log_zoom_rate, scaling
from zihdesign.protocol._quantizer import _HALF_DOWN
from zihdesign.sim import DIVERGENCE_THRESHOLD
from zihdesign.sim._linear_loop import BETA_FLOOR, RESOLUTION_ULPS

__all__ = ["BETA_TABLE_MAX", "BITS_MAX", "AgentModel"]

#: Widest symbol the C library sends: 31 bits, so that every symbol, and the code
#: ``2^31 - 1`` of the two's complement field, fits the 32 bits C99 guarantees a ``long``.
BITS_MAX = 31
#: Most entries of the beta table (8 bytes each in the library's read-only data).
BETA_TABLE_MAX = 1 << 20


def _field(name: str) -> str:
    return f"export.{name}"


def _finite_array(value: Any, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SpecError(f"expected real numbers ({exc})", field=_field(name)) from None
    if shape is not None and arr.shape != shape:
        raise SpecError(f"must have shape {shape}, got {arr.shape}", field=_field(name))
    if not np.all(np.isfinite(arr)):
        raise SpecError("must be finite", field=_field(name))
    return arr


@dataclass(frozen=True)
class AgentModel:
    """The numbers of one exported agent library (every agent of the network shares them).

    Attributes
    ----------
    kind : str
        ``"linear"`` (Section IV agents: the library carries each agent's plant model)
        or ``"strict-feedback"`` (the library is the sampled controller: ESO + protocol).
    n : int
        Agents in the network.
    r : int
        Plant order (states per agent).
    K, bits : int
        Quantizer range (symbols ``-K..K``) and bits of one symbol.
    cT : float
        ``c T``, folded into the coupling rows.
    rows : tuple of tuple of (int, float)
        Agent i's CSR row of ``cT L`` (linear designs; of ``L`` for strict-feedback
        ones, whose input is ``-c (L chi)_i``): (column, coefficient) in index order.
    k : tuple of float
        ``k_1..k_{r-1}`` of (16) (linear designs; ``k_r = 1``).
    P, P_inv : tuple of tuple of float
        ``x_c = P x`` and back (linear designs).
    beta : tuple of float
        ``beta(n)``, ``n = 0..len-1`` (numpy's ``exp``; linear designs: strict-feedback
        agents compute ``max(beta0 exp(n log gamma1), sqrt(eps))`` with the C library's
        ``exp``, as the simulator's compiled code does).
    log_rate : float
        ``log gamma1``.
    params : ProtocolParameters
    eso : dict or None
        Strict-feedback designs: ``eps``, ``l``, ``M``, ``k`` and the sampling of the
        controller (:func:`zihdesign.codegen.eso_inputs`).
    """

    kind: str
    n: int
    r: int
    K: int
    bits: int
    cT: float
    rows: tuple[tuple[tuple[int, float], ...], ...]
    k: tuple[float, ...]
    P: tuple[tuple[float, ...], ...]
    P_inv: tuple[tuple[float, ...], ...]
    beta: tuple[float, ...]
    log_rate: float
    params: ProtocolParameters
    eso: dict | None = None

    @property
    def neighbours(self) -> tuple[tuple[int, ...], ...]:
        """Agent i's neighbours: the off-diagonal columns of its row, in index order."""
        return tuple(tuple(j for j, _ in row if j != i) for i, row in enumerate(self.rows))

    @property
    def max_degree(self) -> int:
        """Most neighbours of any agent."""
        return max((len(nb) for nb in self.neighbours), default=0)

    @property
    def datagram_bytes(self) -> int:
        """Header (attempt uint32, sender uint16) plus the payload's whole bytes."""
        return 6 + (self.bits + 7) // 8

    @property
    def nmax_limit(self) -> int:
        """The largest resolution floor the table serves (``len(beta) - 2``)."""
        return len(self.beta) - 2

    @property
    def divergence_threshold(self) -> float:
        """The linear engines' divergence guard: ``|x| >`` this stops a run."""
        return float(DIVERGENCE_THRESHOLD)

    @property
    def resolution_ulps(self) -> float:
        """``RESOLUTION_ULPS`` of the engine's resolution floor."""
        return float(RESOLUTION_ULPS)

    @property
    def beta_floor(self) -> float:
        """``BETA_FLOOR`` of the engine's resolution floor."""
        return float(BETA_FLOOR)

    @property
    def half_down(self) -> float:
        """The quantizer's ``nextafter(1/2, 0)``."""
        return float(_HALF_DOWN)

    @classmethod
    def build(
        cls,
        params: ProtocolParameters,
        laplacian: Any,
        *,
        canonical: Any = None,
        eso: dict | None = None,
    ) -> AgentModel:
        """Check the plain inputs and compute every number of the library.

        Parameters
        ----------
        params : ProtocolParameters
            The design's parameters (``T, c, K, beta0, one_minus_gamma1, k``).
        laplacian : array_like, scipy.sparse matrix or Graph-like
            The network's Laplacian (validated as the linear engine does).
        canonical : object, optional
            A linear plant's canonical form: attributes ``a``, ``P`` and ``P_inv``
            (``x_c = P x``). Exactly one of ``canonical`` and ``eso`` is given.
        eso : dict, optional
            A strict-feedback design's controller (:func:`zihdesign.codegen.eso_inputs`).

        Raises
        ------
        SpecError
            A field is malformed, ``gamma1 > 1`` (the scaling grows: no finite table),
            ``K`` needs more than :data:`BITS_MAX` bits, or the beta table would exceed
            :data:`BETA_TABLE_MAX` entries; the message names the field.
        """
        if not isinstance(params, ProtocolParameters):
            raise SpecError(f"expected ProtocolParameters, got {type(params).__name__}",
                            field=_field("parameters"))
        if (canonical is None) == (eso is None):
            raise SpecError("give exactly one of a linear plant's canonical form and a "
                            "strict-feedback design's ESO settings", field=_field("plant"))
        if params.bits > BITS_MAX:
            raise SpecError(
                f"K = {params.K} needs {params.bits} bits per symbol; the C library sends "
                f"at most {BITS_MAX} bits (K <= {2 ** (BITS_MAX - 1) - 1})",
                field=_field("K"),
            )
        if params.one_minus_gamma1 < 0:
            raise SpecError(
                f"gamma1 = 1 - ({params.one_minus_gamma1:g}) > 1: the scaling grows without "
                "bound, no finite table serves it; give gamma1 <= 1",
                field=_field("gamma1"),
            )
        if not params.beta0 > 0:
            raise SpecError(f"must be > 0, got {params.beta0!r}", field=_field("beta0"))
        lap = validate_laplacian(laplacian, field=_field("laplacian"))
        # The engine's operator and coupling calls, so the rows are its CSR rows.
        rows = _rows(coupling_operator(lap.operator(0), params.c * params.T))
        lg = log_zoom_rate(params.one_minus_gamma1)
        if canonical is not None:
            beta = _beta_table(params.beta0, lg)
            missing = [a for a in ("a", "P", "P_inv") if not hasattr(canonical, a)]
            if missing:
                raise SpecError(f"the canonical form needs a, P and P_inv; missing "
                                f"{', '.join(missing)}", field=_field("canonical"))
            a = _finite_array(canonical.a, "canonical.a")
            r = int(a.shape[0]) if a.ndim == 1 else 0
            if r < 1:
                raise SpecError("must be a vector of at least one entry", field=_field("canonical.a"))
            P = _finite_array(canonical.P, "canonical.P", (r, r))
            P_inv = _finite_array(canonical.P_inv, "canonical.P_inv", (r, r))
            k = _finite_array(params.k, "parameters.k", (r - 1,))
            return cls("linear", lap.n, r, params.K, params.bits, params.c * params.T, rows,
                       tuple(float(v) for v in k), _mat(P), _mat(P_inv), beta, lg, params)
        assert eso is not None
        r = int(eso["r"])
        k = _finite_array(params.k, "parameters.k", (r - 1,))
        # the strict-feedback input (39) is -c (L chi)_i: L's own rows, c applied after
        rows_l = _rows(lap.operator(0))
        eye = tuple(tuple(1.0 if i == j else 0.0 for j in range(r)) for i in range(r))
        return cls("strict-feedback", lap.n, r, params.K, params.bits, params.c * params.T,
                   rows_l, tuple(float(v) for v in k), eye, eye, (params.beta0, params.beta0),
                   lg, params, dict(eso))


def _rows(M: Any) -> tuple[tuple[tuple[int, float], ...], ...]:
    """The CSR rows of ``M`` as (column, value) in index order."""
    return tuple(
        tuple((int(M.indices[jj]), float(M.data[jj]))
              for jj in range(int(M.indptr[i]), int(M.indptr[i + 1])))
        for i in range(M.shape[0])
    )


def _mat(m: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in m)


def _beta_table(beta0: float, lg: float) -> tuple[float, ...]:
    """``beta(n)`` for ``n = 0 .. nmax(BETA_FLOOR) + 1`` by numpy, as the engines read it.

    The largest floor index the engine can reach is the one of ``BETA_FLOOR`` (the
    floor is ``max(..., BETA_FLOOR)``), and an agent reads ``beta(nmax + 1)`` after its
    last update: so the table ends one past the last ``n`` with ``beta(n) >= BETA_FLOOR``.
    """
    if lg == 0.0:  # gamma1 = 1: beta never moves, the engine has no floor
        return (float(beta0), float(beta0))
    if beta0 < BETA_FLOOR:
        last = -1
    else:
        last = math.floor(math.log(BETA_FLOOR / beta0) / lg)
    if last + 2 > BETA_TABLE_MAX:
        raise SpecError(
            f"the scaling needs {last + 2:,} table entries to reach the resolution floor "
            f"(gamma1 = 1 - {-lg:.3g}); the C library carries at most {BETA_TABLE_MAX:,}",
            field=_field("gamma1"),
        )
    size = max(last, 0) + 8
    while True:
        tab = scaling(beta0, lg, np.arange(size, dtype=np.int64))
        # Settle the estimate on the table itself: the last n with beta(n) >= BETA_FLOOR.
        ok = np.flatnonzero(tab >= BETA_FLOOR)
        last = int(ok[-1]) if ok.size else -1
        if last + 2 <= size:
            break
        size *= 2
    if last + 2 > BETA_TABLE_MAX:
        raise SpecError(
            f"the scaling needs {last + 2:,} table entries to reach the resolution floor "
            f"(gamma1 = 1 - {-lg:.3g}); the C library carries at most {BETA_TABLE_MAX:,}",
            field=_field("gamma1"),
        )
    return tuple(float(v) for v in tab[: last + 2])


def c_double(x: float) -> str:
    """A C99 hexadecimal literal of the double ``x``: exact, whatever the C library's strtod."""
    v = float(x)
    if not math.isfinite(v):
        raise SpecError(f"cannot write the non-finite number {v!r} into C", field=_field("number"))
    return v.hex()


def c_doubles(values: Sequence[float], per_line: int = 4, indent: str = "    ") -> str:
    """Comma-separated hex literals, ``per_line`` a line."""
    items = [c_double(v) for v in values]
    if not items:
        return indent + "0x0p+0"
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return ",\n".join(indent + ln for ln in lines)

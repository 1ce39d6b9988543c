"""Protocol parameters (c, gamma1, K, beta0, C_h, eps0, k) shared by every stage."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from zihdesign.errors import SpecError
from zihdesign.protocol._quantizer import bits_for_levels

__all__ = ["ProtocolParameters"]


def _finite(name: str, v, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SpecError(f"must be a number, got {v!r}", field=name)
    v = float(v)
    if not math.isfinite(v):
        raise SpecError(f"must be finite, got {v!r}", field=name)
    if positive and v <= 0:
        raise SpecError(f"must be > 0, got {v!r}", field=name)
    return v


@dataclass(frozen=True)
class ProtocolParameters:
    """A complete parameter set of the zooming-in-and-holding protocol.

    ``one_minus_gamma1`` is the authoritative form of gamma1: on large graphs
    ``1 - gamma1`` can be 1e-20, far below what a double near 1 can hold, so
    ``gamma1`` itself is only a convenience (``1 - one_minus_gamma1`` rounded).

    Attributes
    ----------
    T : float
        Sampling period in seconds.
    K : int
        Quantizer range: 2K + 1 levels (20).
    c : float
        Consensus gain.
    one_minus_gamma1 : float
        1 - gamma1, the zooming rate of the scaling function (82).
    beta0 : float
        Initial scaling beta(0).
    C_h : float
        Claimed bound on max_i ``|h_i(0)|``.
    k : tuple of float
        h = k_1 x_1 + ... + k_{r-1} x_{r-1} + x_r (k_r = 1 is implied).
    eps0 : float or None
        The eps0 of (98) for Theorems 2/3; None for Theorem 1.
    """

    T: float
    K: int
    c: float
    one_minus_gamma1: float
    beta0: float
    C_h: float
    k: tuple[float, ...] = field(default_factory=tuple)
    eps0: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "T", _finite("network.T", self.T, positive=True))
        if isinstance(self.K, bool) or not isinstance(self.K, int) or self.K < 1:
            raise SpecError(f"must be an integer >= 1, got {self.K!r}", field="network.K")
        object.__setattr__(self, "c", _finite("design.c", self.c))
        object.__setattr__(
            self, "one_minus_gamma1", _finite("design.gamma1", self.one_minus_gamma1)
        )
        object.__setattr__(self, "beta0", _finite("design.beta0", self.beta0))
        object.__setattr__(self, "C_h", _finite("initial.C_h", self.C_h))
        object.__setattr__(self, "k", tuple(_finite("design.k", v) for v in self.k))
        if self.eps0 is not None:
            object.__setattr__(self, "eps0", _finite("design.eps0", self.eps0))

    @property
    def gamma1(self) -> float:
        """gamma1 = 1 - one_minus_gamma1 (rounded to double)."""
        return 1.0 - self.one_minus_gamma1

    @property
    def levels(self) -> int:
        """Quantization levels 2K + 1."""
        return 2 * self.K + 1

    @property
    def bits(self) -> int:
        """Bits per link and attempt, ceil(log2(2K + 1))."""
        return bits_for_levels(self.levels)

    def transmissions_to_shrink(self, factor: float = 1e3) -> float:
        """Successful transmissions for beta to shrink by ``factor``: ceil(ln f / -ln gamma1)."""
        d = self.one_minus_gamma1
        if not 0 < d < 1:
            return math.inf
        return float(math.ceil(math.log(factor) / -math.log1p(-d)))

    def replace(self, **changes) -> ProtocolParameters:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-ready dict (the ``parameters`` block of design.json)."""
        return {
            "T": self.T,
            "K": self.K,
            "levels": self.levels,
            "bits": self.bits,
            "c": self.c,
            "gamma1": self.gamma1,
            "one_minus_gamma1": self.one_minus_gamma1,
            "beta0": self.beta0,
            "C_h": self.C_h,
            "eps0": self.eps0,
            "k": list(self.k),
        }

    @classmethod
    def from_dict(cls, d: dict) -> ProtocolParameters:
        """Inverse of :meth:`to_dict` (``one_minus_gamma1`` wins over ``gamma1``)."""
        omg = d.get("one_minus_gamma1")
        if omg is None:
            omg = 1.0 - float(d["gamma1"])
        return cls(
            T=d["T"],
            K=int(d["K"]),
            c=d["c"],
            one_minus_gamma1=omg,
            beta0=d["beta0"],
            C_h=d["C_h"],
            k=tuple(d.get("k", ())),
            eps0=d.get("eps0"),
        )

    def __repr__(self) -> str:
        eps = "" if self.eps0 is None else f", eps0={self.eps0:.6g}"
        return (
            f"ProtocolParameters(T={self.T:g}, K={self.K}, c={self.c:.6g}, "
            f"gamma1=1-{self.one_minus_gamma1:.6g}, beta0={self.beta0:.6g}, C_h={self.C_h:.6g}{eps})"
        )

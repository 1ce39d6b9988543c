"""The result of a gain choice."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from zihdesign.gains._common import fmt

__all__ = ["GainChoice"]


@dataclass(frozen=True)
class GainChoice:
    """Gains together with the poles they place and how they were chosen.

    Attributes
    ----------
    k : tuple of float
        ``k_1, ..., k_{r-1}`` (k_r = 1 is implicit).
    poles : tuple of float or complex
        Eigenvalues of A~ in (132) (roots of ``s^(r-1) + k_{r-1} s^(r-2) + ... + k_1``),
        sorted.
    method : str
        ``"place"``, ``"optimize"`` or ``"acker"``.
    criterion_value : float or None
        Value of :attr:`criterion` at ``k``, when one was evaluated.
    criterion : str or None
        What :attr:`criterion_value` measures, e.g. ``"C_h = max_i |h_i(0)| over 5 states"``.
    """

    k: tuple[float, ...]
    poles: tuple[Any, ...]
    method: str
    criterion_value: float | None = None
    criterion: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "k", tuple(float(v) + 0.0 for v in self.k))
        poles = []
        for p in self.poles:
            c = complex(p)
            poles.append(c.real if c.imag == 0 else c)
        object.__setattr__(self, "poles", tuple(poles))
        if self.criterion_value is not None:
            object.__setattr__(self, "criterion_value", float(self.criterion_value))

    @property
    def k_array(self) -> np.ndarray:
        """``k`` as a float array."""
        return np.asarray(self.k, dtype=np.float64)

    def to_dict(self) -> dict:
        """JSON-ready dict; a complex pole is written as ``[re, im]``."""
        return {
            "k": list(self.k),
            "poles": [p if isinstance(p, float) else [p.real, p.imag] for p in self.poles],
            "method": self.method,
            "criterion": self.criterion,
            "criterion_value": self.criterion_value,
        }

    @classmethod
    def from_dict(cls, d: dict) -> GainChoice:
        """Inverse of :meth:`to_dict`."""
        poles = [complex(p[0], p[1]) if isinstance(p, (list, tuple)) else p for p in d["poles"]]
        return cls(
            k=tuple(d["k"]),
            poles=tuple(poles),
            method=d["method"],
            criterion_value=d.get("criterion_value"),
            criterion=d.get("criterion"),
        )

    def __repr__(self) -> str:
        extra = ""
        if self.criterion_value is not None:
            extra = f", criterion={self.criterion_value:.6g}"
        return (
            f"GainChoice(k={fmt(self.k)}, poles={fmt(np.asarray(self.poles))}, "
            f"method={self.method!r}{extra})"
        )

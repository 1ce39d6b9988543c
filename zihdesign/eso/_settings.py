"""The ESO settings one simulation uses: eps, the gains l and the saturation bounds M."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from zihdesign.errors import SpecError
from zihdesign.gains import validate_eso_gains

__all__ = ["EsoSettings"]


@dataclass(frozen=True)
class EsoSettings:
    """eps, l and M of the extended state observer (10)-(11), frozen for a simulation.

    Attributes
    ----------
    eps : float
        The observer's time-scale parameter (Remark 3: found by a line search, not
        certified by the theorems).
    l : tuple of float
        ESO gains ``l_1, ..., l_{r+1}`` (roots of ``s^(r+1) + l_1 s^r + ... + l_{r+1}``
        in the open left half plane).
    M : tuple of float
        Saturation bounds of ``rho_hat_1, ..., rho_hat_r`` and of the estimate of F.
    source : str
        Where the values come from (``"design.extras.eso"``, ``"spec"``, ...), recorded
        in simulation.json.
    """

    eps: float
    l: tuple[float, ...]  # noqa: E741
    M: tuple[float, ...]
    source: str = ""

    def __post_init__(self) -> None:
        eps = float(self.eps)
        if not (math.isfinite(eps) and eps > 0):
            raise SpecError(f"eps must be a finite number > 0, got {self.eps!r}", field="design.eps")
        object.__setattr__(self, "eps", eps)
        object.__setattr__(self, "l", tuple(float(v) for v in self.l))
        object.__setattr__(self, "M", tuple(float(v) for v in self.M))
        object.__setattr__(self, "source", str(self.source))
        validate_eso_gains(list(self.l))

    @property
    def r(self) -> int:
        """The relative degree the settings are for (``len(l) - 1``)."""
        return len(self.l) - 1

    def check(self, r: int) -> EsoSettings:
        """Raise :class:`~zihdesign.errors.SpecError` unless l and M have r + 1 entries."""
        if len(self.l) != r + 1:
            raise SpecError(f"l needs r + 1 = {r + 1} entries, got {len(self.l)}", field="design.l")
        if len(self.M) != r + 1:
            raise SpecError(f"M needs r + 1 = {r + 1} entries, got {len(self.M)}", field="design.M")
        return self

    def with_eps(self, eps: float, source: str) -> EsoSettings:
        """The same l and M with another eps (e.g. a verification override)."""
        return EsoSettings(eps, self.l, self.M, source)

    def to_dict(self) -> dict[str, Any]:
        """``{"eps", "l", "M", "source"}`` (JSON-ready; simulation.json's ``eso``)."""
        return {"eps": self.eps, "l": list(self.l), "M": list(self.M), "source": self.source}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str | None = None) -> EsoSettings:
        """Inverse of :meth:`to_dict` (``source`` overrides the stored one)."""
        l: Sequence[float] = d["l"]  # noqa: E741
        return cls(
            float(d["eps"]), tuple(l), tuple(d["M"]), d.get("source", "") if source is None else source
        )

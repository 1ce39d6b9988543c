"""The Feng-Ishii baseline's conditions as the paper restates them, checked for a table.

Section V-B restates the zooming-in/zooming-out scheme: (125) asks ``0 < gamma1 < 1``
and ``gamma2 > 1``; (130) asks that ``A - lambda_i B K_c`` be Schur for every nonzero
Laplacian eigenvalue; Remark 8 bounds the tolerable DoS level by
``-ln gamma1 / (ln gamma2 - ln gamma1)``. One condition follows directly from (124):
during a loss the estimate runs open loop, ``xhat(k+1) = A xhat(k)``, so the innovation
``x - A xhat`` grows like ``A^k`` while ``beta`` grows like ``gamma2^k``: unless
``gamma2 > rho(A)`` the quantizer argument grows over a long enough loss run. The
results are :class:`~zihdesign.theorems.Condition` rows, as in the certificates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from zihdesign._core.fmt import number
from zihdesign.errors import SpecError
from zihdesign.theorems._certify import Condition

__all__ = ["BaselineCheck", "check_baseline", "feng_ishii_level_bound"]

_DERIVED = "follows from (124), (125): open-loop estimate during losses"


def feng_ishii_level_bound(gamma1: float, gamma2: float) -> float:
    """The tolerable DoS level of Feng and Ishii quoted in Remark 8.

    ``1/T_D + T/tau_D < -ln gamma1 / (ln gamma2 - ln gamma1)``; this returns the right
    side (``0 < gamma1 < 1 < gamma2``).
    """
    return -math.log(gamma1) / (math.log(gamma2) - math.log(gamma1))


def _row(name: str, equation: str, value: float, rel: str, bound: float, *, note: str = "",
         origin: str = "paper", scale: float | None = None) -> Condition:
    margin = bound - value if rel in ("<", "<=") else value - bound
    holds = bool(value < bound if rel == "<" else value > bound) if math.isfinite(margin) \
        else False
    s = abs(bound) if scale is None else scale
    return Condition(name=name, equation=equation, value=float(value), bound=float(bound),
                     relation=rel, margin=float(margin), holds=holds, note=note, origin=origin,
                     rel_margin=float(margin / s) if s > 0 else float(margin), strict=True)


@dataclass(frozen=True)
class BaselineCheck:
    """The baseline's conditions for one ``[baseline]`` table (:func:`check_baseline`).

    Attributes
    ----------
    conditions : tuple of Condition
        Every condition, in the paper's order; ``origin`` is ``"paper"`` for the ones
        the paper states and names the equations for the one that follows from them.
    """

    conditions: tuple[Condition, ...]

    @property
    def holds(self) -> bool:
        """Whether every condition holds."""
        return all(c.holds for c in self.conditions)

    @property
    def failed(self) -> tuple[Condition, ...]:
        """The conditions that do not hold."""
        return tuple(c for c in self.conditions if not c.holds)

    def lines(self) -> list[str]:
        """One printable line per condition, then the verdict."""
        out = []
        for c in self.conditions:
            mark = "ok" if c.holds else "FAIL"
            star = "" if c.origin == "paper" else " *"
            out.append(f"baseline check {mark:4} {c.equation:9} {c.name}: "
                       f"{number(c.value, 6)} {c.relation} {number(c.bound, 6)}, margin "
                       f"{number(c.margin, 3)}{star}" + (f" [{c.note}]" if c.note else ""))
        bad = ", ".join(c.equation for c in self.failed)
        out.append("baseline check: " + ("all conditions met" if self.holds
                                         else f"NOT met: {bad}"))
        if any(c.origin != "paper" for c in self.conditions):
            out.append(f"  * not stated by the paper; {_DERIVED}")
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (``holds`` and ``conditions``)."""
        return {"holds": self.holds, "conditions": [c.to_dict() for c in self.conditions]}

    @classmethod
    def from_dict(cls, d: dict) -> BaselineCheck:
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(Condition.from_dict(c) for c in d["conditions"]))

    def __repr__(self) -> str:
        bad = ", ".join(c.equation for c in self.failed)
        return (f"BaselineCheck(holds={self.holds}" + (f", failed={bad}" if bad else "")
                + f", conditions={len(self.conditions)})")


def _matrix(value: Any, name: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SpecError(f"expected an array of real numbers, got {value!r}", field=name) from None
    if not np.all(np.isfinite(m)):
        raise SpecError("must be finite", field=name)
    return m


def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise SpecError(f"expected a real number, got {value!r}", field=name)
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise SpecError(f"must be a finite number > 0, got {value!r}", field=name)
    return v


def check_baseline(
    A: Any,
    B: Any,
    laplacian: Any,
    *,
    Kc: Any,
    gamma1: float,
    gamma2: float,
    dos_level: float | None = None,
    observed_level: float | None = None,
) -> BaselineCheck:
    """Check a Feng-Ishii ``[baseline]`` table against the conditions the paper restates.

    Parameters
    ----------
    A : array_like, shape (r, r)
        Agent state matrix of (99).
    B : array_like, shape (r,) or (r, 1)
        Input matrix.
    laplacian : array_like, scipy.sparse matrix or Graph
        Laplacian of the undirected graph (its nonzero eigenvalues are used).
    Kc : array_like, shape (r,)
        Feedback gain of (130).
    gamma1, gamma2 : float
        Zoom-in and zoom-out rates of (125), both ``> 0`` (the check reports, rather
        than refuses, values outside ``0 < gamma1 < 1 < gamma2``).
    dos_level : float, optional
        The attack's long-run fraction of failed attempts, compared with Remark 8's
        bound (it stands for ``1/T_D + T/tau_D``); omitted when None.
    observed_level : float, optional
        The failed fraction of the simulated attempts, shown beside it (a finite list of
        failed instants has long-run level 0 however dense it is over a short horizon).

    Returns
    -------
    BaselineCheck
        Conditions ``gamma1 > 0``, ``gamma1 < 1``, ``gamma2 > 1`` (125),
        ``max_i rho(A - lambda_i B Kc) < 1`` (130), ``gamma2 > rho(A)`` (from (124)) and,
        with ``dos_level``, Remark 8.

    Raises
    ------
    SpecError
        Shapes that do not match, or ``gamma1`` / ``gamma2`` not finite and positive.
    """
    Am = _matrix(A, "A")
    if Am.ndim != 2 or Am.shape[0] != Am.shape[1] or Am.shape[0] < 1:
        raise SpecError(f"must be a square matrix, got shape {Am.shape}", field="A")
    r = Am.shape[0]
    Bv = _matrix(B, "B").reshape(-1)
    kc = _matrix(Kc, "baseline.Kc").reshape(-1)
    if Bv.size != r:
        raise SpecError(f"needs {r} entries, got {Bv.size}", field="B")
    if kc.size != r:
        raise SpecError(f"needs {r} entries, got {kc.size}", field="baseline.Kc")
    if hasattr(laplacian, "laplacian"):  # a Graph
        laplacian = laplacian.laplacian
    if hasattr(laplacian, "toarray"):  # a scipy.sparse matrix: N is small here
        laplacian = laplacian.toarray()
    lap = _matrix(laplacian, "graph.laplacian")
    if lap.ndim != 2 or lap.shape[0] != lap.shape[1]:
        raise SpecError(f"must be a square matrix, got shape {lap.shape}", field="graph.laplacian")
    g1 = _positive(gamma1, "baseline.gamma1")
    g2 = _positive(gamma2, "baseline.gamma2")
    lams = np.linalg.eigvalsh((lap + lap.T) / 2)
    nonzero = lams[lams > 1e-9 * max(1.0, float(np.max(np.abs(lams))))]
    closed = max((float(np.max(np.abs(np.linalg.eigvals(Am - lam * np.outer(Bv, kc)))))
                  for lam in nonzero), default=math.inf)
    rho_a = float(np.max(np.abs(np.linalg.eigvals(Am))))
    rows = [
        _row("gamma1 > 0", "(125)", g1, ">", 0.0, scale=1.0),
        _row("gamma1 < 1", "(125)", g1, "<", 1.0),
        _row("gamma2 > 1", "(125)", g2, ">", 1.0),
        _row("max_i rho(A - lambda_i B Kc) < 1", "(130)", closed, "<", 1.0,
             note=f"lambda_i = {', '.join(number(v, 4) for v in nonzero)}"),
        _row("gamma2 > rho(A)", "(124)", g2, ">", rho_a, origin=_DERIVED,
             note="beta must outgrow the open-loop estimate during losses"),
    ]
    if dos_level is not None:
        level = float(dos_level)
        if 0 < g1 < 1 < g2:
            bound, note = feng_ishii_level_bound(g1, g2), "the attack's long-run failed fraction"
            if observed_level is not None:
                note += f"; {number(float(observed_level), 3)} over the attempts simulated"
        else:
            bound, note = math.nan, "undefined unless 0 < gamma1 < 1 < gamma2"
        rows.append(_row("DoS level < -ln gamma1 / (ln gamma2 - ln gamma1)", "Remark 8",
                         level, "<", bound, note=note))
    return BaselineCheck(tuple(rows))

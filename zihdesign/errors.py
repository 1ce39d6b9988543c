"""Exceptions raised by zihdesign.

Every error a user can cause subclasses a builtin (``ValueError`` or ``TypeError``)
as well as :class:`ZihError`, so ``except ValueError`` keeps working, and the CLI can
print any :class:`ZihError` as one line and exit with status 2.

Messages name the offending field (for spec input, its dotted path such as
``graph.edges[3]``) and say what would be valid.
"""

from __future__ import annotations

__all__ = [
    "DosError",
    "EquationError",
    "GainError",
    "GraphError",
    "InfeasibleError",
    "OutputError",
    "PlantError",
    "SimulationError",
    "SolverError",
    "SpecError",
    "ZihError",
]


class ZihError(Exception):
    """Base class of every error zihdesign raises on purpose."""

    def __init__(self, message: str, *, field: str | None = None) -> None:
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


class SpecError(ZihError, ValueError):
    """A spec file or spec dictionary is malformed (unknown key, wrong type, bad value)."""


class GraphError(ZihError, ValueError):
    """A communication graph violates Assumption A1 or is malformed."""


class PlantError(ZihError, ValueError):
    """An agent model is malformed or outside the theory (e.g. uncontrollable)."""


class EquationError(ZihError, ValueError):
    """Equation text failed the whitelist parser or the strict-feedback structure check."""


class GainError(ZihError, ValueError):
    """Feedback or observer gains do not meet the paper's requirements."""


class DosError(ZihError, ValueError):
    """A DoS attack model or pattern is malformed."""


class SimulationError(ZihError, ValueError):
    """A simulation request is malformed (shapes, horizon, initial states)."""


class OutputError(ZihError, ValueError):
    """An output folder or file cannot be written, is locked by another run, or a set of
    output files does not belong together (a companion's sha256 differs from its index).
    """


class InfeasibleError(ZihError, ValueError):
    """A synthesis request has no certified solution.

    Attributes
    ----------
    best : dict
        The best achievable value(s), e.g. ``{"gamma1": ..., "one_minus_gamma1": ...}``.
    """

    def __init__(self, message: str, *, best: dict | None = None, field: str | None = None):
        self.best = dict(best or {})
        super().__init__(message, field=field)


class SolverError(ZihError, RuntimeError):
    """The numerical solver failed even after retries and fallbacks.

    This is never a statement that a problem is infeasible: the status is *unknown*.
    """

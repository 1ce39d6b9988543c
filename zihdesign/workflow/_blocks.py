"""The typed blocks of a :class:`~zihdesign.Design` and their design.json form.

Each block is a frozen dataclass with ``to_dict`` (its design.json object, key for key
what zihdesign 0.1.0 wrote) and ``from_dict`` (which raises
:class:`~zihdesign.errors.SpecError` naming ``design.json:<block>`` on malformed
content). Blocks are also read-only mappings of their design.json object, so code
written against the 0.1.0 dicts (``design.C_h["value"]``, ``design.solver.get(...)``)
keeps working.
"""

from __future__ import annotations

import importlib.metadata as md
import platform
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from zihdesign.errors import SpecError, ZihError
from zihdesign.eso import EsoSettings
from zihdesign.gains import GainChoice
from zihdesign.spec import MAX_SPEC_BYTES

__all__ = [
    "ChBound",
    "EsoBlock",
    "GainsBlock",
    "Provenance",
    "SolverInfo",
    "VerificationRecord",
    "codesign_lines",
]

#: The packages whose versions a design records (``reproducibility.packages``).
RECORDED_PACKAGES = ("numpy", "scipy", "sympy", "control", "casadi", "cvxpy", "clarabel", "networkx")


class _Block(Mapping[str, Any]):
    """Read-only mapping access to a block's design.json object (0.1.0 compatibility)."""

    def to_dict(self) -> dict[str, Any]:  # pragma: no cover - every block defines it
        raise NotImplementedError

    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.to_dict())

    def __len__(self) -> int:
        return len(self.to_dict())


def _malformed(block: str, exc: Exception) -> SpecError:
    return SpecError(f"malformed block ({type(exc).__name__}: {exc})", field=f"design.json:{block}")


def _object(d: Any, block: str) -> Mapping[str, Any]:
    if not isinstance(d, Mapping):
        raise SpecError(f"must be an object, got {type(d).__name__}", field=f"design.json:{block}")
    return d


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


def _opt_str(v: Any) -> str | None:
    return None if v is None else str(v)


@dataclass(frozen=True, eq=False)
class ChBound(_Block):
    """The C_h of a design: the value used and where it came from.

    Attributes
    ----------
    value : float or None
        The C_h the parameters were certified with (``parameters.C_h``).
    source : str
        ``"given"`` (``[initial] C_h``) or the set the true bound was taken over.
    true_bound : float or None
        sup_i |h_i(0)| over the initial states or box, when they were given.
    true_bound_over : str or None
        What ``true_bound`` was taken over (``"the initial box"``, ...).
    """

    value: float | None
    source: str = ""
    true_bound: float | None = None
    true_bound_over: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"value", "source", "true_bound", "true_bound_over"}``."""
        return {
            "value": self.value,
            "source": self.source,
            "true_bound": self.true_bound,
            "true_bound_over": self.true_bound_over,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ChBound:
        """Inverse of :meth:`to_dict` (missing keys are None)."""
        d = _object(d, "C_h")
        try:
            return cls(
                _opt_float(d.get("value")),
                str(d.get("source") or ""),
                _opt_float(d.get("true_bound")),
                _opt_str(d.get("true_bound_over")),
            )
        except (TypeError, ValueError) as exc:
            raise _malformed("C_h", exc) from None


@dataclass(frozen=True, eq=False)
class SolverInfo(_Block):
    """How the synthesis found its parameters (empty for :func:`~zihdesign.check`).

    Attributes
    ----------
    method : str or None
        ``"closed form (97)-(98)"``, ``"closed-form frontier, then a search ..."``, ...
    design_margin_used : float or None
        The relative slack the certified parameters keep (after rounding retries).
    rounding_attempts : int or None
        How many margins were tried until the rounded parameters certified.
    other : dict
        Further keys a solver reported (kept as they are).
    """

    method: str | None = None
    design_margin_used: float | None = None
    rounding_attempts: int | None = None
    other: Mapping[str, Any] = field(default_factory=dict)

    _KEYS = ("method", "design_margin_used", "rounding_attempts")

    def to_dict(self) -> dict[str, Any]:
        """The keys that are set, in the order the synthesis writes them."""
        out = {k: getattr(self, k) for k in self._KEYS if getattr(self, k) is not None}
        out.update(self.other)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SolverInfo:
        """Inverse of :meth:`to_dict`."""
        d = _object(d, "solver")
        try:
            attempts = d.get("rounding_attempts")
            return cls(
                _opt_str(d.get("method")),
                _opt_float(d.get("design_margin_used")),
                None if attempts is None else int(attempts),
                {k: v for k, v in d.items() if k not in cls._KEYS},
            )
        except (TypeError, ValueError, OverflowError) as exc:
            raise _malformed("solver", exc) from None


@dataclass(frozen=True, eq=False)
class GainsBlock(_Block):
    """How the h-gains k were chosen.

    Attributes
    ----------
    method : str
        ``"given"`` (``[design] k``), ``"place"``, ``"optimize"`` or ``"acker"``.
    choice : GainChoice or None
        The poles placed and the criterion, when the toolbox chose k.
    """

    method: str
    choice: GainChoice | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"method": "given"}`` or :meth:`GainChoice.to_dict`."""
        return {"method": self.method} if self.choice is None else self.choice.to_dict()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GainsBlock:
        """Inverse of :meth:`to_dict`."""
        d = _object(d, "gains")
        try:
            if "k" in d and "poles" in d:
                choice = GainChoice.from_dict(dict(d))
                return cls(choice.method, choice)
            return cls(str(d["method"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise _malformed("gains", exc) from None


@dataclass(frozen=True, eq=False)
class Provenance(_Block):
    """What a design was made with (design.json ``reproducibility``).

    Attributes
    ----------
    spec_sha256 : str or None
        SHA-256 of the spec's canonical JSON.
    python : str or None
        The Python version.
    packages : dict
        Versions of numpy, scipy, sympy, control, casadi, cvxpy, clarabel, networkx
        (None: not installed).
    command : tuple of str
        The command line (or the ``argv`` given to :func:`~zihdesign.design`).
    spec_toml : str or None
        The spec as TOML text (:func:`~zihdesign.spec.dump_spec_toml`): a design made
        from Python objects can be made again with ``zihdesign design`` from it
        (:meth:`Design.spec_toml <zihdesign.Design.spec_toml>`). None in design.json
        files written before it was recorded, and for a spec whose text is longer than
        :data:`~zihdesign.spec.MAX_SPEC_BYTES` (no spec file that large can be read back;
        design.json stays far below its own size limit).
    """

    spec_sha256: str | None
    python: str | None = None
    packages: Mapping[str, str | None] = field(default_factory=dict)
    command: tuple[str, ...] = ()
    spec_toml: str | None = None

    @classmethod
    def here(
        cls,
        spec_sha256: str,
        argv: Sequence[str] | None = None,
        *,
        spec_toml: str | None = None,
    ) -> Provenance:
        """The provenance of a design made now, in this interpreter.

        ``spec_toml`` is recorded when it is at most :data:`~zihdesign.spec.MAX_SPEC_BYTES`
        long (UTF-8).
        """
        if spec_toml is not None and len(spec_toml.encode()) > MAX_SPEC_BYTES:
            spec_toml = None
        versions: dict[str, str | None] = {}
        for pkg in RECORDED_PACKAGES:
            try:
                versions[pkg] = md.version(pkg)
            except md.PackageNotFoundError:  # pragma: no cover
                versions[pkg] = None
        return cls(
            spec_sha256,
            platform.python_version(),
            versions,
            tuple(argv if argv is not None else sys.argv),
            spec_toml,
        )

    def to_dict(self) -> dict[str, Any]:
        """``{"spec_sha256", "python", "packages", "command"}``, and ``"spec_toml"`` when
        recorded."""
        out: dict[str, Any] = {
            "spec_sha256": self.spec_sha256,
            "python": self.python,
            "packages": dict(self.packages),
            "command": list(self.command),
        }
        if self.spec_toml is not None:
            out["spec_toml"] = self.spec_toml
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Provenance:
        """Inverse of :meth:`to_dict`."""
        d = _object(d, "reproducibility")
        try:
            packages = d.get("packages") or {}
            command = d.get("command") or ()
            if not isinstance(packages, Mapping) or isinstance(command, (str, bytes)):
                raise TypeError("packages must be an object and command a list")
            text = d.get("spec_toml")
            if text is not None and not isinstance(text, str):
                raise TypeError("spec_toml must be a string")
            return cls(
                _opt_str(d.get("spec_sha256")),
                _opt_str(d.get("python")),
                dict(packages),
                tuple(command),
                text,
            )
        except (TypeError, ValueError) as exc:
            raise _malformed("reproducibility", exc) from None


@dataclass(frozen=True, eq=False)
class EsoBlock(_Block):
    """The ESO of a strict-feedback design: its frozen settings and how they were found.

    Attributes
    ----------
    settings : EsoSettings
        eps, l, M every simulation of the design uses.
    given : tuple of str
        Which of eps, l, M the spec fixed.
    bounds : dict or None
        The saturation bounds' derivation (``EsoBounds.to_dict()``).
    tuning : dict or None
        The eps line search (``EpsTuning.to_dict()``); None when eps was given.
    """

    settings: EsoSettings
    given: tuple[str, ...] = ()
    bounds: Mapping[str, Any] | None = None
    tuning: Mapping[str, Any] | None = None

    #: ``EsoSettings.source`` of the settings a design carries.
    SOURCE = "design.extras.eso"

    @property
    def eps(self) -> float:
        return self.settings.eps

    @property
    def l(self) -> tuple[float, ...]:  # noqa: E743
        return self.settings.l

    @property
    def M(self) -> tuple[float, ...]:
        return self.settings.M

    def to_dict(self) -> dict[str, Any]:
        """``{"eps", "l", "M", "given", "bounds", "tuning"}``."""
        return {
            "eps": self.settings.eps,
            "l": list(self.settings.l),
            "M": list(self.settings.M),
            "given": list(self.given),
            "bounds": None if self.bounds is None else dict(self.bounds),
            "tuning": None if self.tuning is None else dict(self.tuning),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EsoBlock:
        """Inverse of :meth:`to_dict` (``given``, ``bounds``, ``tuning`` optional)."""
        d = _object(d, "eso")
        try:
            settings = EsoSettings(float(d["eps"]), tuple(d["l"]), tuple(d["M"]), cls.SOURCE)
            given = d.get("given") or ()
            bounds, tuning = d.get("bounds"), d.get("tuning")
            for what, v in (("bounds", bounds), ("tuning", tuning)):
                if v is not None and not isinstance(v, Mapping):
                    raise TypeError(f"{what} must be an object")
            return cls(settings, tuple(str(g) for g in given), bounds, tuning)
        except ZihError as exc:
            raise SpecError(str(exc), field="design.json:eso") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise _malformed("eso", exc) from None


@dataclass(frozen=True, eq=False)
class VerificationRecord(_Block):
    """The verification of a design, held once.

    Either the live :class:`~zihdesign.Verification` of this session (``run``) or the
    summary read back from a design.json (``stored``); the mapping and :meth:`summary`
    are the simulation.json figures either way.
    """

    run: Any = None
    stored: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        if (self.run is None) == (self.stored is None):
            raise ValueError("a verification record holds either a run or a stored summary")

    @cached_property
    def _summary(self) -> dict[str, Any]:
        # the run is frozen: its summary is computed once
        return dict(self.run.summary()) if self.run is not None else dict(self.stored)

    def summary(self) -> dict[str, Any]:
        """The simulation.json figures (a fresh dict)."""
        return dict(self._summary)

    def to_dict(self) -> dict[str, Any]:
        """design.json ``verification``: the summary."""
        return self.summary()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> VerificationRecord:
        """A stored summary."""
        return cls(stored=dict(_object(d, "verification")))


def codesign_lines(block: Mapping[str, Any]) -> list[str]:
    """The readable lines of a design.json ``codesign`` block (docs/codesign.md).

    Tolerant of a hand-edited block: a figure that is missing prints as ``?``.
    """

    def fig(d: Any, key: str, fmt: str) -> str:
        v = d.get(key) if isinstance(d, Mapping) else None
        return "?" if not isinstance(v, (int, float)) else format(v, fmt)

    objective = block.get("objective", "?")
    edges = block.get("edges") if isinstance(block.get("edges"), list) else []
    if block.get("uniform_optimal"):
        out = [
            f"weights: uniform weights are already optimal for objective {objective!r} on "
            "this edge set (no candidate of the SDP search beats them)"
        ]
    else:
        out = [f"weights: co-designed for objective {objective!r} on {len(edges)} edges"]
    c, u = block.get("chosen") or {}, block.get("uniform")
    if not isinstance(u, Mapping):
        out.append("  uniform weights: no certified design")
        return out
    gain = block.get("gain") or {}
    out.append(
        f"  gamma1 = {fig(c, 'gamma1', '.9g')} (uniform {fig(u, 'gamma1', '.9g')}); "
        f"1 - gamma1 x {fig(gain, 'one_minus_gamma1_ratio', '.4g')}"
    )
    out.append(
        f"  successful transmissions to precision {fig(block, 'precision', '.3g')}: "
        f"{fig(c, 'transmissions_to_precision', 'g')} (uniform "
        f"{fig(u, 'transmissions_to_precision', 'g')})"
    )
    out.append(f"  levels: {fig(c, 'levels', 'd')} (uniform {fig(u, 'levels', 'd')})")
    out.append(
        f"  lambda2/lambda_N = {fig(c, 'q', '.6g')} (uniform {fig(u, 'q', '.6g')}); "
        f"d*/lambda_N = {fig(c, 'delta', '.6g')} (uniform {fig(u, 'delta', '.6g')})"
    )
    return out

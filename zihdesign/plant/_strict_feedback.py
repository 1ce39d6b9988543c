"""Uncertain nonlinear strict-feedback agents (1) and their normal form (32).

An agent is

    x_j' = f_j(x_1, ..., x_j) + x_{j+1},   1 <= j <= r-1,
    x_r' = f_r(x, z, w) + u,
    z'   = f_0(x, z, w),
    y    = x_1,

with heterogeneous parameters per agent and disturbance signals w(t). The normal form
uses rho_1 = y, rho_j = d rho_{j-1}/dt (j <= r) and the extended state
rho_{r+1} = F(rho, z, w) = d rho_r/dt - u, see Section III-A of the paper.

This module is the plant: declarations, parameters, the parsed equations and signals.
The structure check of (1) and the derivation of (32) are in ``plant/_normal_form.py``
(run once, when the plant is built), the evaluation of the sympy trees with numpy and
CasADi in ``plant/_lowering.py``. The derivation and the structure check are described
in ``docs/equations.md``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy

from zihdesign._core.budget import check_chain
from zihdesign.errors import EquationError, PlantError
from zihdesign.plant._equations import parse_expression, validate_name
from zihdesign.plant._lowering import casadi_agent_functions, numpy_eval
from zihdesign.plant._normal_form import (
    MAX_NORMAL_FORM_NODES,
    NormalForm,
    check_strict_feedback,
    derive_normal_form,
    h_from_rho,
)

if TYPE_CHECKING:  # pragma: no cover - annotations only
    import casadi

__all__ = ["MAX_NORMAL_FORM_NODES", "StrictFeedbackPlant", "h_from_rho"]

PLANT_TYPE = "strict-feedback"
_VALID_KEYS = (
    "disturbances",
    "equations",
    "input",
    "parameters",
    "signals",
    "states",
    "type",
    "zero_states",
)
_RESERVED = {
    "t": "'t' is reserved for time",
    "i": "'i' is reserved for the agent index",
}
_RHO_RE = re.compile(r"^rho[0-9]+$")


# ---------------------------------------------------------------------------- the plant
@dataclass(frozen=True, eq=False, repr=False)
class StrictFeedbackPlant:
    """A network of N uncertain strict-feedback agents (1) with their normal form (32).

    Build one with :meth:`from_table` (the TOML ``[plant]`` table) or directly; every
    argument is validated, the equations are parsed with the safe parser and checked
    against the structure of (1), and the normal form is derived symbolically.

    Parameters
    ----------
    states : sequence of str
        ``x_1, ..., x_r`` in chain order; ``r = len(states)`` is the relative degree and
        ``y = x_1``.
    zero_states : sequence of str
        States ``z`` of the zero dynamics (may be empty).
    disturbances : sequence of str
        Disturbance inputs ``w`` (may be empty); each needs a law in ``signals``.
    input : str
        The control input ``u``.
    equations : mapping of str to str
        Right-hand side of ``name'`` for every state and zero-dynamics state.
    parameters : mapping of str to (str or float or sequence of float)
        Per-agent constants: an expression of the agent index ``i`` (1-based), one
        number for all agents, or a list of N numbers.
    signals : mapping of str to str
        ``w(t)`` for every disturbance: an expression of ``t``, ``i`` and parameters.
    n_agents : int
        N, the number of agents.
    where : str
        Dotted prefix of error messages (``"plant"``).

    Attributes
    ----------
    rho : tuple of sympy.Expr
        ``rho_1, ..., rho_r`` in the original states (and parameters).
    F_x : sympy.Expr
        ``F = d rho_r/dt - u`` in the original coordinates.
    F : sympy.Expr
        ``F(rho, z, w)`` in the symbols ``rho1, ..., rhor`` (form (32)).
    F0 : tuple of sympy.Expr
        ``z' = F_0(rho, z, w)``, one per zero state.
    inverse : tuple of sympy.Expr
        ``x_j`` as functions of ``rho`` (the inverse map of the coordinate change).
    parameter_values : numpy.ndarray, shape (N, n_parameters)
        Row ``i - 1`` holds agent i's parameters in :attr:`parameter_names` order.
    """

    states: tuple[str, ...]
    zero_states: tuple[str, ...]
    disturbances: tuple[str, ...]
    input: str
    equations: Mapping[str, str]
    parameters: Mapping[str, Any]
    signals: Mapping[str, str]
    n_agents: int
    where: str = field(default="plant", compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_table(
        cls, table: Mapping[str, Any], *, n_agents: int, where: str = "plant"
    ) -> StrictFeedbackPlant:
        """Build the plant from its spec table.

        Parameters
        ----------
        table : mapping
            Keys ``type`` (optional, ``"strict-feedback"``), ``states``,
            ``zero_states``, ``disturbances``, ``input`` (default ``"u"``),
            ``equations``, ``parameters``, ``signals``.
        n_agents : int
            N, the number of agents (from the graph).
        where : str
            Dotted prefix for error messages.

        Raises
        ------
        PlantError
            Unknown keys, wrong types, parameter lists of the wrong length.
        EquationError
            Bad names, bad equation text, missing or extra equations, or equations that
            violate the structure of (1).
        """
        if not isinstance(table, Mapping):
            raise PlantError(f"expected a table, got {type(table).__name__}", field=where)
        for key in table:
            if key not in _VALID_KEYS:
                raise PlantError(
                    f"unknown key {key!r}; valid keys: {', '.join(_VALID_KEYS)}",
                    field=f"{where}.{key}",
                )
        kind = table.get("type", PLANT_TYPE)
        if kind != PLANT_TYPE:
            raise PlantError(
                f"type must be {PLANT_TYPE!r} for this model, got {kind!r}",
                field=f"{where}.type",
            )
        if "states" not in table:
            raise PlantError("missing key 'states' (the chain x_1, ..., x_r)", field=where)
        return cls(
            states=_name_list(table["states"], f"{where}.states"),
            zero_states=_name_list(table.get("zero_states", []), f"{where}.zero_states"),
            disturbances=_name_list(table.get("disturbances", []), f"{where}.disturbances"),
            input=table.get("input", "u"),
            equations=_mapping(table.get("equations", {}), f"{where}.equations"),
            parameters=_mapping(table.get("parameters", {}), f"{where}.parameters"),
            signals=_mapping(table.get("signals", {}), f"{where}.signals"),
            n_agents=n_agents,
            where=where,
        )

    def __post_init__(self) -> None:
        w = self.where
        n = self.n_agents
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise PlantError(f"n_agents must be a positive integer, got {n!r}", field=w)
        object.__setattr__(self, "n_agents", int(n))
        for attr in ("states", "zero_states", "disturbances"):
            object.__setattr__(self, attr, _name_list(getattr(self, attr), f"{w}.{attr}"))
        if not self.states:
            raise PlantError("states must list at least one state (x_1 = y)", field=f"{w}.states")
        # each state adds a Lie derivative (and an ESO row): bound r before any sympy work
        check_chain(len(self.states), f"{w}.states")
        check_chain(len(self.zero_states), f"{w}.zero_states")
        validate_name(self.input, f"{w}.input")
        for attr in ("equations", "parameters", "signals"):
            object.__setattr__(
                self, attr, MappingProxyType(dict(_mapping(getattr(self, attr), f"{w}.{attr}")))
            )
        self._declare()
        self._parse_parameters()
        self._parse_equations()
        self._check_structure()
        self._parse_signals()
        # The normal form is derived here, once per plant, and kept: every later use (the
        # text of normal_form_dict, the CasADi functions, to_rho/from_rho, the bounds)
        # reads these expressions instead of differentiating again.
        nf = derive_normal_form(
            self.states,
            self._s["x"],
            self._s["rho"],
            self._f,
            {n: self._rhs[n] for n in self.zero_states},
            where=self.where,
        )
        object.__setattr__(self, "_normal_form", nf)
        for name in ("rho", "F_x", "F", "F0", "inverse"):
            object.__setattr__(self, name, getattr(nf, name))

    def _declare(self) -> None:
        w = self.where
        declared: dict[str, str] = {}
        groups = [
            ("states", self.states),
            ("zero_states", self.zero_states),
            ("input", (self.input,)),
            ("disturbances", self.disturbances),
            ("parameters", tuple(self.parameters)),
        ]
        for group, names in groups:
            for k, name in enumerate(names):
                if group == "input":
                    here = f"{w}.input"
                elif group == "parameters":
                    here = f"{w}.parameters.{name}"
                else:
                    here = f"{w}.{group}[{k}]"
                validate_name(name, here)
                if name in _RESERVED:
                    raise EquationError(f"invalid name {name!r}: {_RESERVED[name]}", field=here)
                if _RHO_RE.match(name):
                    raise EquationError(
                        f"invalid name {name!r}: rho1, rho2, ... are reserved for the "
                        "normal-form coordinates",
                        field=here,
                    )
                if name in declared:
                    raise EquationError(
                        f"name {name!r} is declared twice (also in {declared[name]})",
                        field=here,
                    )
                declared[name] = group
        r = len(self.states)
        sym = {name: sympy.Symbol(name, real=True) for name in declared}
        syms = {
            "x": tuple(sym[s] for s in self.states),
            "z": tuple(sym[s] for s in self.zero_states),
            "w": tuple(sym[s] for s in self.disturbances),
            "u": sym[self.input],
            "p": tuple(sym[s] for s in self.parameters),
            "t": sympy.Symbol("t", real=True),
            "i": sympy.Symbol("i", integer=True, positive=True),
            "rho": tuple(sympy.Symbol(f"rho{j + 1}", real=True) for j in range(r)),
        }
        object.__setattr__(self, "_sym", MappingProxyType(sym))
        object.__setattr__(self, "_s", MappingProxyType(syms))

    def _parse_parameters(self) -> None:
        w = self.where
        n = self.n_agents
        i_sym = self._s["i"]
        hints = {name: "a parameter may depend only on the agent index i" for name in self._sym}
        hints["t"] = "parameters are constant in time; time-varying terms go in signals"
        exprs: dict[str, sympy.Expr | None] = {}
        stored: dict[str, Any] = {}  # lists become tuples, so the plant stays immutable
        columns = []
        for name, value in self.parameters.items():
            here = f"{w}.parameters.{name}"
            if isinstance(value, list | tuple | np.ndarray):
                vals = list(value)
                if len(vals) != n:
                    raise PlantError(
                        f"a list of values needs one per agent: N = {n}, got {len(vals)}",
                        field=here,
                    )
                for k, v in enumerate(vals):
                    if isinstance(v, bool) or not isinstance(v, int | float | np.number):
                        raise PlantError(
                            f"agent {k + 1}: expected a number, got {type(v).__name__}",
                            field=f"{here}[{k}]",
                        )
                    if not math.isfinite(float(v)):
                        raise PlantError(
                            f"agent {k + 1}: value {v!r} is not finite", field=f"{here}[{k}]"
                        )
                columns.append(np.array(vals, dtype=float))
                exprs[name] = None
                stored[name] = tuple(float(v) for v in vals)
                continue
            expr = parse_expression(value, names={"i": i_sym}, field=here, hints=hints)
            col = numpy_eval(expr, {i_sym: np.arange(1.0, n + 1.0)}, (n,)).copy()
            bad = np.flatnonzero(~np.isfinite(col))
            if bad.size:
                raise PlantError(
                    f"value for agent {bad[0] + 1} is not finite ({col[bad[0]]})", field=here
                )
            columns.append(col)
            exprs[name] = expr
            stored[name] = value
        values = np.column_stack(columns) if columns else np.zeros((n, 0))
        values.setflags(write=False)
        object.__setattr__(self, "parameter_values", values)
        object.__setattr__(self, "_param_exprs", MappingProxyType(exprs))
        object.__setattr__(self, "parameters", MappingProxyType(stored))

    def _parse_equations(self) -> None:
        w = self.where
        dynamic = (*self.states, *self.zero_states)
        for name in self.equations:
            if name not in dynamic:
                what = (
                    "the input"
                    if name == self.input
                    else "a disturbance"
                    if name in self.disturbances
                    else "a parameter"
                    if name in self.parameters
                    else "not declared"
                )
                raise EquationError(
                    f"equation for {name!r}, which is {what}; equations are needed exactly "
                    f"for the states: {', '.join(dynamic)}",
                    field=f"{w}.equations.{name}",
                )
        missing = [s for s in dynamic if s not in self.equations]
        if missing:
            raise EquationError(
                f"missing equation for {', '.join(repr(s) for s in missing)}; every state "
                f"needs one ({', '.join(dynamic)})",
                field=f"{w}.equations",
            )
        names = {
            s: self._sym[s]
            for s in (
                *self.states,
                *self.zero_states,
                self.input,
                *self.disturbances,
                *self.parameters,
            )
        }
        hints = {
            "t": "the dynamics are time-invariant; time-varying terms enter through a "
            "disturbance declared in 'disturbances' with its law in 'signals'",
            "i": "agent-dependent coefficients are declared in 'parameters'",
        }
        rhs = {
            s: parse_expression(
                self.equations[s], names=names, field=f"{w}.equations.{s}", hints=hints
            )
            for s in dynamic
        }
        object.__setattr__(self, "_rhs", MappingProxyType(rhs))

    def _check_structure(self) -> None:
        """Check that the equations have the strict-feedback form (1); keep f_1..f_r."""
        f = check_strict_feedback(
            self.states,
            self.zero_states,
            self._rhs,
            self._s,
            tuple(self._sym.values()),
            where=self.where,
        )
        object.__setattr__(self, "_f", f)

    def _parse_signals(self) -> None:
        w = self.where
        for name in self.signals:
            if name not in self.disturbances:
                raise EquationError(
                    f"signal for {name!r}, which is not a declared disturbance; "
                    f"disturbances: {', '.join(self.disturbances) or '(none)'}",
                    field=f"{w}.signals.{name}",
                )
        missing = [d for d in self.disturbances if d not in self.signals]
        if missing:
            raise EquationError(
                f"missing signal for disturbance {', '.join(repr(m) for m in missing)} "
                '(write e.g. "0" for none)',
                field=f"{w}.signals",
            )
        names = {"t": self._s["t"], "i": self._s["i"]}
        names.update({pname: self._sym[pname] for pname in self.parameters})
        hints = {
            n: "a disturbance signal may depend only on t, i and parameters"
            for n in (*self.states, *self.zero_states, self.input, *self.disturbances)
        }
        sig = tuple(
            parse_expression(self.signals[d], names=names, field=f"{w}.signals.{d}", hints=hints)
            for d in self.disturbances
        )
        object.__setattr__(self, "_signals", sig)

    # ------------------------------------------------------------------ properties
    @property
    def relative_degree(self) -> int:
        """r, the number of chain states."""
        return len(self.states)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Parameter names, in the column order of :attr:`parameter_values`."""
        return tuple(self.parameters)

    @property
    def symbols(self) -> Mapping[str, sympy.Symbol]:
        """The sympy symbol of every declared name, plus ``t``, ``i`` and ``rho1..rhor``."""
        out = dict(self._sym)
        out["t"] = self._s["t"]
        out["i"] = self._s["i"]
        out.update({str(v): v for v in self._s["rho"]})
        return MappingProxyType(out)

    @property
    def rhs(self) -> Mapping[str, sympy.Expr]:
        """Parsed right-hand side of every state and zero-dynamics equation."""
        return self._rhs

    @property
    def signal_expressions(self) -> tuple[sympy.Expr, ...]:
        """Parsed ``w(t)`` laws, in :attr:`disturbances` order."""
        return self._signals

    def parameter_expression(self, name: str) -> sympy.Expr | None:
        """The law ``p(i)`` of a parameter, or ``None`` when it was given as a list."""
        if name not in self._param_exprs:
            raise PlantError(
                f"unknown parameter {name!r}; parameters: {', '.join(self.parameters)}",
                field=f"{self.where}.parameters",
            )
        return self._param_exprs[name]

    # ------------------------------------------------------------------ normal form
    @property
    def normal_form(self) -> NormalForm:
        """The normal form (32), derived once when the plant was built."""
        return self._normal_form

    def normal_form_dict(self) -> dict[str, Any]:
        """The normal form (32) as text, for design.json and ``zihdesign normal-form``.

        Returns
        -------
        dict
            ``{"rho": [...], "F": "...", "F0": [...], "inverse": {...}}``: ``rho_j`` in the
            original states; ``F`` and ``F0`` in ``rho1..rhor``, the zero states,
            disturbances and parameters; ``inverse`` maps each state to its expression
            in ``rho``. All strings read back with the equation parser.
        """
        return self._normal_form.to_dict()

    # ------------------------------------------------------------------ numerics
    @cached_property
    def _casadi(self) -> dict[str, casadi.Function]:
        return casadi_agent_functions(
            self._s,
            xdot=[self._rhs[n] for n in self.states],
            zdot=[self._rhs[n] for n in self.zero_states],
            rho=self.rho,
            inverse=self.inverse,
            F=self.F,
            F0=self.F0,
            F_x=self.F_x,
            signals=self._signals,
        )

    def casadi_functions(self) -> dict[str, casadi.Function]:
        """CasADi functions of the agent model, translated from the sympy trees.

        Returns
        -------
        dict of str to casadi.Function
            - ``"f"``: ``(x[r], z[n_z], w[n_w], u, p[n_p]) -> (xdot[r], zdot[n_z])``
            - ``"rho"``: ``(x, p) -> rho[r]``
            - ``"from_rho"``: ``(rho, p) -> x[r]``
            - ``"F_rho"``: ``(rho, z, w, p) -> F`` (the extended state rho_{r+1})
            - ``"F0_rho"``: ``(rho, z, w, p) -> zdot``
            - ``"F_x"``: ``(x, z, w, p) -> F`` in the original coordinates
            - ``"w"``: ``(t, i, p) -> w[n_w]``, the disturbance of agent ``i``

            ``p`` is a row of :attr:`parameter_values`.
        """
        return dict(self._casadi)

    def _leaves(self, arr: np.ndarray, syms: Sequence[sympy.Symbol], what: str) -> dict:
        if arr.shape[-1] != len(syms):
            raise PlantError(
                f"{what} must have a last axis of length {len(syms)}, got shape {arr.shape}",
                field=self.where,
            )
        return {sym: arr[..., k] for k, sym in enumerate(syms)}

    def _params_array(self, p: Any) -> np.ndarray:
        npar = len(self.parameters)
        if p is None:
            if npar:
                raise PlantError(
                    f"parameter values are required ({npar}: {', '.join(self.parameters)}); "
                    "pass a row of parameter_values",
                    field=self.where,
                )
            return np.zeros(0)
        return np.atleast_1d(np.asarray(p, dtype=float))

    def _convert(self, pts: Any, p: Any, exprs, syms_in, what: str) -> np.ndarray:
        pts = np.atleast_1d(np.asarray(pts, dtype=float))
        pa = self._params_array(p)
        leaves = self._leaves(pts, syms_in, what)
        leaves.update(self._leaves(pa, self._s["p"], "p"))
        shape = np.broadcast_shapes(pts.shape[:-1], pa.shape[:-1])
        return np.stack([numpy_eval(e, leaves, shape) for e in exprs], axis=-1)

    def to_rho(self, x: Any, p: Any = None) -> np.ndarray:
        """Map points from the original states to normal-form coordinates.

        Parameters
        ----------
        x : array_like, shape (..., r)
            Chain states ``x_1..x_r``.
        p : array_like, shape (n_p,) or (..., n_p), optional
            Parameter values (a row of :attr:`parameter_values`, or all N rows together
            with ``x`` of shape ``(N, r)``); may be omitted when there are no parameters.

        Returns
        -------
        numpy.ndarray, shape (..., r)
        """
        return self._convert(x, p, self.rho, self._s["x"], "x")

    def from_rho(self, rho: Any, p: Any = None) -> np.ndarray:
        """Map points from normal-form coordinates back to the original states.

        Parameters
        ----------
        rho : array_like, shape (..., r)
        p : array_like, shape (n_p,) or (..., n_p), optional
            As in :meth:`to_rho`.

        Returns
        -------
        numpy.ndarray, shape (..., r)
        """
        return self._convert(rho, p, self.inverse, self._s["rho"], "rho")

    def rho_matrix(self, p: Any = None) -> np.ndarray | None:
        """The matrix M with ``rho = M x`` when the coordinate change is linear, else None.

        For the paper's example (18) M is lower triangular with ones. A linear map lets a
        box in the original states be handled exactly (h = k^T M x is linear, so its
        supremum over a box sits at a vertex); for a nonlinear map, use :meth:`to_rho`.

        Parameters
        ----------
        p : array_like, shape (n_p,), optional
            One agent's parameters (a row of :attr:`parameter_values`).

        Returns
        -------
        numpy.ndarray of shape (r, r), or None
            None when some ``rho_j`` is not linear in ``x`` (as far as sympy's automatic
            simplification shows).
        """
        x = self._s["x"]
        zero_x = dict.fromkeys(x, sympy.S.Zero)
        rows = []
        for e in self.rho:
            grad = [sympy.diff(e, xk) for xk in x]
            if any(g.free_symbols & set(x) for g in grad) or e.xreplace(zero_x) != 0:
                return None
            rows.append(grad)
        pa = self._params_array(p)
        if pa.ndim != 1:
            raise PlantError("p must be one row of parameter values", field=self.where)
        leaves = self._leaves(pa, self._s["p"], "p")
        return np.array([[float(numpy_eval(g, leaves, ())) for g in row] for row in rows])

    def h_from_x(self, k: Sequence[float], x: Any, p: Any = None) -> np.ndarray:
        """``h`` of eq. (2) at points given in the original states (see :func:`h_from_rho`)."""
        return h_from_rho(k, self.to_rho(x, p))

    # ------------------------------------------------------------------ (de)serialise
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: the spec table plus ``n_agents``."""
        params: dict[str, Any] = {}
        for name, value in self.parameters.items():
            if isinstance(value, list | tuple | np.ndarray):
                params[name] = [float(v) for v in value]
            else:
                params[name] = value
        return {
            "type": PLANT_TYPE,
            "states": list(self.states),
            "zero_states": list(self.zero_states),
            "disturbances": list(self.disturbances),
            "input": self.input,
            "equations": dict(self.equations),
            "parameters": params,
            "signals": dict(self.signals),
            "n_agents": self.n_agents,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, where: str = "plant") -> StrictFeedbackPlant:
        """Inverse of :meth:`to_dict`."""
        table = dict(d)
        if "n_agents" not in table:
            raise PlantError("missing key 'n_agents'", field=where)
        n = table.pop("n_agents")
        return cls.from_table(table, n_agents=n, where=where)

    def __repr__(self) -> str:
        return (
            f"StrictFeedbackPlant(r={self.relative_degree}, states={self.states}, "
            f"zero_states={self.zero_states}, disturbances={self.disturbances}, "
            f"input={self.input!r}, parameters={self.parameter_names}, N={self.n_agents})"
        )


def _name_list(value: Any, field: str) -> tuple[str, ...]:
    if isinstance(value, str):
        # A single name is accepted for convenience: "z" means ["z"].
        value = [value]
    if not isinstance(value, list | tuple):
        raise PlantError(f"expected a list of names, got {type(value).__name__}", field=field)
    return tuple(value)


def _mapping(value: Any, field: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise PlantError(f"expected a table, got {type(value).__name__}", field=field)
    for key in value:
        if not isinstance(key, str):
            raise PlantError(f"keys must be names, got {key!r}", field=field)
    return value

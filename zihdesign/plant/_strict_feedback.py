"""Uncertain nonlinear strict-feedback agents (1) and their normal form (32).

An agent is

    x_j' = f_j(x_1, ..., x_j) + x_{j+1},   1 <= j <= r-1,
    x_r' = f_r(x, z, w) + u,
    z'   = f_0(x, z, w),
    y    = x_1,

with heterogeneous parameters per agent and disturbance signals w(t). The normal form
uses rho_1 = y, rho_j = d rho_{j-1}/dt (j <= r) and the extended state
rho_{r+1} = F(rho, z, w) = d rho_r/dt - u, see Section III-A of the paper.

The derivation and the structure check are described in ``docs/equations.md``.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property, reduce
from types import MappingProxyType
from typing import Any

import casadi
import numpy as np
import sympy

from zihdesign._core.budget import check_chain, check_derivative
from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import EquationError, GainError, PlantError
from zihdesign.plant._equations import expression_to_text, parse_expression, validate_name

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
#: Largest accepted size (syntax-tree nodes, shared subtrees counted at each use) of any
#: expression of the normal form. Each Lie derivative can multiply the size several times
#: (a chain of 8 states with products of tanh and sin reaches millions of nodes), so the
#: derivation stops with an error instead of running for hours.
MAX_NORMAL_FORM_NODES = 50_000
_NONSMOOTH = (sympy.Abs, sympy.sign, sympy.Min, sympy.Max)
_NONSMOOTH_TEXT = "abs, sign, sat, min and max"


# --------------------------------------------------------------------------- numerics
class _Ops:
    """The primitive operations a backend needs to evaluate a sympy tree."""

    def __init__(
        self, unary: dict[type, Callable], sqrt: Callable, fmin: Callable, fmax: Callable
    ) -> None:
        self.unary = unary
        self.sqrt = sqrt
        self.fmin = fmin
        self.fmax = fmax


def _unary_table(m: Any, atan: Callable, fabs: Callable) -> dict[type, Callable]:
    return {
        sympy.sin: m.sin,
        sympy.cos: m.cos,
        sympy.tan: m.tan,
        sympy.exp: m.exp,
        sympy.log: m.log,
        sympy.tanh: m.tanh,
        sympy.sinh: m.sinh,
        sympy.cosh: m.cosh,
        sympy.atan: atan,
        sympy.Abs: fabs,
        sympy.sign: m.sign,
    }


_NUMPY = _Ops(_unary_table(np, np.arctan, np.abs), np.sqrt, np.minimum, np.maximum)
_CASADI = _Ops(
    _unary_table(casadi, casadi.atan, casadi.fabs), casadi.sqrt, casadi.fmin, casadi.fmax
)


def _lower(expr: sympy.Expr, leaves: Mapping[sympy.Symbol, Any], ops: _Ops) -> Any:
    """Evaluate a sympy tree with a numeric or CasADi backend (no lambdify, no strings).

    Only the node types that the equation grammar and differentiation of it can produce
    are handled; anything else is an error rather than a guess.
    """
    cache: dict[sympy.Basic, Any] = {}

    def walk(e: sympy.Basic) -> Any:
        hit = cache.get(e)
        if hit is not None:
            return hit
        if e.is_Symbol:
            if e not in leaves:
                raise PlantError(f"internal: no value for symbol {e} in numeric evaluation")
            out = leaves[e]
        elif e.is_Number:
            out = float(e)
        elif e.is_Add:
            out = reduce(lambda a, b: a + b, (walk(a) for a in e.args))
        elif e.is_Mul:
            out = reduce(lambda a, b: a * b, (walk(a) for a in e.args))
        elif e.is_Pow:
            base, ex = e.args
            b = walk(base)
            if ex == sympy.S.Half:
                out = ops.sqrt(b)
            elif ex == -sympy.S.Half:
                out = 1.0 / ops.sqrt(b)
            elif ex == -1:
                out = 1.0 / b
            elif ex.is_Integer:
                out = b ** int(ex)
            else:
                out = b ** walk(ex)
        elif type(e) in ops.unary:
            out = ops.unary[type(e)](walk(e.args[0]))
        elif isinstance(e, sympy.Min):
            out = reduce(ops.fmin, (walk(a) for a in e.args))
        elif isinstance(e, sympy.Max):
            out = reduce(ops.fmax, (walk(a) for a in e.args))
        else:
            raise PlantError(f"cannot evaluate {type(e).__name__} numerically (in {e})")
        cache[e] = out
        return out

    return walk(expr)


def _numpy_eval(expr: sympy.Expr, leaves: Mapping[sympy.Symbol, Any], shape: tuple) -> np.ndarray:
    with np.errstate(all="ignore"):
        out = _lower(expr, leaves, _NUMPY)
    return np.broadcast_to(np.asarray(out, dtype=float), shape)


def _sx_column(items: Sequence[Any]) -> casadi.SX:
    if not items:
        return casadi.SX(0, 1)
    return casadi.vertcat(*[v if isinstance(v, casadi.SX) else casadi.SX(v) for v in items])


# Bounds for attempting sympy.simplify on an identity: simplify has no time limit and can
# run for minutes on e.g. (x1 + x1**2 + sin(x1))**64 - 1, so it is only tried on small
# expressions with small integer powers.
_SIMPLIFY_MAX_OPS = 40
_SIMPLIFY_MAX_POWER = 6


def _same(a: sympy.Expr, b: sympy.Expr) -> bool | None:
    """Decide whether ``a == b`` identically, without risking an unbounded computation.

    Returns True when the two are structurally equal or sympy proves it, False when they
    differ numerically at some random point, and None when they agree numerically
    everywhere tried but no proof was found.
    """
    diff = a - b
    if diff == 0:
        return True
    if diff.is_Number:
        return False
    syms = sorted(diff.free_symbols, key=str)
    rng = np.random.default_rng(20220716)
    # Signed and positive points: the positive ones stay inside the domain of log/sqrt.
    pts = np.concatenate([rng.uniform(-2, 2, (8, len(syms))), rng.uniform(0.1, 2, (8, len(syms)))])
    leaves = {sym: pts[:, k] for k, sym in enumerate(syms)}
    va = _numpy_eval(a, leaves, (len(pts),))
    vb = _numpy_eval(b, leaves, (len(pts),))
    ok = np.isfinite(va) & np.isfinite(vb)
    scale = np.maximum(1.0, np.maximum(np.abs(va), np.abs(vb)))
    if np.any(np.abs(va - vb)[ok] > 1e-9 * scale[ok]):
        return False
    powers = [abs(int(e.exp)) for e in diff.atoms(sympy.Pow) if e.exp.is_Integer]
    if sympy.count_ops(diff) <= _SIMPLIFY_MAX_OPS and max(powers, default=0) <= _SIMPLIFY_MAX_POWER:
        if sympy.simplify(diff) == 0:
            return True
    return None


def _fold(expr: sympy.Basic, leaf) -> int:
    """``leaf(e) + sum over e.args`` of the expression DAG, post-order without recursion.

    Each distinct subtree is visited once (memoized), but counted at every use, so the
    result is the size of the tree the DAG stands for.
    """
    memo: dict[sympy.Basic, int] = {}
    stack = [expr]
    while stack:
        e = stack[-1]
        if e in memo:
            stack.pop()
            continue
        pending = [a for a in e.args if a not in memo]
        if pending:
            stack.extend(pending)
            continue
        memo[e] = leaf(e) + sum(memo[a] for a in e.args)
        stack.pop()
    return memo[expr]


def _tree_size(expr: sympy.Basic) -> int:
    """Number of nodes of the expression tree, computed over the shared DAG (cheap)."""
    return _fold(expr, lambda e: 1)


def _occurrences(expr: sympy.Basic, sym: sympy.Symbol) -> int:
    """How often ``sym`` occurs in the expression tree (shared subtrees at each use)."""
    return _fold(expr, lambda e: 1 if e == sym else 0)


def _lie_estimate(expr: sympy.Expr, xs, drift) -> int:
    """Upper estimate of the tree size of ``sum_k d(expr)/d(x_k) * drift_k``.

    The product and chain rules turn each occurrence of x_k into one copy of (at most)
    the whole tree with one factor replaced by its derivative, so the derivative has at
    most ``occurrences x (size + small)`` nodes; the drift factor adds its own size.
    Checked before sympy differentiates, so a huge derivative is refused in
    milliseconds instead of being built for minutes.
    """
    size = _tree_size(expr)
    total = 0
    for xk, fk in zip(xs, drift, strict=False):
        occ = _occurrences(expr, xk)
        if occ:
            total += occ * (size + 4) + _tree_size(fk) + 2
    return total


def _short(expr: sympy.Expr, limit: int = 120) -> str:
    text = expression_to_text(expr)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def h_from_rho(k: Sequence[float], rho: Any) -> np.ndarray:
    """The consensus variable h = k_1 rho_1 + ... + k_{r-1} rho_{r-1} + rho_r, eq. (2).

    Parameters
    ----------
    k : sequence of float
        ``(k_1, ..., k_{r-1})``; ``k_r = 1`` is implied (it may also be passed as a
        trailing 1).
    rho : array_like, shape (..., r)
        Points in normal-form coordinates.

    Returns
    -------
    numpy.ndarray, shape (...)
        h at each point.

    Raises
    ------
    GainError
        If ``k`` has the wrong length or non-finite entries.
    """
    rho = np.asarray(rho, dtype=float)
    if rho.ndim == 0:
        raise GainError("rho must have a last axis of length r", field="rho")
    r = rho.shape[-1]
    kk = np.asarray(k, dtype=float).reshape(-1)
    if kk.size == r and r >= 1 and kk[-1] == 1.0:
        kk = kk[:-1]
    if kk.size != r - 1:
        raise GainError(
            f"k must have r-1 = {r - 1} entries (k_1..k_{{r-1}}; k_r = 1 is implied), "
            f"got {kk.size}",
            field="k",
        )
    if not np.all(np.isfinite(kk)):
        raise GainError("k has non-finite entries", field="k")
    return rho[..., : r - 1] @ kk + rho[..., r - 1]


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
        self._derive_normal_form()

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
            col = _numpy_eval(expr, {i_sym: np.arange(1.0, n + 1.0)}, (n,)).copy()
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

    def _fmt_names(self, symbols: Sequence[sympy.Symbol]) -> str:
        return ", ".join(str(s) for s in symbols)

    def _offending(self, expr: sympy.Expr, allowed: set[sympy.Symbol]) -> list[str]:
        order = [self._sym[n] for n in self._sym]
        free = expr.free_symbols
        return [str(s) for s in order if s in free and s not in allowed]

    def _check_structure(self) -> None:
        """Check that the equations have the strict-feedback form (1)."""
        w = self.where
        s = self._s
        x, z, dist, u, p = s["x"], s["z"], s["w"], s["u"], s["p"]
        r = len(x)
        params = set(p)
        parts: list[sympy.Expr] = []
        for j in range(r):
            name = self.states[j]
            here = f"{w}.equations.{name}"
            e = self._rhs[name]
            if j < r - 1:
                nxt = x[j + 1]
                proto = f"{name}' must be f_{j + 1}({self._fmt_names(x[: j + 1])}) + {nxt}"
                allowed = set(x[: j + 2]) | params
            else:
                nxt = u
                proto = f"{name}' must be f_{r}({self._fmt_names((*x, *z, *dist))}) + {u}"
                allowed = set(x) | set(z) | set(dist) | params | {u}
            bad = self._offending(e, allowed)
            if bad:
                raise EquationError(f"{proto}, but it depends on {', '.join(bad)}", field=here)
            coeff = sympy.diff(e, nxt)
            if coeff == 0:
                raise EquationError(
                    f"{proto}, but {nxt} does not appear (it must enter with coefficient 1)",
                    field=here,
                )
            if coeff.has(nxt):
                raise EquationError(f"{proto}, but {nxt} enters nonlinearly", field=here)
            verdict = _same(coeff, sympy.S.One)
            if verdict is False:
                raise EquationError(
                    f"{proto}, but the coefficient of {nxt} is {_short(coeff)}, not 1",
                    field=here,
                )
            if verdict is None:
                raise EquationError(
                    f"{proto}, but the coefficient of {nxt} is {_short(coeff)}, "
                    f"which could not be proven to equal 1; write the equation as f + {nxt}",
                    field=here,
                )
            # e is affine in nxt with coefficient 1 (the coefficient is free of nxt), so
            # setting nxt = 0 leaves exactly f_j; f_j + nxt is the canonical form used for
            # the normal form, also when the 1 only appeared after simplification.
            f_j = e.xreplace({nxt: sympy.S.Zero})
            if j < r - 1:
                rough = [a for a in f_j.atoms(*_NONSMOOTH) if a.free_symbols & set(x)]
                if rough:
                    times = r - (j + 1)
                    raise EquationError(
                        f"f_{j + 1} is differentiated {times} time{'s' if times > 1 else ''} "
                        f"to build the normal form, so it must be smooth (C^{r - j}); "
                        f"{_NONSMOOTH_TEXT} of states are not allowed in {name}' "
                        f"(found {_short(rough[0])})",
                        field=here,
                    )
            elif f_j.atoms(sympy.sign):
                warnings.warn(
                    f"{here}: sign() makes f_{r} discontinuous; the paper assumes locally "
                    "Lipschitz dynamics",
                    ZihWarning,
                    stacklevel=4,
                )
            parts.append(f_j)
        allowed0 = set(x) | set(z) | set(dist) | params
        for name in self.zero_states:
            here = f"{w}.equations.{name}"
            e = self._rhs[name]
            bad = self._offending(e, allowed0)
            if bad:
                raise EquationError(
                    f"{name}' must be f_0({self._fmt_names((*x, *z, *dist))}), but it depends "
                    f"on {', '.join(bad)}",
                    field=here,
                )
            if e.atoms(sympy.sign):
                warnings.warn(
                    f"{here}: sign() makes f_0 discontinuous; the paper assumes locally "
                    "Lipschitz dynamics",
                    ZihWarning,
                    stacklevel=4,
                )
        object.__setattr__(self, "_f", tuple(parts))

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

    def _derive_normal_form(self) -> None:
        w = self.where
        s = self._s
        x, rho_s = s["x"], s["rho"]
        r = len(x)
        # Drift vector field of the chain in the canonical form of the structure check:
        # f_j + x_{j+1} for j < r (free of u and w), and f_r = x_r' - u for the last state.
        drift = [self._f[j] + x[j + 1] for j in range(r - 1)] + [self._f[-1]]

        def bounded(expr: sympy.Expr, what: str) -> sympy.Expr:
            n = _tree_size(expr)
            if n > MAX_NORMAL_FORM_NODES:
                raise PlantError(
                    f"the normal form is too large: {what} has {n} nodes (limit "
                    f"{MAX_NORMAL_FORM_NODES}); simplify f_1..f_{r - 1} or reduce the chain",
                    field=f"{w}.equations",
                )
            return expr

        def lie_budget(expr: sympy.Expr, k: int, what: str) -> None:
            check_derivative(
                _lie_estimate(expr, x[:k], drift[:k]), what, f"{w}.equations", error=PlantError
            )

        rho = [x[0]]
        for j in range(1, r):
            # rho_{j} depends on x_1..x_{j} only, so its Lie derivative needs those rows.
            prev = rho[-1]
            lie_budget(prev, j, f"rho_{j + 1}")
            nxt = sum((sympy.diff(prev, x[k]) * drift[k] for k in range(j)), sympy.S.Zero)
            rho.append(bounded(nxt, f"rho_{j + 1}"))
        lie_budget(rho[-1], r, "F")
        F_x = sum((sympy.diff(rho[-1], x[k]) * drift[k] for k in range(r)), sympy.S.Zero)
        bounded(F_x, "F")

        # Inverse map: rho_j = x_j + g_j(x_1..x_{j-1}), so solve one state at a time; each
        # equation is linear in the new unknown once the earlier ones are substituted.
        inv: dict[sympy.Symbol, sympy.Expr] = {}
        for j in range(r):
            here = f"{w}.equations.{self.states[j]}"
            e = rho[j].xreplace(inv)
            a = sympy.diff(e, x[j])
            if a.has(x[j]) or a.free_symbols & set(x) or a == 0:
                raise PlantError(
                    f"cannot invert the normal-form map: rho_{j + 1} = "
                    f"{_short(rho[j])} is not linear in {x[j]} with a constant "
                    "coefficient",
                    field=here,
                )
            b = e - a * x[j]
            # By construction rho_j = x_j + g_j(x_1..x_{j-1}), so this cannot fail.
            if b.has(x[j]):  # pragma: no cover
                raise PlantError(
                    f"cannot invert the normal-form map: failed to solve rho_{j + 1} = "
                    f"{_short(rho[j])} for {x[j]}",
                    field=here,
                )
            inv[x[j]] = bounded(
                (rho_s[j] - b) / a if a != 1 else rho_s[j] - b, f"the inverse x_{j + 1}(rho)"
            )
        for j in range(r):
            back = rho[j].xreplace(inv)
            if _same(back, rho_s[j]) is not True:  # pragma: no cover - exact by construction
                raise PlantError(
                    f"the inverse of the normal-form map fails for rho_{j + 1} "
                    f"(residual {_short(back - rho_s[j])})",
                    field=f"{w}.equations.{self.states[j]}",
                )
        F = bounded(F_x.xreplace(inv), "F(rho, z, w)")
        F0 = tuple(bounded(self._rhs[n].xreplace(inv), f"F_0 of {n}") for n in self.zero_states)
        object.__setattr__(self, "rho", tuple(rho))
        object.__setattr__(self, "F_x", F_x)
        object.__setattr__(self, "F", F)
        object.__setattr__(self, "F0", F0)
        object.__setattr__(self, "inverse", tuple(inv[xj] for xj in x))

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
        return {
            "rho": [expression_to_text(e) for e in self.rho],
            "F": expression_to_text(self.F),
            "F0": [expression_to_text(e) for e in self.F0],
            "inverse": {
                name: expression_to_text(e)
                for name, e in zip(self.states, self.inverse, strict=True)
            },
        }

    # ------------------------------------------------------------------ numerics
    @cached_property
    def _casadi(self) -> dict[str, casadi.Function]:
        s = self._s
        r, nz, nw, npar = len(s["x"]), len(s["z"]), len(s["w"]), len(s["p"])
        X = casadi.SX.sym("x", r)
        Z = casadi.SX.sym("z", nz)
        W = casadi.SX.sym("w", nw)
        U = casadi.SX.sym("u")
        P = casadi.SX.sym("p", npar)
        R = casadi.SX.sym("rho", r)
        T = casadi.SX.sym("t")
        I_ = casadi.SX.sym("i")
        base: dict[sympy.Symbol, Any] = {}
        base.update({sym: X[k] for k, sym in enumerate(s["x"])})
        base.update({sym: Z[k] for k, sym in enumerate(s["z"])})
        base.update({sym: W[k] for k, sym in enumerate(s["w"])})
        base.update({sym: P[k] for k, sym in enumerate(s["p"])})
        base[s["u"]] = U
        rho_leaves = {sym: R[k] for k, sym in enumerate(s["rho"])}
        rho_leaves.update({sym: Z[k] for k, sym in enumerate(s["z"])})
        rho_leaves.update({sym: W[k] for k, sym in enumerate(s["w"])})
        rho_leaves.update({sym: P[k] for k, sym in enumerate(s["p"])})
        sig_leaves = {s["t"]: T, s["i"]: I_}
        sig_leaves.update({sym: P[k] for k, sym in enumerate(s["p"])})

        def col(exprs: Sequence[sympy.Expr], leaves: Mapping) -> casadi.SX:
            return _sx_column([_lower(e, leaves, _CASADI) for e in exprs])

        xdot = col([self._rhs[n] for n in self.states], base)
        zdot = col([self._rhs[n] for n in self.zero_states], base)
        return {
            "f": casadi.Function(
                "f", [X, Z, W, U, P], [xdot, zdot], ["x", "z", "w", "u", "p"], ["xdot", "zdot"]
            ),
            "rho": casadi.Function("rho", [X, P], [col(self.rho, base)], ["x", "p"], ["rho"]),
            "from_rho": casadi.Function(
                "from_rho", [R, P], [col(self.inverse, rho_leaves)], ["rho", "p"], ["x"]
            ),
            "F_rho": casadi.Function(
                "F_rho",
                [R, Z, W, P],
                [col([self.F], rho_leaves)],
                ["rho", "z", "w", "p"],
                ["F"],
            ),
            "F0_rho": casadi.Function(
                "F0_rho",
                [R, Z, W, P],
                [col(self.F0, rho_leaves)],
                ["rho", "z", "w", "p"],
                ["F0"],
            ),
            "F_x": casadi.Function(
                "F_x", [X, Z, W, P], [col([self.F_x], base)], ["x", "z", "w", "p"], ["F"]
            ),
            "w": casadi.Function(
                "w", [T, I_, P], [col(self._signals, sig_leaves)], ["t", "i", "p"], ["w"]
            ),
        }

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
        return np.stack([_numpy_eval(e, leaves, shape) for e in exprs], axis=-1)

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
        return np.array([[float(_numpy_eval(g, leaves, ())) for g in row] for row in rows])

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

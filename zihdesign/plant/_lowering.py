"""Lowering of sympy expression trees to numpy values and CasADi functions.

The plant's equations and its normal form (32) are sympy trees; the simulators, the
bounds of the ESO and the coordinate changes evaluate them. :func:`numpy_eval` walks a
tree once per call with numpy; :func:`casadi_agent_functions` builds the CasADi functions
of one agent (no lambdify, no strings: only the node types the equation grammar and its
derivatives produce are translated, anything else is an error).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from functools import reduce
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy

from zihdesign.errors import PlantError

if TYPE_CHECKING:  # pragma: no cover - annotations only
    import casadi

__all__ = ["casadi_agent_functions", "numpy_eval"]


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


@functools.cache
def _casadi_ops() -> _Ops:
    # casadi is heavy and only the simulators and the bounds of sup |F| need it: it is
    # imported the first time an expression is lowered to CasADi, not with the plant.
    import casadi

    return _Ops(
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


def numpy_eval(expr: sympy.Expr, leaves: Mapping[sympy.Symbol, Any], shape: tuple) -> np.ndarray:
    """Evaluate ``expr`` at arrays of leaf values, broadcast to ``shape`` (NaN/inf kept)."""
    with np.errstate(all="ignore"):
        out = _lower(expr, leaves, _NUMPY)
    return np.broadcast_to(np.asarray(out, dtype=float), shape)


def _sx_column(items: Sequence[Any]) -> casadi.SX:
    import casadi

    if not items:
        return casadi.SX(0, 1)
    return casadi.vertcat(*[v if isinstance(v, casadi.SX) else casadi.SX(v) for v in items])


def casadi_agent_functions(
    symbols: Mapping[str, Any],
    *,
    xdot: Sequence[sympy.Expr],
    zdot: Sequence[sympy.Expr],
    rho: Sequence[sympy.Expr],
    inverse: Sequence[sympy.Expr],
    F: sympy.Expr,
    F0: Sequence[sympy.Expr],
    F_x: sympy.Expr,
    signals: Sequence[sympy.Expr],
) -> dict[str, casadi.Function]:
    """The CasADi functions of one agent (see ``StrictFeedbackPlant.casadi_functions``).

    Parameters
    ----------
    symbols : mapping
        The plant's symbol groups: ``"x"``, ``"z"``, ``"w"``, ``"p"``, ``"rho"`` (tuples),
        ``"u"``, ``"t"``, ``"i"``.
    xdot, zdot : sequences of sympy.Expr
        Right-hand sides of the chain and the zero dynamics.
    rho, inverse, F, F0, F_x :
        The normal form (32): the coordinate change, its inverse, the extended state in
        rho and in x, and the zero dynamics in rho.
    signals : sequence of sympy.Expr
        The disturbance laws ``w(t, i, p)``.
    """
    import casadi

    s = symbols
    ops = _casadi_ops()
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
        return _sx_column([_lower(e, leaves, ops) for e in exprs])

    return {
        "f": casadi.Function(
            "f",
            [X, Z, W, U, P],
            [col(xdot, base), col(zdot, base)],
            ["x", "z", "w", "u", "p"],
            ["xdot", "zdot"],
        ),
        "rho": casadi.Function("rho", [X, P], [col(rho, base)], ["x", "p"], ["rho"]),
        "from_rho": casadi.Function(
            "from_rho", [R, P], [col(inverse, rho_leaves)], ["rho", "p"], ["x"]
        ),
        "F_rho": casadi.Function(
            "F_rho", [R, Z, W, P], [col([F], rho_leaves)], ["rho", "z", "w", "p"], ["F"]
        ),
        "F0_rho": casadi.Function(
            "F0_rho", [R, Z, W, P], [col(F0, rho_leaves)], ["rho", "z", "w", "p"], ["F0"]
        ),
        "F_x": casadi.Function(
            "F_x", [X, Z, W, P], [col([F_x], base)], ["x", "z", "w", "p"], ["F"]
        ),
        "w": casadi.Function("w", [T, I_, P], [col(signals, sig_leaves)], ["t", "i", "p"], ["w"]),
    }

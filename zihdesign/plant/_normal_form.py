"""The normal form (32) of a strict-feedback agent (1), derived with sympy.

:func:`check_strict_feedback` checks that the equations have the form (1) and isolates
f_1..f_r; :func:`derive_normal_form` builds the coordinate change ``rho = rho(x)``, its inverse,
the extended state ``F(rho, z, w) = d rho_r/dt - u`` and the zero dynamics ``F_0`` in
rho; a :class:`NormalForm` holds the result. ``StrictFeedbackPlant`` derives it once,
when it is built, and keeps it (``plant.normal_form``). The size helpers bound the
derivation (and the interval bounds of ``plant/_bounds.py``) before sympy runs.
See ``docs/equations.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy

from zihdesign._core.budget import check_derivative
from zihdesign._core.warnings import warn
from zihdesign.errors import EquationError, GainError, PlantError
from zihdesign.plant._equations import expression_to_text
from zihdesign.plant._lowering import numpy_eval

__all__ = ["MAX_NORMAL_FORM_NODES", "NormalForm", "check_strict_feedback", "derive_normal_form", "h_from_rho"]

#: Largest accepted size (syntax-tree nodes, shared subtrees counted at each use) of any
#: expression of the normal form. Each Lie derivative can multiply the size several times
#: (a chain of 8 states with products of tanh and sin reaches millions of nodes), so the
#: derivation stops with an error instead of running for hours.
MAX_NORMAL_FORM_NODES = 50_000
_NONSMOOTH = (sympy.Abs, sympy.sign, sympy.Min, sympy.Max)
_NONSMOOTH_TEXT = "abs, sign, sat, min and max"


@dataclass(frozen=True, eq=False)
class NormalForm:
    """The normal form (32) of one strict-feedback agent.

    Attributes
    ----------
    states : tuple of str
        Names of x_1..x_r (the keys of :meth:`to_dict`'s ``inverse``).
    rho : tuple of sympy.Expr
        ``rho_1, ..., rho_r`` in the original states (and parameters).
    F_x : sympy.Expr
        ``F = d rho_r/dt - u`` in the original coordinates.
    F : sympy.Expr
        ``F(rho, z, w)`` in the symbols ``rho1, ..., rhor``.
    F0 : tuple of sympy.Expr
        ``z' = F_0(rho, z, w)``, one per zero state.
    inverse : tuple of sympy.Expr
        ``x_j`` as functions of ``rho``.
    """

    states: tuple[str, ...]
    rho: tuple[sympy.Expr, ...]
    F_x: sympy.Expr
    F: sympy.Expr
    F0: tuple[sympy.Expr, ...]
    inverse: tuple[sympy.Expr, ...]

    def to_dict(self) -> dict[str, Any]:
        """The normal form as text: ``{"rho": [...], "F": "...", "F0": [...], "inverse": {...}}``.

        ``rho_j`` in the original states; ``F`` and ``F0`` in ``rho1..rhor``, the zero
        states, disturbances and parameters; ``inverse`` maps each state to its
        expression in rho. All strings read back with the equation parser.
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
    va = numpy_eval(a, leaves, (len(pts),))
    vb = numpy_eval(b, leaves, (len(pts),))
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


def _fmt_names(symbols: Sequence[sympy.Symbol]) -> str:
    return ", ".join(str(s) for s in symbols)


def check_strict_feedback(
    states: Sequence[str],
    zero_states: Sequence[str],
    rhs: Mapping[str, sympy.Expr],
    s: Mapping[str, Any],
    declared: Sequence[sympy.Symbol],
    *,
    where: str = "plant",
) -> tuple[sympy.Expr, ...]:
    """Check that parsed equations have the strict-feedback form (1); return f_1..f_r.

    ``x_j' = f_j(x_1..x_j) + x_{j+1}`` (j < r) and ``x_r' = f_r(x, z, w) + u``, each next
    state entering with coefficient 1 (proved, not assumed), ``f_j`` smooth enough to be
    differentiated r - j times, and ``z' = f_0(x, z, w)``. The returned ``f_j`` is the
    equation with its next state set to 0, the canonical form the derivation uses.

    Parameters
    ----------
    states, zero_states : sequences of str
    rhs : mapping of str to sympy.Expr
        The parsed right-hand sides.
    s : mapping
        The plant's symbol groups ``"x"``, ``"z"``, ``"w"``, ``"u"``, ``"p"``.
    declared : sequence of sympy.Symbol
        Every declared symbol, in declaration order (the order offending names are listed).
    where : str
        Dotted prefix of error fields.

    Raises
    ------
    EquationError
        An equation outside the form (1).
    """
    w = where

    def _offending(expr: sympy.Expr, allowed: set[sympy.Symbol]) -> list[str]:
        free = expr.free_symbols
        return [str(v) for v in declared if v in free and v not in allowed]

    x, z, dist, u, p = s["x"], s["z"], s["w"], s["u"], s["p"]
    r = len(x)
    params = set(p)
    parts: list[sympy.Expr] = []
    for j in range(r):
        name = states[j]
        here = f"{w}.equations.{name}"
        e = rhs[name]
        if j < r - 1:
            nxt = x[j + 1]
            proto = f"{name}' must be f_{j + 1}({_fmt_names(x[: j + 1])}) + {nxt}"
            allowed = set(x[: j + 2]) | params
        else:
            nxt = u
            proto = f"{name}' must be f_{r}({_fmt_names((*x, *z, *dist))}) + {u}"
            allowed = set(x) | set(z) | set(dist) | params | {u}
        bad = _offending(e, allowed)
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
            warn(f"{here}: sign() makes f_{r} discontinuous; the paper assumes locally "
                 "Lipschitz dynamics")
        parts.append(f_j)
    allowed0 = set(x) | set(z) | set(dist) | params
    for name in zero_states:
        here = f"{w}.equations.{name}"
        e = rhs[name]
        bad = _offending(e, allowed0)
        if bad:
            raise EquationError(
                f"{name}' must be f_0({_fmt_names((*x, *z, *dist))}), but it depends "
                f"on {', '.join(bad)}",
                field=here,
            )
        if e.atoms(sympy.sign):
            warn(f"{here}: sign() makes f_0 discontinuous; the paper assumes locally "
                 "Lipschitz dynamics")
    return tuple(parts)


def derive_normal_form(
    states: Sequence[str],
    x: Sequence[sympy.Symbol],
    rho_symbols: Sequence[sympy.Symbol],
    f: Sequence[sympy.Expr],
    zero_dynamics: Mapping[str, sympy.Expr],
    *,
    where: str = "plant",
) -> NormalForm:
    """Derive the normal form (32) of a strict-feedback agent (1) symbolically.

    ``rho_1 = x_1`` and ``rho_{j+1}`` is the Lie derivative of ``rho_j`` along the drift
    ``f_j + x_{j+1}`` (``f_r`` for the last state); ``F`` is the Lie derivative of
    ``rho_r``; the inverse map is solved one state at a time. Every expression is bounded
    in size (:data:`MAX_NORMAL_FORM_NODES`) and every Lie derivative is estimated before
    sympy builds it (``check_derivative``), so a chain whose normal form explodes is
    refused instead of running for hours.

    Parameters
    ----------
    states : sequence of str
        Names of x_1..x_r (for error fields).
    x, rho_symbols : sequences of sympy.Symbol
        The chain states and the normal-form coordinates ``rho1..rhor``.
    f : sequence of sympy.Expr
        ``f_1..f_r`` of (1), as the structure check isolated them (``x_j' - x_{j+1}``
        and ``x_r' - u``).
    zero_dynamics : mapping of str to sympy.Expr
        ``z' = f_0(x, z, w)`` per zero state, in order.
    where : str
        Dotted prefix of error fields.

    Returns
    -------
    NormalForm

    Raises
    ------
    PlantError
        An expression beyond the size limits, or a map that cannot be inverted.
    """
    w = where
    x = tuple(x)
    rho_s = tuple(rho_symbols)
    r = len(x)
    # Drift vector field of the chain in the canonical form of the structure check:
    # f_j + x_{j+1} for j < r (free of u and w), and f_r = x_r' - u for the last state.
    drift = [f[j] + x[j + 1] for j in range(r - 1)] + [f[-1]]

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
        here = f"{w}.equations.{states[j]}"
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
                field=f"{w}.equations.{states[j]}",
            )
    F = bounded(F_x.xreplace(inv), "F(rho, z, w)")
    F0 = tuple(bounded(e.xreplace(inv), f"F_0 of {n}") for n, e in zero_dynamics.items())
    return NormalForm(
        states=tuple(states),
        rho=tuple(rho),
        F_x=F_x,
        F=F,
        F0=F0,
        inverse=tuple(inv[xj] for xj in x),
    )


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

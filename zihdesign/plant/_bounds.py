"""Rigorous bounds of plant expressions over boxes: interval arithmetic with branch and bound.

Used for C_h = sup_i |h_i(0)| when the initial box is given in the *original* states
of a plant whose normal-form coordinates rho(x) are nonlinear (h = k . rho(x) is then
not linear in the box's coordinates), and for the saturation bounds M of the ESO (the
supremum of the extended state F over the operating set, see
``zihdesign/eso/_eso.py``).

How the bound is made rigorous
------------------------------
* **Interval evaluation** of the sympy tree. Every node of the tree is evaluated on
  intervals ``[lo, hi]``, vectorized over many boxes at once. The operations are those the
  equation grammar (and differentiation of it) produces: ``+ - * /``, powers with integer
  exponent (even powers are handled exactly: ``[-2, 1]^2 = [0, 4]``), rational powers of
  nonnegative bases (sqrt), ``exp log sin cos tan tanh sinh cosh atan abs sign min max``.
  Anything else is refused (:class:`~zihdesign.errors.PlantError`), never guessed.
* **Outward rounding.** The IEEE operations ``+ - * /`` are correctly rounded, so moving
  each result one ulp outward (``nextafter``) encloses the exact value. Elementary
  functions (numpy's ``exp``, ``sin``, ``pow`` ...) are accurate within one ulp on the
  platforms we support; their results are widened by 4 ulps relative (plus the smallest
  subnormal), which encloses them with room to spare. Constants that are not doubles
  (1/3, pi) get one ulp either side.
* **Mean-value form.** Natural interval extensions overestimate by O(width); the bound
  used is the intersection of the natural extension with the mean-value form
  ``f(c) + sum_j [df/dx_j](X) (X_j - c_j)``, whose overestimate is O(width^2), so the
  branch and bound converges quickly near smooth maximizers.
* **Branch and bound.** Boxes are kept in a priority queue by upper bound; the boxes with
  the largest upper bounds are split at the midpoint of their relatively widest side.
  The lower bound is the best value *attained* at a sample (seeded random points, the
  vertices, every box centre), polished by a bounded local optimizer (L-BFGS-B). The
  search stops when ``upper - lower <= rtol * |lower|`` (``rtol = 1e-3`` by default) or
  after ``max_boxes`` boxes; in both cases the upper bound is valid, only the gap differs
  (``converged`` says which).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy

from zihdesign._core.budget import check_derivative
from zihdesign.errors import PlantError
from zihdesign.plant._normal_form import _occurrences, _tree_size

__all__ = [
    "BoxBound",
    "IntervalProgram",
    "bound_over_box",
    "bound_over_boxes",
    "range_over_box",
    "sup_abs_h_box",
]

_REL = 4.0 * 2.0**-52  # widening of elementary-function results (4 ulps relative)
_TINY = 5e-324
_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- rounding
def _down(a: np.ndarray) -> np.ndarray:
    return np.nextafter(a, -np.inf)


def _up(a: np.ndarray) -> np.ndarray:
    return np.nextafter(a, np.inf)


def _widen(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with np.errstate(invalid="ignore"):
        return lo - np.abs(lo) * _REL - _TINY, hi + np.abs(hi) * _REL + _TINY


def _nan_to_zero(a: np.ndarray) -> np.ndarray:
    # 0 * inf arises from products of a zero endpoint with an unbounded one; the exact
    # product of the sets is 0 there.
    return np.where(np.isnan(a), 0.0, a)


# --------------------------------------------------------------------------- operations
def _add(a, b):
    return _down(a[0] + b[0]), _up(a[1] + b[1])


def _mul(a, b):
    with np.errstate(invalid="ignore", over="ignore"):
        p = [_nan_to_zero(x * y) for x in (a[0], a[1]) for y in (b[0], b[1])]
    lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
    hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
    return _down(lo), _up(hi)


def _recip(a):
    lo, hi = a
    with np.errstate(divide="ignore", invalid="ignore"):
        rlo = _down(1.0 / hi)
        rhi = _up(1.0 / lo)
    pos = lo > 0
    neg = hi < 0
    out_lo = np.where(pos | neg, rlo, -np.inf)
    out_hi = np.where(pos | neg, rhi, np.inf)
    # [0, hi] -> [1/hi, inf], [lo, 0] -> [-inf, 1/lo]
    z_lo = (lo == 0) & (hi > 0)
    z_hi = (hi == 0) & (lo < 0)
    out_lo = np.where(z_lo, rlo, out_lo)
    out_hi = np.where(z_hi, rhi, out_hi)
    return out_lo, out_hi


def _int_pow(a, n: int):
    lo, hi = a
    if n == 0:
        return np.ones_like(lo), np.ones_like(hi)
    if n < 0:
        return _recip(_int_pow(a, -n))
    with np.errstate(over="ignore"):
        plo, phi = lo**n, hi**n
    if n % 2:  # odd: monotone
        return _widen(plo, phi)
    # even
    alo, ahi = np.abs(lo), np.abs(hi)
    mn = np.minimum(alo, ahi)
    mx = np.maximum(alo, ahi)
    with np.errstate(over="ignore"):
        out_lo = np.where((lo <= 0) & (hi >= 0), 0.0, mn**n)
        out_hi = mx**n
    wl, wh = _widen(out_lo, out_hi)
    return np.maximum(wl, 0.0), wh


def _real_pow(a, ex: float):
    """x^ex for a non-integer constant exponent: defined for x >= 0 only."""
    lo, hi = np.maximum(a[0], 0.0), a[1]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        plo, phi = lo**ex, hi**ex
    if ex > 0:
        out = _widen(plo, phi)
    else:
        out = _widen(phi, plo)
    bad = a[1] < 0  # empty domain
    return np.where(bad, np.nan, np.maximum(out[0], 0.0)), np.where(bad, np.nan, out[1])


def _monotone(fn):
    def op(a):
        with np.errstate(all="ignore"):
            return _widen(fn(a[0]), fn(a[1]))

    return op


def _log(a):
    lo = np.maximum(a[0], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = _widen(np.log(lo), np.log(a[1]))
    bad = a[1] <= 0
    return np.where(bad, np.nan, out[0]), np.where(bad, np.nan, out[1])


def _contains_point(lo, hi, offset: float, period: float):
    """Whether [lo, hi] contains offset + k * period for an integer k (tested generously)."""
    slack = 1e-12 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
    with np.errstate(invalid="ignore"):
        k_lo = np.ceil((lo - slack - offset) / period)
        k_hi = np.floor((hi + slack - offset) / period)
    return k_lo <= k_hi


def _sin_like(fn, peak: float, trough: float):
    def op(a):
        lo, hi = a
        with np.errstate(invalid="ignore"):
            flo, fhi = fn(lo), fn(hi)
        mn = np.minimum(flo, fhi)
        mx = np.maximum(flo, fhi)
        mn, mx = _widen(mn, mx)
        wide = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= _TWO_PI)
        has_max = wide | _contains_point(lo, hi, peak, _TWO_PI)
        has_min = wide | _contains_point(lo, hi, trough, _TWO_PI)
        out_hi = np.where(has_max, 1.0, np.minimum(mx, 1.0))
        out_lo = np.where(has_min, -1.0, np.maximum(mn, -1.0))
        return out_lo, out_hi

    return op


def _tan(a):
    lo, hi = a
    with np.errstate(invalid="ignore"):
        out = _widen(np.tan(lo), np.tan(hi))
    pole = ~np.isfinite(lo) | ~np.isfinite(hi) | (hi - lo >= math.pi)
    pole |= _contains_point(lo, hi, math.pi / 2, math.pi)
    return np.where(pole, -np.inf, out[0]), np.where(pole, np.inf, out[1])


def _cosh(a):
    lo, hi = a
    mx = np.maximum(np.abs(lo), np.abs(hi))
    mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    with np.errstate(over="ignore"):
        out = _widen(np.cosh(mn), np.cosh(mx))
    return np.maximum(out[0], 1.0), out[1]


def _abs(a):
    lo, hi = a
    mx = np.maximum(np.abs(lo), np.abs(hi))
    mn = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
    return mn, mx


def _sign(a):
    return np.sign(a[0]), np.sign(a[1])


_UNARY = {
    sympy.exp: _monotone(np.exp),
    sympy.tanh: _monotone(np.tanh),
    sympy.sinh: _monotone(np.sinh),
    sympy.atan: _monotone(np.arctan),
    sympy.log: _log,
    sympy.sin: _sin_like(np.sin, math.pi / 2, -math.pi / 2),
    sympy.cos: _sin_like(np.cos, 0.0, math.pi),
    sympy.tan: _tan,
    sympy.cosh: _cosh,
    sympy.Abs: _abs,
    sympy.sign: _sign,
}


def _const(value: sympy.Expr) -> tuple[float, float]:
    v = float(value)
    exact = (value.is_Integer and abs(int(value)) <= 2**53) or isinstance(value, sympy.Float)
    if exact:
        return v, v
    return float(np.nextafter(v, -np.inf)), float(np.nextafter(v, np.inf))


# --------------------------------------------------------------------------- the program
class IntervalProgram:
    """Interval evaluator of sympy expressions, compiled once, vectorized over boxes.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        The outputs (shared subexpressions are evaluated once).
    variables : sequence of sympy.Symbol
        Symbols that receive intervals (the box's coordinates).
    fixed : mapping of sympy.Symbol to float, optional
        Symbols with known values (parameters); every other free symbol is an error.
    """

    def __init__(
        self,
        exprs: Sequence[sympy.Expr],
        variables: Sequence[sympy.Symbol],
        fixed: Mapping[sympy.Symbol, float] | None = None,
    ) -> None:
        self.variables = tuple(variables)
        fixed = dict(fixed or {})
        index: dict[sympy.Basic, int] = {}
        code: list[tuple] = []

        def emit(e: sympy.Basic) -> int:
            hit = index.get(e)
            if hit is not None:
                return hit
            if e.is_Symbol:
                if e in self.variables:
                    ins = ("var", self.variables.index(e))
                elif e in fixed:
                    v = float(fixed[e])
                    ins = ("const", v, v)
                else:
                    raise PlantError(f"no value or interval for symbol {e} in a bound")
            elif e.is_Number or e in (sympy.pi, sympy.E):
                ins = ("const", *_const(e))
            elif e.is_Add or e.is_Mul:
                args = [emit(a) for a in e.args]
                ins = ("add" if e.is_Add else "mul", tuple(args))
            elif e.is_Pow:
                base, ex = e.args
                b = emit(base)
                if ex.is_Integer:
                    ins = ("ipow", b, int(ex))
                elif ex.is_Number:
                    ins = ("rpow", b, float(ex))
                else:  # a^b = exp(b log a)
                    ins = ("gpow", b, emit(ex))
            elif type(e) in _UNARY:
                ins = ("unary", type(e), emit(e.args[0]))
            elif isinstance(e, sympy.Min | sympy.Max):
                ins = ("min" if isinstance(e, sympy.Min) else "max", tuple(emit(a) for a in e.args))
            else:
                raise PlantError(f"cannot bound {type(e).__name__} by interval arithmetic (in {e})")
            code.append(ins)
            index[e] = len(code) - 1
            return index[e]

        self.outputs = tuple(emit(sympy.sympify(e)) for e in exprs)
        self.code = tuple(code)

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Enclosures of the outputs over boxes ``[lo, hi]`` of shape (m, n_variables)."""
        lo = np.atleast_2d(np.asarray(lo, dtype=float))
        hi = np.atleast_2d(np.asarray(hi, dtype=float))
        m = lo.shape[0]
        vals: list[tuple[np.ndarray, np.ndarray]] = []
        for ins in self.code:
            op = ins[0]
            if op == "var":
                out = (lo[:, ins[1]], hi[:, ins[1]])
            elif op == "const":
                out = (np.full(m, ins[1]), np.full(m, ins[2]))
            elif op == "add":
                out = vals[ins[1][0]]
                for a in ins[1][1:]:
                    out = _add(out, vals[a])
            elif op == "mul":
                out = vals[ins[1][0]]
                for a in ins[1][1:]:
                    out = _mul(out, vals[a])
            elif op == "ipow":
                out = _int_pow(vals[ins[1]], ins[2])
            elif op == "rpow":
                out = _real_pow(vals[ins[1]], ins[2])
            elif op == "gpow":
                out = _UNARY[sympy.exp](_mul(vals[ins[2]], _log(vals[ins[1]])))
            elif op == "unary":
                out = _UNARY[ins[1]](vals[ins[2]])
            elif op == "min":
                out = vals[ins[1][0]]
                for a in ins[1][1:]:
                    out = (np.minimum(out[0], vals[a][0]), np.minimum(out[1], vals[a][1]))
            else:  # max
                out = vals[ins[1][0]]
                for a in ins[1][1:]:
                    out = (np.maximum(out[0], vals[a][0]), np.maximum(out[1], vals[a][1]))
            vals.append(out)
        return [vals[i] for i in self.outputs]

    def point(self, x: np.ndarray) -> list[np.ndarray]:
        """Values at points ``x`` (m, n_variables) (midpoints of degenerate enclosures)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return [0.5 * (a + b) for a, b in self(x, x)]


# --------------------------------------------------------------------------- branch and bound
@dataclass(frozen=True)
class BoxBound:
    """A bracket of the supremum of an objective over a box.

    Attributes
    ----------
    upper : float
        Rigorous upper bound (interval arithmetic, outward rounding).
    lower : float
        Value attained at ``argmax`` (so ``lower <= sup <= upper``).
    argmax : tuple of float
        The best point found.
    boxes : int
        Boxes evaluated by the branch and bound.
    converged : bool
        Whether the relative gap reached ``rtol``.
    rtol : float
    """

    upper: float
    lower: float
    argmax: tuple[float, ...]
    boxes: int
    converged: bool
    rtol: float

    @property
    def gap(self) -> float:
        """``(upper - lower) / max(|lower|, tiny)``."""
        return (self.upper - self.lower) / max(abs(self.lower), 1e-300)

    def to_dict(self) -> dict[str, Any]:
        return {
            "upper": self.upper,
            "lower": self.lower,
            "relative_gap": self.gap,
            "argmax": list(self.argmax),
            "boxes": self.boxes,
            "converged": self.converged,
            "rtol": self.rtol,
        }


def _objective(lo, hi, mode: str):
    if mode == "max":
        return hi
    if mode == "min":  # maximize -f
        return -lo
    return np.maximum(np.abs(lo), np.abs(hi))


def _point_objective(v, mode: str):
    if mode == "max":
        return v
    if mode == "min":
        return -v
    return np.abs(v)


def bound_over_box(
    expr: sympy.Expr,
    variables: Sequence[sympy.Symbol],
    box: Any,
    fixed: Mapping[sympy.Symbol, float] | None = None,
    *,
    mode: str = "abs",
    rtol: float = 1e-3,
    atol: float = 1e-12,
    max_boxes: int = 200_000,
    batch: int = 64,
    samples: int = 256,
    seed: int = 0,
    polish: bool = True,
) -> BoxBound:
    """Bracket ``sup |f|`` (``mode="abs"``), ``sup f`` (``"max"``) or ``sup -f`` (``"min"``).

    Parameters
    ----------
    expr : sympy.Expr
        f, in ``variables`` and the ``fixed`` symbols.
    variables : sequence of sympy.Symbol
    box : array_like, shape (n, 2)
        ``[lo, hi]`` per variable (finite, lo <= hi).
    fixed : mapping, optional
        Values of the other symbols (e.g. one agent's parameters).
    mode : {"abs", "max", "min"}
    rtol, atol : float
        Stop when ``upper - lower <= max(rtol * |lower|, atol)``.
    max_boxes : int
        Budget of evaluated boxes; the bound stays valid when it is exhausted.
    seed : int
        Seed of the random samples of the lower bound.

    Returns
    -------
    BoxBound
    """
    return bound_over_boxes(
        expr, variables, [box], [fixed or {}], mode=mode, rtol=rtol, atol=atol,
        max_boxes=max_boxes, batch=batch, samples=samples, seed=seed, polish=polish,
    )[0]


class _RowProgram:
    """One problem's view of a program whose trailing variables are its fixed values."""

    def __init__(self, prog: IntervalProgram, values: np.ndarray) -> None:
        self.prog = prog
        self.values = values

    def point(self, x: np.ndarray) -> list[np.ndarray]:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        return self.prog.point(np.hstack([x, np.broadcast_to(self.values, (x.shape[0], self.values.size))]))


def bound_over_boxes(
    expr: sympy.Expr,
    variables: Sequence[sympy.Symbol],
    boxes: Sequence[Any],
    fixed: Sequence[Mapping[sympy.Symbol, float]],
    *,
    mode: str = "abs",
    rtol: float = 1e-3,
    atol: float = 1e-12,
    max_boxes: int = 200_000,
    batch: int = 64,
    samples: int = 256,
    seed: int = 0,
    polish: bool = True,
) -> list[BoxBound]:
    """:func:`bound_over_box` for several problems at once: one per ``(box, fixed)`` pair.

    The problems share ``expr`` and ``variables`` and differ in their box and in the
    values of the fixed symbols (e.g. the agents' parameters; every mapping has the same
    symbols). Each runs its own branch and bound, exactly as :func:`bound_over_box` would
    (the same samples, polish, heap, splits and stopping rule, hence the same
    :class:`BoxBound`), but in lockstep: the boxes of all problems still running are
    enclosed in one vectorised evaluation per step, the fixed values entering the
    program as degenerate intervals (bit for bit the constants they were).
    """
    if mode not in ("abs", "max", "min"):
        raise ValueError(f"mode must be 'abs', 'max' or 'min', got {mode!r}")
    if len(boxes) != len(fixed):
        raise ValueError(f"needs one fixed mapping per box, got {len(fixed)} for {len(boxes)}")
    variables = tuple(variables)
    n = len(variables)
    keys = tuple(fixed[0]) if fixed else ()
    for f in fixed:
        if set(f) != set(keys):
            raise PlantError("every problem of a batched bound needs the same fixed symbols")
    B = []
    for box in boxes:
        box = np.asarray(box, dtype=float).reshape(n, 2)
        if not np.all(np.isfinite(box)) or np.any(box[:, 0] > box[:, 1]):
            raise PlantError(f"a bounding box must be finite with lo <= hi, got {box.tolist()}")
        B.append(box)
    F = np.array([[float(f[k]) for k in keys] for f in fixed]).reshape(len(B), len(keys))
    expr = sympy.sympify(expr)
    # the mean-value form needs every partial derivative: estimate their size first
    size = _tree_size(expr)
    est = sum(_occurrences(expr, v) * (size + 4) for v in variables)
    check_derivative(est, "the gradient of a bounded expression", "plant.equations", error=PlantError)
    grads = [sympy.diff(expr, v) for v in variables]
    prog = IntervalProgram([expr, *grads], (*variables, *keys))

    def enclose(lo: np.ndarray, hi: np.ndarray, fv: np.ndarray) -> np.ndarray:
        """Upper bound of the objective per box (natural extension ∩ mean-value form);
        ``fv`` holds each box's fixed values."""
        outs = prog(np.hstack([lo, fv]), np.hstack([hi, fv]))
        flo, fhi = outs[0]
        c = 0.5 * (lo + hi)
        cf = np.hstack([c, fv])
        fc = prog(cf, cf)[0]
        mlo, mhi = fc
        for j in range(n):
            g = outs[1 + j]
            d = (_down(lo[:, j] - c[:, j]), _up(hi[:, j] - c[:, j]))
            mlo, mhi = _add((mlo, mhi), _mul(g, d))
        with np.errstate(invalid="ignore"):
            blo = np.fmax(flo, mlo)  # intersection (fmax/fmin ignore a NaN side)
            bhi = np.fmin(fhi, mhi)
        ub = _objective(blo, bhi, mode)
        return np.where(np.isnan(ub), np.inf, ub)

    def values(x: np.ndarray, fv: np.ndarray) -> np.ndarray:
        v = _point_objective(prog.point(np.hstack([x, fv]))[0], mode)
        return np.where(np.isfinite(v), v, -np.inf)

    def rows(fv_row: np.ndarray, m: int) -> np.ndarray:
        return np.broadcast_to(fv_row, (m, fv_row.size))

    state = []
    for q, box in enumerate(B):
        lo0, hi0 = box[:, 0].copy(), box[:, 1].copy()
        # lower bound: vertices, centre, seeded random samples, then a local polish
        rng = np.random.default_rng(seed)
        pts = [0.5 * (lo0 + hi0)[None, :], lo0 + (hi0 - lo0) * rng.random((samples, n))]
        if n <= 10:
            corners = np.array(np.meshgrid(*[box[j] for j in range(n)], indexing="ij"))
            pts.append(corners.reshape(n, -1).T)
        P = np.vstack(pts)
        V = values(P, rows(F[q], P.shape[0]))
        best = int(np.argmax(V))
        lower, arg = float(V[best]), P[best].copy()
        if polish:
            lower, arg = _polish(
                _RowProgram(prog, F[q]), mode, box, P[np.argsort(-V)[:4]], lower, arg
            )
        ub0 = float(enclose(lo0[None, :], hi0[None, :], F[q][None, :])[0])
        st = {
            "width0": np.where(hi0 > lo0, hi0 - lo0, 1.0),
            "heap": [(-ub0, 0, lo0, hi0)],
            "counter": 0,
            "n_boxes": 1,
            "dropped": -np.inf,  # largest upper bound of a box dropped as no better than lower
            "converged": False,
            "done": False,
            "lower": lower,
            "arg": arg,
        }
        state.append(st)

    while True:
        # each running problem takes its step's boxes, exactly as it would alone
        work = []
        for q, st in enumerate(state):
            if st["done"]:
                continue
            heap = st["heap"]
            if not heap:
                st["done"] = True
                continue
            top = -heap[0][0]
            tol = max(rtol * abs(st["lower"]), atol)
            if top - st["lower"] <= tol:
                st["converged"], st["done"] = True, True
                continue
            if st["n_boxes"] >= max_boxes:
                st["done"] = True
                continue
            take = [heapq.heappop(heap) for _ in range(min(batch, len(heap)))]
            los = np.array([t[2] for t in take])
            his = np.array([t[3] for t in take])
            rel = (his - los) / st["width0"]
            j = np.argmax(rel, axis=1)
            idx = np.arange(len(take))
            mid = 0.5 * (los[idx, j] + his[idx, j])
            l1, h1 = los.copy(), his.copy()
            h1[idx, j] = mid
            l2, h2 = los.copy(), his.copy()
            l2[idx, j] = mid
            work.append((q, np.vstack([l1, l2]), np.vstack([h1, h2]), bool(np.all(rel[idx, j] < 1e-15))))
        if not work:
            break
        clo = np.vstack([w[1] for w in work])
        chi = np.vstack([w[2] for w in work])
        fv = np.vstack([rows(F[w[0]], w[1].shape[0]) for w in work])
        ubs_all = enclose(clo, chi, fv)
        cv_all = values(0.5 * (clo + chi), fv)
        a = 0
        for q, wlo, whi, stuck in work:
            st = state[q]
            m = wlo.shape[0]
            ubs, cv = ubs_all[a : a + m], cv_all[a : a + m]
            a += m
            st["n_boxes"] += m
            k = int(np.argmax(cv))
            if cv[k] > st["lower"]:
                st["lower"], st["arg"] = float(cv[k]), 0.5 * (wlo[k] + whi[k])
            tol = max(rtol * abs(st["lower"]), atol)
            for r_ in range(m):
                if ubs[r_] - st["lower"] <= tol:
                    st["dropped"] = max(st["dropped"], float(ubs[r_]))
                    continue
                st["counter"] += 1
                heapq.heappush(st["heap"], (-float(ubs[r_]), st["counter"], wlo[r_], whi[r_]))
            if stuck:  # cannot split further
                st["done"] = True

    out = []
    for st in state:
        heap, lower = st["heap"], st["lower"]
        upper = max(-heap[0][0] if heap else -np.inf, st["dropped"], lower)
        out.append(
            BoxBound(
                float(upper),
                float(lower),
                tuple(float(v) for v in st["arg"]),
                st["n_boxes"],
                bool(st["converged"] or not heap),
                float(rtol),
            )
        )
    return out


def _polish(prog, mode, box, starts, lower, arg):
    """Improve the lower bound with L-BFGS-B from the best samples (analytic gradient)."""
    from scipy.optimize import minimize

    n = box.shape[0]
    bounds = [(float(a), float(b)) for a, b in box]

    def fun(x):
        vals = prog.point(x[None, :])
        f = float(vals[0][0])
        g = np.array([float(v[0]) for v in vals[1:]])
        if mode == "min":
            return f, g  # maximize -f = minimize f
        if mode == "max":
            return -f, -g
        s = 1.0 if f >= 0 else -1.0
        return -s * f, -s * g

    for x0 in starts:
        try:
            res = minimize(
                fun,
                np.clip(x0, box[:, 0], box[:, 1]),
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": 200},
            )
        except (ValueError, FloatingPointError):  # pragma: no cover - non-finite region
            continue
        x = np.clip(res.x, box[:, 0], box[:, 1]).reshape(1, n)
        v = float(_point_objective(prog.point(x)[0], mode)[0])
        if np.isfinite(v) and v > lower:
            lower, arg = v, x[0].copy()
    return lower, arg


def range_over_box(
    expr: sympy.Expr,
    variables: Sequence[sympy.Symbol],
    box: Any,
    fixed: Mapping[sympy.Symbol, float] | None = None,
    **kw,
) -> tuple[BoxBound, BoxBound]:
    """``(sup f, sup -f)`` brackets: the range of f over the box is within
    ``[-second.upper, first.upper]``."""
    return (
        bound_over_box(expr, variables, box, fixed, mode="max", **kw),
        bound_over_box(expr, variables, box, fixed, mode="min", **kw),
    )


# --------------------------------------------------------------------------- C_h
def _param_rows(plant, params) -> list[np.ndarray | None]:
    names = plant.parameter_names
    if not names:
        return [None]
    P = np.asarray(plant.parameter_values if params is None else params, dtype=float)
    P = np.atleast_2d(P)
    if P.shape[1] != len(names):
        raise PlantError(
            f"parameter rows need {len(names)} values ({', '.join(names)}), got shape {P.shape}"
        )
    return [row for row in np.unique(P, axis=0)]


def h_expression(plant, k: Sequence[float]) -> sympy.Expr:
    """h = k_1 rho_1 + ... + k_{r-1} rho_{r-1} + rho_r in the original states (eq. (2))."""
    r = plant.relative_degree
    kk = [float(v) for v in k]
    if len(kk) == r and kk[-1] == 1.0:
        kk = kk[:-1]
    if len(kk) != r - 1:
        raise PlantError(f"k needs r - 1 = {r - 1} entries, got {len(kk)}")
    rho = plant.rho
    return sum((sympy.Float(kk[j]) * rho[j] for j in range(r - 1)), sympy.S.Zero) + rho[r - 1]


def sup_abs_h_box(
    plant, k: Sequence[float], box: Any, params: Any = None, *, rtol: float = 1e-3, **kw
) -> tuple[float, float]:
    """A rigorous bracket of ``sup_i sup_{x in box} |h_i(x)|`` for a box in original states.

    Parameters
    ----------
    plant : StrictFeedbackPlant
    k : sequence of float
        ``k_1..k_{r-1}`` (a trailing ``k_r = 1`` is accepted).
    box : array_like, shape (r, 2) (extra rows, e.g. zero states, are ignored)
        ``[lo, hi]`` of x_1..x_r.
    params : array_like, shape (N, n_p) or (n_p,), optional
        Agents' parameters (default ``plant.parameter_values``); the supremum is over
        all of them.
    rtol : float
        Relative gap at which the branch and bound stops (default 1e-3).

    Returns
    -------
    (upper, lower) : tuple of float
        ``upper`` is a rigorous upper bound (interval arithmetic with outward rounding);
        ``lower`` is attained at some point of the box, so the true supremum lies in
        between. They differ by at most ``rtol * lower`` unless the box budget ran out.
    """
    return _sup_abs_h(plant, k, box, params, rtol=rtol, **kw)[:2]


def _sup_abs_h(plant, k, box, params, *, rtol=1e-3, **kw) -> tuple[float, float, list]:
    r = plant.relative_degree
    box = np.asarray(box, dtype=float)
    if box.ndim != 2 or box.shape[1] != 2 or box.shape[0] < r:
        raise PlantError(f"the box needs r = {r} rows [lo, hi], got shape {box.shape}")
    expr = h_expression(plant, k)
    syms = plant.symbols
    xs = [syms[s] for s in plant.states]
    ps = [syms[s] for s in plant.parameter_names]
    upper, lower, details = 0.0, 0.0, []
    for row in _param_rows(plant, params):
        fixed = {} if row is None else dict(zip(ps, row, strict=True))
        b = bound_over_box(expr, xs, box[:r], fixed, mode="abs", rtol=rtol, **kw)
        upper, lower = max(upper, b.upper), max(lower, b.lower)
        details.append(b)
    return upper, lower, details

"""Saturation bounds M of the ESO (10) and the bound C_h for nonlinear coordinate changes.

Remark 3 of the paper asks for ``M_j >= sup_i |rho_ij|`` (j <= r + 1, rho_{r+1} = F, the
extended state) "such that the saturations will not be invoked in the steady state of the
observer". The supremum is over the set the closed loop operates in, which the paper
leaves open. zihdesign computes it over a documented **operating set** and then refines
it from simulation (the eps line search of ``workflow/_tuning.py``):

* **rho** (per agent, one box for all agents): the hull of the initial rho box and the
  *consensus set* ``{rho_1 = h*/k_1, rho_2 = ... = rho_r = 0}``, h* ranging over
  ``[min h(0), max h(0)]`` (at consensus h_i = h* and rho~ of (3) is at its equilibrium).
  For an initial box in normal-form coordinates the rho box is the box itself; for a box
  in the original states it is a rigorous outer box of its image ``rho(box)`` (interval
  branch and bound, ``plant/_bounds.py``); explicit states give their hull.
* **z**: a given ``zero_box`` (``[initial] zero_box``: a set containing z(t) for all t,
  Assumption A3), else the initial z box (right when the zero dynamics are
  non-expansive, as in the paper's example, where ``|z|`` decreases).
* **w**, per agent: the range of ``w(t, i)`` sampled every ``T/8`` (at least 2001 points)
  over ``[0, horizon]``. The horizon is an argument: the workflow passes the largest of
  ``[tuning] horizon``, the simulated horizon (``[simulate] horizon`` or ``steps * T``)
  and a horizon its caller asks for, so the ranges cover every run the bounds serve.

This module sees no spec: the plant, the initial set, k, T, the horizon and the optional
``zero_box`` / given M / margin are explicit arguments.

``sup |rho_j|`` (j <= r) over a box is exact (the larger endpoint modulus). ``sup |F|`` is
found with CasADi/IPOPT from several seeded starts (the box centre, the best of 2000
seeded samples and the vertices, random points), maximizing ``F`` and ``-F`` per agent;
the value reported is *attained*, hence a lower bound of the true supremum, and the
interval branch and bound of ``plant/_bounds.py`` gives a rigorous upper bound beside it.
The samples of w and F are valued with vectorised numpy over all samples at once, on the
sympy trees the CasADi functions are lowered from (``plant/_lowering.py``).
The chosen M is ``M_margin`` (``[tuning] M_margin``, default 1.2) times the larger of that
supremum and the simulated envelope (:func:`run_envelope`), i.e. the largest ``|rho_j|`` and
``|F|`` seen after the transient in the tuning runs. A given ``[design] M`` is kept, and
:class:`EsoBounds` says (and a :class:`~zihdesign.ZihWarning` warns) when it lies below
either supremum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from zihdesign._core.warnings import warn as _warn
from zihdesign.errors import SpecError

__all__ = [
    "DEFAULT_M_MARGIN",
    "M_RAISE_TOL",
    "EsoBounds",
    "OperatingSet",
    "eso_bounds",
    "operating_set",
    "raise_M",
    "run_envelope",
    "sup_abs_F",
]

#: ``[tuning] M_margin``'s default: M = 1.2 x the larger supremum.
DEFAULT_M_MARGIN = 1.2
#: Relative increase of some M_j (margin x envelope over the M in use) that triggers a
#: re-check of the chosen eps; smaller excesses leave M as simulated.
M_RAISE_TOL = 0.05
_W_GRID_MIN = 2001
_NLP_SAMPLES = 2000
_NLP_STARTS = 6


# --------------------------------------------------------------------------- operating set
@dataclass(frozen=True, eq=False)
class OperatingSet:
    """The sets over which the saturation bounds are computed (see the module docstring).

    Attributes
    ----------
    rho_initial : (r, 2) array
        Box of the initial normal-form coordinates.
    rho : (r, 2) array
        The operating rho box: hull of ``rho_initial`` and the consensus set.
    z : (n_z, 2) array
    w : (N, n_w, 2) array
        Per-agent disturbance ranges.
    h_range : (2,) array
        ``[min h(0), max h(0)]`` over the initial set and all agents.
    horizon : float
        The time span of the disturbance ranges.
    notes : dict
        How each part was obtained.
    """

    rho_initial: np.ndarray
    rho: np.ndarray
    z: np.ndarray
    w: np.ndarray
    h_range: np.ndarray
    horizon: float
    notes: dict

    def to_dict(self) -> dict[str, Any]:
        return {
            "rho_initial_box": self.rho_initial.tolist(),
            "rho_box": self.rho.tolist(),
            "z_box": self.z.tolist(),
            "w_range_per_agent": self.w.tolist(),
            "h_range": self.h_range.tolist(),
            "horizon": self.horizon,
            "notes": dict(self.notes),
        }


def _hull(*boxes: np.ndarray) -> np.ndarray:
    stack = np.stack([np.asarray(b, dtype=float) for b in boxes])
    return np.column_stack([stack[:, :, 0].min(axis=0), stack[:, :, 1].max(axis=0)])


def _kk(k, r: int) -> np.ndarray:
    kk = np.asarray(list(k), dtype=float)
    if kk.size == r and r >= 1 and kk[-1] == 1.0:
        kk = kk[:-1]
    if kk.size != r - 1:
        raise SpecError(f"k needs r - 1 = {r - 1} entries, got {kk.size}", field="design.k")
    return np.append(kk, 1.0)


_EVAL_BLOCK = 1 << 20  # samples per vectorised evaluation: bounds the temporaries (8 MB each)


def _w_ranges(plant, horizon: float, T: float) -> np.ndarray:
    """Per agent, ``[min, max]`` of each ``w(t, i)`` over the sampled ``[0, horizon]``.

    The laws are evaluated with numpy over all samples at once (the same sympy trees the
    CasADi functions are lowered from, by the same node-by-node translation), in blocks of
    agents that keep the temporaries under ``_EVAL_BLOCK`` values.
    """
    from zihdesign.plant._lowering import numpy_eval

    N = plant.n_agents
    nw = len(plant.disturbances)
    if nw == 0:
        return np.zeros((N, 0, 2))
    n_t = max(_W_GRID_MIN, math.ceil(8 * horizon / T) + 1)
    t = np.linspace(0.0, horizon, n_t)
    P = np.asarray(plant.parameter_values, dtype=float).reshape(N, -1)
    syms = plant.symbols
    psyms = [syms[s] for s in plant.parameter_names]
    out = np.zeros((N, nw, 2))
    t_block = max(1, min(n_t, _EVAL_BLOCK))
    a_block = max(1, _EVAL_BLOCK // t_block)
    for a0 in range(0, N, a_block):
        rows = slice(a0, min(N, a0 + a_block))
        n_a = rows.stop - rows.start
        lo = np.full((n_a, nw), np.inf)
        hi = np.full((n_a, nw), -np.inf)
        for t0 in range(0, n_t, t_block):
            tb = t[t0 : t0 + t_block]
            ia = np.arange(a0 + 1.0, rows.stop + 1.0)[:, None]
            leaves = {syms["t"]: tb[None, :], syms["i"]: ia}
            leaves.update({ps: P[rows, k][:, None] for k, ps in enumerate(psyms)})
            for j, expr in enumerate(plant.signal_expressions):
                vals = numpy_eval(expr, leaves, (n_a, tb.size))
                # np.minimum/np.maximum propagate a NaN sample, as one min over all would
                lo[:, j] = np.minimum(lo[:, j], vals.min(axis=1))
                hi[:, j] = np.maximum(hi[:, j], vals.max(axis=1))
        out[rows, :, 0] = lo
        out[rows, :, 1] = hi
    return out


def operating_set(
    plant, initial, k, *, T: float, horizon: float, zero_box=None
) -> OperatingSet:
    """The operating set of a strict-feedback plant (see the module docstring).

    Parameters
    ----------
    plant : StrictFeedbackPlant
    initial : InitialSet
        The initial states or box (original or normal-form coordinates).
    k : sequence of float
        h-gains ``k_1 .. k_{r-1}`` (a trailing ``k_r = 1`` is accepted).
    T : float
        Sampling period (the disturbance grid is at most ``T/8``).
    horizon : float
        Time span ``[0, horizon]`` of the disturbance ranges; the caller makes it cover
        every run the bounds are for.
    zero_box : (n_z, 2) array_like, optional
        A box containing z(t) for all t (Assumption A3); default: the initial z box.

    Raises
    ------
    SpecError
        Empty initial set, wrong length of k or of ``zero_box``.
    """
    from zihdesign.plant._bounds import h_expression, range_over_box

    init = initial
    r = plant.relative_degree
    nz = len(plant.zero_states)
    kk = _kk(k, r)
    T = float(T)
    if init.empty:
        raise SpecError("the saturation bounds need [initial] states or box", field="initial")
    P = np.asarray(plant.parameter_values, dtype=float)
    notes: dict[str, str] = {}
    rows = init.box if init.box is not None else None
    if init.coordinates == "normal-form":
        if rows is not None:
            rho0 = rows[:r].copy()
            lo, hi = rho0[:, 0], rho0[:, 1]
            h_lo = float(np.sum(np.minimum(kk * lo, kk * hi)))
            h_hi = float(np.sum(np.maximum(kk * lo, kk * hi)))
            notes["rho_initial"] = "the initial box (normal-form coordinates)"
        else:
            pts = init.states[:, :r]
            rho0 = np.column_stack([pts.min(axis=0), pts.max(axis=0)])
            h = pts @ kk
            h_lo, h_hi = float(h.min()), float(h.max())
            notes["rho_initial"] = "hull of the initial states (normal-form coordinates)"
    elif rows is None:
        pts = plant.to_rho(init.states[:, :r], P if P.size else None)
        rho0 = np.column_stack([pts.min(axis=0), pts.max(axis=0)])
        h = pts @ kk
        h_lo, h_hi = float(h.min()), float(h.max())
        notes["rho_initial"] = "hull of rho(x) at the initial states"
    else:
        syms = plant.symbols
        xs = [syms[s] for s in plant.states]
        ps = [syms[s] for s in plant.parameter_names]
        prow = np.unique(P, axis=0) if P.size else [None]
        boxes, hl, hh = [], [], []
        hexpr = h_expression(plant, kk[:-1])
        for prm in prow:
            fixed = {} if prm is None else dict(zip(ps, prm, strict=True))
            b = np.zeros((r, 2))
            for j in range(r):
                up, dn = range_over_box(
                    plant.rho[j], xs, rows[:r], fixed, rtol=1e-3, max_boxes=20_000
                )
                b[j] = (-dn.upper, up.upper)
            boxes.append(b)
            up, dn = range_over_box(hexpr, xs, rows[:r], fixed, rtol=1e-3, max_boxes=20_000)
            hl.append(-dn.upper)
            hh.append(up.upper)
        rho0 = _hull(*boxes)
        h_lo, h_hi = float(min(hl)), float(max(hh))
        notes["rho_initial"] = (
            "rigorous outer box of rho(initial box) (interval branch and bound), hull over agents"
        )
    # consensus set: rho_1 = h*/k_1, the rest 0
    cons = np.zeros((r, 2))
    if r == 1:
        cons[0] = (h_lo, h_hi)
    else:
        k1 = float(kk[0])
        cons[0] = sorted((h_lo / k1, h_hi / k1))
    rho_op = _hull(rho0, cons)
    notes["rho"] = (
        "hull of the initial rho box and the consensus set {rho_1 = h*/k_1, rho_j = 0}, "
        "h* in [min h(0), max h(0)]"
    )
    if zero_box is not None:
        zbox = np.asarray(zero_box, dtype=float).reshape(-1, 2)
        if zbox.shape[0] != nz:
            raise SpecError(
                f"zero_box needs {nz} rows, got {zbox.shape[0]}", field="initial.zero_box"
            )
        notes["z"] = "[initial] zero_box (Assumption A3)"
    elif rows is not None:
        zbox = rows[r:].copy()
        notes["z"] = "the initial z box (Assumption A3; no [initial] zero_box given)"
    else:
        zp = init.states[:, r:]
        zbox = np.column_stack([zp.min(axis=0), zp.max(axis=0)]) if nz else np.zeros((0, 2))
        notes["z"] = "hull of the initial z states (no [initial] zero_box given)"
    horizon = float(horizon)
    if not (math.isfinite(horizon) and horizon >= 0):
        raise ValueError(f"horizon must be a finite number >= 0, got {horizon!r}")
    w = _w_ranges(plant, horizon, T)
    notes["w"] = f"range of w(t, i) sampled every <= T/8 over [0, {float(horizon):g}] s"
    return OperatingSet(rho0, rho_op, zbox, w, np.array([h_lo, h_hi]), float(horizon), notes)


# --------------------------------------------------------------------------- sup |F|
def _F_functions(plant):
    import casadi as ca

    r = plant.relative_degree
    nz, nw = len(plant.zero_states), len(plant.disturbances)
    npar = len(plant.parameter_names)
    fn = plant.casadi_functions()["F_rho"]
    v = ca.SX.sym("v", r + nz + nw)
    p = ca.SX.sym("p", npar)
    expr = fn(v[:r], v[r : r + nz], v[r + nz :], p)
    expr = expr if isinstance(expr, ca.SX) else ca.SX(expr)
    return v, p, expr


def _F_values(plant, X: np.ndarray, prm: np.ndarray) -> np.ndarray:
    """F(rho, z, w, p) at the rows ``X = [rho, z, w]`` for one agent's parameters ``prm``.

    Vectorised numpy over all rows at once, walking the same sympy tree the CasADi NLP is
    lowered from (``plant/_lowering.py``: one translation of each node type for both).
    """
    from zihdesign.plant._lowering import numpy_eval

    syms = plant.symbols
    names = [f"rho{j + 1}" for j in range(plant.relative_degree)]
    names += [*plant.zero_states, *plant.disturbances]
    leaves = {syms[nm]: X[:, k] for k, nm in enumerate(names)}
    leaves.update({syms[nm]: float(v) for nm, v in zip(plant.parameter_names, prm, strict=True)})
    return numpy_eval(plant.F, leaves, (X.shape[0],))


def sup_abs_F(
    plant,
    rho_box,
    z_box,
    w_box,
    params,
    *,
    seed: int = 0,
    starts: int = _NLP_STARTS,
    samples: int = _NLP_SAMPLES,
    interval: bool = True,
    _cache: dict | None = None,
) -> dict[str, Any]:
    """Bracket ``sup |F(rho, z, w, p)|`` over a box for one agent's parameters ``params``.

    Returns ``{"sup": attained value (IPOPT multi-start and samples), "argmax": point,
    "upper": rigorous interval upper bound (or None), "interval_converged": bool}``.
    """
    import casadi as ca

    cache = _cache if _cache is not None else {}
    if "F" not in cache:
        cache["F"] = _F_functions(plant)
    v, p, expr = cache["F"]
    box = np.vstack([np.asarray(b, dtype=float).reshape(-1, 2) for b in (rho_box, z_box, w_box)])
    n = box.shape[0]
    prm = np.asarray(params if params is not None else [], dtype=float).ravel()
    lo, hi = box[:, 0], box[:, 1]
    rng = np.random.default_rng(seed)
    pts = [0.5 * (lo + hi)[None, :], lo + (hi - lo) * rng.random((samples, n))]
    if n <= 10:
        corners = np.array(np.meshgrid(*[box[j] for j in range(n)], indexing="ij"))
        pts.append(corners.reshape(n, -1).T)
    X = np.vstack(pts)
    absv = np.abs(_F_values(plant, X, prm))
    best = int(np.argmax(absv))
    sup, arg = float(absv[best]), X[best].copy()
    if "solvers" not in cache:
        opts = {
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": 300,
            "ipopt.tol": 1e-10,
        }
        cache["solvers"] = {
            s: ca.nlpsol(
                f"supF{'p' if s > 0 else 'm'}", "ipopt", {"x": v, "p": p, "f": -s * expr}, opts
            )
            for s in (1.0, -1.0)
        }
    order = np.argsort(-absv)
    x_starts = [
        X[0],
        *X[order[: max(1, starts // 2)]],
        *(lo + (hi - lo) * rng.random((max(0, starts - 1 - starts // 2), n))),
    ]
    found = []
    for _s, solver in cache["solvers"].items():
        for x0 in x_starts:
            try:
                sol = solver(x0=x0, lbx=lo, ubx=hi, p=prm)
            except RuntimeError:  # pragma: no cover - IPOPT failure: keep the samples
                continue
            found.append(np.clip(np.asarray(sol["x"]).ravel(), lo, hi))
    if found:
        # the IPOPT points are valued like the samples (one vectorised evaluation)
        Xs = np.vstack(found)
        vals = np.abs(_F_values(plant, Xs, prm))
        for x, val in zip(Xs, vals, strict=True):
            if math.isfinite(val) and val > sup:
                sup, arg = float(val), x
    out: dict[str, Any] = {
        "sup": sup,
        "argmax": arg.tolist(),
        "upper": None,
        "interval_converged": None,
    }
    if interval:
        _with_interval(plant, [box], [prm], [out], seed)
    return out


def _with_interval(plant, boxes, prms, outs, seed: int) -> None:
    """Add the interval branch and bound of ``sup |F|`` to results of :func:`sup_abs_F`
    (in place): ``upper`` (rigorous), ``interval_converged``, and ``sup`` / ``argmax``
    when the branch and bound attained more. All boxes are bounded in lockstep
    (``bound_over_boxes``: each exactly as alone, one vectorised evaluation per step)."""
    from zihdesign.plant._bounds import bound_over_boxes

    syms = plant.symbols
    variables = [syms[f"rho{j + 1}"] for j in range(plant.relative_degree)]
    variables += [syms[s] for s in plant.zero_states]
    variables += [syms[s] for s in plant.disturbances]
    fixed = [
        {syms[s]: float(val) for s, val in zip(plant.parameter_names, prm, strict=True)}
        for prm in prms
    ]
    bounds = bound_over_boxes(
        plant.F, variables, boxes, fixed, mode="abs", rtol=1e-3, max_boxes=20_000, seed=seed
    )
    for out, b in zip(outs, bounds, strict=True):
        out["upper"] = max(b.upper, out["sup"])
        out["interval_converged"] = b.converged
        if b.lower > out["sup"]:
            out["sup"], out["argmax"] = b.lower, list(b.argmax)


# --------------------------------------------------------------------------- the bounds
@dataclass(frozen=True, eq=False)
class EsoBounds:
    """The saturation bounds M_1..M_{r+1} and how they were found.

    Attributes
    ----------
    names : tuple of str
        ``rho1 .. rhor, F``.
    initial_sup : tuple of float
        ``sup_i |rho_ij|`` over the *initial* set (for F: attained, IPOPT + samples).
    operating_sup : tuple of float
        The same over the operating set (the "bound from NLP").
    operating_upper : tuple of float
        Rigorous upper bounds over the operating set (exact for rho; interval branch and
        bound for F).
    envelope : tuple of float or None
        Largest ``|rho_j|`` and ``|F|`` observed after the transient in the tuning runs.
    margin : float
        ``M_margin``.
    M : tuple of float
        The bounds in force: the given ones, else ``margin * max(operating_sup, envelope)``.
    given : tuple of float or None
        ``[design] M`` as given.
    operating_set : OperatingSet
    argmax_F : list
        Per agent, the point ``(rho, z, w)`` where the largest ``|F|`` was attained.
    """

    names: tuple[str, ...]
    initial_sup: tuple[float, ...]
    operating_sup: tuple[float, ...]
    operating_upper: tuple[float, ...]
    envelope: tuple[float, ...] | None
    margin: float
    M: tuple[float, ...]
    given: tuple[float, ...] | None
    operating_set: OperatingSet
    argmax_F: tuple = ()

    @property
    def bound(self) -> tuple[float, ...]:
        """``max(operating_sup, envelope)`` per state (before the margin)."""
        env = self.envelope or (0.0,) * len(self.names)
        return tuple(max(a, b) for a, b in zip(self.operating_sup, env, strict=True))

    @property
    def below(self) -> tuple[bool, ...] | None:
        """Per state, whether the given M lies below :attr:`bound`; None if none given."""
        if self.given is None:
            return None
        return tuple(g < b for g, b in zip(self.given, self.bound, strict=True))

    @property
    def below_initial(self) -> tuple[bool, ...] | None:
        """Per state, whether the given M lies below the supremum over the initial set."""
        if self.given is None:
            return None
        return tuple(g < b for g, b in zip(self.given, self.initial_sup, strict=True))

    def with_envelope(self, envelope) -> EsoBounds:
        """A copy refined with the simulated envelope (M recomputed unless given)."""
        env = tuple(float(v) for v in envelope)
        if len(env) != len(self.names):
            raise ValueError(f"envelope needs {len(self.names)} entries, got {len(env)}")
        out = replace(self, envelope=env)
        if self.given is None:
            out = replace(out, M=tuple(self.margin * b for b in out.bound))
        return out

    def messages(self) -> list[str]:
        """One sentence per given bound below the supremum, with the true figures."""
        out = []
        if self.given is None:
            return out
        for j, name in enumerate(self.names):
            g = self.given[j]
            parts = []
            if g < self.initial_sup[j]:
                parts.append(f"sup |{name}| = {self.initial_sup[j]:.4g} over the initial set")
            if g < self.operating_sup[j]:
                parts.append(f"sup |{name}| = {self.operating_sup[j]:.4g} over the operating set")
            if self.envelope is not None and g < self.envelope[j]:
                parts.append(f"|{name}| reaches {self.envelope[j]:.4g} in simulation")
            if parts:
                parts_text = "; ".join(parts)
                msg = f"M_{j + 1} = {g:g} lies below the bound on |{name}|: {parts_text}"
                out.append(msg)
        return out

    def to_dict(self) -> dict[str, Any]:
        rows = []
        for j, name in enumerate(self.names):
            rows.append(
                {
                    "state": name,
                    "initial_set_sup": self.initial_sup[j],
                    "nlp": self.operating_sup[j],
                    "interval_upper": self.operating_upper[j],
                    "envelope": None if self.envelope is None else self.envelope[j],
                    "chosen": self.M[j],
                    "given": None if self.given is None else self.given[j],
                    "below": None if self.given is None else bool(self.below[j]),
                    "below_initial_set": None
                    if self.given is None
                    else bool(self.below_initial[j]),
                }
            )
        return {
            "M": list(self.M),
            "margin": self.margin,
            "per_state": rows,
            "messages": self.messages(),
            "operating_set": self.operating_set.to_dict(),
            "argmax_F": [list(a) for a in self.argmax_F],
            "method": (
                "rho: exact over boxes; F: CasADi/IPOPT multi-start (seeded) with samples, "
                "interval branch and bound for the upper bound; M = margin * max(NLP, "
                "simulated envelope) unless given"
            ),
        }


def eso_bounds(
    plant,
    initial,
    k,
    *,
    T: float,
    horizon: float,
    margin: float = DEFAULT_M_MARGIN,
    given=None,
    zero_box=None,
    envelope=None,
    seed: int = 0,
    interval: bool = True,
    warn: bool = True,
) -> EsoBounds:
    """The saturation bounds M of Remark 3 for a strict-feedback plant (module docstring).

    Parameters
    ----------
    plant : StrictFeedbackPlant
    initial : InitialSet
    k : sequence of float
        h-gains ``k_1 .. k_{r-1}``.
    T : float
        Sampling period.
    horizon : float
        Span of the disturbance ranges (see :func:`operating_set`).
    margin : float
        ``M_margin``: M = margin x the larger supremum.
    given : sequence of float, optional
        Fixed M (``None`` or ``()``: none); checked against the suprema, never changed.
    zero_box : (n_z, 2) array_like, optional
        See :func:`operating_set`.
    envelope : sequence of float, optional
        Simulated envelope to refine with (see :meth:`EsoBounds.with_envelope`).
    seed : int
        Seed of the samples and IPOPT starts.
    interval : bool
        Also compute the rigorous interval upper bound of sup ``|F|``.
    warn : bool
        Issue a :class:`ZihWarning` when a given M is below a supremum.
    """
    r = plant.relative_degree
    if given is not None and len(given) == 0:  # () means "no given M"
        given = None
    if given is not None:
        given = tuple(float(v) for v in given)
        if len(given) != r + 1:
            raise SpecError(f"M needs r + 1 = {r + 1} entries, got {len(given)}", field="design.M")
    ops = operating_set(plant, initial, k, T=T, horizon=horizon, zero_box=zero_box)
    P = np.asarray(plant.parameter_values, dtype=float).reshape(plant.n_agents, -1)
    cache: dict = {}
    sup_init = sup_op = up_op = 0.0
    args = []
    ops_res = []
    for i in range(plant.n_agents):
        a = sup_abs_F(
            plant, ops.rho_initial, ops.z, ops.w[i], P[i], seed=seed, interval=False, _cache=cache
        )
        sup_init = max(sup_init, a["sup"])
        ops_res.append(
            sup_abs_F(plant, ops.rho, ops.z, ops.w[i], P[i], seed=seed, interval=False, _cache=cache)
        )
    if interval:  # every agent's branch and bound at once (the same results as one by one)
        boxes = [
            np.vstack([np.asarray(b, dtype=float).reshape(-1, 2) for b in (ops.rho, ops.z, ops.w[i])])
            for i in range(plant.n_agents)
        ]
        _with_interval(plant, boxes, list(P), ops_res, seed)
    for b in ops_res:
        sup_op = max(sup_op, b["sup"])
        up_op = max(up_op, b["upper"] if b["upper"] is not None else math.nan)
        args.append(tuple(b["argmax"]))
    absmax = lambda box: tuple(float(max(abs(lo), abs(hi))) for lo, hi in box)  # noqa: E731
    names = (*(f"rho{j + 1}" for j in range(r)), "F")
    init_sup = (*absmax(ops.rho_initial), sup_init)
    op_sup = (*absmax(ops.rho), sup_op)
    op_up = (*absmax(ops.rho), up_op if interval else math.nan)
    chosen = given if given is not None else tuple(margin * v for v in op_sup)
    out = EsoBounds(
        names, init_sup, op_sup, op_up, None, float(margin), tuple(chosen), given, ops, tuple(args)
    )
    if envelope is not None:
        out = out.with_envelope(envelope)
    if warn:
        for msg in out.messages():
            _warn(msg)
    return out


def run_envelope(results, transient: float) -> tuple[float, ...] | None:
    """Largest ``|rho_j|`` (j <= r) and ``|F|`` over the recorded instants ``t >= transient`` of the
    runs that did not diverge; None when there are none (or nothing was recorded).

    F, the extended state rho_{r+1}, is not recorded; it is the estimate plus the
    estimation error, ``rho_hat_{r+1} + (rho_{r+1} - rho_hat_{r+1})``.
    """
    env = None
    for res in results:
        if res.status != "ok" or res.rho is None or res.rho_hat is None or res.eso_error is None:
            continue
        sel = np.asarray(res.t) >= transient - 1e-12
        if not sel.any():
            continue
        r = res.rho.shape[2]
        rho = np.abs(res.rho[sel]).max(axis=(0, 1))
        F = np.abs(res.rho_hat[sel, :, r] + res.eso_error[sel, :, r]).max()
        cur = np.append(rho, F)
        env = cur if env is None else np.maximum(env, cur)
    return None if env is None else tuple(float(v) for v in env)


def raise_M(M, envelope, margin: float, *, tol: float = M_RAISE_TOL) -> tuple[float, ...]:
    """M refined with a simulated envelope: ``M_j`` becomes ``margin * envelope_j`` where
    that exceeds ``M_j`` by more than the relative ``tol``, and stays otherwise.

    Small excesses leave M as simulated, so a refinement only re-runs a trial when the
    bound in use was clearly too tight.
    """
    return tuple(
        margin * b if margin * b > a * (1 + tol) else a for a, b in zip(M, envelope, strict=True)
    )

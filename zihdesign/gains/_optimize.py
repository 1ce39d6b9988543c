"""CasADi/IPOPT choice of the poles of A~ (132) minimizing C_h; see ``choose_discrete_k``."""

from __future__ import annotations

import numpy as np

from zihdesign.errors import GainError, SolverError
from zihdesign.gains._ch import ch_of_box, ch_of_states
from zihdesign.gains._common import SEPARATION_TOL, UNIT_CIRCLE_MARGIN, coefficients_from_poles, fmt

__all__ = ["optimize_poles"]

#: Extra slack when checking IPOPT's answer against the constraints: IPOPT satisfies
#: them to its tolerance (1e-8) and relaxes bounds by a relative 1e-8.
_FEAS_SLACK = 1e-7


def _start_default(n: int, p_max: float, s_min: float) -> np.ndarray:
    """The default poles projected onto the feasible set (still symmetric, evenly spaced)."""
    if n == 1:
        return np.zeros(1)
    half = 0.5
    half = min(half, p_max)
    half = max(half, (n - 1) * s_min / 2.0)
    return np.linspace(-half, half, n)


def _feasible(p: np.ndarray, p_max: float, s_min: float) -> bool:
    srt = np.sort(p)
    if np.any(np.abs(srt) > p_max + _FEAS_SLACK):
        return False
    return bool(srt.size == 1 or np.min(np.diff(srt)) >= s_min - _FEAS_SLACK)


def _value(p: np.ndarray, x0: np.ndarray | None, box: tuple | None) -> float:
    kk = coefficients_from_poles(p)
    return ch_of_states(kk, x0) if x0 is not None else ch_of_box(kk, *box)


def optimize_poles(
    n: int,
    *,
    x0: np.ndarray | None,
    box: tuple[np.ndarray, np.ndarray] | None,
    p_max: float,
    s_min: float,
    n_starts: int,
    seed: int,
    extra_start: np.ndarray | None = None,
) -> np.ndarray:
    """Sorted poles of A~ minimizing C_h (states ``x0`` or ``box``), multi-start IPOPT."""
    if not (np.isfinite(p_max) and 0 < p_max <= 1.0 - 1e3 * UNIT_CIRCLE_MARGIN):
        raise GainError(
            f"p_max must be in (0, {1 - 1e3 * UNIT_CIRCLE_MARGIN:g}] so that the poles stay "
            f"inside the unit circle, got {p_max!r}",
            field="design.p_max",
        )
    if n > 1 and not (np.isfinite(s_min) and s_min >= 10 * SEPARATION_TOL):
        raise GainError(
            f"s_min must be >= {10 * SEPARATION_TOL:g} (10 x the repeated-eigenvalue "
            f"tolerance), got {s_min!r}",
            field="design.s_min",
        )
    if n > 1 and (n - 1) * s_min > 2 * p_max:
        raise GainError(
            f"{n} poles at least s_min = {s_min:g} apart do not fit in [-{p_max:g}, {p_max:g}] "
            f"(need (r-2) s_min <= 2 p_max)",
            field="design.s_min",
        )
    if isinstance(n_starts, bool) or not isinstance(n_starts, (int, np.integer)) or n_starts < 0:
        raise GainError(f"n_starts must be an integer >= 0, got {n_starts!r}", field="n_starts")

    import casadi as ca

    r = n + 1
    # Work with states scaled to O(1) so that IPOPT's absolute tolerances mean the same
    # thing whatever the units of x.
    if x0 is not None:
        scale = float(np.max(np.abs(x0))) or 1.0
        xs = x0 / scale
    else:
        scale = float(max(np.max(np.abs(box[0])), np.max(np.abs(box[1])))) or 1.0
        lo, hi = box[0] / scale, box[1] / scale

    p = ca.SX.sym("p", n)
    t = ca.SX.sym("t")
    c = [ca.SX(1.0)]
    for i in range(n):
        # Multiply the monic polynomial by (s - p_i); c[j] is the coefficient of s^(deg-j).
        c = [c[0]] + [c[j] - p[i] * c[j - 1] for j in range(1, len(c))] + [-p[i] * c[-1]]
    k = [c[n + 1 - j] for j in range(1, n + 1)]  # k_j multiplies x_j; k_1 = c_n

    g, lbg, ubg = [], [], []
    for i in range(n - 1):
        g.append(p[i + 1] - p[i])
        lbg.append(s_min)
        ubg.append(ca.inf)
    if x0 is not None:
        extra_vars: list = []
        for m in range(xs.shape[0]):
            h = sum(k[j] * xs[m, j] for j in range(n)) + xs[m, n]
            g += [t - h, t + h]
            lbg += [0.0, 0.0]
            ubg += [ca.inf, ca.inf]
    else:
        u = ca.SX.sym("u", n)
        w = ca.SX.sym("w", n)
        extra_vars = [u, w]
        for j in range(n):
            g += [u[j] - k[j] * lo[j], u[j] - k[j] * hi[j]]
            g += [k[j] * lo[j] - w[j], k[j] * hi[j] - w[j]]
            lbg += [0.0] * 4
            ubg += [ca.inf] * 4
        g += [t - ca.sum1(u) - hi[n], t + ca.sum1(w) + lo[n]]
        lbg += [0.0, 0.0]
        ubg += [ca.inf, ca.inf]
    z = ca.vertcat(p, t, *extra_vars)
    nz = z.shape[0]
    lbz = [-p_max] * n + [0.0] + [-ca.inf] * (nz - n - 1)
    ubz = [p_max] * n + [ca.inf] * (nz - n)
    opts = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": 0,
        "ipopt.tol": 1e-10,
        "ipopt.max_iter": 500,
    }
    solver = ca.nlpsol("zih_ch", "ipopt", {"x": z, "f": t, "g": ca.vertcat(*g)}, opts)
    k_fun = ca.Function("k_of_p", [p], [ca.vertcat(*k)])

    def initial(p0: np.ndarray) -> np.ndarray:
        kk = np.asarray(k_fun(p0)).reshape(-1)
        if x0 is not None:
            t0 = float(np.max(np.abs(xs[:, :-1] @ kk + xs[:, -1])))
            return np.concatenate([p0, [t0]])
        a, b = kk * lo[:n], kk * hi[:n]
        u0, w0 = np.maximum(a, b), np.minimum(a, b)
        t0 = max(u0.sum() + hi[n], -(w0.sum() + lo[n]))
        return np.concatenate([p0, [t0], u0, w0])

    rng = np.random.default_rng(seed)
    starts = [_start_default(n, p_max, s_min)]
    if extra_start is not None:
        starts.append(np.sort(np.clip(extra_start, -p_max, p_max)))
    starts += [np.sort(rng.uniform(-p_max, p_max, n)) for _ in range(int(n_starts))]

    best_p, best_v = None, np.inf
    for p0 in starts:
        candidates = [p0]
        sol = solver(x0=initial(p0), lbx=lbz, ubx=ubz, lbg=lbg, ubg=ubg)
        if solver.stats().get("success", False):
            candidates.append(np.sort(np.asarray(sol["x"]).reshape(-1)[:n]))
        for cand in candidates:
            cand = np.clip(cand, -p_max, p_max)
            if not _feasible(cand, p_max, s_min):
                continue
            v = _value(cand, x0, box)
            if v < best_v - 1e-12 * max(1.0, abs(best_v) if np.isfinite(best_v) else 1.0):
                best_p, best_v = cand, v
    if best_p is None:  # pragma: no cover - the default start is feasible by construction
        raise SolverError(
            f"no feasible poles found for r = {r}, p_max = {p_max:g}, s_min = {s_min:g} "
            f"(starts {fmt(np.concatenate(starts))})"
        )
    return np.sort(best_p)

"""Discrete-time gains k of Section IV: eigenvalues of A~ (132) real, distinct, ``|.|`` < 1.

The transmitted variable is ``h = k_1 x_1 + ... + k_{r-1} x_{r-1} + x_r`` (16), and
``x~(k+1) = A~ x~(k) + B~ h(k)`` (128) with A~ the companion matrix of (132), whose
characteristic polynomial is ``s^(r-1) + k_{r-1} s^(r-2) + ... + k_1``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from zihdesign.errors import GainError, SolverError
from zihdesign.gains._ch import _box, _states, ch_of_box, ch_of_states
from zihdesign.gains._common import (
    SEPARATION_TOL,
    UNIT_CIRCLE_MARGIN,
    as_k,
    as_poles,
    coefficients_from_poles,
    companion,
    fmt,
    shift_pair,
)
from zihdesign.gains._optimize import optimize_poles
from zihdesign.gains._result import GainChoice

__all__ = [
    "DEFAULT_P_MAX",
    "DEFAULT_S_MIN",
    "choose_discrete_k",
    "default_discrete_poles",
    "validate_discrete_k",
]

#: Defaults of ``method="optimize"``: poles in [-0.5, 0.5] (no slower than the default
#: poles +-0.5) with pairwise separation >= 0.1 (keeps Gamma in Section IV well-conditioned).
DEFAULT_P_MAX = 0.5
DEFAULT_S_MIN = 0.1


# ============================================================================ validation


def validate_discrete_k(
    k: Any, *, field: str = "design.k", separation: float = SEPARATION_TOL
) -> np.ndarray:
    """Check the Section IV requirements on k and return the eigenvalues of A~ (132).

    Parameters
    ----------
    k : (r-1,) array_like
        ``k_1, ..., k_{r-1}``.
    field : str
        Dotted field named in errors.
    separation : float
        Eigenvalues closer than this count as repeated (default ``SEPARATION_TOL``).

    Returns
    -------
    (r-1,) float array
        The eigenvalues, real and sorted ascending.

    Raises
    ------
    GainError
        Listing the eigenvalues and every failed requirement: repeated (within
        ``separation``), complex, or not inside the unit circle
        (``|lambda| > 1 - UNIT_CIRCLE_MARGIN``).
    """
    kk = as_k(k, field)
    eig = np.linalg.eigvals(companion(kk))
    order = np.lexsort((eig.imag, eig.real))
    eig = eig[order]
    failures = []
    n = eig.size
    close = [(i, j) for i in range(n) for j in range(i + 1, n) if abs(eig[i] - eig[j]) < separation]
    if close:
        pairs = ", ".join(f"{fmt(eig[i])[1:-1]} ~ {fmt(eig[j])[1:-1]}" for i, j in close[:3])
        failures.append(f"repeated eigenvalues ({pairs}; separation tolerance {separation:g})")
    # A pair within the separation tolerance is reported as repeated only: its imaginary
    # part is rounding of a multiple root as often as it is real.
    clustered = {i for pair in close for i in pair}
    cplx = [i for i in range(n) if i not in clustered and eig[i].imag != 0]
    if cplx:
        failures.append(f"complex eigenvalues {fmt(eig[cplx])}")
    outside = np.abs(eig) > 1.0 - UNIT_CIRCLE_MARGIN
    if np.any(outside):
        failures.append(f"eigenvalues not inside the unit circle {fmt(eig[outside])}")
    if failures:
        raise GainError(
            f"k = {fmt(kk)} gives A~ (132) eigenvalues {fmt(eig)}; Section IV needs them real, "
            "distinct and inside the unit circle: " + "; ".join(failures),
            field=field,
        )
    return np.sort(eig.real)


def _validate_discrete_poles(poles: np.ndarray, field: str, separation: float) -> None:
    n = poles.size
    srt = np.sort(poles)
    problems = []
    if n > 1 and np.min(np.diff(srt)) < separation:
        problems.append(f"repeated (separation tolerance {separation:g})")
    if np.any(np.abs(srt) > 1.0 - UNIT_CIRCLE_MARGIN):
        problems.append("not all inside the unit circle")
    if problems:
        raise GainError(
            f"poles {fmt(srt)} are "
            + " and ".join(problems)
            + "; Section IV needs real, distinct poles inside the unit circle",
            field=field,
        )


def default_discrete_poles(r: int) -> np.ndarray:
    """Default poles of A~: ``linspace(-0.5, 0.5, r-1)``, and ``[0.0]`` for r = 2.

    Equally spaced, symmetric about 0 and of modulus at most 0.5: real and distinct by
    construction, decaying at least as fast as ``0.5^k`` in (128), and the symmetry keeps
    the odd elementary symmetric functions (hence half of k) zero, which keeps ``|h|`` small.
    For r = 3 this is ``+-0.5``, the paper's ``k = (-0.25, 0)`` (Section V-B). For r = 2
    the symmetric choice is the single pole 0 (``k_1 = 0``, ``h = x_2``).
    """
    n = _check_r(r) - 1
    if n == 1:
        return np.zeros(1)
    return np.linspace(-0.5, 0.5, n)


def _check_r(r: Any) -> int:
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)):
        raise GainError(f"r must be an integer >= 2, got {r!r}", field="plant.r")
    if r < 2:
        raise GainError(f"r must be >= 2 (r = {r} has no gains k_1..k_(r-1))", field="plant.r")
    return int(r)


# ============================================================================ criteria


def _criterion(kk: np.ndarray, x0: np.ndarray | None, box: tuple | None) -> float | None:
    if x0 is not None:
        return ch_of_states(kk, x0)
    if box is not None:
        return ch_of_box(kk, *box)
    return None


def _criterion_name(x0: np.ndarray | None, box: tuple | None) -> str | None:
    if x0 is not None:
        return f"C_h = max_i |h_i(0)| over {x0.shape[0]} given initial states"
    if box is not None:
        return "C_h = sup |h| over the given box of initial states"
    return None


# ============================================================================ choice


def choose_discrete_k(
    r: int,
    *,
    poles: Any = None,
    method: str = "place",
    x0: Any = None,
    box: Any = None,
    p_max: float = DEFAULT_P_MAX,
    s_min: float = DEFAULT_S_MIN,
    n_starts: int = 8,
    seed: int = 0,
) -> GainChoice:
    """Choose k for Section IV: eigenvalues of A~ in (132) real, distinct, of modulus below 1.

    Parameters
    ----------
    r : int
        State dimension (>= 2); k has r - 1 entries.
    poles : (r-1,) array_like, optional
        ``method="place"``: the eigenvalues of A~ (default :func:`default_discrete_poles`).
        ``method="optimize"``: an extra starting point.
    method : {"place", "optimize"}
        ``"place"``: ``k = control.place(A0, B0, poles)`` with A0 the shift matrix and
        ``B0 = e_{r-1}``, so that ``A~ = A0 - B0 k``. ``"optimize"``: a CasADi/IPOPT NLP
        over the poles, see Notes.
    x0 : (N, r) array_like, optional
        Initial states in canonical coordinates; the criterion is ``max_i |h_i(0)|``.
    box : (lo, hi), optional
        Bounds on the initial canonical states; the criterion is the exact ``sup |h|``.
        Give at most one of ``x0`` and ``box`` (exactly one for ``"optimize"``).
    p_max, s_min : float
        ``"optimize"`` only: poles in ``[-p_max, p_max]``, pairwise at least ``s_min`` apart.
    n_starts : int
        ``"optimize"`` only: seeded random starting points in addition to the default poles.
    seed : int
        Seed of the :class:`numpy.random.Generator` drawing those starting points.

    Returns
    -------
    GainChoice
        ``criterion_value`` is C_h for the given ``x0`` / ``box`` (None without them).

    Notes
    -----
    ``"optimize"`` minimizes C_h, because the initial scaling ``beta_0`` in (134) is
    proportional to C_h and so is the number of successful transmissions needed to reach
    a given accuracy (through ``log(C_h / accuracy)``). The variables are the sorted poles
    ``p_1 < ... < p_{r-1}`` with ``p_{i+1} - p_i >= s_min`` and ``|p_i| <= p_max``;
    ``k`` are the coefficients of ``prod (s - p_i)``. The max and the absolute value are
    replaced by an epigraph variable t: ``-t <= h_i(0) <= t`` for states; for a box,
    ``u_j >= k_j lo_j, k_j hi_j``, ``w_j <= k_j lo_j, k_j hi_j``,
    ``t >= sum u_j + hi_r`` and ``t >= -(sum w_j + lo_r)``. The problem is nonconvex:
    IPOPT runs from the default poles (projected onto the constraints), from ``poles`` if
    given and from ``n_starts`` random points, and the best feasible point, starting points
    included, is returned, so the result is never worse than the feasible default.
    """
    r = _check_r(r)
    n = r - 1
    if x0 is not None and box is not None:
        raise GainError("give either x0 or box, not both", field="design.k")
    x0_arr = _states(x0, r) if x0 is not None else None
    box_t = _box(box, r) if box is not None else None
    if method == "place":
        p = (
            default_discrete_poles(r)
            if poles is None
            else as_poles(poles, n, "design.poles", real=True)
        )
        _validate_discrete_poles(p, "design.poles", SEPARATION_TOL)
        kk = _place(p)
        return GainChoice(
            k=tuple(kk),
            poles=tuple(np.sort(p)),
            method="place",
            criterion_value=_criterion(kk, x0_arr, box_t),
            criterion=_criterion_name(x0_arr, box_t),
        )
    if method == "optimize":
        if x0_arr is None and box_t is None:
            raise GainError(
                'method="optimize" minimizes C_h and needs x0 (initial states) or box',
                field="design.k",
            )
        extra = None if poles is None else as_poles(poles, n, "design.poles", real=True)
        p = optimize_poles(
            n,
            x0=x0_arr,
            box=box_t,
            p_max=p_max,
            s_min=s_min,
            n_starts=n_starts,
            seed=seed,
            extra_start=extra,
        )
        kk = coefficients_from_poles(p)
        eig = validate_discrete_k(kk)
        if not np.allclose(eig, np.sort(p), atol=1e-8):
            raise SolverError(f"optimized poles {fmt(p)} but k places {fmt(eig)}")
        return GainChoice(
            k=tuple(kk),
            poles=tuple(np.sort(p)),
            method="optimize",
            criterion_value=_criterion(kk, x0_arr, box_t),
            criterion=_criterion_name(x0_arr, box_t),
        )
    raise GainError(f'method must be "place" or "optimize", got {method!r}', field="design.method")


def _place(p: np.ndarray) -> np.ndarray:
    """k with eig(A0 - B0 k) = p, by python-control's ``place`` (distinct poles)."""
    import control

    A0, B0 = shift_pair(p.size)
    kk = np.asarray(control.place(A0, B0, p), dtype=np.float64).reshape(-1)
    # Entries at the level of rounding (e.g. the odd coefficients of symmetric poles,
    # which are 0 exactly) are set to 0 so that the paper's k = (-0.25, 0) comes out as such.
    kk[np.abs(kk) <= 1e-14 * max(1.0, float(np.max(np.abs(kk))))] = 0.0
    # place_poles works through an eigenvector basis; compare with the polynomial
    # coefficients so that a badly conditioned placement cannot pass silently.
    ref = coefficients_from_poles(p)
    if not np.allclose(kk, ref, rtol=1e-8, atol=1e-10):
        raise SolverError(
            f"control.place gave k = {fmt(kk)} but the coefficients of prod(s - p) are "
            f"{fmt(ref)} (poles {fmt(p)})"
        )
    eig = validate_discrete_k(kk)
    if not np.allclose(eig, np.sort(p), atol=1e-8):
        raise SolverError(f"placed poles {fmt(p)} but A~ has eigenvalues {fmt(eig)}")
    return kk

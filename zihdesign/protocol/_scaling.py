"""The zooming-in-and-holding scaling function beta of (82) / (100) (and (40) with its floor).

``beta(0) = beta0``; at every attempt ``beta`` zooms in by ``gamma1`` if the attempt got
through and holds if it was blocked::

    beta(k+1) = gamma1 beta(k)   if k+1 in H_v                          (82), (100)
    beta(k+1) = beta(k)          otherwise

so ``beta(k) = beta0 gamma1^n(k)`` with ``n(k)`` the number of successful attempts
``1..k``. This module evaluates it in that closed form, in one exact way::

    beta(k) = beta0 * exp(n(k) * log1p(-(1 - gamma1)))

with ``1 - gamma1`` carried separately (:attr:`zihdesign.ProtocolParameters.one_minus_gamma1`).
Why not the recursion ``beta *= gamma1``: on large graphs ``1 - gamma1`` is far below
the resolution of a double near 1 (``1 - 1e-17`` *is* 1.0), and even when it is not, the
product rounds at every step, a relative drift of up to ``n 2^-53`` after ``n`` zooms. The
closed form rounds a fixed number of times: its relative error is a few ulps plus
``|log(beta/beta0)| 2^-53`` (the rounding of the exponent ``n log gamma1``), independent of
how many attempts it took to get there.

The nonlinear protocol (40) floors the scaling at ``sqrt(eps)``:
``beta(k+1) = max(gamma beta(k), sqrt(eps))``; as ``gamma <= 1`` the floor, once reached,
holds, so ``beta(k) = max(beta0 gamma1^n(k), sqrt(eps))`` for ``k >= 1`` (and ``beta0`` at
``k = 0``): the ``floor`` argument below.

:func:`scaling` (numpy) and :func:`scaling_casadi` (the compiled simulator) are the same
formula; :func:`zoom_count` is the one-step update ``n(k+1) = n(k) + [k+1 in H_v]`` and
:func:`beta_sequence` the whole sequence for a success pattern.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["beta_sequence", "log_zoom_rate", "scaling", "scaling_casadi", "zoom_count"]


def log_zoom_rate(one_minus_gamma1: float | None = None, *, gamma1: float | None = None) -> float:
    """``log gamma1``, to full relative accuracy even when ``gamma1`` rounds to 1.

    Parameters
    ----------
    one_minus_gamma1 : float, optional
        ``1 - gamma1`` (the authoritative form, kept exact): ``log1p(-one_minus_gamma1)``.
    gamma1 : float, optional
        Used only when ``one_minus_gamma1`` is not given: ``log(gamma1)``, exact for the
        double that was given (and equal to ``log1p(-(1 - gamma1))`` for
        ``gamma1 >= 1/2``, where ``1 - gamma1`` is exact).

    Returns
    -------
    float
        ``log gamma1 <= 0`` for ``0 < gamma1 <= 1``.

    Examples
    --------
    >>> log_zoom_rate(1e-20)  # gamma1 = 1 - 1e-20 is 1.0 in double, its log is not 0
    -1e-20
    """
    # numpy's log/log1p (not math's): the engines have always used these, and libm and
    # numpy may round differently in the last bit
    if one_minus_gamma1 is not None:
        return float(np.log1p(-float(one_minus_gamma1)))
    if gamma1 is None:
        raise TypeError("give one_minus_gamma1 or gamma1")
    return float(np.log(float(gamma1)))


def zoom_count(n: Any, success: Any) -> Any:
    """One step of the scaling function: ``n(k+1) = n(k) + 1`` on success, ``n(k)`` on failure.

    Works on numpy arrays (bool or 0/1 ``success``) and on CasADi expressions alike; the
    scaling itself is then :func:`scaling` / :func:`scaling_casadi` of the count.
    """
    return n + success


def scaling(beta0: float, log_rate: float, n: Any, *, floor: float = 0.0) -> np.ndarray:
    """``max(beta0 * exp(n log gamma1), floor)``: the scaling function after ``n`` zooms.

    Parameters
    ----------
    beta0 : float
        ``beta(0) > 0``.
    log_rate : float
        ``log gamma1`` from :func:`log_zoom_rate`.
    n : array_like of int or float
        Number(s) of successful attempts so far.
    floor : float
        Lower bound of (40) (``sqrt(eps)``); 0 for the linear protocol (100).

    Returns
    -------
    numpy.ndarray
        ``beta`` with the shape of ``n``.
    """
    beta = beta0 * np.exp(np.asarray(n, dtype=np.float64) * log_rate)
    return np.maximum(beta, floor) if floor > 0 else beta


def scaling_casadi(beta0: Any, log_rate: Any, n: Any, floor: Any = 0.0) -> Any:
    """The CasADi expression of :func:`scaling` (arguments may be symbolic)."""
    import casadi as ca  # deferred: casadi is optional and heavy

    return ca.fmax(beta0 * ca.exp(n * log_rate), floor)


def beta_sequence(
    beta0: float, one_minus_gamma1: float, success: Any, *, floor: float = 0.0
) -> np.ndarray:
    """``beta(k)`` for ``k = 0..steps`` along a success pattern.

    Parameters
    ----------
    beta0 : float
        ``beta(0) > 0``.
    one_minus_gamma1 : float
        ``1 - gamma1`` in ``[0, 1)``.
    success : array_like of bool, shape (steps+1,) or (runs, steps+1)
        ``success[..., k]`` is True iff attempt ``k`` got through; entry 0 (the
        initialisation) does not zoom.
    floor : float
        ``sqrt(eps)`` for (40); applied from ``k = 1`` on (``beta(0) = beta0``).

    Returns
    -------
    numpy.ndarray
        Float64 array of ``success``'s shape.

    Examples
    --------
    >>> beta_sequence(8.0, 0.5, [True, True, False, True]).tolist()
    [8.0, 4.0, 4.0, 2.0]
    """
    s = np.asarray(success, dtype=bool)
    n = np.cumsum(s, axis=-1, dtype=np.int64) - s[..., :1]
    beta = scaling(beta0, log_zoom_rate(one_minus_gamma1), n, floor=floor)
    beta[..., 0] = beta0
    return beta

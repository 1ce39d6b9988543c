"""The finite-level uniform quantizer q of (20) and its vector form Q.

(20) rounds half away from zero and saturates at ``K``::

    q(nu) = 0                 for -1/2 < nu < 1/2
    q(nu) = i                 for (2i - 1)/2 <= nu < (2i + 1)/2,  i = 1..K-1
    q(nu) = K                 for nu >= (2K - 1)/2
    q(nu) = -q(-nu)           for nu <= -1/2

so ``q(nu) = sign(nu) * min(K, floor(|nu| + 1/2))`` in exact arithmetic.  The textbook
float64 evaluation ``floor(|nu| + 0.5)`` is wrong for exactly one input per sign: the
largest double below 1/2 (0.49999999999999994), for which ``|nu| + 0.5`` rounds up to
1.0.  Adding the largest double below 1/2 instead of 1/2 is exact for every
``|nu| < 2**52`` (ties at the half-integers still round up, the value just below a
half-integer never does), so the kernels here use ``floor(|nu| + nextafter(0.5, 0))``.

The CasADi form :func:`quantize_casadi` builds the same expression (same half-down
constant, same clip) for the compiled nonlinear simulator, so the numpy and compiled
quantizers agree bit for bit.

A *saturation event* is one quantized component with ``|nu| > K + 1/2``: there the
quantization error exceeds 1/2 (in units of the scaling function), which is what the
"never saturated" statement of Theorem 3 excludes.  ``|nu| = K + 1/2`` exactly is
still quantized with error 1/2 and is not counted.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from zihdesign.errors import SimulationError, SpecError

__all__ = [
    "bits_for_levels",
    "bits_per_sample",
    "quantize",
    "quantize_casadi",
    "quantize_into",
]

#: Largest double below 1/2; see the module docstring for why it replaces 0.5.
_HALF_DOWN = float(np.nextafter(0.5, 0.0))

#: K above this would make ``floor(|nu| + 1/2)`` inexact (doubles >= 2**52 are integers
#: whose neighbours are >= 1 apart) -- far beyond any meaningful channel anyway.
_K_MAX = 2**52


def bits_for_levels(levels: int) -> int:
    """Bits per link and attempt for a quantizer with ``levels`` levels: ceil(log2(levels)).

    The one bit count of the package: :func:`bits_per_sample` is this for
    ``levels = 2K + 1`` and :attr:`zihdesign.ProtocolParameters.bits` calls it. Integer arithmetic, so exact for any size: ceil(log2 n) is
    the bit length of n - 1 (at least 1 bit, even for a single level).
    """
    if isinstance(levels, bool) or not isinstance(levels, numbers.Integral) or levels < 1:
        raise SpecError(f"must be an integer >= 1, got {levels!r}", field="levels")
    return max(1, (int(levels) - 1).bit_length())


def _check_levels(K: Any, field: str = "simulate.K") -> int:
    """Validate the quantization parameter K of (20) and return it as an int."""
    if isinstance(K, bool) or not isinstance(K, numbers.Real):
        raise SimulationError(f"K must be an integer >= 1, got {K!r}", field=field)
    if isinstance(K, numbers.Integral):
        k_int = int(K)
    else:
        kf = float(K)
        if not np.isfinite(kf) or kf != np.floor(kf):
            raise SimulationError(f"K must be an integer >= 1, got {K!r}", field=field)
        k_int = int(kf)
    if k_int < 1 or k_int > _K_MAX:
        raise SimulationError(f"K must be an integer in [1, 2**52], got {k_int}", field=field)
    return k_int


def bits_per_sample(K: int) -> int:
    """Bits needed for one quantized sample of the (2K+1)-level quantizer (20).

    Parameters
    ----------
    K : int
        Quantization parameter, ``K >= 1``.

    Returns
    -------
    int
        ``ceil(log2(2K + 1))``, computed exactly with integer arithmetic.

    Notes
    -----
    The integer formula is :func:`bits_for_levels`; this function adds the validation
    of K.
    """
    return bits_for_levels(2 * _check_levels(K) + 1)


def quantize(nu: Any, K: int, *, out: np.ndarray | None = None) -> np.ndarray:
    """Apply q of (20) componentwise (this is also Q, the vector quantizer).

    Parameters
    ----------
    nu : array_like
        Arguments (already divided by the scaling function). Must be finite.
    K : int
        Quantization parameter, ``K >= 1``; the quantizer has ``2K + 1`` levels.
    out : numpy.ndarray, optional
        Float64 array of ``nu``'s shape to write the codes into.

    Returns
    -------
    numpy.ndarray
        Float64 codes in ``{-K, ..., K}`` (integers stored as floats, so that they can
        be multiplied by the scaling function without a cast).

    Examples
    --------
    >>> quantize([-0.5, 0.49, 0.5, 1.5, 7.0], 3).tolist()
    [-1.0, 0.0, 1.0, 2.0, 3.0]
    """
    k_int = _check_levels(K, field="quantize.K")
    arr = np.asarray(nu, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise SimulationError("quantizer arguments must be finite", field="quantize.nu")
    if out is None:
        out = np.empty_like(arr)
    quantize_into(arr, k_int, out)
    return out


def quantize_into(
    nu: np.ndarray, K: int, out: np.ndarray, *, axis: int | tuple[int, ...] | None = None
) -> tuple[np.ndarray | float, np.ndarray | None]:
    """Kernel of :func:`quantize` for the simulators: no validation, no temporaries.

    Parameters
    ----------
    nu : numpy.ndarray
        Float64 arguments; left untouched.
    K : int
        Quantization parameter (validated by the caller).
    out : numpy.ndarray
        Float64 buffer of ``nu``'s shape; receives the codes. Must not alias ``nu``.
    axis : int or tuple of int, optional
        Axes reduced for the returned statistics (the agent/component axes, so that one
        value per Monte-Carlo run comes back); ``None`` reduces everything.

    Returns
    -------
    max_abs : numpy.ndarray or float
        ``max |nu|`` over ``axis``.
    saturations : numpy.ndarray or None
        Count of ``|nu| > K + 1/2`` over ``axis``, or ``None`` when there is none
        (the common case, detected from ``max_abs`` without a second pass).
    """
    np.abs(nu, out=out)
    max_abs = out.max(axis=axis)
    edge = K + 0.5
    # Only when some |nu| reaches K + 1/2 is a clip (and a count) needed: below it,
    # floor(|nu| + 1/2) <= K already, so the common path skips two passes.
    clip = bool(np.max(max_abs) >= edge)
    saturations = np.count_nonzero(out > edge, axis=axis) if clip else None
    out += _HALF_DOWN
    np.floor(out, out=out)
    if clip:
        np.minimum(out, K, out=out)
    np.copysign(out, nu, out=out)
    if saturations is not None and not np.any(saturations):
        saturations = None
    return max_abs, saturations


def quantize_casadi(nu: Any, K: Any) -> Any:
    """The CasADi expression of q of (20), elementwise: the compiled form of :func:`quantize`.

    Parameters
    ----------
    nu : casadi.SX or casadi.MX
        Arguments (already divided by the scaling function).
    K : casadi.SX, casadi.MX or int
        Quantization parameter; may be a symbolic run-time input.

    Returns
    -------
    casadi.SX or casadi.MX
        ``sign(nu) * min(K, floor(|nu| + nextafter(1/2, 0)))``, the expression the numpy
        kernel evaluates (see the module docstring for the half-down constant).
    """
    import casadi as ca  # deferred: casadi is optional and heavy

    return ca.sign(nu) * ca.fmin(K, ca.floor(ca.fabs(nu) + _HALF_DOWN))

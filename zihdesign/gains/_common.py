"""Helpers shared by the gain modules and :mod:`zihdesign.plant._linear`."""

from __future__ import annotations

from typing import Any

import numpy as np

from zihdesign._core.fmt import compact as fmt
from zihdesign.errors import GainError

__all__ = [
    "SEPARATION_TOL",
    "UNIT_CIRCLE_MARGIN",
    "as_k",
    "as_poles",
    "coefficients_from_poles",
    "companion",
    "fmt",
    "shift_pair",
]

#: Two eigenvalues of A~ closer than this (absolute; they lie in the unit disc) count as
#: repeated. Eigenvalues of a double root are only computed to about sqrt(eps) ~ 1.5e-8,
#: so the tolerance sits well above that.
SEPARATION_TOL = 1e-6

#: "Inside the unit circle" means ``|lambda| <= 1 - UNIT_CIRCLE_MARGIN``, so that an
#: eigenvalue on the circle cannot pass through rounding.
UNIT_CIRCLE_MARGIN = 1e-9


def companion(c: np.ndarray) -> np.ndarray:
    """Companion matrix with ones on the superdiagonal and last row ``-c``.

    Its characteristic polynomial is ``s^n + c_n s^(n-1) + ... + c_1``; this is A_c of (99)
    for ``c = a`` and A~ of (132) for ``c = k``.
    """
    c = np.asarray(c, dtype=np.float64).reshape(-1)
    n = c.shape[0]
    M = np.diag(np.ones(n - 1), 1)
    M[-1, :] = -c
    return M


def shift_pair(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A0, B0)``: the n x n shift matrix and ``e_n``, so that ``A0 - B0 k^T`` is (132)."""
    A0 = np.diag(np.ones(n - 1), 1)
    B0 = np.zeros((n, 1))
    B0[-1, 0] = 1.0
    return A0, B0


def coefficients_from_poles(poles: np.ndarray) -> np.ndarray:
    """``c_1..c_n`` with ``prod (s - p_i) = s^n + c_n s^(n-1) + ... + c_1``.

    This is the ordering of k in (132) and of a in (99) (lowest order coefficient first).
    """
    poly = np.poly(np.asarray(poles))
    if np.iscomplexobj(poly):
        raise GainError(
            f"poles {fmt(poles)} are not closed under complex conjugation, so the gains "
            "would be complex"
        )
    return np.asarray(poly[1:][::-1], dtype=np.float64)


def as_k(k: Any, field: str = "design.k", name: str = "k") -> np.ndarray:
    """A non-empty finite real gain vector; accepts an object with a ``.k`` attribute."""
    k = getattr(k, "k", k)
    try:
        raw = np.asarray(k)
    except (TypeError, ValueError) as exc:
        raise GainError(f"{name} must be a vector of real numbers", field=field) from exc
    if raw.dtype.kind == "c":
        raise GainError(f"{name} must be real, got complex entries", field=field)
    if raw.dtype.kind not in "iuf":
        raise GainError(f"{name} must be a vector of real numbers", field=field)
    arr = np.array(raw, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise GainError(f"{name} must be a non-empty vector, got shape {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        raise GainError(f"{name} has non-finite entries (nan or inf)", field=field)
    return arr


def as_poles(poles: Any, n: int, field: str, *, real: bool) -> np.ndarray:
    """Validate the count (and realness) of user-given poles."""
    try:
        arr = np.asarray(poles)
    except (TypeError, ValueError) as exc:
        raise GainError("poles must be a vector of numbers", field=field) from exc
    if arr.dtype.kind not in "iufc":
        raise GainError("poles must be a vector of numbers", field=field)
    arr = arr.reshape(-1) if arr.ndim == 0 else arr
    if arr.ndim != 1 or arr.size != n:
        raise GainError(f"need exactly {n} poles, got shape {arr.shape}", field=field)
    if not np.all(np.isfinite(arr)):
        raise GainError("poles have non-finite entries", field=field)
    if real:
        if np.iscomplexobj(arr) and np.any(arr.imag != 0):
            raise GainError(
                f"poles {fmt(arr)} must be real (Section IV needs real eigenvalues of A~)",
                field=field,
            )
        return np.asarray(arr.real if np.iscomplexobj(arr) else arr, dtype=np.float64)
    return arr.astype(np.complex128) if np.iscomplexobj(arr) else arr.astype(np.float64)

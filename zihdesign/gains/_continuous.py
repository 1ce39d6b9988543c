"""Continuous-time gains: k of Lemma 1 and the ESO gains l of (10), (34)."""

from __future__ import annotations

from math import comb
from typing import Any

import numpy as np

from zihdesign.errors import GainError, SolverError
from zihdesign.gains._common import (
    as_k,
    as_poles,
    coefficients_from_poles,
    companion,
    fmt,
    shift_pair,
)
from zihdesign.gains._discrete import _check_r
from zihdesign.gains._result import GainChoice

__all__ = [
    "DEFAULT_HURWITZ_POLE",
    "HURWITZ_MARGIN",
    "choose_eso_gains",
    "choose_hurwitz_k",
    "eso_matrix",
    "validate_eso_gains",
    "validate_hurwitz_k",
]

#: Hurwitz means ``max Re(lambda) < -HURWITZ_MARGIN * max(1, max |lambda|)``, so that
#: roots on the imaginary axis cannot pass through rounding.
HURWITZ_MARGIN = 1e-9

#: Default pole of Lemma 1's polynomial, repeated r - 1 times: (s + 2)^2 = s^2 + 4 s + 4
#: gives the paper's k_1 = k_2 = 4 for r = 3 (Section V-A).
DEFAULT_HURWITZ_POLE = -2.0


def _hurwitz_failure(eig: np.ndarray) -> bool:
    scale = max(1.0, float(np.max(np.abs(eig))))
    return bool(np.max(eig.real) >= -HURWITZ_MARGIN * scale)


def _poly_str(low_first: np.ndarray) -> str:
    """``s^n + c_n s^(n-1) + ... + c_1`` with the numbers filled in."""
    n = low_first.size
    terms = [f"s^{n}" if n > 1 else "s"]
    for j in range(n - 1, -1, -1):
        c = float(low_first[j]) + 0.0
        sign = "-" if c < 0 else "+"
        power = "" if j == 0 else (" s" if j == 1 else f" s^{j}")
        terms.append(f"{sign} {abs(c):.6g}{power}")
    return " ".join(terms)


def _sorted(eig: np.ndarray) -> np.ndarray:
    return eig[np.lexsort((eig.imag, eig.real))]


def validate_hurwitz_k(k: Any, *, field: str = "design.k") -> np.ndarray:
    """Check that ``s^(r-1) + k_{r-1} s^(r-2) + … + k_1`` is Hurwitz (Lemma 1).

    This is the characteristic polynomial of A~ in (132) (the paper's text writes degree r;
    see NOTES.md).

    Parameters
    ----------
    k : (r-1,) array_like
    field : str
        Dotted field named in errors.

    Returns
    -------
    (r-1,) array
        The roots, sorted by real part (complex dtype when some root is complex).

    Raises
    ------
    GainError
        Listing the roots, when some root has ``Re >= -HURWITZ_MARGIN * max(1, |root|)``.
    """
    kk = as_k(k, field)
    eig = _sorted(np.linalg.eigvals(companion(kk)))
    if _hurwitz_failure(eig):
        bad = eig[eig.real >= -HURWITZ_MARGIN * max(1.0, float(np.max(np.abs(eig))))]
        raise GainError(
            f"k = {fmt(kk)}: the Lemma 1 polynomial {_poly_str(kk)} has roots {fmt(eig)}, "
            f"and {fmt(bad)} are not in the open left half-plane (it must be Hurwitz)",
            field=field,
        )
    return eig if np.any(eig.imag != 0) else eig.real


def choose_hurwitz_k(r: int, *, poles: Any = None) -> GainChoice:
    """Choose k for Lemma 1 by pole placement (python-control ``acker``).

    Parameters
    ----------
    r : int
        Relative degree (>= 2).
    poles : (r-1,) array_like, optional
        Roots of the Lemma 1 polynomial, in the open left half-plane and closed under
        conjugation. Default: all at ``DEFAULT_HURWITZ_POLE = -2``, i.e. the binomial
        coefficients of ``(s + 2)^(r-1)``; r = 3 gives the paper's ``k = (4, 4)``.

    Returns
    -------
    GainChoice
        ``method="acker"``; Ackermann's formula allows repeated poles, unlike ``place``.
    """
    import control

    r = _check_r(r)
    n = r - 1
    p = (
        np.full(n, DEFAULT_HURWITZ_POLE)
        if poles is None
        else as_poles(poles, n, "design.poles", real=False)
    )
    ref = coefficients_from_poles(p)  # also rejects poles not closed under conjugation
    A0, B0 = shift_pair(n)
    kk = np.real_if_close(np.asarray(control.acker(A0, B0, p))).reshape(-1)
    if np.iscomplexobj(kk) or not np.allclose(kk, ref, rtol=1e-8, atol=1e-10):
        raise SolverError(f"control.acker gave k = {fmt(kk)}, expected {fmt(ref)}")
    validate_hurwitz_k(kk.astype(np.float64))
    # Record the requested poles: computed roots of a repeated pole are only accurate to
    # about eps^(1/multiplicity).
    return GainChoice(k=tuple(kk.astype(np.float64)), poles=tuple(_sorted(p)), method="acker")


# ============================================================================ ESO


def eso_matrix(l: Any) -> np.ndarray:  # noqa: E741 - the paper's name
    """The matrix E of (34): first column ``-l``, ones on the superdiagonal.

    Its characteristic polynomial is ``s^(r+1) + l_1 s^r + ... + l_{r+1}``. This is the
    one home of E in zihdesign: the ESO simulator, :func:`validate_eso_gains` and the
    eso layer (:mod:`zihdesign.eso` re-exports it) all build E here.

    Parameters
    ----------
    l : (r+1,) array_like
    """
    ll = as_k(l, "design.l", "l")
    m = ll.size
    E = np.diag(np.ones(m - 1), 1)
    E[:, 0] = -ll
    return E


def validate_eso_gains(l: Any, *, field: str = "design.l") -> np.ndarray:  # noqa: E741
    """Check that E in (34) is Hurwitz and return its eigenvalues.

    Parameters
    ----------
    l : (r+1,) array_like
        ``l_1, ..., l_{r+1}`` (r >= 1, so at least 2 entries).

    Raises
    ------
    GainError
        Listing the eigenvalues of E when one has
        ``Re >= -HURWITZ_MARGIN * max(1, |lambda|)``.
    """
    ll = as_k(l, field, "l")
    if ll.size < 2:
        raise GainError(
            f"l must have r + 1 >= 2 entries (l_1..l_(r+1)), got {ll.size}", field=field
        )
    eig = _sorted(np.linalg.eigvals(eso_matrix(ll)))
    if _hurwitz_failure(eig):
        raise GainError(
            f"l = {fmt(ll)}: E in (34) has eigenvalues {fmt(eig)}, not all in the open left "
            "half-plane (E must be Hurwitz)",
            field=field,
        )
    return eig if np.any(eig.imag != 0) else eig.real


def choose_eso_gains(r: int, *, bandwidth: float = 1.0, poles: Any = None) -> np.ndarray:
    """ESO gains l for (10) with E in (34) Hurwitz.

    Parameters
    ----------
    r : int
        Relative degree (>= 2); l has r + 1 entries.
    bandwidth : float
        Default design ``(s + bandwidth)^(r+1)``: ``l_j = C(r+1, j) bandwidth^j``, all r + 1
        poles at ``-bandwidth``. ``bandwidth = 1``, r = 3 gives the paper's [4, 6, 4, 1].
        (The observer speed is further scaled by 1/epsilon in (10).)
    poles : (r+1,) array_like, optional
        Eigenvalues of E instead (open left half-plane, closed under conjugation);
        ``bandwidth`` is then ignored.

    Returns
    -------
    (r+1,) float array
        ``l_1, ..., l_{r+1}``.
    """
    r = _check_r(r)
    m = r + 1
    if poles is None:
        if isinstance(bandwidth, bool) or not (
            isinstance(bandwidth, (int, float, np.integer, np.floating))
            and np.isfinite(bandwidth)
            and bandwidth > 0
        ):
            raise GainError(
                f"bandwidth must be a finite number > 0, got {bandwidth!r}",
                field="design.eso.bandwidth",
            )
        w = float(bandwidth)
        ll = np.array([comb(m, j) * w**j for j in range(1, m + 1)], dtype=np.float64)
    else:
        p = as_poles(poles, m, "design.eso.poles", real=False)
        # coefficients_from_poles returns lowest order first; l_1 multiplies s^r.
        ll = coefficients_from_poles(p)[::-1].copy()
    validate_eso_gains(ll)
    return ll

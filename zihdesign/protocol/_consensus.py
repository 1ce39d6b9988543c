"""The consensus law of the protocol and its limit, each written once.

Consensus term.  Every agent applies ``c sum_j a_ij (hhat_ji - hhat_ii)`` of (16) / (39)
/ (101), and because each decoder of agent j reproduces agent j's encoder state
(``hhat_ji = chi_j``) this is ``-c (L chi)_i`` for the whole network.  It acts on ``h``
only at attempts that got through (``k in H_v``); at blocked attempts the agents hold.
In the discrete-time linear loop it enters as ``h(k+1) = h(k) - cT L chi(k)`` (106), so
the loop folds the gain into the operator once (:func:`coupling_operator`).
:func:`consensus_term` is the numpy form, :func:`consensus_term_casadi` the form compiled
into the nonlinear simulator.

Final consensus state (127).  ``h`` converges to ``h* = mean_i h_i(0)`` and
``x~_i = (x_i1, ..., x_{i,r-1})`` obeys (128), ``x~(k+1) = A~ x~(k) + B~ h(k)`` with A~ of
(132) the companion matrix of ``lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1``. If A~ is
Schur stable the limit is ``x~* = (I - A~)^-1 B~ h*``; (127) writes
``Gamma Lambda~^dagger Gamma^-1`` for ``(I - A~)^-1``, which needs A~ diagonalisable.  For a
companion matrix the fixed point is explicit: ``x_l* = x_{l+1}*`` for ``l < r-1`` and
``x_{r-1}* = h* - sum_l k_l x_l*``, so every component of the limit is
``h* / (1 + k_1 + ... + k_{r-1})`` (the denominator is A~'s characteristic polynomial at 1,
non-zero when A~ is Schur), and so is ``x_r* = h* - sum_l k_l x_l*``.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign.errors import SimulationError

__all__ = [
    "consensus_limit",
    "consensus_term",
    "consensus_term_casadi",
    "coupling_operator",
    "limit_direction",
]


def consensus_term(laplacian: Any, chi: Any, c: float) -> np.ndarray:
    """``-c L chi``: the consensus input of every agent (agents along axis 0 of ``chi``).

    Parameters
    ----------
    laplacian : numpy.ndarray or scipy.sparse array
        ``N x N`` Laplacian ``L = D - A``.
    chi : array_like, shape (N,) or (N, runs)
        Encoder states (= the decoders' estimates ``hhat``).
    c : float
        Coupling gain of (16) / (39) (times T for the discrete-time step (106)).
    """
    return -c * (laplacian @ np.asarray(chi, dtype=np.float64))


def consensus_term_casadi(laplacian: Any, chi: Any, c: Any) -> Any:
    """The CasADi expression of :func:`consensus_term` (``laplacian`` may be symbolic)."""
    import casadi as ca  # deferred: casadi is optional and heavy

    return -c * ca.mtimes(laplacian, chi)


def coupling_operator(laplacian: Any, gain: float) -> Any:
    """``gain * L`` in the storage of ``laplacian`` (CSR stays CSR, dense stays C-contiguous).

    The linear loop applies (106) as ``h -= (cT L) chi``: one product and one subtraction
    per attempt, the gain folded in once.
    """
    if sp.issparse(laplacian):
        return (laplacian * gain).tocsr()
    return np.ascontiguousarray(laplacian * gain)


def _gains(k: Any) -> np.ndarray:
    if isinstance(k, (str, bytes)):
        raise SimulationError(f"expected a vector of real numbers, got {k!r}", field="simulate.k")
    try:
        arr = np.asarray(k)
    except (TypeError, ValueError) as exc:
        raise SimulationError(
            f"expected a vector of real numbers ({exc})", field="simulate.k"
        ) from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise SimulationError(
            f"expected a vector of real numbers, got dtype {arr.dtype}", field="simulate.k"
        )
    arr = arr.astype(np.float64)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise SimulationError(f"must have shape (r-1,), got {arr.shape}", field="simulate.k")
    if not np.all(np.isfinite(arr)):
        raise SimulationError("contains nan or inf", field="simulate.k")
    return arr


def limit_direction(k: Any) -> np.ndarray | None:
    """The vector ``v`` with ``lim x_i = v h*`` of (127), or None if A~ is not Schur stable.

    Parameters
    ----------
    k : array_like, shape (r-1,)
        ``(k_1, ..., k_{r-1})`` of (16) (``k_r = 1``).

    Returns
    -------
    numpy.ndarray or None
        ``(r,)``: every entry ``1 / (1 + k_1 + ... + k_{r-1})`` (see the module docstring).
    """
    kg = _gains(k)
    r = kg.shape[0] + 1
    if r > 1:
        # eigenvalues of A~ = roots of lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1
        roots = np.roots(np.r_[1.0, kg[::-1]])
        if roots.size and np.max(np.abs(roots)) >= 1.0:
            return None
    return np.full(r, 1.0 / (1.0 + float(np.sum(kg))))


def consensus_limit(k: Any, x0: Any) -> np.ndarray:
    """Final consensus state (127) in canonical coordinates.

    Parameters
    ----------
    k : array_like, shape (r-1,)
        ``(k_1, ..., k_{r-1})`` of (16); ``k_r = 1``.
    x0 : array_like, shape (N, r) or (runs, N, r)
        Canonical initial states.

    Returns
    -------
    numpy.ndarray
        ``(r,)`` or ``(runs, r)``: ``v h*`` with ``h* = mean_i h_i(0)``.

    Raises
    ------
    SimulationError
        If ``A~`` of (132) is not Schur stable (then x does not converge).

    Examples
    --------
    >>> consensus_limit([0.5], [[1.0, 2.0], [3.0, 4.0]]).tolist()  # h* = 4, 1 + k_1 = 1.5
    [2.6666666666666665, 2.6666666666666665]
    """
    kg = _gains(k)
    r = kg.shape[0] + 1
    if isinstance(x0, (str, bytes)) or isinstance(x0, numbers.Number):
        raise SimulationError(f"must have shape (N, {r}) or (runs, N, {r})", field="simulate.x0")
    try:
        arr = np.asarray(x0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SimulationError(
            f"expected an array of real numbers ({exc})", field="simulate.x0"
        ) from None
    if arr.ndim not in (2, 3) or arr.shape[-1] != r:
        raise SimulationError(f"must have shape (N, {r}) or (runs, N, {r})", field="simulate.x0")
    if not np.all(np.isfinite(arr)):
        raise SimulationError("contains nan or inf", field="simulate.x0")
    v = limit_direction(kg)
    if v is None:
        raise SimulationError("A~ of (132) is not Schur stable: no limit (127)", field="simulate.k")
    hstar = (arr @ np.r_[kg, 1.0]).mean(axis=-1)
    return hstar[..., None] * v

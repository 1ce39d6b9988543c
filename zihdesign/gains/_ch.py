"""C_h = sup |h(0)| of (16) for a gain k: over given initial states or over a box.

The criterion that ``choose_discrete_k(method="optimize")`` minimizes and that a design
reports; shared by the pole placement and the IPOPT pole search.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from zihdesign.errors import GainError
from zihdesign.gains._common import as_k

__all__ = ["ch_of_box", "ch_of_states", "sup_abs_linear_over_box"]


def _states(x0: Any, r: int, field: str = "x0") -> np.ndarray:
    try:
        x = np.asarray(x0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise GainError("initial states must be an (N, r) array of numbers", field=field) from exc
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != r or x.shape[0] == 0:
        raise GainError(f"initial states must have shape (N, {r}), got {x.shape}", field=field)
    if not np.all(np.isfinite(x)):
        raise GainError("initial states have non-finite entries", field=field)
    return x


def _box(box: Any, r: int, field: str = "box") -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = box
        lo = np.asarray(lo, dtype=np.float64).reshape(-1)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise GainError("box must be a pair (lo, hi) of length-r vectors", field=field) from exc
    if lo.shape != (r,) or hi.shape != (r,):
        raise GainError(
            f"box bounds must both have length r = {r}, got {lo.shape} and {hi.shape}",
            field=field,
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise GainError("box bounds must be finite", field=field)
    if np.any(lo > hi):
        j = int(np.flatnonzero(lo > hi)[0])
        raise GainError(f"box has lo[{j}] = {lo[j]:g} > hi[{j}] = {hi[j]:g}", field=field)
    return lo, hi


def ch_of_states(k: Any, x0_canonical: Any) -> float:
    """``C_h = max_i |h_i(0)|`` over given initial states (canonical coordinates).

    Parameters
    ----------
    k : (r-1,) array_like
    x0_canonical : (N, r) array_like
    """
    kk = as_k(k)
    x = _states(x0_canonical, kk.size + 1)
    return float(np.max(np.abs(x[:, :-1] @ kk + x[:, -1])))


def sup_abs_linear_over_box(w: np.ndarray, box: np.ndarray) -> float:
    """Exact sup over a box of ``|w @ x|``: the larger of ``|max|`` and ``|min|`` of the linear form.

    ``box`` has shape (n, 2) with rows [lo, hi]; the extremes of a linear form over a box
    are attained at vertices chosen coordinate by coordinate.
    """
    lo, hi = box[:, 0], box[:, 1]
    hi_val = np.sum(np.maximum(w * lo, w * hi))
    lo_val = np.sum(np.minimum(w * lo, w * hi))
    return float(max(abs(hi_val), abs(lo_val)))


def ch_of_box(k: Any, lo: Any, hi: Any) -> float:
    """Exact ``sup |h|`` over the box ``lo <= x <= hi`` (canonical coordinates).

    h is affine in x, so over a box its maximum is ``sum_j max(k_j lo_j, k_j hi_j)``
    and its minimum ``sum_j min(k_j lo_j, k_j hi_j)`` (with ``k_r = 1``), and
    ``sup |h| = max(h_max, -h_min)``. (The bound ``sum_j max(|k_j lo_j|, |k_j hi_j|)``
    is exact only for boxes symmetric about 0.)
    """
    kk = as_k(k)
    lo_a, hi_a = _box((lo, hi), kk.size + 1)
    return sup_abs_linear_over_box(np.append(kk, 1.0), np.column_stack([lo_a, hi_a]))

"""The compiled (numba) per-run kernel of the zooming-in-and-holding linear engine.

The numpy loop (:mod:`zihdesign.sim._linear_loop`) steps all Monte-Carlo runs at once,
about 25 numpy calls per attempt; on small graphs that is pure call overhead. This
kernel runs the same equations one run at a time, every agent and every attempt inside
compiled code, for the final-only record (``record="summary"``): what a campaign needs.

It is bit-identical to the numpy loop because it performs the same float64 operations in
the same order:

- ``L @ chi`` is a CSR product in both (the numpy loop always uses scipy's CSR kernels,
  whose sum over a row runs in index order from 0.0, exactly as here);
- the scaling ``beta0 exp(n log gamma1)`` is read from a table the caller computes with
  :func:`zihdesign.protocol.scaling` (numpy's ``exp``, not libm's, which may round
  differently in the last bit);
- the quantizer is ``copysign(min(floor(|nu| + nextafter(1/2, 0)), K), nu)`` as in
  :func:`zihdesign.protocol.quantize_into`;
- the plant update, the divergence guard, the resolution floor (``nmax``) and the
  snapshot of a diverged run are those of ``_zih_loop``.

numba is imported here only; the engine imports this module inside a function, when the
kernel is selected, so ``import zihdesign`` never loads numba. ``cache=True`` keeps the
machine code on disk next to this file (``__pycache__``): the compile cost (a few
seconds) is paid once per installation, not once per process.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from zihdesign.protocol import scaling
from zihdesign.protocol._quantizer import _HALF_DOWN

__all__ = ["zih_kernel_final"]


@numba.njit(cache=True, nogil=True)
def _zih_final(
    success: np.ndarray,
    x0: np.ndarray,
    kg: np.ndarray,
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    beta_tab: np.ndarray,
    nmax: np.ndarray,
    kf: float,
    edge: float,
    half_down: float,
    ideal: bool,
    threshold: float,
    final_x: np.ndarray,
    final_h: np.ndarray,
    final_chi: np.ndarray,
    final_beta: np.ndarray,
    h0_out: np.ndarray,
    run_max: np.ndarray,
    sat_count: np.ndarray,
    first_sat: np.ndarray,
    diverged_at: np.ndarray,
    halted_at: np.ndarray,
) -> None:  # pragma: no cover - compiled; covered through the engine
    runs, n_att = success.shape
    steps = n_att - 1
    n_ag = x0.shape[1]
    r = x0.shape[2]
    xb = np.empty((r, n_ag))
    h = np.empty(n_ag)
    chi = np.empty(n_ag)
    for run in range(runs):
        # Ring buffer as in _zih_loop: component l at the current time is xb[(p + l) % r].
        for i in range(n_ag):
            for m in range(r):
                xb[m, i] = x0[run, i, m]
        p = 0
        for i in range(n_ag):
            hv = xb[r - 1, i]
            for m in range(r - 1):
                if kg[m] != 0.0:
                    hv += xb[m, i] * kg[m]
            h[i] = hv
            h0_out[run, i] = hv
            chi[i] = 0.0
        n = 0  # executed updates so far (beta(j) = beta_tab[n])
        cum = 0  # successes among attempts 1..j-1
        nm = nmax[run]
        rmax = -np.inf
        sats = 0
        fsat = -1
        halted = -1
        div = -1
        for j in range(n_att):
            executed = False
            if j > 0 and success[run, j]:
                if cum <= nm:
                    executed = True
                elif halted < 0:
                    halted = j
                cum += 1
            if executed:
                bb = beta_tab[n]
                n += 1
                if ideal:
                    for i in range(n_ag):
                        chi[i] = h[i]
                else:
                    mx = 0.0
                    cnt = 0
                    for i in range(n_ag):
                        nu = (h[i] - chi[i]) / bb
                        a = abs(nu)
                        # numpy's max: the first element, then NaN sticks.
                        if i == 0 or (mx == mx and (a != a or a > mx)):
                            mx = a
                        if a > edge:
                            cnt += 1
                        q = np.floor(a + half_down)
                        if q > kf:
                            q = kf
                        q = np.copysign(q, nu)
                        chi[i] = chi[i] + q * bb
                    if rmax == rmax and (mx != mx or mx > rmax):
                        rmax = mx
                    if cnt > 0:
                        sats += cnt
                        if fsat < 0:
                            fsat = j
            if j == steps:
                final_beta[run] = beta_tab[n]
                break
            if executed:
                # (106): h -= (cT L) chi, each row summed in CSR order from 0.0.
                for i in range(n_ag):
                    acc = 0.0
                    for jj in range(indptr[i], indptr[i + 1]):
                        acc += data[jj] * chi[indices[jj]]
                    h[i] -= acc
            # (128) into the oldest slot, in _zih_loop's order of operations.
            bad = False
            for i in range(n_ag):
                first = True
                v = 0.0
                for m in range(r - 1):
                    if kg[m] != 0.0:
                        if first:
                            v = xb[(p + 1 + m) % r, i] * (-kg[m])
                            first = False
                        else:
                            v -= xb[(p + 1 + m) % r, i] * kg[m]
                if first:
                    v = h[i]
                else:
                    v += h[i]
                xb[p, i] = v
                if abs(v) > threshold:
                    bad = True
            p = (p + 1) % r
            if bad:
                div = j + 1
                final_beta[run] = beta_tab[n]
                break
        for i in range(n_ag):
            for m in range(r):
                final_x[run, i, m] = xb[(p + m) % r, i]
            final_h[run, i] = h[i]
            final_chi[run, i] = chi[i]
        run_max[run] = rmax
        sat_count[run] = sats
        first_sat[run] = fsat
        diverged_at[run] = div
        # A suppressed success at or after the divergence never happened.
        halted_at[run] = -1 if (div >= 0 and halted >= div) else halted


def zih_kernel_final(
    kg: np.ndarray,
    lop: Any,
    cT: float,
    lg: float,
    beta0: float,
    K: int,
    success: np.ndarray,
    X0: np.ndarray,
    ideal: bool,
    nmax: np.ndarray,
    threshold: float,
) -> dict[str, Any]:
    """The final-only output of ``_zih_loop`` (``rec is None``), from the compiled kernel.

    Same arguments as ``_zih_loop`` except ``success``, which is ``(runs, steps+1)`` (one
    run's pattern contiguous), and ``lop``, which must be a scipy CSR matrix/array (the
    numpy loop's storage). Returns the same keys with the same values, bit for bit.
    """
    from zihdesign.protocol import coupling_operator

    M = coupling_operator(lop, cT)
    runs, n_att = success.shape
    _, N, r = X0.shape
    steps = n_att - 1
    # beta(n) for every count the run can reach (n <= steps), by numpy's exp as in the loop.
    beta_tab = np.ascontiguousarray(scaling(beta0, lg, np.arange(steps + 2, dtype=np.int64)))
    final_x = np.empty((runs, N, r))
    final_h = np.empty((runs, N))
    final_chi = np.empty((runs, N))
    final_beta = np.empty(runs)
    h0 = np.empty((runs, N))
    run_max = np.empty(runs)
    sat_count = np.empty(runs, dtype=np.int64)
    first_sat = np.empty(runs, dtype=np.int64)
    diverged_at = np.empty(runs, dtype=np.int64)
    halted_at = np.empty(runs, dtype=np.int64)
    _zih_final(
        np.ascontiguousarray(success, dtype=np.bool_),
        np.ascontiguousarray(X0, dtype=np.float64),
        np.ascontiguousarray(kg, dtype=np.float64),
        np.ascontiguousarray(M.indptr, dtype=np.int64),
        np.ascontiguousarray(M.indices, dtype=np.int64),
        np.ascontiguousarray(M.data, dtype=np.float64),
        beta_tab,
        np.ascontiguousarray(nmax, dtype=np.int64),
        float(K),
        K + 0.5,
        _HALF_DOWN,
        bool(ideal),
        float(threshold),
        final_x,
        final_h,
        final_chi,
        final_beta,
        h0,
        run_max,
        sat_count,
        first_sat,
        diverged_at,
        halted_at,
    )
    return {
        "final_x": final_x,
        "final_h": final_h,
        "final_chi": final_chi,
        "final_beta": final_beta,
        "h0": h0,
        "run_max": run_max,
        "sat_count": sat_count,
        "first_sat": first_sat,
        "diverged_at": diverged_at,
        "halted_at": halted_at,
    }

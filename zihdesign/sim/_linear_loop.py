"""The time loop of the zooming-in-and-holding linear engine (see :mod:`zihdesign.sim._linear`).

Layout: every per-agent quantity is an ``(N, runs)`` C-contiguous float64 array, so
``L @ chi`` is one sparse-times-dense-block product over all Monte-Carlo runs and
per-run scalars (``beta``) broadcast along the last axis. The canonical state is kept
as a ring buffer of ``r`` such arrays: in companion form ``x_il(k+1) = x_{i,l+1}(k)``,
so advancing time only writes the new last component and rotates an index.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign.protocol import coupling_operator, quantize_into, scaling

__all__ = ["BETA_FLOOR", "RESOLUTION_ULPS"]

#: The encoder stops once its whole range ``beta (K + 1/2)`` is below this many float64
#: ulps of ``max_i |h_i(0)|``: from then on its codes would encode rounding noise.
RESOLUTION_ULPS = 8.0
#: ...and in any case before ``beta`` could underflow (``(h - chi) / 0`` is inf/NaN).
BETA_FLOOR = 1e-290

_ALL = slice(None)

#: Bytes of one precomputed (attempts x runs) table block: bounds the attempts per block,
#: so the tables stay small next to the O(runs N r) state however many runs there are.
_CHUNK_BYTES = 1 << 19
#: "Never stop the encoder"; small enough that ``nmax + 1`` cannot overflow int64.
_NO_FLOOR = 2**62


def _schedule(
    rows: np.ndarray, first: int, cum_prev_carry: np.ndarray, nmax: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which runs execute each attempt of a block, and the update counts around it.

    ``rows[t]`` are the DoS flags of attempt ``first + t``. Attempt ``j >= 1`` is
    executed iff it succeeded and the encoder has not reached its resolution floor, i.e.
    iff fewer than ``nmax + 1`` updates happened before it; so the first ``nmax + 1``
    successes are executed and the count after attempt j is
    ``n(j) = min(#successes in 1..j, nmax + 1)``. Knowing this up front lets the time
    loop read ``beta(j-1)``, ``beta(j)`` and the executing runs from tables instead of
    recomputing them with several tiny numpy calls per attempt.

    Returns
    -------
    executed, n_before, n_after, suppressed : numpy.ndarray
        ``(len(rows), runs)``: executed flags, ``n(j-1)``, ``n(j)``, and successes that
        were suppressed by the floor.
    """
    raw = rows.astype(np.int64)
    if first == 0:
        raw[0] = 0  # attempt 0 is the initialisation v_0 = 0: nothing is quantized
    cum = cum_prev_carry + np.cumsum(raw, axis=0)
    cum_prev = cum - raw
    ok = cum_prev <= nmax
    executed = (raw > 0) & ok
    suppressed = (raw > 0) & ~ok
    n_after = np.minimum(cum, nmax + 1)
    n_before = n_after - executed
    return executed, n_before, n_after, suppressed


def _zih_loop(
    kg: np.ndarray,
    lop: Any,
    cT: float,
    lg: float,
    beta0: float,
    K: int,
    St: np.ndarray,
    X0: np.ndarray,
    rec: np.ndarray | None,
    ideal: bool,
    nmax: np.ndarray,
    threshold: float,
    keep_attempt_stats: bool,
    track: np.ndarray | None = None,
    tol: float = 0.0,
) -> dict[str, Any]:
    """Step the encoder, (106)/(110) and (128) for all runs at once.

    ``St`` is the DoS pattern transposed to ``(steps+1, runs)`` (one attempt's flags
    are a contiguous row). Iteration ``j`` runs, for the runs whose attempt j was
    executed, the encoder at attempt j (``chi(j)`` from ``h(j)``, ``chi(j-1)``,
    ``beta(j-1)``) and then the consensus term of ``u(j)`` (``h(j+1)``) -- both use
    the same runs, so their columns are gathered once -- and then the plant step to
    ``x(j+1)`` for every run.

    ``track`` (the ``(r, r)`` map to the user's coordinates, the identity for canonical
    ones) also keeps, per run, the last attempt whose consensus error exceeds ``tol``
    (``"last_above"``, -1 if none): what time to consensus is read from.
    """
    n_att, runs = St.shape
    steps = n_att - 1
    _, N, r = X0.shape
    f64 = np.float64
    # Always CSR, whatever the graph's size: scipy's CSR kernels sum each row in index
    # order from 0.0 (no BLAS blocking, no FMA), so the product does not depend on how
    # many runs share the call, and the compiled kernel (sim._kernel) reproduces it bit
    # for bit. cT folded into the operator: h -= (cT L) chi is one product, one subtraction.
    M = coupling_operator(lop if sp.issparse(lop) else sp.csr_array(lop), cT)
    sparse_op = True

    # Ring buffer: component l (0-based) at the current time is xb[(p + l) % r].
    xb = np.array(X0.transpose(2, 1, 0), dtype=f64, order="C")  # a copy: X0 may be read-only
    p = 0
    h = xb[r - 1].copy()
    tmp = np.empty((N, runs))
    for m in range(r - 1):
        if kg[m] != 0.0:
            np.multiply(xb[m], kg[m], out=tmp)
            h += tmp
    h0 = h.copy()
    last_above = None
    if track is not None:
        last_above = np.full(runs, -1, dtype=np.int64)
        last_above[_user_spread(xb, 0, track) > tol] = 0
    chi = np.zeros((N, runs))
    nu_buf = np.empty((N, runs))
    cod_buf = np.empty((N, runs))
    nz = [(m, float(kg[m])) for m in range(r - 1) if kg[m] != 0.0]

    alive = np.ones(runs, dtype=bool)
    any_dead = False
    diverged_at = np.full(runs, -1, dtype=np.int64)
    halted_at = np.full(runs, -1, dtype=np.int64)
    run_max = np.full(runs, -np.inf)
    sat_count = np.zeros(runs, dtype=np.int64)
    first_sat = np.full(runs, -1, dtype=np.int64)
    final_beta = np.full(runs, beta0)
    snap: dict[str, np.ndarray] = {}

    full = rec is not None
    jr = 0
    next_rec = -1
    if full:
        n_rec = rec.shape[0]
        X = np.empty((n_rec, runs, N, r))
        H = np.empty((n_rec, runs, N))
        CHI = np.empty((n_rec, runs, N))
        BETA = np.empty((n_rec, runs))
        ARG = np.full((n_rec, runs, N), np.nan)
        CODES = np.zeros((n_rec, runs, N), dtype=np.int32 if K < 2**31 else np.int64)
        next_rec = int(rec[0])
    if keep_attempt_stats:
        MAXARG = np.full((n_att, runs), np.nan)
        SATS = np.zeros((n_att, runs), dtype=np.int64)
    has_floor = bool(np.any(nmax < _NO_FLOOR))
    one_col = sparse_op and runs == 1  # scipy's 1-D csr_matvec beats its 2-D kernel

    cum_carry = np.zeros(runs, dtype=np.int64)
    stop = False
    chunk = int(np.clip(_CHUNK_BYTES // (8 * runs), 16, 1024))
    for c0 in range(0, n_att, chunk):
        c1 = min(n_att, c0 + chunk)
        ex, n_b, n_a, sup = _schedule(St[c0:c1], c0, cum_carry, nmax)
        cum_carry = cum_carry + np.count_nonzero(St[c0:c1], axis=0) - (1 if c0 == 0 else 0)
        beta_b = scaling(beta0, lg, n_b)  # beta(j-1), used by attempt j
        beta_a = scaling(beta0, lg, n_a)  # beta(j): held exactly when n does not move
        counts = np.count_nonzero(ex, axis=1).tolist()
        if has_floor and sup.any():
            hit = sup.any(axis=0) & (halted_at < 0)
            halted_at[hit] = sup.argmax(axis=0)[hit] + c0

        for j in range(c0, c1):
            t = j - c0
            cnt = counts[t]
            if cnt and any_dead:
                sel_mask = ex[t] & alive
                cnt = int(np.count_nonzero(sel_mask))
            else:
                sel_mask = ex[t]
            recording = j == next_rec
            sel: Any = None
            if cnt:
                # -- encoder/decoders at attempt j (linear encoder, linear_decoder, (100)).
                if cnt == runs:
                    sel = _ALL
                    hs, cs, bs = h, chi, beta_b[t]
                else:
                    sel = np.flatnonzero(sel_mask)
                    hs, cs, bs = h[:, sel], chi[:, sel], beta_b[t, sel]
                if ideal:
                    np.copyto(cs, hs)
                else:
                    if sel is _ALL:
                        nu, cod = nu_buf, cod_buf
                        np.subtract(hs, cs, out=nu)
                    else:
                        nu = hs - cs
                        cod = np.empty_like(nu)
                    nu /= bs
                    m, sat = quantize_into(nu, K, cod, axis=0)
                    if recording:
                        ARG[jr, sel] = nu.T
                        CODES[jr, sel] = cod.T
                    if sel is _ALL:
                        np.maximum(run_max, m, out=run_max)
                    else:
                        run_max[sel] = np.maximum(run_max[sel], m)
                    if keep_attempt_stats:
                        MAXARG[j, sel] = m
                    if sat is not None:
                        sat_count[sel] += sat
                        hit = np.zeros(runs, dtype=bool)
                        hit[sel] = sat > 0
                        first_sat[hit & (first_sat < 0)] = j
                        if keep_attempt_stats:
                            SATS[j, sel] = sat
                    cod *= bs
                    cs += cod
                if sel is not _ALL:
                    chi[:, sel] = cs

            if recording:
                for m in range(r):
                    X[jr, :, :, m] = xb[(p + m) % r].T
                H[jr] = h.T
                CHI[jr] = chi.T
                BETA[jr] = beta_a[t]
                jr += 1
                next_rec = int(rec[jr]) if jr < n_rec else -1
            if j == steps:
                final_beta[:] = beta_a[t]
                break

            # -- (106)/(110): the consensus term of u(j), only where attempt j got
            #    through; failed attempts skip the product, which also makes the hold exact.
            if sel is not None:
                if one_col:
                    hs[:, 0] -= M @ cs[:, 0]
                else:
                    hs -= M @ cs
                if sel is not _ALL:
                    h[:, sel] = hs

            # -- (128): x_l(j+1) = x_{l+1}(j); x_r(j+1) = h(j+1) - sum_l k_l x_l(j+1).
            dst = xb[p]
            if nz:
                l0, k0 = nz[0]
                np.multiply(xb[(p + 1 + l0) % r], -k0, out=dst)
                for m, km in nz[1:]:
                    np.multiply(xb[(p + 1 + m) % r], km, out=tmp)
                    dst -= tmp
                dst += h
            else:
                np.copyto(dst, h)
            p = (p + 1) % r

            # -- divergence guard: the new component is the only one that can have grown.
            if dst.max() > threshold or dst.min() < -threshold:
                bad = np.any(np.abs(dst) > threshold, axis=0) & alive
                idx_bad = np.flatnonzero(bad)
                if idx_bad.size:
                    order = [(p + m) % r for m in range(r)]
                    snap.setdefault("x", np.zeros((runs, N, r)))
                    snap.setdefault("h", np.zeros((runs, N)))
                    snap.setdefault("chi", np.zeros((runs, N)))
                    snap.setdefault("beta", np.zeros(runs))
                    snap["x"][idx_bad] = xb[order][:, :, idx_bad].transpose(2, 1, 0)
                    snap["h"][idx_bad] = h[:, idx_bad].T
                    snap["chi"][idx_bad] = chi[:, idx_bad].T
                    snap["beta"][idx_bad] = beta_a[t, idx_bad]
                    # Zeroed columns stay zero under the linear updates: no overflow later.
                    xb[:, :, idx_bad] = 0.0
                    h[:, idx_bad] = 0.0
                    chi[:, idx_bad] = 0.0
                    diverged_at[idx_bad] = j + 1
                    alive[idx_bad] = False
                    any_dead = True
                    if not alive.any():
                        stop = True
                        break
            if last_above is not None:
                last_above[_user_spread(xb, p, track) > tol] = j + 1
        if stop:
            break

    final_x = xb[[(p + m) % r for m in range(r)]].transpose(2, 1, 0).copy()
    final_h = h.T.copy()
    final_chi = chi.T.copy()
    dead = np.flatnonzero(diverged_at >= 0)
    if dead.size:
        final_x[dead] = snap["x"][dead]
        final_h[dead] = snap["h"][dead]
        final_chi[dead] = snap["chi"][dead]
        final_beta[dead] = snap["beta"][dead]
        # Attempt diverged_at is never processed for that run: a success suppressed
        # there (found only when another run kept the block going) did not happen.
        late = (halted_at >= diverged_at) & (diverged_at >= 0)
        halted_at[late] = -1
    out: dict[str, Any] = {
        "final_x": final_x,
        "final_h": final_h,
        "final_chi": final_chi,
        "final_beta": final_beta,
        "h0": h0.T.copy(),
        "run_max": run_max,
        "sat_count": sat_count,
        "first_sat": first_sat,
        "diverged_at": diverged_at,
        "halted_at": halted_at,
    }
    if full:
        for d in dead:
            later = rec >= diverged_at[d]
            X[later, d] = snap["x"][d]
            H[later, d] = snap["h"][d]
            CHI[later, d] = snap["chi"][d]
            BETA[later, d] = snap["beta"][d]
        out.update(x=X, h=H, chi=CHI, beta=BETA, argument=ARG, codes=CODES)
    if keep_attempt_stats:
        out.update(max_argument_per_attempt=MAXARG, saturations_per_attempt=SATS)
    if last_above is not None:
        out["last_above"] = last_above
    return out


def _user_spread(xb: np.ndarray, p: int, pinv: np.ndarray) -> np.ndarray:
    """Per run, the consensus error of the user's states ``P_inv x`` of the ring buffer.

    Component c is ``sum_m P_inv[c, m] x_m`` summed in m order from the first product,
    exactly as the compiled kernel sums it; the error is the largest spread over agents
    of any component (:func:`zihdesign.sim.consensus_error`'s definition).
    """
    r = xb.shape[0]
    err = None
    tmp = np.empty(xb.shape[1:])
    for c in range(r):
        acc = pinv[c, 0] * xb[p % r]
        for m in range(1, r):
            np.multiply(xb[(p + m) % r], pinv[c, m], out=tmp)
            acc += tmp
        s = acc.max(axis=0) - acc.min(axis=0)
        err = s if err is None else np.maximum(err, s)
    return err


def _resolution_nmax(h0: np.ndarray, beta0: float, lg: float, K: int, ideal: bool) -> np.ndarray:
    """Per run, the largest update count n with ``beta0 e^(n lg) >= floor``.

    The floor is ``max(RESOLUTION_ULPS * eps * max_i |h_i(0)| / (K + 1/2), BETA_FLOOR)``:
    below it the quantizer's whole range is a few ulps of the signal it encodes.
    """
    runs = h0.shape[1]
    if ideal or lg >= 0.0:
        return np.full(runs, _NO_FLOOR, dtype=np.int64)
    scale = np.abs(h0).max(axis=0)
    floor = np.maximum(RESOLUTION_ULPS * np.finfo(float).eps * scale / (K + 0.5), BETA_FLOOR)
    est = np.floor(np.log(floor / beta0) / lg)
    est = np.clip(est, -1, float(_NO_FLOOR - 2)).astype(np.int64)
    # Settle the estimate against the very formula the loop evaluates.
    for _ in range(3):
        up = (est + 1 < _NO_FLOOR - 1) & (scaling(beta0, lg, est + 1) >= floor)
        est[up] += 1
        down = (est >= 0) & (scaling(beta0, lg, np.maximum(est, 0)) < floor)
        est[down] -= 1
    return est

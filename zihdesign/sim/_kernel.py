"""The compiled (numba) per-run kernels of the linear engines.

The numpy loops (:mod:`zihdesign.sim._linear_loop`, ``sim._baseline._feng_ishii_loop``)
step all Monte-Carlo runs at once, about 25 numpy calls per attempt; on small graphs
that is pure call overhead. These kernels run the same equations one run at a time,
every agent and every attempt inside compiled code: :func:`zih_kernel_final` for the
zooming-in-and-holding loop (final values, and the full or decimated record),
:func:`feng_ishii_kernel_final` for the Feng-Ishii baseline (the same records).

From ``FUSED_MIN_N`` agents on, :func:`zih_kernel_final` runs the fused kernel
(``_zih_fused``): one pass over the agents per attempt instead of three, with a
matrix-free stencil for rings and grids recognised in the CSR arrays
(:func:`stencil_of`); see the comment above ``_BLOCK`` for its memory traffic and
``docs/kernel.md`` for when each loop runs.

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
  snapshot of a diverged run are those of ``_zih_loop``;
- the baseline's small products and its mean over agents are summed term by term in
  the order its numpy loop uses, and its scaling is tabulated by numpy (see
  :func:`feng_ishii_kernel_final`).

numba is imported here only; the engine imports this module inside a function, when the
kernel is selected, so ``import zihdesign`` never loads numba. ``cache=True`` keeps the
machine code on disk next to this file (``__pycache__``): the compile cost (a few
seconds) is paid once per installation, not once per process.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
import scipy.sparse as sp

from zihdesign.protocol import coupling_operator, scaling
from zihdesign.protocol._quantizer import _HALF_DOWN
from zihdesign.sim._options import FUSED_MIN_N

__all__ = ["feng_ishii_kernel_final", "stencil_of", "zih_kernel_final"]


@numba.njit(cache=True, nogil=True)
def _spread(xb, p, pinv, n_ag, r):  # pragma: no cover - compiled
    # consensus error of the user's states P_inv x: _zih_loop's _user_spread term by term
    err = 0.0
    for c in range(r):
        mx = 0.0
        mn = 0.0
        for i in range(n_ag):
            acc = pinv[c, 0] * xb[p % r, i]
            for m in range(1, r):
                acc += pinv[c, m] * xb[(p + m) % r, i]
            if i == 0 or acc > mx:
                mx = acc
            if i == 0 or acc < mn:
                mn = acc
        if c == 0 or mx - mn > err:
            err = mx - mn
    return err


@numba.njit(cache=True, nogil=True, inline="always")
def _slot_spread(xb, q, n_ag, sspread, samax):  # pragma: no cover - compiled
    # spread and largest magnitude over agents of ring-buffer slot q
    mx = xb[q, 0]
    mn = mx
    for i in range(1, n_ag):
        v = xb[q, i]
        mx = max(mx, v)
        mn = min(mn, v)
    sspread[q] = mx - mn
    samax[q] = max(abs(mx), abs(mn))


@numba.njit(cache=True, nogil=True)
def _above(xb, p, pinv, pabs, pnorm, prow_inv, dabs, tol, n_ag, r, sspread,
           samax):  # pragma: no cover - compiled
    # Whether the user's consensus error exceeds tol, decided where possible from the
    # canonical spreads s_m alone: with x = P_inv c and c = P x,
    #   max_m s_m / sum_l |P_ml|  <=  error  <=  max_l sum_m |P_inv_lm| s_m,
    # so only attempts whose bounds straddle tol (beyond a margin above the rounding of
    # either computation) need the exact error, and the answer is always the exact
    # one's. The spreads are kept per ring-buffer slot (sspread, samax): an attempt
    # writes one slot, so it costs one pass over the agents, fused with the plant step.
    lb = 0.0
    cmax = 0.0
    for m in range(r):
        q = p + m
        if q >= r:
            q -= r
        # P P_inv = I + D with D the validated inverse's residual: P x = c + D c, so
        # s_m <= sum_l |P_ml| error + sum_l |D_ml| s_l
        defect = 0.0
        for c in range(r):
            qc = p + c
            if qc >= r:
                qc -= r
            defect += dabs[m, c] * sspread[qc]
        b = (sspread[q] - defect) * prow_inv[m]
        if b > lb:
            lb = b
        if samax[q] > cmax:
            cmax = samax[q]
    # rounding: the exact error is off by at most ~2 r eps |P_inv| max|c| (its sums), the
    # bounds by a few eps of their size (<= 2 |P_inv| max|c| or ~tol); 16 (r + 2) eps of
    # both covers every term with room
    margin = 16.0 * (r + 2) * 2.220446049250313e-16 * (cmax * pnorm + tol)
    if lb > tol + margin:
        return True
    ub = 0.0
    for c in range(r):
        acc = 0.0
        for m in range(r):
            q = p + m
            if q >= r:
                q -= r
            acc += pabs[c, m] * sspread[q]
        if acc > ub:
            ub = acc
    if ub < tol - margin:
        return False
    return _spread(xb, p, pinv, n_ag, r) > tol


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
    rec: np.ndarray,
    rec_x: np.ndarray,
    rec_h: np.ndarray,
    rec_chi: np.ndarray,
    rec_beta: np.ndarray,
    rec_arg: np.ndarray,
    rec_codes: np.ndarray,
    maxarg: np.ndarray,
    sats_att: np.ndarray,
    pinv: np.ndarray,
    pmat: np.ndarray,
    dabs: np.ndarray,
    tol: float,
    last_above: np.ndarray,
) -> None:  # pragma: no cover - compiled; covered through the engine
    runs, n_att = success.shape
    track = pinv.shape[0] > 0
    pabs = np.abs(pinv)
    pnorm = 0.0
    for c in range(pinv.shape[0]):
        acc = 0.0
        for m in range(pinv.shape[1]):
            acc += pabs[c, m]
        pnorm = max(pnorm, acc)
    # identity P (canonical coordinates, or a plant given in them): the exact error is
    # the largest slot spread (1 x + 0 y + ... is x exactly), no bound needed
    ident = pinv.shape[0] > 0 and np.all(pinv == np.eye(pinv.shape[0]))
    prow_inv = np.empty(pmat.shape[0])
    for m in range(pmat.shape[0]):
        acc = 0.0
        for c in range(pmat.shape[1]):
            acc += abs(pmat[m, c])
        prow_inv[m] = 1.0 / acc if acc > 0.0 else 0.0
    sspread = np.empty(x0.shape[2])
    samax = np.empty(x0.shape[2])
    n_rec = rec.shape[0]
    full = n_rec > 0
    steps = n_att - 1
    n_ag = x0.shape[1]
    r = x0.shape[2]
    xb = np.empty((r, n_ag))
    h = np.empty(n_ag)
    chi = np.empty(n_ag)
    # The non-zero gains k_m, their negatives and, per attempt, their ring-buffer slots.
    nnz = 0
    for m in range(r - 1):
        if kg[m] != 0.0:
            nnz += 1
    nzm = np.empty(nnz, dtype=np.int64)
    nzk = np.empty(nnz)
    nzneg = np.empty(nnz)
    slot = np.empty(nnz, dtype=np.int64)
    t = 0
    for m in range(r - 1):
        if kg[m] != 0.0:
            nzm[t] = m
            nzk[t] = kg[m]
            nzneg[t] = -kg[m]
            t += 1
    for run in range(runs):
        # Ring buffer as in _zih_loop: component c at the current time is xb[(p + c) % r].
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
        above = -1
        if track:
            for q in range(r):
                _slot_spread(xb, q, n_ag, sspread, samax)
            if _above(xb, 0, pinv, pabs, pnorm, prow_inv, dabs, tol, n_ag, r, sspread, samax):
                above = 0
        n = 0  # executed updates so far (beta(j) = beta_tab[n])
        cum = 0  # successes among attempts 1..j-1
        nm = nmax[run]
        rmax = -np.inf
        sats = 0
        fsat = -1
        halted = -1
        div = -1
        jr = 0
        next_rec = rec[0] if full else -1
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
                        if full and j == next_rec:
                            rec_arg[jr, run, i] = nu
                            rec_codes[jr, run, i] = q
                        chi[i] = chi[i] + q * bb
                    if rmax == rmax and (mx != mx or mx > rmax):
                        rmax = mx
                    if full:
                        maxarg[j, run] = mx
                        sats_att[j, run] = cnt
                    if cnt > 0:
                        sats += cnt
                        if fsat < 0:
                            fsat = j
            if full and j == next_rec:
                for i in range(n_ag):
                    for m in range(r):
                        rec_x[jr, run, i, m] = xb[(p + m) % r, i]
                    rec_h[jr, run, i] = h[i]
                    rec_chi[jr, run, i] = chi[i]
                rec_beta[jr, run] = beta_tab[n]
                jr += 1
                next_rec = rec[jr] if jr < n_rec else -1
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
            # (128) into the oldest slot, in _zih_loop's order of operations (the slots
            # of the non-zero gains are found once per attempt, not once per agent).
            for t in range(nnz):
                slot[t] = (p + 1 + nzm[t]) % r
            bad = False
            for i in range(n_ag):
                if nnz == 0:
                    v = h[i]
                else:
                    v = xb[slot[0], i] * nzneg[0]
                    for t in range(1, nnz):
                        v -= xb[slot[t], i] * nzk[t]
                    v += h[i]
                xb[p, i] = v
                if abs(v) > threshold:
                    bad = True
            p = (p + 1) % r
            if bad:
                div = j + 1
                final_beta[run] = beta_tab[n]
                break
            if track:
                _slot_spread(xb, p - 1 if p > 0 else r - 1, n_ag, sspread, samax)
                if ident:
                    e = sspread[0]
                    for q in range(1, r):
                        e = max(e, sspread[q])
                    if e > tol:
                        above = j + 1
                elif _above(xb, p, pinv, pabs, pnorm, prow_inv, dabs, tol, n_ag, r, sspread,
                            samax):
                    above = j + 1
        for i in range(n_ag):
            for m in range(r):
                final_x[run, i, m] = xb[(p + m) % r, i]
            final_h[run, i] = h[i]
            final_chi[run, i] = chi[i]
        # A diverged run's later records hold its last finite values, as in _zih_loop.
        for jj in range(jr, n_rec):
            for i in range(n_ag):
                for m in range(r):
                    rec_x[jj, run, i, m] = final_x[run, i, m]
                rec_h[jj, run, i] = h[i]
                rec_chi[jj, run, i] = chi[i]
            rec_beta[jj, run] = final_beta[run]
        if track:
            last_above[run] = above
        run_max[run] = rmax
        sat_count[run] = sats
        first_sat[run] = fsat
        diverged_at[run] = div
        # A suppressed success at or after the divergence never happened.
        halted_at[run] = -1 if (div >= 0 and halted >= div) else halted


def _inverse_defect(P: np.ndarray, P_inv: np.ndarray) -> np.ndarray:
    """``|P P_inv - I|`` elementwise, inflated by the rounding of computing it (a bound
    on the true residual, which the validated coordinate change keeps small)."""
    P = np.asarray(P, dtype=np.float64)
    Pi = np.asarray(P_inv, dtype=np.float64)
    r = P.shape[0]
    rounding = 4.0 * (r + 1) * np.finfo(float).eps * (np.abs(P) @ np.abs(Pi))
    return np.ascontiguousarray(np.abs(P @ Pi - np.eye(r)) + rounding)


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
    rec: np.ndarray | None = None,
    track: tuple[np.ndarray, np.ndarray] | None = None,
    tol: float = 0.0,
    path: str = "auto",
) -> dict[str, Any]:
    """The output of ``_zih_loop`` from the compiled kernel, bit for bit.

    Same arguments as ``_zih_loop`` except ``success``, which is ``(runs, steps+1)`` (one
    run's pattern contiguous); ``rec`` (the recorded attempts, or None for final values
    only) also implies the per-attempt statistics, as ``keep_attempt_stats`` does there.
    Returns the same keys with the same values. ``track`` is ``(P_inv, P)`` where the
    loop takes ``P_inv``.

    ``path`` picks the compiled loop: ``"auto"`` the fused one-pass kernel from
    ``sim._options.FUSED_MIN_N`` agents on (graphs below run the per-run kernel, which
    the campaigns' small graphs always ran) (with the matrix-free stencil when :func:`stencil_of`
    recognises a ring or a grid) and the per-run kernel below that or when ``track`` is
    given; ``"loop"``, ``"fused-csr"`` (the fused kernel with the CSR product whatever
    the graph) and ``"fused"`` force one (all are bit-identical; tests compare them).
    """
    if path == "auto":
        path = "fused" if track is None and X0.shape[1] >= FUSED_MIN_N else "loop"
    if path != "loop":
        if track is not None:
            raise ValueError("the fused kernel does not track the consensus error")
        L = lop if sp.issparse(lop) else sp.csr_array(lop)
        # cT L's values as coupling_operator computes them (scipy scales the data array
        # elementwise), without its copy of the index arrays (0.2 s at 10^6 agents)
        return _fused_final(kg, L, np.multiply(L.data, cT), lg, beta0, K, success, X0, ideal,
                            nmax, threshold, rec, stencil=path == "fused")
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
    full = rec is not None
    n_rec = rec.shape[0] if full else 0
    rr, ra = (runs, n_att) if full else (0, 0)
    rec_x = np.empty((n_rec, rr, N, r))
    rec_h = np.empty((n_rec, rr, N))
    rec_chi = np.empty((n_rec, rr, N))
    rec_beta = np.empty((n_rec, rr))
    rec_arg = np.full((n_rec, rr, N), np.nan)
    rec_codes = np.zeros((n_rec, rr, N), dtype=np.int32 if K < 2**31 else np.int64)
    maxarg = np.full((ra, rr), np.nan)
    sats_att = np.zeros((ra, rr), dtype=np.int64)
    last_above = np.full(runs if track is not None else 0, -1, dtype=np.int64)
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
        np.zeros(0, dtype=np.int64) if rec is None else np.ascontiguousarray(rec, dtype=np.int64),
        rec_x,
        rec_h,
        rec_chi,
        rec_beta,
        rec_arg,
        rec_codes,
        maxarg,
        sats_att,
        np.zeros((0, 0)) if track is None else np.ascontiguousarray(track[0], dtype=np.float64),
        np.zeros((0, 0)) if track is None else np.ascontiguousarray(track[1], dtype=np.float64),
        np.zeros((0, 0)) if track is None else _inverse_defect(track[1], track[0]),
        float(tol),
        last_above,
    )
    out = {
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
    if track is not None:
        out["last_above"] = last_above
    if full:
        out.update(x=rec_x, h=rec_h, chi=rec_chi, beta=rec_beta, argument=rec_arg,
                   codes=rec_codes, max_argument_per_attempt=maxarg,
                   saturations_per_attempt=sats_att)  # fmt: skip
    return out


# ============================================================================ fused kernel
# For large graphs the per-run kernel above makes three passes over the agents per
# attempt (encoder, CSR product, plant step), each streaming the agents' arrays from
# memory. The fused kernel below makes one: attempt j's pass couples row i (106), steps
# agent i's plant (128) and runs agent i's encoder of attempt j+1 -- everything agent i
# needs is its own h_i, its slots and the neighbours' chi(j). The encoder writes chi(j+1)
# into a second buffer (the rows after i still read chi(j)), so the two chi buffers swap
# at every executed attempt. The pass goes by blocks of _BLOCK agents (the block's |nu|
# kept for its statistics, _block_stats): one trip through memory. In the common case
# (attempts j and j+1 both executed, one non-zero gain, nothing recorded) interior ring
# and grid rows run a branch-free loop that LLVM vectorises (_ring_fast, _grid_fast) and
# CSR rows a gather then such a loop (_csr_fast); everything else runs _block.
#
# Bytes per agent-step that must move through memory (float64 = 8 B, attempts executed):
#   h read + written                          16
#   ring buffer: the slot of each non-zero gain read (8 each; the AUV's k = (-0.25, 0)
#   has one) and the oldest slot written     16 (8 + 8)
#   chi(j) read (the gather's own row and the encoder's read hit the same line)  8
#   chi(j+1) written                           8
#   = 48 B for the stencil (ring, grid: no index or value read); the CSR path adds the
#   row's column indices (4 B each, int32), its values (8 B each) and the row pointer
#   (4 B): + 12 nnz_row + 4, i.e. + 40 B on a ring (3 entries a row) = 88 B.
# (A write to a line not in cache costs a read too on most x86 parts: the benchmark
# counts the ideal figure above and says so.)

#: Agents per block of the fused pass (its |nu| scratch: 8 KiB, in L1).
_BLOCK = 1024
#: Topologies of the fused kernel: the CSR product, or a matrix-free stencil.
_CSR, _RING, _GRID = 0, 1, 2
#: The bits of +inf as an int64: larger bits of a non-negative double are a NaN.
_INF_BITS = 0x7FF0000000000000


def stencil_of(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray,
               n: int) -> tuple[int, int, np.ndarray]:
    """Recognise a ring or a grid in the CSR arrays of ``cT L`` (checked exactly, once).

    Returns ``(kind, cols, values)``: ``kind`` is ``_RING`` (agent i linked to
    i -+ 1 mod N, N >= 3), ``_GRID`` (a ``rows x cols`` lattice, agent ``a cols + b``,
    a path when ``rows == 1`` or ``cols == 1``) or ``_CSR`` (anything else, including a
    ring or grid numbered otherwise or with unequal weights). ``values`` is the
    off-diagonal value followed by the diagonal value of each degree 0..4. The stencil
    reproduces every stored entry and the order in which CSR sums each row (columns
    ascending), so it is bit-identical to the CSR product; what it cannot reproduce is
    ``_CSR``. One compiled pass over the arrays per candidate (a few ms at 10^6 agents).
    """
    if n < 2 or int(indptr[n]) != data.shape[0] or int(indptr[1]) < 2:
        return _CSR, 0, np.zeros(6)
    first = [int(c) for c in indices[indptr[0]:indptr[1]] if c != 0]
    cands: list[tuple[int, int]] = []
    if n >= 3 and int(indptr[n]) == 3 * n:
        cands.append((_RING, 0))
    cands += [(_GRID, c) for c in first if n % c == 0]
    if first == [1]:
        cands.append((_GRID, n))  # a path: one row of n
    for kind, cols in cands:
        vals = np.zeros(6)
        if _lattice_matches(kind, cols, indptr, indices, data, n, vals):
            return kind, cols, vals
    return _CSR, 0, np.zeros(6)


@numba.njit(cache=True, nogil=True)
def _lattice_matches(kind, cols, indptr, indices, data, n, vals):  # pragma: no cover - compiled
    # Whether every row of the CSR arrays is exactly the lattice's row: its columns in
    # ascending order (ring: i-1, i, i+1 mod N; grid: i-cols, i-1, i, i+1, i+cols where
    # they exist), one off-diagonal value everywhere and one diagonal value per degree
    # (vals[0] and vals[1 + degree], filled here).
    seen = np.zeros(5, dtype=np.bool_)
    have_off = False
    exp = np.empty(5, dtype=np.int64)
    nrow = n // cols if kind == _GRID else 0
    for i in range(n):
        m = 0
        if kind == _RING:
            if i == 0:
                exp[0] = 0
                exp[1] = 1
                exp[2] = n - 1
            elif i == n - 1:
                exp[0] = 0
                exp[1] = n - 2
                exp[2] = n - 1
            else:
                exp[0] = i - 1
                exp[1] = i
                exp[2] = i + 1
            m = 3
        else:
            ga = i // cols
            gb = i - ga * cols
            if ga > 0:
                exp[m] = i - cols
                m += 1
            if gb > 0:
                exp[m] = i - 1
                m += 1
            exp[m] = i
            m += 1
            if gb < cols - 1:
                exp[m] = i + 1
                m += 1
            if ga < nrow - 1:
                exp[m] = i + cols
                m += 1
        if indptr[i + 1] - indptr[i] != m:
            return False
        for t in range(m):
            jj = indptr[i] + t
            if indices[jj] != exp[t]:
                return False
            v = data[jj]
            if exp[t] == i:
                if not seen[m - 1]:
                    seen[m - 1] = True
                    vals[m] = v
                elif v != vals[m]:
                    return False
            elif not have_off:
                have_off = True
                vals[0] = v
            elif v != vals[0]:
                return False
    return True


@numba.njit(cache=True, nogil=True)
def _block(kind, ex, exn, store, ideal, i0, i1, n, cols, vals, indptr, indices, data, ca, cb,
           h, xb, src, dst, slot, nzk, nz0, nnz, threshold, bb, kf, half_down, ab, rec_arg,
           rec_codes, jr, run):  # pragma: no cover - compiled
    # Agents i0..i1-1 of one attempt j in one loop: (106) of attempt j if it was executed
    # (ex), (128), and the encoder of attempt j+1 if it is executed (exn), its |nu| kept
    # in ab for _block_stats. Returns whether a new state exceeds the threshold.
    bad = False
    nrow = n // cols if cols > 0 else 0
    ga = i0 // cols if cols > 0 else 0  # lattice row and column of agent i (grids)
    gb = i0 - ga * cols
    ov = vals[0]
    for i in range(i0, i1):
        hv = h[i]
        if ex:
            # the row of cT L summed from 0.0 in ascending column order, as CSR sums it
            acc = 0.0
            if kind == _RING:
                if i == 0:
                    acc += vals[3] * ca[0]
                    acc += ov * ca[1]
                    acc += ov * ca[n - 1]
                elif i == n - 1:
                    acc += ov * ca[0]
                    acc += ov * ca[n - 2]
                    acc += vals[3] * ca[n - 1]
                else:
                    acc += ov * ca[i - 1]
                    acc += vals[3] * ca[i]
                    acc += ov * ca[i + 1]
            elif kind == _GRID:
                up = ga > 0
                down = ga < nrow - 1
                left = gb > 0
                right = gb < cols - 1
                if up:
                    acc += ov * ca[i - cols]
                if left:
                    acc += ov * ca[i - 1]
                acc += vals[1 + up + down + left + right] * ca[i]
                if right:
                    acc += ov * ca[i + 1]
                if down:
                    acc += ov * ca[i + cols]
            else:
                for jj in range(indptr[i], indptr[i + 1]):
                    acc += data[jj] * ca[indices[jj]]
            hv -= acc
            h[i] = hv
        if kind == _GRID:
            gb += 1
            if gb == cols:
                gb = 0
                ga += 1
        # (128) into the oldest slot, in _zih_final's order of operations
        if nnz == 0:
            v = hv
        elif nnz == 1:
            v = src[i] * nz0
            v += hv
        else:
            v = src[i] * nz0
            for t in range(1, nnz):
                v -= xb[slot[t], i] * nzk[t]
            v += hv
        dst[i] = v
        bad |= abs(v) > threshold
        if exn:
            c = ca[i]
            if ideal:
                cb[i] = hv
            else:
                nu = (hv - c) / bb
                av = abs(nu)
                ab[i - i0] = av
                q = np.floor(av + half_down)
                q = kf if q > kf else q
                q = np.copysign(q, nu)
                if store:
                    rec_arg[jr, run, i] = nu
                    rec_codes[jr, run, i] = q
                cb[i] = c + q * bb
    return bad


@numba.njit(cache=True, nogil=True)
def _ring_fast(i0, i1, ov, dv, ca, cb, h, src, dst, nz0, threshold, bb, kf, half_down,
               ab):  # pragma: no cover - compiled
    # _block's loop for the common case alone -- interior ring rows (0 < i < N-1),
    # attempts j and j+1 both executed, one non-zero gain, nothing recorded -- without
    # its loop-invariant branches: the same operations in the same order. Indexed by
    # k = i - i0 from 0 on slices: numba's negative-index wrap-around check on ca[i - 1]
    # is then provably dead, and LLVM vectorises the loop (4-5x faster here); the
    # vector instructions are the scalar ones lane by lane (no fast-math, no FMA), so
    # the results do not change in any bit.
    m = i1 - i0
    cm = ca[i0 - 1:i1 - 1]
    c0 = ca[i0:i1]
    cp = ca[i0 + 1:i1 + 1]
    hh = h[i0:i1]
    ss = src[i0:i1]
    dd = dst[i0:i1]
    cn = cb[i0:i1]
    bad = False
    for k in range(m):
        acc = 0.0
        acc += ov * cm[k]
        acc += dv * c0[k]
        acc += ov * cp[k]
        hv = hh[k] - acc
        hh[k] = hv
        v, cn[k], ab[k] = _tail(hv, c0[k], ss[k], nz0, bb, kf, half_down)
        dd[k] = v
        bad |= abs(v) > threshold
    return bad


@numba.njit(cache=True, nogil=True)
def _tail(hv, c, s, nz0, bb, kf, half_down):  # pragma: no cover - compiled
    # one agent's (128) and encoder after (106), as in _block: (new slot, chi, |nu|)
    v = s * nz0
    v += hv
    nu = (hv - c) / bb
    av = abs(nu)
    q = np.floor(av + half_down)
    q = kf if q > kf else q
    q = np.copysign(q, nu)
    return v, c + q * bb, av


@numba.njit(cache=True, nogil=True)
def _grid_fast(i0, i1, cols, vals, ca, cb, h, src, dst, nz0, threshold, bb, kf, half_down,
               ab):  # pragma: no cover - compiled
    # _ring_fast for agents i0..i1-1 of interior lattice rows (a neighbour above and
    # below): each row's first and last column one by one, the columns between in a
    # branch-free loop; every row summed i-cols, i-1, i, i+1, i+cols as CSR sums it.
    ov = vals[0]
    d4 = vals[5]
    bad = False
    i = i0
    while i < i1:
        rs = (i // cols) * cols
        e = min(i1, rs + cols)
        if i == rs:  # first column: no left neighbour
            acc = 0.0
            acc += ov * ca[i - cols]
            acc += vals[3 + (cols > 1)] * ca[i]
            if cols > 1:
                acc += ov * ca[i + 1]
            acc += ov * ca[i + cols]
            hv = h[i] - acc
            h[i] = hv
            v, cn, av = _tail(hv, ca[i], src[i], nz0, bb, kf, half_down)
            dst[i] = v
            bad |= abs(v) > threshold
            cb[i] = cn
            ab[i - i0] = av
            i += 1
        stop = min(e, rs + cols - 1)
        if stop > i:  # the interior columns
            m = stop - i
            cu = ca[i - cols:stop - cols]
            cm = ca[i - 1:stop - 1]
            c0 = ca[i:stop]
            cp = ca[i + 1:stop + 1]
            cd = ca[i + cols:stop + cols]
            hh = h[i:stop]
            ss = src[i:stop]
            dd = dst[i:stop]
            cn_ = cb[i:stop]
            aa = ab[i - i0:stop - i0]
            for k in range(m):
                acc = 0.0
                acc += ov * cu[k]
                acc += ov * cm[k]
                acc += d4 * c0[k]
                acc += ov * cp[k]
                acc += ov * cd[k]
                hv = hh[k] - acc
                hh[k] = hv
                v, cn_[k], aa[k] = _tail(hv, c0[k], ss[k], nz0, bb, kf, half_down)
                dd[k] = v
                bad |= abs(v) > threshold
            i = stop
        if i < e:  # last column (cols > 1): no right neighbour
            acc = 0.0
            acc += ov * ca[i - cols]
            acc += ov * ca[i - 1]
            acc += vals[4] * ca[i]
            acc += ov * ca[i + cols]
            hv = h[i] - acc
            h[i] = hv
            v, cn, av = _tail(hv, ca[i], src[i], nz0, bb, kf, half_down)
            dst[i] = v
            bad |= abs(v) > threshold
            cb[i] = cn
            ab[i - i0] = av
            i += 1
    return bad


@numba.njit(cache=True, nogil=True)
def _csr_fast(i0, i1, indptr, indices, data, ca, cb, h, src, dst, nz0, threshold, bb, kf,
              half_down, ab):  # pragma: no cover - compiled
    # _block's work for CSR rows i0..i1-1 when attempts j and j+1 are both executed and
    # there is one non-zero gain: the rows' sums first (a gather: not vectorisable),
    # then (128) and the encoder in a branch-free loop on the block, still in L1.
    for i in range(i0, i1):
        acc = 0.0
        for jj in range(indptr[i], indptr[i + 1]):
            acc += data[jj] * ca[indices[jj]]
        h[i] -= acc
    m = i1 - i0
    c0 = ca[i0:i1]
    hh = h[i0:i1]
    ss = src[i0:i1]
    dd = dst[i0:i1]
    cn = cb[i0:i1]
    bad = False
    for k in range(m):
        hv = hh[k]
        v = ss[k] * nz0
        v += hv
        dd[k] = v
        bad |= abs(v) > threshold
        c = c0[k]
        nu = (hv - c) / bb
        av = abs(nu)
        ab[k] = av
        q = np.floor(av + half_down)
        q = kf if q > kf else q
        q = np.copysign(q, nu)
        cn[k] = c + q * bb
    return bad


@numba.njit(cache=True, nogil=True)
def _block_stats(ab, m, edge):  # pragma: no cover - compiled
    # The block's largest |nu| as the bits of a non-negative double (their order as
    # integers is the values' order, and a NaN's bits exceed +inf's: numpy's NaN-sticky
    # max without a branch on NaN), and its count above K + 1/2 (NaN: not counted).
    ib = ab.view(np.int64)
    imx = -1
    cnt = 0
    for k in range(m):
        v = ib[k]
        imx = v if v > imx else imx
        cnt += ab[k] > edge
    return imx, cnt


@numba.njit(cache=True, nogil=True)
def _zih_fused(
    success, x0, kg, kind, cols, vals, indptr, indices, data, beta_tab, nmax, kf, edge,
    half_down, ideal, threshold, final_x, final_h, final_chi, final_beta, h0_out, run_max,
    sat_count, first_sat, diverged_at, halted_at, rec, rec_x, rec_h, rec_chi, rec_beta,
    rec_arg, rec_codes, maxarg, sats_att,
):  # pragma: no cover - compiled; covered through the engine
    runs, n_att = success.shape
    n_rec = rec.shape[0]
    full = n_rec > 0
    steps = n_att - 1
    n_ag = x0.shape[1]
    r = x0.shape[2]
    xb = np.empty((r, n_ag))
    h = np.empty(n_ag)
    chi2 = np.empty((2, n_ag))
    nnz = 0
    for m in range(r - 1):
        if kg[m] != 0.0:
            nnz += 1
    nzm = np.empty(nnz, dtype=np.int64)
    nzk = np.empty(nnz)
    slot = np.empty(nnz, dtype=np.int64)
    t = 0
    for m in range(r - 1):
        if kg[m] != 0.0:
            nzm[t] = m
            nzk[t] = kg[m]
            t += 1
    nz0 = -nzk[0] if nnz > 0 else 0.0
    ab = np.empty(_BLOCK)
    nrow = n_ag // cols if cols > 0 else 0
    ibits = np.empty(1, dtype=np.int64)
    fbits = ibits.view(np.float64)
    for run in range(runs):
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
            chi2[0, i] = 0.0
        cur = 0
        n = 0
        cum = 0
        nm = nmax[run]
        rmax = -np.inf
        sats = 0
        fsat = -1
        halted = -1
        div = -1
        jr = 0
        next_rec = rec[0] if full else -1
        if full and next_rec == 0:  # attempt 0: the initial state, nothing quantized
            for i in range(n_ag):
                for m in range(r):
                    rec_x[0, run, i, m] = xb[m, i]
                rec_h[0, run, i] = h[i]
                rec_chi[0, run, i] = 0.0
            rec_beta[0, run] = beta_tab[0]
            jr = 1
            next_rec = rec[1] if n_rec > 1 else -1
        ex = False  # attempt 0 (v_0 = 0) is never executed
        final_beta[run] = beta_tab[0]
        for j in range(steps):
            jn = j + 1
            exn = False
            if success[run, jn]:
                if cum <= nm:
                    exn = True
                elif halted < 0:
                    halted = jn
                cum += 1
            store = full and jn == next_rec and exn and not ideal
            bb = beta_tab[n]
            ca = chi2[cur]
            cb = chi2[1 - cur]
            for t in range(nnz):
                slot[t] = (p + 1 + nzm[t]) % r
            s0 = slot[0] if nnz > 0 else 0
            dst = xb[p]
            bad = False
            src = xb[s0]
            imx = -1
            cnt = 0
            # the branch-free loops take the interior agents of a ring or a grid when
            # both attempts are executed (the common case), _block everything else
            fast = ex and exn and nnz == 1 and not store and not ideal
            for i0 in range(0, n_ag, _BLOCK):
                i1 = min(n_ag, i0 + _BLOCK)
                i = i0
                while i < i1:
                    kf_ = 0  # which loop runs agents i..e-1: 0 _block, 1 ring, 2 grid, 3 CSR
                    e = i1
                    if fast and kind == _CSR:
                        kf_ = 3
                    elif fast and kind == _RING:
                        if i == 0 or i == n_ag - 1:
                            e = i + 1
                        else:
                            e = min(i1, n_ag - 1)
                            kf_ = 1
                    elif fast:
                        ga = i // cols
                        if ga == 0 or ga == nrow - 1:
                            e = min(i1, (ga + 1) * cols)
                        else:  # every interior lattice row of the block in one call
                            e = min(i1, (nrow - 1) * cols)
                            kf_ = 2
                    if kf_ == 1:
                        bad |= _ring_fast(i, e, vals[0], vals[3], ca, cb, h, src, dst, nz0,
                                          threshold, bb, kf, half_down, ab)
                    elif kf_ == 3:
                        bad |= _csr_fast(i, e, indptr, indices, data, ca, cb, h, src, dst, nz0,
                                         threshold, bb, kf, half_down, ab)
                    elif kf_ == 2:
                        bad |= _grid_fast(i, e, cols, vals, ca, cb, h, src, dst, nz0,
                                          threshold, bb, kf, half_down, ab)
                    else:
                        bad |= _block(kind, ex, exn, store, ideal, i, e, n_ag, cols, vals,
                                      indptr, indices, data, ca, cb, h, xb, src, dst, slot,
                                      nzk, nz0, nnz, threshold, bb, kf, half_down, ab,
                                      rec_arg, rec_codes, jr, run)
                    if exn and not ideal:
                        bm, bc = _block_stats(ab, e - i, edge)
                        imx = bm if bm > imx else imx
                        cnt += bc
                    i = e
            p = p + 1 if p + 1 < r else 0
            if bad:
                # stopped after the plant step of attempt j, as _zih_final: chi(j) is the
                # intact buffer, the encoder of j+1 never happened
                div = jn
                if store:
                    for i in range(n_ag):
                        rec_arg[jr, run, i] = np.nan
                        rec_codes[jr, run, i] = 0
                break
            if exn:
                n += 1
                cur = 1 - cur
                if not ideal:
                    ibits[0] = imx
                    m_att = np.nan if imx > _INF_BITS else fbits[0]
                    if rmax == rmax and (m_att != m_att or m_att > rmax):
                        rmax = m_att
                    if full:
                        maxarg[jn, run] = m_att
                        sats_att[jn, run] = cnt
                    if cnt > 0:
                        sats += cnt
                        if fsat < 0:
                            fsat = jn
            ex = exn
            final_beta[run] = beta_tab[n]
            if full and jn == next_rec:
                cc = chi2[cur]
                for i in range(n_ag):
                    for m in range(r):
                        q = p + m
                        rec_x[jr, run, i, m] = xb[q - r if q >= r else q, i]
                    rec_h[jr, run, i] = h[i]
                    rec_chi[jr, run, i] = cc[i]
                rec_beta[jr, run] = beta_tab[n]
                jr += 1
                next_rec = rec[jr] if jr < n_rec else -1
        cc = chi2[cur]
        for i in range(n_ag):
            for m in range(r):
                q = p + m
                final_x[run, i, m] = xb[q - r if q >= r else q, i]
            final_h[run, i] = h[i]
            final_chi[run, i] = cc[i]
        for jj in range(jr, n_rec):
            for i in range(n_ag):
                for m in range(r):
                    rec_x[jj, run, i, m] = final_x[run, i, m]
                rec_h[jj, run, i] = h[i]
                rec_chi[jj, run, i] = cc[i]
            rec_beta[jj, run] = final_beta[run]
        run_max[run] = rmax
        sat_count[run] = sats
        first_sat[run] = fsat
        diverged_at[run] = div
        halted_at[run] = -1 if (div >= 0 and halted >= div) else halted


def _fused_final(kg: np.ndarray, L: Any, data: np.ndarray, lg: float, beta0: float, K: int,
                 success: np.ndarray, X0: np.ndarray, ideal: bool, nmax: np.ndarray,
                 threshold: float, rec: np.ndarray | None, *, stencil: bool) -> dict[str, Any]:
    """:func:`zih_kernel_final` on the fused kernel (``data``: the values of ``cT L``)."""
    runs, n_att = success.shape
    _, N, r = X0.shape
    steps = n_att - 1
    beta_tab = np.ascontiguousarray(scaling(beta0, lg, np.arange(steps + 2, dtype=np.int64)))
    # int32 CSR indices whenever they fit (a Graph's may be int64): 4 bytes a read, not 8,
    # and one compiled specialisation
    idx = np.int32 if int(L.indptr[-1]) < 2**31 - 1 else np.int64
    indptr = np.ascontiguousarray(L.indptr, dtype=idx)
    indices = np.ascontiguousarray(L.indices, dtype=idx)
    data = np.ascontiguousarray(data, dtype=np.float64)
    kind, cols, vals = stencil_of(indptr, indices, data, N) if stencil else (_CSR, 0, np.zeros(6))
    full = rec is not None
    n_rec = rec.shape[0] if full else 0
    rr, ra = (runs, n_att) if full else (0, 0)
    out = {
        "final_x": np.empty((runs, N, r)),
        "final_h": np.empty((runs, N)),
        "final_chi": np.empty((runs, N)),
        "final_beta": np.empty(runs),
        "h0": np.empty((runs, N)),
        "run_max": np.empty(runs),
        "sat_count": np.empty(runs, dtype=np.int64),
        "first_sat": np.empty(runs, dtype=np.int64),
        "diverged_at": np.empty(runs, dtype=np.int64),
        "halted_at": np.empty(runs, dtype=np.int64),
    }
    recs = {
        "x": np.empty((n_rec, rr, N, r)),
        "h": np.empty((n_rec, rr, N)),
        "chi": np.empty((n_rec, rr, N)),
        "beta": np.empty((n_rec, rr)),
        "argument": np.full((n_rec, rr, N), np.nan),
        "codes": np.zeros((n_rec, rr, N), dtype=np.int32 if K < 2**31 else np.int64),
        "max_argument_per_attempt": np.full((ra, rr), np.nan),
        "saturations_per_attempt": np.zeros((ra, rr), dtype=np.int64),
    }
    _zih_fused(
        np.ascontiguousarray(success, dtype=np.bool_), np.ascontiguousarray(X0, dtype=np.float64),
        np.ascontiguousarray(kg, dtype=np.float64), int(kind), int(cols), vals, indptr,
        indices, data, beta_tab, np.ascontiguousarray(nmax, dtype=np.int64), float(K), K + 0.5,
        _HALF_DOWN, bool(ideal), float(threshold), out["final_x"], out["final_h"],
        out["final_chi"], out["final_beta"], out["h0"], out["run_max"], out["sat_count"],
        out["first_sat"], out["diverged_at"], out["halted_at"],
        np.zeros(0, dtype=np.int64) if rec is None else np.ascontiguousarray(rec, dtype=np.int64),
        *recs.values(),
    )  # fmt: skip
    if full:
        out.update(recs)
    return out


@numba.njit(cache=True, nogil=True)
def _fi_final(
    success: np.ndarray,
    xrel0: np.ndarray,
    xbar0: np.ndarray,
    A: np.ndarray,
    B: np.ndarray,
    kc: np.ndarray,
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    beta_tab: np.ndarray,
    kf: float,
    edge: float,
    half_down: float,
    threshold: float,
    underflow: float,
    final_rel: np.ndarray,
    final_xhat: np.ndarray,
    final_xbar: np.ndarray,
    final_beta: np.ndarray,
    run_max: np.ndarray,
    sat_count: np.ndarray,
    first_sat: np.ndarray,
    diverged_at: np.ndarray,
    halted_at: np.ndarray,
    rec: np.ndarray,
    rec_x: np.ndarray,
    rec_xhat: np.ndarray,
    rec_xbar: np.ndarray,
    rec_beta: np.ndarray,
    rec_arg: np.ndarray,
    rec_codes: np.ndarray,
    maxarg: np.ndarray,
    sats_att: np.ndarray,
) -> None:  # pragma: no cover - compiled; covered through simulate_feng_ishii
    runs, n_att = success.shape
    n_rec = rec.shape[0]
    full = n_rec > 0
    steps = n_att - 1
    n_ag = xrel0.shape[1]
    r = xrel0.shape[2]
    x = np.empty((n_ag, r))
    xn = np.empty((n_ag, r))
    xhat = np.empty((n_ag, r))
    pred = np.empty((n_ag, r))
    xbar = np.empty(r)
    xbn = np.empty(r)
    w = np.empty(n_ag)
    shift = np.empty(r)
    for run in range(runs):
        for c in range(r):
            xbar[c] = xbar0[run, c]
        for i in range(n_ag):
            for c in range(r):
                x[i, c] = xrel0[run, i, c]
                xhat[i, c] = -xbar[c]
        rmax = -np.inf
        sats = 0
        fsat = -1
        div = -1
        halt = -1
        beta = beta_tab[run, 0]
        jr = 0
        if full:  # attempt 0 is always recorded: the initial state
            for i in range(n_ag):
                for c in range(r):
                    rec_x[0, run, i, c] = x[i, c]
                    rec_xhat[0, run, i, c] = xhat[i, c]
            for c in range(r):
                rec_xbar[0, run, c] = xbar[c]
            rec_beta[0, run] = beta
            jr = 1
        for k in range(steps):
            recording = full and jr < n_rec and rec[jr] == k + 1
            # u = -L (xhat K_c): w = xhat K_c term by term, then the CSR row sums.
            for i in range(n_ag):
                v = xhat[i, 0] * kc[0]
                for m in range(1, r):
                    v += xhat[i, m] * kc[m]
                w[i] = v
            for i in range(n_ag):
                acc = 0.0
                for jj in range(indptr[i], indptr[i + 1]):
                    acc += data[jj] * w[indices[jj]]
                for c in range(r):
                    v = x[i, 0] * A[c, 0]
                    for m in range(1, r):
                        v += x[i, m] * A[c, m]
                    xn[i, c] = v - acc * B[c]
            for i in range(n_ag):
                for c in range(r):
                    x[i, c] = xn[i, c]
            for c in range(r):
                v = xbar[0] * A[c, 0]
                for m in range(1, r):
                    v += xbar[m] * A[c, m]
                xbn[c] = v
            for c in range(r):
                xbar[c] = xbn[c]
            s = success[run, k + 1]
            bq = beta if s else 0.0
            mx = 0.0
            cnt = 0
            for i in range(n_ag):
                for c in range(r):  # A xhat_i(k), before xhat_i is overwritten below
                    v = xhat[i, 0] * A[c, 0]
                    for m in range(1, r):
                        v += xhat[i, m] * A[c, m]
                    pred[i, c] = v
                for c in range(r):
                    v = pred[i, c]
                    nu = (x[i, c] - v) / beta
                    a = abs(nu)
                    if (i == 0 and c == 0) or (mx == mx and (a != a or a > mx)):
                        mx = a
                    if a > edge:
                        cnt += 1
                    q = np.floor(a + half_down)
                    if q > kf:
                        q = kf
                    q = np.copysign(q, nu)
                    if recording and s:
                        rec_arg[jr, run, i, c] = nu
                        rec_codes[jr, run, i, c] = q
                    xhat[i, c] = v + q * bq
            if full and s:
                maxarg[k + 1, run] = mx
                sats_att[k + 1, run] = cnt
            if s:
                if rmax == rmax and (mx != mx or mx > rmax):
                    rmax = mx
                if cnt > 0:
                    sats += cnt
                    if fsat < 0:
                        fsat = k + 1
            # Re-centre: the mean over agents, summed in agent order from 0.0.
            for c in range(r):
                acc = 0.0
                for i in range(n_ag):
                    acc += 1.0 * x[i, c]
                shift[c] = acc / n_ag
            for i in range(n_ag):
                for c in range(r):
                    x[i, c] -= shift[c]
            for i in range(n_ag):
                for c in range(r):
                    xhat[i, c] -= shift[c]
            for c in range(r):
                xbar[c] += shift[c]
            beta = beta_tab[run, k + 1]
            xbm = 0.0
            for c in range(r):
                if c == 0 or abs(xbar[c]) > xbm:
                    xbm = abs(xbar[c])
            xm = 0.0
            xhm = 0.0
            for i in range(n_ag):
                for c in range(r):
                    if (i == 0 and c == 0) or abs(x[i, c]) > xm:
                        xm = abs(x[i, c])
                    if (i == 0 and c == 0) or abs(xhat[i, c]) > xhm:
                        xhm = abs(xhat[i, c])
            over = xm + xbm > threshold or xhm + xbm > threshold or beta > threshold
            if over:
                div = k + 1
                break
            if beta < underflow:
                halt = k + 1
                break
            if recording:
                for i in range(n_ag):
                    for c in range(r):
                        rec_x[jr, run, i, c] = x[i, c]
                        rec_xhat[jr, run, i, c] = xhat[i, c]
                for c in range(r):
                    rec_xbar[jr, run, c] = xbar[c]
                rec_beta[jr, run] = beta
                jr += 1
        for i in range(n_ag):
            for c in range(r):
                final_rel[run, i, c] = x[i, c]
                final_xhat[run, i, c] = xhat[i, c]
        for c in range(r):
            final_xbar[run, c] = xbar[c]
        final_beta[run] = beta
        # A stopped run's later records hold its last values, as in _feng_ishii_loop.
        for jj in range(jr, n_rec):
            for i in range(n_ag):
                for c in range(r):
                    rec_x[jj, run, i, c] = x[i, c]
                    rec_xhat[jj, run, i, c] = xhat[i, c]
            for c in range(r):
                rec_xbar[jj, run, c] = xbar[c]
            rec_beta[jj, run] = beta
        run_max[run] = rmax
        sat_count[run] = sats
        first_sat[run] = fsat
        diverged_at[run] = div
        halted_at[run] = halt


def feng_ishii_kernel_final(
    A: np.ndarray,
    B: np.ndarray,
    kc: np.ndarray,
    lop: Any,
    lg1: float,
    lg2: float,
    beta0: float,
    K: int,
    success: np.ndarray,
    X0: np.ndarray,
    threshold: float,
    underflow: float,
    rec: np.ndarray | None = None,
) -> dict[str, Any]:
    """The output of ``_feng_ishii_loop``, bit for bit.

    ``success`` is ``(runs, steps+1)``; ``rec`` the recorded attempts (None: final values
    only). The scaling ``beta(k) = exp(log beta(k))`` is
    tabulated by numpy a block of runs at a time (``log beta`` summed in attempt order
    as the loop does, then numpy's ``exp``), so the kernel never calls libm's ``exp``.
    """
    L = lop if sp.issparse(lop) else sp.csr_array(lop)
    runs, n_att = success.shape
    _, N, r = X0.shape
    xbar0 = X0.mean(axis=1)  # as the loop computes it, on the whole batch
    xrel0 = X0.copy()
    xrel0 -= xbar0[:, None, :]
    final_rel = np.empty((runs, N, r))
    final_xhat = np.empty((runs, N, r))
    final_xbar = np.empty((runs, r))
    final_beta = np.empty(runs)
    run_max = np.empty(runs)
    sat_count = np.empty(runs, dtype=np.int64)
    first_sat = np.empty(runs, dtype=np.int64)
    diverged_at = np.empty(runs, dtype=np.int64)
    halted_at = np.empty(runs, dtype=np.int64)
    S = np.ascontiguousarray(success, dtype=np.bool_)
    full = rec is not None
    n_rec = rec.shape[0] if full else 0
    rr, ra = (runs, n_att) if full else (0, 0)
    XR = np.empty((n_rec, rr, N, r))
    XHR = np.empty((n_rec, rr, N, r))
    XBAR = np.empty((n_rec, rr, r))
    BETA = np.empty((n_rec, rr))
    ARG = np.full((n_rec, rr, N, r), np.nan)
    CODES = np.zeros((n_rec, rr, N, r), dtype=np.int32 if K < 2**31 else np.int64)
    MAXARG = np.full((ra, rr), np.nan)
    SATS = np.zeros((ra, rr), dtype=np.int64)
    rec_i = np.zeros(0, dtype=np.int64) if rec is None else np.ascontiguousarray(rec, np.int64)
    args = (
        np.ascontiguousarray(A, dtype=np.float64),
        np.ascontiguousarray(B, dtype=np.float64),
        np.ascontiguousarray(kc, dtype=np.float64),
        np.ascontiguousarray(L.indptr, dtype=np.int64),
        np.ascontiguousarray(L.indices, dtype=np.int64),
        np.ascontiguousarray(L.data, dtype=np.float64),
    )
    log_b0 = np.log(beta0)
    block = max(1, (1 << 22) // n_att)  # bounds the (block x attempts) beta table
    for r0 in range(0, runs, block):
        r1 = min(runs, r0 + block)
        logb = np.empty((r1 - r0, n_att))
        logb[:, 0] = log_b0
        logb[:, 1:] = np.where(S[r0:r1, 1:], lg1, lg2)
        np.cumsum(logb, axis=1, out=logb)
        with np.errstate(over="ignore"):  # past a run's divergence: never read
            beta_tab = np.exp(logb)
        beta_tab[:, 0] = beta0
        _fi_final(
            S[r0:r1], xrel0[r0:r1], xbar0[r0:r1], *args, beta_tab, float(K), K + 0.5,
            _HALF_DOWN, float(threshold), float(underflow), final_rel[r0:r1],
            final_xhat[r0:r1], final_xbar[r0:r1], final_beta[r0:r1], run_max[r0:r1],
            sat_count[r0:r1], first_sat[r0:r1], diverged_at[r0:r1], halted_at[r0:r1],
            rec_i, XR[:, r0:r1], XHR[:, r0:r1], XBAR[:, r0:r1], BETA[:, r0:r1],
            ARG[:, r0:r1], CODES[:, r0:r1], MAXARG[:, r0:r1], SATS[:, r0:r1],
        )  # fmt: skip
    out = {
        "final_rel": final_rel,
        "final_xbar": final_xbar,
        "final_x": final_rel + final_xbar[:, None, :],
        "final_xhat": final_xhat + final_xbar[:, None, :],
        "final_beta": final_beta,
        "run_max": run_max,
        "sat_count": sat_count,
        "first_sat": first_sat,
        "diverged_at": diverged_at,
        "halted_at": halted_at,
    }
    if full:
        # x_rel is re-centred, so it *is* the disagreement delta_i = x_i - mean_j x_j.
        X = XR + XBAR[:, :, None, :]
        XHR += XBAR[:, :, None, :]
        out.update(x=X, xhat=XHR, disagreement=XR, beta=BETA, argument=ARG, codes=CODES,
                   max_argument_per_attempt=MAXARG, saturations_per_attempt=SATS)  # fmt: skip
    return out

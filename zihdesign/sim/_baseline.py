"""The zooming-in/zooming-out baseline of Feng and Ishii, as restated in the Discussion.

Encoder (124) with the NOTES.md reading of the innovation, scaling function (100) with
(125), protocol (130)::

    xhat_i(0)    = 0
    Delta_i(k+1) = Q((x_i(k+1) - A xhat_i(k)) / beta(k))                 (r channels)
    xhat_i(k+1)  = A xhat_i(k) + beta(k) Delta_i(k+1)   if k+1 in H_v
    xhat_i(k+1)  = A xhat_i(k)                          if k+1 not in H_v
    beta(k+1)    = gamma1 beta(k) on success, gamma2 beta(k) on failure
    u_i(k)       = K_c sum_j a_ij (xhat_j(k) - xhat_i(k)) = -K_c (L xhat)_i

Decoders run the same recursion on the received codes, so ``xhat_j`` is known to every
neighbour and (130) uses it for all ``j in N_i`` (no ``N_i^DoS`` here: during DoS the
estimates are propagated open loop, which is why ``beta`` must zoom out).

Layout: states are ``(N, runs, r)`` so that ``x @ A.T`` is one batched product and
``L @ (xhat K_c)`` one sparse-times-block product over all runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign.dos import longest_failure_run
from zihdesign.errors import SimulationError
from zihdesign.protocol import bits_per_sample, quantize_into
from zihdesign.protocol._quantizer import _check_levels
from zihdesign.sim._linear import _DENSE_MAX_N
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE, DIVERGENCE_THRESHOLD, SimOptions
from zihdesign.sim._result import LinearSimulation, consensus_error
from zihdesign.sim._validate import (
    _broadcast_runs,
    _check_record_size,
    _f,
    _laplacian,
    _real_array,
    _record_steps,
    _scalar,
    _states,
    _success,
    _vector,
)

__all__ = ["simulate_feng_ishii"]

#: Below this the scaling function is about to underflow: the run is stopped (halted).
_BETA_UNDERFLOW = 1e-290


def simulate_feng_ishii(
    A: Any,
    B: Any,
    laplacian: Any,
    *,
    Kc: Any,
    gamma1: float,
    gamma2: float,
    beta0: float,
    K: int,
    success: Any,
    x0: Any,
    record: str | int = "full",
    consensus_tolerance: float | None = None,
    divergence_threshold: float = DIVERGENCE_THRESHOLD,
    backend: str = "numpy",
) -> LinearSimulation:
    """Simulate the zooming-in/zooming-out protocol (124), (125), (130).

    Parameters
    ----------
    A : array_like, shape (r, r)
        Agent state matrix of (99) (any coordinates).
    B : array_like, shape (r,) or (r, 1)
        Input matrix.
    laplacian : array_like, scipy.sparse matrix or Graph-like
        Laplacian of the undirected communication graph.
    Kc : array_like, shape (r,) or (1, r)
        Feedback gain of (130). The paper's AUV values are
        ``[0.0720, -0.4426, 0.4029]``.
    gamma1 : float
        Zoom-in rate on successful attempts, ``0 < gamma1 < 1`` (125) (AUV: 0.9).
    gamma2 : float
        Zoom-out rate on failed attempts, ``gamma2 > 1`` (125) (AUV: 4.8).
    beta0 : float
        ``beta(0) > 0`` (AUV: 100).
    K : int
        Quantization parameter of each of the r channels (AUV: 1600).
    success : array_like of bool, shape (steps+1,) or (runs, steps+1)
        DoS pattern, ``success[..., 0]`` True.
    x0 : array_like, shape (N, r) or (runs, N, r)
        Initial states.
    record : {"full", "summary"} or int
        As in :func:`simulate_zih_canonical`.
    consensus_tolerance : float, optional
        Absolute tolerance; default ``1e-6 * max(1, max |x0|)``.
    divergence_threshold : float
        A run is stopped and marked diverged at the first attempt where ``|x|``,
        ``|xhat|`` or ``beta`` exceeds this (default 1e150): no inf/NaN is produced.
    backend : {"numpy", "numba", "auto"}
        The numpy reference (default), the compiled kernel, or the kernel when
        ``record="summary"`` and numba imports (``"auto"``); bit-identical results
        (:class:`~zihdesign.sim.SimOptions`).

    Returns
    -------
    LinearSimulation
        ``scheme == "feng-ishii"``; ``predicted_consensus_state`` is None (with A
        unstable the common trajectory grows without bound);
        ``bits_per_link_per_attempt = r * bits_per_sample(K)`` (r channels of
        ``ceil(log2(2K + 1))`` bits each).
    """
    Am = _real_array(A, "A")
    if Am.ndim != 2 or Am.shape[0] != Am.shape[1] or Am.shape[0] < 1:
        raise SimulationError(f"must be a square matrix, got shape {Am.shape}", field=_f("A"))
    r = Am.shape[0]
    Bv = _vector(B, "B", r)
    kc = _vector(Kc, "Kc", r)
    lap = _laplacian(laplacian)
    # (125): 0 < gamma1 < 1 < gamma2, as the spec schema's [baseline] table demands
    g1 = _scalar(gamma1, "gamma1", low=0.0, high=1.0)
    g2 = _scalar(gamma2, "gamma2", low=0.0)
    if not g2 > 1.0:
        raise SimulationError(
            f"the zoom-out rate must be > 1 ((125): gamma2 > 1), got {g2!r}", field=_f("gamma2")
        )
    b0 = _scalar(beta0, "beta0")
    k_lev = _check_levels(K)
    options = SimOptions(
        record=record,
        consensus_tolerance=consensus_tolerance,
        divergence_threshold=divergence_threshold,
        backend=backend,
    )
    thr = options.divergence_threshold
    S, batched_s = _success(success)
    steps = S.shape[1] - 1
    X0, batched_x = _states(x0, "x0", lap.n, r)
    S, X0 = _broadcast_runs(S, X0, "x0")
    runs, N = S.shape[0], lap.n
    rec = _record_steps(options.record, steps)
    if rec is not None:
        _check_record_size(rec.shape[0], runs, N, r * (8 * 3 + 4))
    if options.consensus_tolerance is None:
        tol = CONSENSUS_TOLERANCE_SCALE * max(1.0, float(np.max(np.abs(X0))))
    else:
        tol = options.consensus_tolerance

    kernel = options.use_kernel()
    if kernel:
        from zihdesign.sim._kernel import feng_ishii_kernel_final  # deferred: loads numba

        out = feng_ishii_kernel_final(
            Am, Bv, kc, lap.operator(_DENSE_MAX_N), np.log(g1), np.log(g2), b0, k_lev, S, X0, thr,
            _BETA_UNDERFLOW, rec,
        )  # fmt: skip
    else:
        out = _feng_ishii_loop(
            Am, Bv, kc, lap.operator(_DENSE_MAX_N), np.log(g1), np.log(g2), b0, k_lev,
            np.ascontiguousarray(S.T), X0, rec, thr,
        )  # fmt: skip
    final = out["final_x"]
    run_max = out["run_max"]
    # The disagreement is computed from the common-mode-free states: exact even when
    # the states themselves have grown far beyond float64 resolution of the error.
    error = consensus_error(out["final_rel"])
    params = {
        "A": Am.tolist(),
        "B": Bv.tolist(),
        "Kc": kc.tolist(),
        "gamma1": g1,
        "gamma2": g2,
        "beta0": b0,
        "K": k_lev,
        "n_agents": N,
        "divergence_threshold": thr,
    }
    return LinearSimulation(
        scheme="feng-ishii",
        coordinates="user",
        params=params,
        batched=bool(batched_s or batched_x),
        success=S,
        final_state=final,
        final_mean_state=out["final_xbar"] + out["final_rel"].mean(axis=1),
        final_consensus_error=error,
        predicted_consensus_state=None,
        prediction_error=None,
        final_h=None,
        final_chi=None,
        final_xhat=out["final_xhat"],
        final_beta=out["final_beta"],
        max_quantizer_argument=np.where(np.isfinite(run_max), run_max, np.nan),
        quantizer_saturations=out["sat_count"],
        first_saturation=out["first_sat"],
        successful_transmissions=np.count_nonzero(S[:, 1:], axis=1).astype(np.int64),
        max_consecutive_losses=longest_failure_run(S, compiled=kernel),
        diverged_at=out["diverged_at"],
        halted_at=out["halted_at"],
        consensus_tolerance=tol,
        bits_per_link_per_attempt=r * bits_per_sample(k_lev),
        directed_links=lap.directed_links,
        record_steps=rec,
        x=out.get("x"),
        xhat=out.get("xhat"),
        disagreement=out.get("disagreement"),
        beta_record=out.get("beta"),
        argument=out.get("argument"),
        codes=out.get("codes"),
        max_argument_per_attempt=out.get("max_argument_per_attempt"),
        saturations_per_attempt=out.get("saturations_per_attempt"),
    )


def _rows_times(v: np.ndarray, A: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[..., c] = sum_m v[..., m] A[c, m]`` (``v @ A.T``), summed in the order m = 0..r-1."""
    r = A.shape[1]
    for c in range(A.shape[0]):
        o = out[..., c]
        np.multiply(v[..., 0], A[c, 0], out=o)
        for m in range(1, r):
            o += v[..., m] * A[c, m]
    return out


def _feng_ishii_loop(
    A: np.ndarray,
    B: np.ndarray,
    kc: np.ndarray,
    lop: Any,
    lg1: float,
    lg2: float,
    beta0: float,
    K: int,
    St: np.ndarray,
    X0: np.ndarray,
    rec: np.ndarray | None,
    threshold: float,
) -> dict[str, Any]:
    """Step (99), (124), (125), (130) for all runs, split into common mode + rest.

    The protocol is invariant under a common shift ``x_i -> x_i - c``,
    ``xhat_i -> xhat_i - c`` with ``c(k+1) = A c(k)``: the innovation
    ``x_i(k+1) - A xhat_i(k)`` and the differences in (130) do not change. With A
    unstable the agents' mean grows like ``A^k`` (to ~1e17 after 400 AUV steps), and
    carrying it inside ``x_i`` would make ``x_i(k+1) - A xhat_i(k)`` a difference of
    huge numbers: float64 resolution runs out and spurious saturations appear. So the
    loop carries ``xbar = mean_i x_i`` separately (``xbar(k+1) = A xbar(k)``, since
    ``sum_i u_i = 0``) and re-centres the rest every step; the codes are those of an
    exact implementation, and ``x = x_rel + xbar`` is rebuilt only for output.
    """
    n_att, runs = St.shape
    steps = n_att - 1
    _, N, r = X0.shape
    xbar = X0.mean(axis=1)  # (runs, r)
    x = np.array(X0.transpose(1, 0, 2), dtype=np.float64, order="C")  # (N, runs, r), a copy
    x -= xbar
    xhat = np.empty_like(x)
    xhat[...] = -xbar  # xhat_i(0) = 0 in absolute terms
    xn = np.empty_like(x)
    pred = np.empty_like(x)
    nu = np.empty_like(x)
    cod = np.empty_like(x)
    logb = np.full(runs, np.log(beta0))
    beta = np.full(runs, beta0)
    alive = np.ones(runs, dtype=bool)
    diverged_at = np.full(runs, -1, dtype=np.int64)
    halted_at = np.full(runs, -1, dtype=np.int64)
    run_max = np.full(runs, -np.inf)
    sat_count = np.zeros(runs, dtype=np.int64)
    first_sat = np.full(runs, -1, dtype=np.int64)
    snap = {
        "x": np.zeros((runs, N, r)),
        "xhat": np.zeros((runs, N, r)),
        "xbar": np.zeros((runs, r)),
    }

    full = rec is not None
    if full:
        n_rec = rec.shape[0]
        XR = np.empty((n_rec, runs, N, r))  # x_rel; x = x_rel + xbar
        XHR = np.empty((n_rec, runs, N, r))
        XBAR = np.empty((n_rec, runs, r))
        BETA = np.empty((n_rec, runs))
        ARG = np.full((n_rec, runs, N, r), np.nan)
        CODES = np.zeros((n_rec, runs, N, r), dtype=np.int32 if K < 2**31 else np.int64)
        MAXARG = np.full((n_att, runs), np.nan)
        SATS = np.zeros((n_att, runs), dtype=np.int64)
        XR[0] = x.transpose(1, 0, 2)
        XHR[0] = xhat.transpose(1, 0, 2)
        XBAR[0] = xbar
        BETA[0] = beta
        j_next = 1
        next_rec = int(rec[1]) if n_rec > 1 else -1

    # CSR for every graph size and the small products term by term (_rows_times): sums
    # in a fixed order, as the compiled kernel (sim._kernel) repeats them bit for bit.
    # BLAS would block and fuse them differently by library, CPU and batch size.
    lop = lop if sp.issparse(lop) else sp.csr_array(lop)
    xbar_n = np.empty_like(xbar)
    ones_row = sp.csr_array(np.ones((1, N)))
    for k in range(steps):
        # (130) and (99): u(k) = -L (xhat(k) K_c), x(k+1) = A x(k) + B u(k).
        w = xhat[..., 0] * kc[0]
        for m in range(1, r):
            w += xhat[..., m] * kc[m]
        u = lop @ w
        _rows_times(x, A, xn)
        xn -= u[:, :, None] * B
        x, xn = xn, x
        _rows_times(xbar, A, xbar_n)
        xbar, xbar_n = xbar_n, xbar
        # (124): A xhat(k) is the open-loop prediction, corrected only on success.
        _rows_times(xhat, A, pred)
        np.subtract(x, pred, out=nu)
        nu /= beta[None, :, None]
        s = St[k + 1] & alive
        m, sat = quantize_into(nu, K, cod, axis=(0, 2))
        recording = full and (k + 1) == next_rec
        if s.any():
            run_max[s] = np.maximum(run_max[s], m[s])
            if sat is not None:
                sat_s = np.where(s, sat, 0)
                sat_count += sat_s
                first_sat[(sat_s > 0) & (first_sat < 0)] = k + 1
                if full:
                    SATS[k + 1] = sat_s
            if full:
                MAXARG[k + 1, s] = m[s]
                if recording:
                    ARG[j_next, s] = nu[:, s].transpose(1, 0, 2)
                    CODES[j_next, s] = cod[:, s].transpose(1, 0, 2)
        # beta(k) * Delta on success, exactly 0 on failure: xhat(k+1) = A xhat(k) then.
        cod *= np.where(s, beta, 0.0)[None, :, None]
        np.add(pred, cod, out=xhat)
        # Re-centre: rounding in sum_i u_i would otherwise grow with A^k inside x_rel.
        # The mean over agents as a CSR row of ones: summed in agent order from 0.0 for
        # every shape (numpy's mean may switch to pairwise sums when runs = r = 1).
        shift = (ones_row @ x.reshape(N, runs * r)).reshape(runs, r) / N
        x -= shift
        xhat -= shift
        xbar += shift
        # (100)/(125), as a log so that long zoom-out stretches cannot overflow silently.
        logb += np.where(s, lg1, lg2) * alive
        np.exp(logb, out=beta)

        # Divergence / underflow guard: stop the run, freeze its last finite values.
        live = alive if not alive.all() else slice(None)
        xb_max = float(np.abs(xbar[live]).max()) if np.any(alive) else 0.0
        b_live = beta[live]
        big = (
            xb_max + max(x.max(), -x.min()) > threshold
            or xb_max + max(xhat.max(), -xhat.min()) > threshold
            or b_live.max() > threshold
            or b_live.min() < _BETA_UNDERFLOW
        )
        if big:
            xbm = np.abs(xbar).max(axis=1)
            over = (np.abs(x).max(axis=(0, 2)) + xbm > threshold) | (
                np.abs(xhat).max(axis=(0, 2)) + xbm > threshold
            )
            over |= beta > threshold
            under = (beta < _BETA_UNDERFLOW) & ~over
            stop = (over | under) & alive
            idx = np.flatnonzero(stop)
            if idx.size:
                snap["x"][idx] = x[:, idx].transpose(1, 0, 2)
                snap["xhat"][idx] = xhat[:, idx].transpose(1, 0, 2)
                snap["xbar"][idx] = xbar[idx]
                x[:, idx] = 0.0  # zero columns stay zero: nothing can overflow later
                xhat[:, idx] = 0.0
                xbar[idx] = 0.0
                diverged_at[over & alive] = k + 1
                halted_at[under & alive] = k + 1
                alive[idx] = False

        if recording:
            XR[j_next] = x.transpose(1, 0, 2)
            XHR[j_next] = xhat.transpose(1, 0, 2)
            XBAR[j_next] = xbar
            BETA[j_next] = beta
            j_next += 1
            next_rec = int(rec[j_next]) if j_next < n_rec else -1
        if not alive.any():
            break

    final_rel = x.transpose(1, 0, 2).copy()
    final_xhat_rel = xhat.transpose(1, 0, 2).copy()
    final_xbar = xbar.copy()
    stopped = np.flatnonzero(~alive)
    final_rel[stopped] = snap["x"][stopped]
    final_xhat_rel[stopped] = snap["xhat"][stopped]
    final_xbar[stopped] = snap["xbar"][stopped]
    out: dict[str, Any] = {
        "final_rel": final_rel,
        "final_xbar": final_xbar,
        "final_x": final_rel + final_xbar[:, None, :],
        "final_xhat": final_xhat_rel + final_xbar[:, None, :],
        "final_beta": beta.copy(),
        "run_max": run_max,
        "sat_count": sat_count,
        "first_sat": first_sat,
        "diverged_at": diverged_at,
        "halted_at": halted_at,
    }
    if full:
        stop_at = np.maximum(diverged_at, halted_at)
        for d in stopped:
            later = rec >= stop_at[d]
            XR[later, d] = snap["x"][d]
            XHR[later, d] = snap["xhat"][d]
            XBAR[later, d] = snap["xbar"][d]
            BETA[later, d] = beta[d]
        # x_rel is re-centred, so it *is* the disagreement delta_i = x_i - mean_j x_j.
        X = XR + XBAR[:, :, None, :]
        XHR += XBAR[:, :, None, :]
        out.update(
            x=X,
            xhat=XHR,
            disagreement=XR,
            beta=BETA,
            argument=ARG,
            codes=CODES,
            max_argument_per_attempt=MAXARG,
            saturations_per_attempt=SATS,
        )
    return out

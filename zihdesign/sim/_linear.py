"""Zooming-in-and-holding quantized consensus of known linear agents (Section IV).

The agents (99) are in controllable canonical form ``x_i(k+1) = A_c x_i(k) + B_c u_i(k)``
with ``A_c`` the companion matrix of last row ``[-a_1, ..., -a_r]`` and ``B_c = e_r``.
With ``h_i = k_1 x_i1 + ... + k_{r-1} x_{i,r-1} + x_ir`` (16), the encoder (linear
encoder), the decoder (linear_decoder), the scaling function (100) with (82) and the
protocol (101) -- read with ``sum_m a_m x_im`` (NOTES.md) -- give, because every
decoder of agent j reproduces agent j's encoder state (``hhat_ji = chi_j``),

    h(k+1)       = h(k) - cT L chi(k)      if k in H_v        (106)-(107)
    h(k+1)       = h(k)                    if k not in H_v    (110)
    x~_i(k+1)    = A~ x~_i(k) + B~ h_i(k)                      (128)

with ``x~_i = (x_i1, ..., x_{i,r-1})``. The simulator steps exactly these equations:
it carries ``h`` as a state and rebuilds ``x_ir = h_i - sum_l k_l x_il``. That is the
closed loop of (99) + (101) in exact arithmetic, and it is what makes the holding
during DoS exact in floating point too (applying ``u`` literally would leave a
rounding residue of order ``eps |a| |x|`` at every held step). The test suite checks it
against a literal per-agent, per-link implementation of (99), (101), the encoder and
the decoders.

Layout: every per-agent quantity is an ``(N, runs)`` C-contiguous float64 array, so
``L @ chi`` is one sparse-times-dense-block product over all Monte-Carlo runs and
per-run scalars (``beta``) broadcast along the last axis. The canonical state is kept
as a ring buffer of ``r`` such arrays: in companion form ``x_il(k+1) = x_{i,l+1}(k)``,
so advancing time only writes the new last component and rotates an index.
"""

from __future__ import annotations

import numbers
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from zihdesign._core.warnings import ZihWarning
from zihdesign.dos import longest_failure_run
from zihdesign.errors import SimulationError
from zihdesign.protocol._quantizer import _check_levels, bits_per_sample, quantize_into
from zihdesign.sim._result import LinearSimulation, consensus_error

__all__ = ["consensus_limit", "simulate_zih_canonical", "simulate_zih_linear"]

#: A run whose state exceeds this magnitude is stopped and marked diverged.
DIVERGENCE_THRESHOLD = 1e150
#: The encoder stops once its whole range ``beta (K + 1/2)`` is below this many float64
#: ulps of ``max_i |h_i(0)|``: from then on its codes would encode rounding noise.
RESOLUTION_ULPS = 8.0
#: ...and in any case before ``beta`` could underflow (``(h - chi) / 0`` is inf/NaN).
BETA_FLOOR = 1e-290
#: Dense Laplacian products beat scipy.sparse's per-call overhead up to about this size.
_DENSE_MAX_N = 256
#: Refuse to allocate recorded trajectories larger than this; use "summary" or decimate.
MAX_RECORD_BYTES = 4 * 2**30

_ALL = slice(None)


# =============================================================================== validation
def _f(name: str) -> str:
    return f"simulate.{name}"


def _scalar(
    value: Any, name: str, *, low: float = 0.0, high: float = np.inf, closed_high: bool = False
) -> float:
    """A finite real in ``(low, high)`` (or ``(low, high]``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SimulationError(f"expected a real number, got {value!r}", field=_f(name))
    v = float(value)
    ok_high = v <= high if closed_high else v < high
    if not np.isfinite(v) or not v > low or not ok_high:
        bracket = "]" if closed_high else ")"
        raise SimulationError(
            f"must be a finite number in ({low:g}, {high:g}{bracket}, got {value!r}",
            field=_f(name),
        )
    return v


def _real_array(value: Any, name: str) -> np.ndarray:
    if isinstance(value, (str, bytes)):
        raise SimulationError(f"expected an array of real numbers, got {value!r}", field=_f(name))
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        msg = f"expected an array of real numbers ({exc})"
        raise SimulationError(msg, field=_f(name)) from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise SimulationError(
            f"expected an array of real numbers, got dtype {arr.dtype}", field=_f(name)
        )
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise SimulationError("contains nan or inf", field=_f(name))
    return arr


def _vector(value: Any, name: str, length: int | None = None) -> np.ndarray:
    arr = _real_array(value, name)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)  # accept row/column vectors such as K_c = [[...]]
    if arr.ndim != 1 or (length is not None and arr.shape[0] != length):
        want = f"({length},)" if length is not None else "(r,)"
        raise SimulationError(f"must have shape {want}, got {arr.shape}", field=_f(name))
    return arr


def _square(value: Any, name: str, n: int) -> np.ndarray:
    arr = _real_array(value, name)
    if arr.shape != (n, n):
        raise SimulationError(f"must have shape ({n}, {n}), got {arr.shape}", field=_f(name))
    return arr


@dataclass(frozen=True)
class _Laplacian:
    op: Any  # dense ndarray or scipy.sparse.csr_array, float64
    n: int
    directed_links: int


def _laplacian(value: Any) -> _Laplacian:
    """Validate a graph Laplacian L = D - A (dense, scipy.sparse, or an object with
    a ``laplacian`` attribute such as :class:`zihdesign.graph.Graph`)."""
    name = "laplacian"
    if not isinstance(value, np.ndarray) and not sp.issparse(value) and hasattr(value, "laplacian"):
        value = value.laplacian
    if sp.issparse(value):
        if value.dtype.kind not in "biuf":
            raise SimulationError(f"expected real entries, got dtype {value.dtype}", field=_f(name))
        lap = sp.csr_array(value, dtype=np.float64)
        lap.eliminate_zeros()
        lap.sort_indices()
        data = lap.data
    else:
        lap = _real_array(value, name)
        data = lap
    if lap.ndim != 2 or lap.shape[0] != lap.shape[1]:
        raise SimulationError(f"must be a square matrix, got shape {lap.shape}", field=_f(name))
    n = int(lap.shape[0])
    if n < 2:
        raise SimulationError(f"needs at least 2 agents, got {n}", field=_f(name))
    if not np.all(np.isfinite(data)):
        raise SimulationError("contains nan or inf", field=_f(name))
    scale = max(1.0, float(np.max(np.abs(data))) if data.size else 1.0)
    if sp.issparse(lap):
        asym = abs(lap - lap.T)
        asym_max = float(asym.max()) if asym.nnz else 0.0
        offdiag = lap - sp.diags_array(lap.diagonal())
        offdiag.eliminate_zeros()
        off_max = float(offdiag.max()) if offdiag.nnz else 0.0
        links = int(offdiag.nnz)
        rowsum = np.asarray(lap.sum(axis=1)).ravel()
    else:
        asym_max = float(np.max(np.abs(lap - lap.T)))
        offdiag = lap - np.diag(np.diag(lap))
        off_max = float(offdiag.max())
        links = int(np.count_nonzero(offdiag))
        rowsum = lap.sum(axis=1)
    if asym_max > 1e-12 * scale:
        raise SimulationError(
            f"must be symmetric (undirected graph, Assumption A1); max |L - L^T| = {asym_max:.3g}",
            field=_f(name),
        )
    if off_max > 0:
        raise SimulationError(
            "off-diagonal entries must be <= 0 (L = D - A with a_ij >= 0)", field=_f(name)
        )
    if np.max(np.abs(rowsum)) > 1e-9 * scale:
        i = int(np.argmax(np.abs(rowsum)))
        raise SimulationError(
            f"rows must sum to 0 (L = D - A); row {i + 1} sums to {rowsum[i]:.3g}", field=_f(name)
        )
    if n <= _DENSE_MAX_N:
        op = lap.toarray() if sp.issparse(lap) else np.ascontiguousarray(lap)
    else:
        op = lap if sp.issparse(lap) else sp.csr_array(lap)
    return _Laplacian(op=op, n=n, directed_links=links)


def _success(value: Any) -> tuple[np.ndarray, bool]:
    """DoS pattern -> ``(runs, steps+1)`` bool and whether it was given as a batch."""
    name = "success"
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise SimulationError(f"expected a bool array ({exc})", field=_f(name)) from None
    if arr.dtype != np.bool_:
        if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
            raise SimulationError(
                f"expected a bool array (True = attempt succeeded), got dtype {arr.dtype}",
                field=_f(name),
            )
        arr = arr.astype(bool)
    if arr.ndim not in (1, 2):
        raise SimulationError(
            f"must have shape (steps+1,) or (runs, steps+1), got {arr.shape}", field=_f(name)
        )
    batched = arr.ndim == 2
    arr = np.atleast_2d(arr)
    if arr.shape[1] < 2 or arr.shape[0] < 1:
        raise SimulationError(
            f"needs attempts k = 0..steps with steps >= 1, got shape {arr.shape}", field=_f(name)
        )
    if not np.all(arr[:, 0]):
        raise SimulationError(
            "attempt 0 is the initial instant v_0 = 0 (chi(0) = hhat(0) = 0) and must be True",
            field=_f(name),
        )
    return arr, batched


def _states(value: Any, name: str, n: int, r: int) -> tuple[np.ndarray, bool]:
    arr = _real_array(value, name)
    if arr.ndim not in (2, 3) or arr.shape[-2:] != (n, r):
        raise SimulationError(
            f"must have shape (runs, N, r) = (runs, {n}, {r}) or (N, r) = ({n}, {r}), "
            f"got {arr.shape}",
            field=_f(name),
        )
    batched = arr.ndim == 3
    arr = arr.reshape((-1, n, r))
    if arr.shape[0] < 1:
        raise SimulationError("needs at least one run", field=_f(name))
    return arr, batched


def _broadcast_runs(
    success: np.ndarray, x0: np.ndarray, x0_name: str
) -> tuple[np.ndarray, np.ndarray]:
    rs, rx = success.shape[0], x0.shape[0]
    if rs != rx and 1 not in (rs, rx):
        raise SimulationError(
            f"has {rs} runs but {x0_name} has {rx}; give one of them a single run to broadcast",
            field=_f("success"),
        )
    runs = max(rs, rx)
    s = np.ascontiguousarray(np.broadcast_to(success, (runs, success.shape[1])))
    x = np.ascontiguousarray(np.broadcast_to(x0, (runs, *x0.shape[1:])))
    return s, x


def _record_steps(record: Any, steps: int) -> np.ndarray | None:
    if isinstance(record, str):
        if record == "summary":
            return None
        if record == "full":
            every = 1
        else:
            raise SimulationError(
                f"must be 'full', 'summary' or a positive int decimation, got {record!r}",
                field=_f("record"),
            )
    elif isinstance(record, numbers.Integral) and not isinstance(record, bool) and record >= 1:
        every = int(record)
    else:
        raise SimulationError(
            f"must be 'full', 'summary' or a positive int decimation, got {record!r}",
            field=_f("record"),
        )
    # The last attempt is always recorded so that plots end where the run ends.
    return np.unique(np.r_[np.arange(0, steps + 1, every), steps]).astype(np.int64)


def _check_record_size(n_rec: int, runs: int, n: int, per_agent_bytes: int) -> None:
    need = n_rec * runs * n * per_agent_bytes
    if need > MAX_RECORD_BYTES:
        raise SimulationError(
            f"recording {n_rec} instants of {runs} run(s) x {n} agents needs "
            f"{need / 2**30:.1f} GiB; use record='summary' or a decimation (an int)",
            field=_f("record"),
        )


def _log_gamma1(gamma1: Any, one_minus_gamma1: Any) -> tuple[float, float, float | None]:
    """``(gamma1, log gamma1, 1 - gamma1)`` with ``log`` accurate near ``gamma1 = 1``.

    For ``gamma1 = 1 - 1e-20`` the double ``gamma1`` is exactly 1.0; the scaling
    function is then computed as ``beta0 * exp(n * log1p(-(1 - gamma1)))`` from the
    count ``n`` of successful attempts, which keeps the rate to full relative accuracy
    and avoids the ``n eps`` drift of a repeated product.
    """
    g1 = _scalar(gamma1, "gamma1", low=0.0, high=1.0, closed_high=True)
    if one_minus_gamma1 is None:
        return g1, float(np.log(g1)), None
    omg = _scalar(one_minus_gamma1, "one_minus_gamma1", low=0.0, high=1.0)
    if abs((1.0 - omg) - g1) > 4 * np.finfo(float).eps:
        raise SimulationError(
            f"1 - one_minus_gamma1 = {1.0 - omg!r} disagrees with gamma1 = {g1!r}",
            field=_f("one_minus_gamma1"),
        )
    return g1, float(np.log1p(-omg)), omg


def _companion_tilde(kg: np.ndarray) -> np.ndarray:
    """A~ of (132): companion matrix of ``lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1``."""
    m = kg.shape[0]
    at = np.zeros((m, m))
    if m:
        at[:-1, 1:] = np.eye(m - 1)
        at[-1, :] = -kg
    return at


def _limit_direction(kg: np.ndarray) -> np.ndarray | None:
    """The vector ``v`` with ``lim x_i = v h*`` of (127), or None if A~ is not Schur.

    ``v = [(I - A~)^-1 B~ ; 1 + A~_{r-1} (I - A~)^-1 B~]``; (127) writes
    ``Gamma Lambda~^dagger Gamma^-1`` for ``(I - A~)^-1``, which needs A~
    diagonalisable, while the limit itself only needs A~ Schur stable.
    """
    m = kg.shape[0]
    if m == 0:
        return np.ones(1)
    at = _companion_tilde(kg)
    if np.max(np.abs(np.linalg.eigvals(at))) >= 1.0:
        return None
    bt = np.zeros(m)
    bt[-1] = 1.0
    head = np.linalg.solve(np.eye(m) - at, bt)
    return np.r_[head, 1.0 + at[-1] @ head]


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
    """
    kg = _vector(k, "k")
    r = kg.shape[0] + 1
    arr = _real_array(x0, "x0")
    if arr.ndim not in (2, 3) or arr.shape[-1] != r:
        raise SimulationError(f"must have shape (N, {r}) or (runs, N, {r})", field=_f("x0"))
    v = _limit_direction(kg)
    if v is None:
        raise SimulationError("A~ of (132) is not Schur stable: no limit (127)", field=_f("k"))
    hstar = (arr @ np.r_[kg, 1.0]).mean(axis=-1)
    return hstar[..., None] * v


# =============================================================================== time loop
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
) -> dict[str, Any]:
    """Step the encoder, (106)/(110) and (128) for all runs at once.

    ``St`` is the DoS pattern transposed to ``(steps+1, runs)`` (one attempt's flags
    are a contiguous row). Iteration ``j`` runs, for the runs whose attempt j was
    executed, the encoder at attempt j (``chi(j)`` from ``h(j)``, ``chi(j-1)``,
    ``beta(j-1)``) and then the consensus term of ``u(j)`` (``h(j+1)``) -- both use
    the same runs, so their columns are gathered once -- and then the plant step to
    ``x(j+1)`` for every run.
    """
    n_att, runs = St.shape
    steps = n_att - 1
    _, N, r = X0.shape
    f64 = np.float64
    sparse_op = sp.issparse(lop)
    # cT folded into the operator: h -= (cT L) chi is one product and one subtraction.
    M = (lop * cT).tocsr() if sparse_op else np.ascontiguousarray(lop * cT)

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
        beta_b = beta0 * np.exp(n_b * lg)  # beta(j-1), used by attempt j
        beta_a = beta0 * np.exp(n_a * lg)  # beta(j): held exactly when n does not move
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
        late = (halted_at > diverged_at) & (diverged_at >= 0)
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
    return out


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
        up = (est + 1 < _NO_FLOOR - 1) & (beta0 * np.exp((est + 1) * lg) >= floor)
        est[up] += 1
        down = (est >= 0) & (beta0 * np.exp(np.maximum(est, 0) * lg) < floor)
        est[down] -= 1
    return est


def _simulate_zih(
    a: Any,
    k: Any,
    laplacian: Any,
    *,
    T: Any,
    c: Any,
    gamma1: Any,
    beta0: Any,
    K: Any,
    success: Any,
    x0: Any,
    x0_name: str,
    to_user: np.ndarray | None,
    one_minus_gamma1: Any,
    record: Any,
    ideal: bool,
    consensus_tolerance: Any,
    divergence_threshold: Any,
    extra_params: dict[str, Any],
) -> LinearSimulation:
    av = _vector(a, "a")
    r = av.shape[0]
    if r < 1:
        raise SimulationError("must have at least one entry", field=_f("a"))
    kg = _vector(k, "k", r - 1)
    lap = _laplacian(laplacian)
    t_s = _scalar(T, "T")
    c_v = _scalar(c, "c")
    b0 = _scalar(beta0, "beta0")
    k_lev = _check_levels(K)
    g1, lg, omg = _log_gamma1(gamma1, one_minus_gamma1)
    if not isinstance(ideal, (bool, np.bool_)):
        raise SimulationError(f"must be True or False, got {ideal!r}", field=_f("ideal"))
    thr = _scalar(divergence_threshold, "divergence_threshold", low=0.0, high=1e300)
    S, batched_s = _success(success)
    steps = S.shape[1] - 1
    X0u, batched_x = _states(x0, x0_name, lap.n, r)
    S, X0u = _broadcast_runs(S, X0u, x0_name)
    runs = S.shape[0]
    rec = _record_steps(record, steps)
    if rec is not None:
        _check_record_size(rec.shape[0], runs, lap.n, 8 * r + 8 * 3 + 4)
    X0c = X0u if to_user is None else X0u @ to_user[1].T  # to_user = (P_inv, P)

    if consensus_tolerance is None:
        tol = 1e-6 * max(1.0, float(np.max(np.abs(X0u))))
    else:
        tol = _scalar(consensus_tolerance, "consensus_tolerance")

    v = _limit_direction(kg)
    if v is None:
        warnings.warn(
            "A~ of (132) built from k is not Schur stable: x does not converge even when h "
            "does, and there is no predicted consensus state (127)",
            ZihWarning,
            stacklevel=3,
        )
    h0_guess = (X0c @ np.r_[kg, 1.0]).T  # (N, runs), only for the resolution floor
    nmax = _resolution_nmax(h0_guess, b0, lg, k_lev, bool(ideal))
    St = np.ascontiguousarray(S.T)
    out = _zih_loop(
        kg,
        lap.op,
        c_v * t_s,
        lg,
        b0,
        k_lev,
        St,
        X0c,
        rec,
        bool(ideal),
        nmax,
        thr,
        keep_attempt_stats=rec is not None,
    )

    final = out["final_x"]
    pred = None
    if v is not None:
        hstar = out["h0"].mean(axis=1)  # (1/N) sum_m sum_j k_j x_mj(0), as in (127)
        pred = hstar[:, None] * v[None, :]
    x_rec = out.get("x")
    if to_user is not None:
        p_inv = to_user[0]
        final = final @ p_inv.T
        if pred is not None:
            pred = pred @ p_inv.T
        if x_rec is not None:
            for j0 in range(0, x_rec.shape[0], 256):  # in place, chunked: no second copy
                x_rec[j0 : j0 + 256] = x_rec[j0 : j0 + 256] @ p_inv.T
    pred_err = None
    if pred is not None:
        pred_err = np.abs(final - pred[:, None, :]).max(axis=(1, 2))
    run_max = out["run_max"]
    run_max = np.where(np.isfinite(run_max), run_max, np.nan)
    if ideal:
        run_max = np.full(runs, np.nan)

    params = {
        "T": t_s,
        "c": c_v,
        "gamma1": g1,
        "one_minus_gamma1": omg,
        "beta0": b0,
        "K": k_lev,
        "a": av.tolist(),
        "k": kg.tolist(),
        "ideal": bool(ideal),
        "n_agents": lap.n,
        "divergence_threshold": thr,
        "resolution_ulps": RESOLUTION_ULPS,
        **extra_params,
    }
    return LinearSimulation(
        scheme="zih-ideal" if ideal else "zih",
        coordinates="canonical" if to_user is None else "user",
        params=params,
        batched=bool(batched_s or batched_x),
        success=S,
        final_state=final,
        final_mean_state=final.mean(axis=1),
        final_consensus_error=consensus_error(final),
        predicted_consensus_state=pred,
        prediction_error=pred_err,
        final_h=out["final_h"],
        final_chi=out["final_chi"],
        final_xhat=None,
        final_beta=out["final_beta"],
        max_quantizer_argument=run_max,
        quantizer_saturations=out["sat_count"],
        first_saturation=out["first_sat"],
        successful_transmissions=np.count_nonzero(S[:, 1:], axis=1).astype(np.int64),
        max_consecutive_losses=longest_failure_run(S),
        diverged_at=out["diverged_at"],
        halted_at=out["halted_at"],
        consensus_tolerance=tol,
        bits_per_link_per_attempt=None if ideal else bits_per_sample(k_lev),
        directed_links=lap.directed_links,
        record_steps=rec,
        x=x_rec,
        h=out.get("h"),
        chi=out.get("chi"),
        beta=out.get("beta"),
        argument=None if ideal else out.get("argument"),
        codes=None if ideal else out.get("codes"),
        max_argument_per_attempt=None if ideal else out.get("max_argument_per_attempt"),
        saturations_per_attempt=None if ideal else out.get("saturations_per_attempt"),
    )


# =============================================================================== public API
def simulate_zih_canonical(
    a: Any,
    k: Any,
    laplacian: Any,
    *,
    T: float,
    c: float,
    gamma1: float,
    beta0: float,
    K: int,
    success: Any,
    x0: Any,
    one_minus_gamma1: float | None = None,
    record: str | int = "full",
    ideal: bool = False,
    consensus_tolerance: float | None = None,
    divergence_threshold: float = DIVERGENCE_THRESHOLD,
) -> LinearSimulation:
    """Simulate the zooming-in-and-holding protocol (101) in canonical coordinates.

    Parameters
    ----------
    a : array_like, shape (r,)
        ``(a_1, ..., a_r)``: the last row of ``A_c`` is ``[-a_1, ..., -a_r]``.
    k : array_like, shape (r-1,)
        ``(k_1, ..., k_{r-1})`` of (16) (``k_r = 1``).
    laplacian : array_like, scipy.sparse matrix or Graph-like
        ``N x N`` Laplacian ``L = D - A`` of an undirected graph (an object with a
        ``laplacian`` attribute is accepted). Kept dense for ``N <= 256``, CSR above.
    T, c : float
        Sampling interval and coupling gain (``c > 0``).
    gamma1 : float
        Zoom-in rate of (82), ``0 < gamma1 <= 1``.
    beta0 : float
        ``beta(0) > 0``.
    K : int
        Quantization parameter of (20) (``2K + 1`` levels).
    success : array_like of bool, shape (steps+1,) or (runs, steps+1)
        ``success[..., k]`` is True iff attempt ``k`` is in ``H_v``; ``success[..., 0]``
        must be True (``v_0 = 0``).
    x0 : array_like, shape (N, r) or (runs, N, r)
        Canonical initial states. ``x0`` and ``success`` broadcast over runs.
    one_minus_gamma1 : float, optional
        ``1 - gamma1`` given separately, to keep the rate exact when it is tiny
        (e.g. ``1e-20``, where the double ``gamma1`` is 1.0).
    record : {"full", "summary"} or int
        ``"full"`` records every attempt, an int ``d`` every d-th (and the last),
        ``"summary"`` none (memory ``O(runs N r)``: running maxima, counts, finals).
    ideal : bool
        Unquantized reference: ``chi = h`` exactly at successful attempts, held otherwise.
    consensus_tolerance : float, optional
        Absolute tolerance of ``consensus_reached``/``prediction_agrees``; default
        ``1e-6 * max(1, max |x0|)``.
    divergence_threshold : float
        A run whose state magnitude exceeds this is stopped and marked diverged.

    Returns
    -------
    LinearSimulation
        Final states in canonical coordinates, predicted state (127), counts, and the
        recorded trajectories.

    Raises
    ------
    SimulationError
        On malformed input; ``err.field`` names the argument (``simulate.x0`` ...).

    Notes
    -----
    Attempt ``k+1`` quantizes ``(h(k+1) - chi(k)) / beta(k)``; with ``chi(0) = 0`` the
    first argument is ``h(0) / beta0`` (``h(1) = h(0)`` because the consensus term is
    0 at ``k = 0``). See ``docs/simulation.md``.
    """
    return _simulate_zih(
        a,
        k,
        laplacian,
        T=T,
        c=c,
        gamma1=gamma1,
        beta0=beta0,
        K=K,
        success=success,
        x0=x0,
        x0_name="x0",
        to_user=None,
        one_minus_gamma1=one_minus_gamma1,
        record=record,
        ideal=ideal,
        consensus_tolerance=consensus_tolerance,
        divergence_threshold=divergence_threshold,
        extra_params={},
    )


def _canonical_transform(canonical: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    name = "canonical"
    missing = [att for att in ("a", "P", "P_inv") if not hasattr(canonical, att)]
    if missing:
        raise SimulationError(
            f"needs attributes a, P (x_c = P x) and P_inv; missing {', '.join(missing)}",
            field=_f(name),
        )
    av = _vector(canonical.a, f"{name}.a")
    r = av.shape[0]
    P = _square(canonical.P, f"{name}.P", r)
    P_inv = _square(canonical.P_inv, f"{name}.P_inv", r)
    err = float(np.max(np.abs(P @ P_inv - np.eye(r))))
    if err > 1e-8 * max(1.0, float(np.linalg.norm(P, 2) * np.linalg.norm(P_inv, 2))):
        raise SimulationError(
            f"P_inv is not the inverse of P (max |P P_inv - I| = {err:.3g})",
            field=_f(f"{name}.P_inv"),
        )
    return av, P, P_inv


def simulate_zih_linear(
    canonical: Any,
    k: Any,
    laplacian: Any,
    *,
    x0_user: Any,
    T: float,
    c: float,
    gamma1: float,
    beta0: float,
    K: int,
    success: Any,
    one_minus_gamma1: float | None = None,
    record: str | int = "full",
    ideal: bool = False,
    consensus_tolerance: float | None = None,
    divergence_threshold: float = DIVERGENCE_THRESHOLD,
) -> LinearSimulation:
    """Simulate the protocol for agents given in the user's coordinates.

    Parameters
    ----------
    canonical : object
        Anything with attributes ``a`` (r,), ``P`` and ``P_inv`` (r, r) such that the
        canonical state is ``x_c = P x`` (e.g. the canonical form of a plant).
    k : array_like, shape (r-1,)
        Gains of (16) in canonical coordinates.
    laplacian : array_like, scipy.sparse matrix or Graph-like
        As in :func:`simulate_zih_canonical`.
    x0_user : array_like, shape (N, r) or (runs, N, r)
        Initial states in the user's coordinates.
    T, c, gamma1, beta0, K, success
        As in :func:`simulate_zih_canonical`.
    one_minus_gamma1, record, ideal, consensus_tolerance, divergence_threshold
        As in :func:`simulate_zih_canonical`.

    Returns
    -------
    LinearSimulation
        With ``coordinates == "user"``: recorded and final states, their mean and the
        predicted consensus state (127) are all mapped back by ``x = P_inv x_c``.
    """
    av, P, P_inv = _canonical_transform(canonical)
    return _simulate_zih(
        av,
        k,
        laplacian,
        T=T,
        c=c,
        gamma1=gamma1,
        beta0=beta0,
        K=K,
        success=success,
        x0=x0_user,
        x0_name="x0_user",
        to_user=(P_inv, P),
        one_minus_gamma1=one_minus_gamma1,
        record=record,
        ideal=ideal,
        consensus_tolerance=consensus_tolerance,
        divergence_threshold=divergence_threshold,
        extra_params={"P": P.tolist(), "P_inv": P_inv.tolist()},
    )

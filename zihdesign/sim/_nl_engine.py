"""The nonlinear engine: checks, compiled-function set-up and the loop over sampling intervals.

:func:`nonlinear_engine` is a pure function of the model, the validated Laplacian, the
:class:`~zihdesign.ProtocolParameters`, the ESO design (eps, l, M), the success patterns,
the initial states and the frozen :class:`~zihdesign.sim.NonlinearSimOptions`.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg as sla

from zihdesign.errors import SimulationError
from zihdesign.gains import eso_matrix
from zihdesign.graph import LaplacianMatrix
from zihdesign.parameters import ProtocolParameters
from zihdesign.protocol import consensus_term, log_zoom_rate, scaling
from zihdesign.sim._nl_build import _Builder, _etd_constants, _input_gain, _Layout
from zihdesign.sim._nl_compile import _PROCESS_CACHE, _compile_functions
from zihdesign.sim._nl_model import NonlinearModel
from zihdesign.sim._nl_record import _RecOffsets, _RunAccumulator
from zihdesign.sim._nonlinear_result import RECORDABLE
from zihdesign.sim._options import NonlinearSimOptions

__all__ = ["nonlinear_engine"]

_FINE_DIVISOR_ETD = 8  # fine substep <= eps / 8 during the peaking transient
_DIRECT_DIVISOR = 4  # RK4 substep <= eps / 4 for method="direct"
_COARSE_HMAX = 0.01  # coarse ETD substep <= 0.01 (time units) after the transient
_FINE_TOL = 1e-9  # the fine window lasts until the homogeneous ESO error is below this
_MAX_FINE_EPS = 400.0  # ... but never longer than 400 eps
_STIFF_MAX = 1.0  # an interval is redone when h * (stiffness estimate) exceeds this
_STIFF_TARGET = 0.25  # ... with substeps such that h * estimate is about this
_MAX_SUBSTEPS = 2**14  # per sampling interval (stiffness refinement stops here)
_PIECE = 16  # substeps per call of the refinement function
_SPLIT = 4  # a refined piece is split into this many pieces
_SWITCH_RES = 1e-6  # saturation switches are located to within this times eps
_CALL_BUDGET = 100  # x N R (r+1) compiled calls per refined interval, then no more splits


def _choose_substeps(
    substeps: tuple[int, int] | None, method: str, T: float, eps: float, rho_E: float = 1.0
) -> tuple[int, int]:
    """(fine, coarse) substep counts per sampling interval (``substeps`` if given)."""
    if substeps is not None:
        return substeps
    if method == "direct":
        n = max(1, math.ceil(T * rho_E / (eps / _DIRECT_DIVISOR) - 1e-9))
        return n, n
    coarse = max(2, math.ceil(T / _COARSE_HMAX - 1e-9))
    fine = max(coarse, math.ceil(T * rho_E / (eps / _FINE_DIVISOR_ETD) - 1e-9))
    return fine, coarse


def _homogeneous_decay(
    E: np.ndarray, eps: float, T: float, eta0: np.ndarray, sc: np.ndarray, tol: float, cap: int
) -> int:
    """Smallest m <= cap with max |sc * exp(m T E / eps) eta0| <= tol (else cap)."""
    Phi = sla.expm(E * (T / eps))
    q = eta0.copy()
    for m in range(cap + 1):
        if np.max(np.abs(sc[:, None] * q)) <= tol:
            return m
        q = Phi @ q
    return cap


def nonlinear_engine(
    model: NonlinearModel,
    laplacian: LaplacianMatrix,
    params: ProtocolParameters,
    success: np.ndarray,
    x0: np.ndarray,
    z0: np.ndarray,
    *,
    eps: float,
    l: np.ndarray,  # noqa: E741
    M: np.ndarray,
    options: NonlinearSimOptions,
) -> tuple:
    """Simulate R runs of the closed loop on validated inputs.

    Parameters
    ----------
    model : NonlinearModel
    laplacian : LaplacianMatrix
        ``N x N``, N = ``model.n_agents``.
    params : ProtocolParameters
        ``T, c, K, beta0, one_minus_gamma1`` and ``k`` (``C_h``, ``eps0`` are not used).
    success : numpy.ndarray of bool, shape (R, steps+1)
    x0, z0 : numpy.ndarray, shapes (R, N, r) and (R, N, n_z)
    eps : float
        ESO parameter (10); ``sqrt(eps)`` is the floor of the scaling (40).
    l, M : numpy.ndarray, shape (r+1,)
        ESO gains (34) and saturation bounds of rho-bar.
    options : NonlinearSimOptions

    Returns
    -------
    tuple of NonlinearSimulationResult
        One per run.
    """
    t_start = time.perf_counter()
    N, r, n_x, n_z = model.n_agents, model.r, model.n_x, model.n_z
    n = r + 1
    T, c, beta0, K = params.T, params.c, params.beta0, params.K
    gamma1 = params.gamma1
    log_rate = log_zoom_rate(params.one_minus_gamma1)
    kv = np.asarray(params.k, dtype=float)
    lv, Mv = l, M
    method, backend, cache_dir = options.method, options.backend, options.cache_dir
    decimate, chunk, thr = options.decimate, options.chunk, options.divergence_threshold
    tau0, sigma = options.tau0, options.sigma
    L = laplacian.dense()
    R = x0.shape[0]
    steps = success.shape[1] - 1
    E = eso_matrix(lv)
    rec_names = set(RECORDABLE) if options.record == "all" else set(options.record)
    if method == "etd":
        resid = model.normal_form_residual()
        if resid > 1e-7:
            raise SimulationError(
                f"rho and F are not the normal form of f (residual {resid:.3g}); "
                "method='etd' integrates the ESO error and needs them exact. Fix the model "
                "or use method='direct'",
                field="model",
            )
    rho_E = float(np.max(np.abs(np.linalg.eigvals(E)))) * (1 - 1e-3)  # multiple roots are perturbed
    n_fine, n_coarse = _choose_substeps(options.substeps, method, T, eps, rho_E)

    # ---- build (or fetch) the compiled functions ------------------------------------
    key = (model.fingerprint(), N, R, method, n_coarse, chunk, backend, str(cache_dir))
    t_build = time.perf_counter()
    comp = _PROCESS_CACHE.get(key)
    process_hit = comp is not None
    if comp is None:
        b = _Builder(model, method, R)
        funcs = [
            b.initial_records(),
            b.chunk(n_coarse, chunk, "zih_chunk"),
            b.piece(_PIECE),
            b.update(),
        ]
        comp = _compile_functions(funcs, backend, cache_dir)
        comp["layout"] = b.layout
        comp["n_s"] = b.n_s
        if comp["backend"] == "c" or backend == "vm":
            _PROCESS_CACHE[key] = comp
    build_seconds = time.perf_counter() - t_build
    fns = comp["funcs"]
    layout: _Layout = comp["layout"]
    n_s = comp["n_s"]

    # ---- run-time constants --------------------------------------------------------
    cst_cache: dict[int, np.ndarray] = {}

    def constants(n_sub: int, coupled: bool = False) -> np.ndarray:
        """Constant vector for substeps h = T / n_sub (``coupled``: the unsaturated
        linear action g^T eta of the ESO error on u is in the exact linear part)."""
        keyc = (n_sub, coupled)
        if keyc in cst_cache:
            return cst_cache[keyc]
        h = T / n_sub
        vals: dict[str, Any] = {"k": kv, "M": Mv, "h": h}
        if method == "etd":
            sc = eps ** (r - np.arange(n))  # e_j = eps^(r+1-j) eta_j
            g = g_eta if coupled else np.zeros(n)
            vals.update(sc=sc, Bu=Bu, g=g)
            vals.update(_etd_constants(E, eps, h, g))
        else:
            vals["sc"] = eps ** (-np.arange(n, dtype=float))  # rho_hat_j = xi_j / eps^(j-1)
            vals.update(l=lv, inv_eps=1.0 / eps, eps_rm1=eps ** (r - 1))
        cst_cache[keyc] = layout.pack(vals)
        return cst_cache[keyc]

    # the linear action of the ESO error on the plant (through u, when unsaturated)
    n_pl = n_x + n_z
    Bu = _input_gain(model) if method == "etd" else None
    if Bu is None:
        Bu = np.zeros(n_pl)  # u enters nonlinearly: keep the whole plant explicit
    sc_eta = eps ** (r - np.arange(n))
    g_eta = np.zeros(n)
    g_eta[1:r] = kv * sc_eta[1:r]
    g_eta[r] = sc_eta[r]
    cst_c = constants(n_coarse, coupled=True)
    sqeps = math.sqrt(eps)
    glob = np.array([c, log_rate, sqeps, K, thr, T, beta0])
    NR = N * R
    P = np.tile(model.params.T, (1, R))  # (n_p, NR), run-major
    IDX = np.tile(np.arange(1, N + 1, dtype=float), R)[None, :]

    # initial state: plant + ESO state (rho_hat(0) = 0)
    xz = np.concatenate([x0, z0], axis=2).reshape(NR, n_x + n_z).T  # (n_x+n_z, NR)
    S = np.zeros((n_s, NR))
    S[: n_x + n_z] = xz
    rec0 = np.asarray(fns["zih_records0"](S, 0.0, IDX, P, cst_c))
    n_rec = rec0.shape[0]
    o = _RecOffsets(r)
    e0 = rec0[o.rho_hat] + rec0[o.e]  # = [rho; F] at t = 0, so e(0) = this (rho_hat(0) = 0)
    sc_etd = eps ** (r - np.arange(n))
    eta0 = e0 / sc_etd[:, None]
    if method == "etd":
        S[n_x + n_z :] = eta0
        rec0 = np.asarray(fns["zih_records0"](S, 0.0, IDX, P, cst_c))
    cap = max(1, math.ceil(_MAX_FINE_EPS * eps / T))
    if n_fine > n_coarse:
        n_fine_int = min(steps, _homogeneous_decay(E, eps, T, eta0, sc_etd, _FINE_TOL, cap))
    else:
        n_fine_int = 0
    if tau0 is None:
        m0 = _homogeneous_decay(E, eps, T, eta0, sc_etd, eps, max(cap, steps))
        tau0_v = m0 * T
    else:
        tau0_v = float(tau0)
    sigma_v = None if sigma is None else float(sigma)

    # ---- main loop -------------------------------------------------------------------
    chi = np.zeros((1, NR))
    n_zoom = np.zeros((1, R))  # successful attempts so far: beta = scaling(beta0, ., n_zoom)
    dead = np.zeros((1, R))
    acc = [_RunAccumulator(N, r, n_x, n_z, K, tau0_v, decimate, rec_names, steps) for _ in range(R)]
    for ridx in range(R):
        sl = slice(ridx * N, (ridx + 1) * N)
        acc[ridx].add_initial(rec0[:, sl], S[:, sl], o, beta0)
    succ_f = success.astype(float)
    counters = {
        "compiled_calls": 0,
        "refined_intervals": 0,
        "max_substeps": n_coarse,
        "split_pieces": 0,
        "stiffness_unresolved_pieces": 0,
        "refinement_budget_exhausted": 0,
    }

    def absorb(k_start, n_valid, n_chunk, S_all, chi_all, n_all, dead_all, rec_all):
        """Hand n_valid accepted intervals to the accumulators; return the final state."""
        n_all = n_all.reshape(n_chunk, R)
        # beta((k+1)T) for k >= 0: the same closed form as the compiled update, floored (40)
        beta_all = scaling(beta0, log_rate, n_all, floor=sqeps)
        S_all = S_all.reshape(n_s, n_chunk, R, N)
        chi_all = chi_all.reshape(n_chunk, R, N)
        dead_all = dead_all.reshape(n_chunk, R)
        rec_all = rec_all.reshape(n_rec, n_chunk, R, N)
        for ridx in range(R):
            if dead[0, ridx] > 0:
                continue
            acc[ridx].add_chunk(
                k_start,
                n_valid,
                T,
                S_all[:, :n_valid, ridx],
                chi_all[:n_valid, ridx],
                beta_all[:n_valid, ridx],
                dead_all[:n_valid, ridx],
                rec_all[:, :n_valid, ridx],
                success[ridx],
                o,
            )
        last = n_valid - 1
        return (
            S_all[:, last].reshape(n_s, NR),
            chi_all[last].reshape(1, NR),
            n_all[last].reshape(1, R),
            dead_all[last].reshape(1, R),
        )

    h_min_switch = max(_SWITCH_RES * eps, T * 2.0**-40)
    h_min_stiff = T / _MAX_SUBSTEPS

    def advance(X, t0, n_tot, v, alive, sat, budget):
        """One piece of _PIECE substeps of h = T / n_tot from t0; split into _SPLIT
        pieces (recursively) while it is too stiff or a saturation switched inside, as
        long as the interval's budget of compiled calls lasts."""
        h = T / n_tot
        Xn, sat_q, st_q, sw_q = fns["zih_piece"](X, t0, v, P, IDX, constants(n_tot))
        counters["compiled_calls"] += 1
        budget[0] -= 1
        st_q = np.asarray(st_q).ravel()[alive]
        sw_q = np.asarray(sw_q).ravel()[alive]
        stiff_bad = bool(np.any(~(st_q <= _STIFF_MAX)))
        switch_bad = bool(np.any(sw_q > 0))
        want = (stiff_bad and h > h_min_stiff) or (switch_bad and h > h_min_switch)
        if want and budget[0] >= _SPLIT:
            counters["split_pieces"] += 1
            H = _PIECE * h
            for j in range(_SPLIT):
                X, sat = advance(X, t0 + j * (H / _SPLIT), n_tot * _SPLIT, v, alive, sat, budget)
            return X, sat
        if want:
            counters["refinement_budget_exhausted"] += 1
        if stiff_bad:
            counters["stiffness_unresolved_pieces"] += 1
        counters["max_substeps"] = max(counters["max_substeps"], n_tot)
        return np.asarray(Xn), np.maximum(sat, np.asarray(sat_q))

    def refined_interval(kk: int, n_total: int):
        """Interval kk in pieces of at least n_total substeps per T, refined adaptively."""
        chiM = chi.reshape(R, N)
        u_cons = consensus_term(L, chiM.T, c).T.reshape(1, NR)  # -c L chi of (39)
        sk = np.repeat(success[:, kk], N)[None, :]
        v = np.where(sk, u_cons, 0.0)
        alive = dead[0] == 0
        m_p = max(1, math.ceil(int(n_total) / _PIECE))
        n_tot = m_p * _PIECE
        X = S
        sat = np.zeros((n, NR))
        budget = [_CALL_BUDGET * NR * n + 2 * m_p]
        for q in range(m_p):
            X, sat = advance(X, kk * T + q * (T / m_p), n_tot, v, alive, sat, budget)
        out = fns["zih_update"](
            S,
            X,
            sat,
            chi,
            n_zoom,
            dead,
            (kk + 1) * T,
            succ_f[:, kk + 1][None, :],
            v,
            P,
            IDX,
            constants(n_tot),
            glob,
        )
        counters["compiled_calls"] += 1
        return [np.asarray(a) for a in out]

    kk = 0
    t_loop = time.perf_counter()
    while kk < steps and not np.all(dead > 0):
        if kk < n_fine_int:
            outs = refined_interval(kk, n_fine)
            counters["refined_intervals"] += 1
            S, chi, n_zoom, dead = absorb(kk, 1, 1, *outs)
            kk += 1
            continue
        n_valid = min(chunk, steps - kk)
        TK = ((kk + np.arange(chunk)) * T)[None, :]
        SK = np.zeros((R, chunk))
        SK1 = np.zeros((R, chunk))
        SK[:, :n_valid] = succ_f[:, kk : kk + n_valid]
        SK1[:, :n_valid] = succ_f[:, kk + 1 : kk + 1 + n_valid]
        out = fns["zih_chunk"](
            S,
            chi,
            n_zoom,
            dead,
            TK,
            SK.T.reshape(1, -1),
            SK1.T.reshape(1, -1),
            P,
            IDX,
            L,
            cst_c,
            glob,
        )
        counters["compiled_calls"] += 1
        S_all, chi_all, n_all, dead_all, rec_all, stiff_all, sw_all = (np.asarray(a) for a in out)
        # the first interval (of a run alive before it) whose explicit stages were too
        # stiff (a non-finite estimate means they blew up) or in which a saturation of
        # rho_bar switched: it is redone with adaptive pieces
        stiff_all = stiff_all.reshape(chunk, R)[:n_valid]
        sw_all = sw_all.reshape(chunk, R)[:n_valid]
        dead_before = np.vstack([dead, dead_all.reshape(chunk, R)[: n_valid - 1]]) > 0
        flagged = (~(stiff_all <= _STIFF_MAX) | (sw_all > 0)) & ~dead_before
        rows = np.flatnonzero(flagged.any(axis=1))
        j = int(rows[0]) if rows.size else n_valid
        if j > 0:
            S, chi, n_zoom, dead = absorb(kk, j, chunk, S_all, chi_all, n_all, dead_all, rec_all)
            kk += j
        if j < n_valid:
            worst = float(stiff_all[j][flagged[j]].max())
            worst = worst if math.isfinite(worst) else 16 * _STIFF_TARGET
            outs = refined_interval(kk, max(n_coarse, math.ceil(n_coarse * worst / _STIFF_TARGET)))
            counters["refined_intervals"] += 1
            S, chi, n_zoom, dead = absorb(kk, 1, 1, *outs)
            kk += 1
    loop_seconds = time.perf_counter() - t_loop

    metadata = {
        "backend": comp["backend"],
        "backend_reason": comp.get("reason"),
        "compiler": comp.get("compiler"),
        "cache_path": comp.get("cache_path"),
        "cache_hit": comp.get("cache_hit"),
        "process_cache_hit": process_hit,
        "compile_seconds": comp.get("compile_seconds"),
        "build_seconds": build_seconds,
        "loop_seconds": loop_seconds,
        "total_seconds": time.perf_counter() - t_start,
        **counters,
        "stiffness_threshold": _STIFF_MAX,
        "method": method,
        "scheme": (
            "ETDRK4 (Cox-Matthews) on [x; z; eta], eta = scaled ESO error; plant rows RK4"
            if method == "etd"
            else "classical RK4 on [x; z; xi], xi_j = eps^(j-1) rho_hat_j"
        ),
        "substeps_fine": n_fine,
        "substeps_coarse": n_coarse,
        "fine_intervals": n_fine_int,
        "piece_substeps": _PIECE,
        "chunk": chunk,
        "runs": R,
        "casadi_version": ca.__version__,
        "model_fingerprint": model.fingerprint(),
        "model_name": model.name,
    }
    params = {
        "T": T,
        "c": c,
        "gamma1": gamma1,
        "beta0": beta0,
        "K": K,
        "eps": eps,
        "k": kv.tolist(),
        "l": lv.tolist(),
        "M": Mv.tolist(),
        "N": N,
        "r": r,
        "n_z": n_z,
        "steps": steps,
        "divergence_threshold": thr,
        "tau0": tau0_v,
        "sigma": sigma_v,
        "decimate": decimate,
        "laplacian": L.tolist(),
    }
    return tuple(
        acc[ridx].finish(success[ridx], params, dict(metadata, run=ridx), T) for ridx in range(R)
    )

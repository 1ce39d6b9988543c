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
See :mod:`zihdesign.sim._linear_loop` for the time loop and its memory layout.

The engine :func:`zih_engine` is a pure function of the agents, the validated Laplacian,
the :class:`~zihdesign.ProtocolParameters`, the success pattern, the initial states and
the frozen :class:`~zihdesign.sim.SimOptions`; the public entry points below check their
loose arguments, build those objects and call it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from zihdesign._core.warnings import warn
from zihdesign.dos import longest_failure_run
from zihdesign.errors import SimulationError
from zihdesign.graph import LaplacianMatrix
from zihdesign.parameters import ProtocolParameters
from zihdesign.protocol import bits_per_sample, limit_direction, log_zoom_rate
from zihdesign.protocol._quantizer import _check_levels
from zihdesign.sim._linear_loop import RESOLUTION_ULPS, _resolution_nmax, _zih_loop
from zihdesign.sim._options import CONSENSUS_TOLERANCE_SCALE, DIVERGENCE_THRESHOLD, SimOptions
from zihdesign.sim._result import LinearSimulation, consensus_error
from zihdesign.sim._validate import (
    _broadcast_runs,
    _check_record_size,
    _f,
    _laplacian,
    _log_gamma1,
    _record_steps,
    _scalar,
    _square,
    _states,
    _success,
    _vector,
)

__all__ = ["simulate_zih_canonical", "simulate_zih_linear", "zih_engine"]

#: Largest graph whose Laplacian is kept dense: none. The loops' ``L chi`` is a CSR
#: product at every size, summed in a fixed order (bit-identical to the compiled kernel
#: and independent of the batch); a dense BLAS product is neither.
_DENSE_MAX_N = 0


# =============================================================================== engine
def zih_engine(
    a: np.ndarray,
    laplacian: LaplacianMatrix,
    params: ProtocolParameters,
    success: np.ndarray,
    x0: np.ndarray,
    *,
    options: SimOptions,
    to_user: tuple[np.ndarray, np.ndarray] | None = None,
    log_rate: float | None = None,
) -> dict[str, Any]:
    """Run the zooming-in-and-holding protocol (101) on validated inputs.

    Parameters
    ----------
    a : numpy.ndarray, shape (r,)
        Canonical coefficients of the agents (99).
    laplacian : LaplacianMatrix
        From :func:`zihdesign.graph.validate_laplacian`.
    params : ProtocolParameters
        ``T, c, K, beta0, one_minus_gamma1`` and ``k`` (``C_h``, ``eps0`` are not used).
    success : numpy.ndarray of bool, shape (runs, steps+1)
    x0 : numpy.ndarray, shape (runs, N, r)
        Initial states, canonical (or the user's when ``to_user`` is given).
    options : SimOptions
    to_user : (P_inv, P), optional
        Coordinate change ``x_c = P x``: ``x0`` is mapped in, every state out.
    log_rate : float, optional
        ``log gamma1`` when known more exactly than from ``1 - gamma1`` (a ``gamma1 <
        1/2`` given as such); default :func:`zihdesign.protocol.log_zoom_rate`.

    Returns
    -------
    dict
        The fields of :class:`~zihdesign.sim.LinearSimulation` that depend on the run.
    """
    r = a.shape[0]
    kg = np.asarray(params.k, dtype=np.float64)
    lg = log_zoom_rate(params.one_minus_gamma1) if log_rate is None else log_rate
    ideal = options.ideal
    runs = success.shape[0]
    steps = success.shape[1] - 1
    rec = _record_steps(options.record, steps)
    if rec is not None:
        _check_record_size(rec.shape[0], runs, laplacian.n, 8 * r + 8 * 3 + 4)
    X0c = x0 if to_user is None else x0 @ to_user[1].T  # to_user = (P_inv, P)
    if options.consensus_tolerance is None:
        tol = CONSENSUS_TOLERANCE_SCALE * max(1.0, float(np.max(np.abs(x0))))
    else:
        tol = options.consensus_tolerance

    v = limit_direction(kg)
    if v is None:
        warn("A~ of (132) built from k is not Schur stable: x does not converge even when h "
             "does, and there is no predicted consensus state (127)")
    track = None  # (P_inv, P): the user's states are P_inv x_c
    if options.track_consensus:
        track = ((np.eye(r), np.eye(r)) if to_user is None
                 else (np.ascontiguousarray(to_user[0], float), np.ascontiguousarray(to_user[1], float)))
    h0_guess = (X0c @ np.r_[kg, 1.0]).T  # (N, runs), only for the resolution floor
    nmax = _resolution_nmax(h0_guess, params.beta0, lg, params.K, ideal)
    kernel = options.use_kernel(laplacian.n)
    if kernel:
        from zihdesign.sim._kernel import zih_kernel_final  # deferred: loads numba

        out = zih_kernel_final(
            kg,
            laplacian.operator(_DENSE_MAX_N),  # CSR, as the numpy loop
            params.c * params.T,
            lg,
            params.beta0,
            params.K,
            success,
            X0c,
            ideal,
            nmax,
            options.divergence_threshold,
            rec,
            track,
            tol,
        )
    else:
        out = _zih_loop(
            kg,
            laplacian.operator(_DENSE_MAX_N),
            params.c * params.T,
            lg,
            params.beta0,
            params.K,
            np.ascontiguousarray(success.T),
            X0c,
            rec,
            ideal,
            nmax,
            options.divergence_threshold,
            keep_attempt_stats=rec is not None,
            track=None if track is None else track[0],
            tol=tol,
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
    final_err = consensus_error(final)
    consensus_attempt = None
    if track is not None:
        # from the last attempt above tolerance; -1 for a run that ends out of consensus
        # (or diverged), consistently with consensus_reached (the final error is the
        # engine's, so a last-bit disagreement with the tracked one cannot contradict it)
        reached = (final_err <= tol) & (out["diverged_at"] < 0)
        consensus_attempt = np.where(reached, np.minimum(out["last_above"] + 1, steps), -1)
    run_max = out["run_max"]
    run_max = np.where(np.isfinite(run_max), run_max, np.nan)
    if ideal:
        run_max = np.full(runs, np.nan)
    return dict(
        scheme="zih-ideal" if ideal else "zih",
        coordinates="canonical" if to_user is None else "user",
        success=success,
        final_state=final,
        final_mean_state=final.mean(axis=1),
        final_consensus_error=final_err,
        predicted_consensus_state=pred,
        prediction_error=pred_err,
        final_h=out["final_h"],
        final_chi=out["final_chi"],
        final_xhat=None,
        final_beta=out["final_beta"],
        max_quantizer_argument=run_max,
        quantizer_saturations=out["sat_count"],
        first_saturation=out["first_sat"],
        successful_transmissions=np.count_nonzero(success[:, 1:], axis=1).astype(np.int64),
        max_consecutive_losses=longest_failure_run(success, compiled=kernel),
        diverged_at=out["diverged_at"],
        halted_at=out["halted_at"],
        consensus_tolerance=tol,
        bits_per_link_per_attempt=None if ideal else bits_per_sample(params.K),
        directed_links=laplacian.directed_links,
        record_steps=rec,
        x=x_rec,
        h=out.get("h"),
        chi=out.get("chi"),
        beta_record=out.get("beta"),
        argument=None if ideal else out.get("argument"),
        codes=None if ideal else out.get("codes"),
        max_argument_per_attempt=None if ideal else out.get("max_argument_per_attempt"),
        saturations_per_attempt=None if ideal else out.get("saturations_per_attempt"),
        consensus_attempt=consensus_attempt,
    )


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
    to_user: tuple[np.ndarray, np.ndarray] | None,
    one_minus_gamma1: Any,
    record: Any,
    ideal: bool,
    consensus_tolerance: Any,
    divergence_threshold: Any,
    extra_params: dict[str, Any],
    backend: Any = "numpy",
    track_consensus: Any = False,
) -> LinearSimulation:
    """Check the loose arguments of the public entry points and call :func:`zih_engine`."""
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
    options = SimOptions(
        record=record,
        ideal=ideal,
        consensus_tolerance=consensus_tolerance,
        divergence_threshold=divergence_threshold,
        backend=backend,
        track_consensus=track_consensus,
    )
    S, batched_s = _success(success)
    X0u, batched_x = _states(x0, x0_name, lap.n, r)
    S, X0u = _broadcast_runs(S, X0u, x0_name)
    X0c = X0u if to_user is None else X0u @ to_user[1].T
    params = ProtocolParameters(
        T=t_s,
        K=k_lev,
        c=c_v,
        one_minus_gamma1=1.0 - g1 if omg is None else omg,
        beta0=b0,
        C_h=float(np.max(np.abs(X0c @ np.r_[kg, 1.0]))),  # the realised max |h_i(0)|
        k=tuple(kg.tolist()),
    )
    fields = zih_engine(av, lap, params, S, X0u, options=options, to_user=to_user, log_rate=lg)
    run_params = {
        "T": t_s,
        "c": c_v,
        "gamma1": g1,
        "one_minus_gamma1": omg,
        "beta0": b0,
        "K": k_lev,
        "a": av.tolist(),
        "k": kg.tolist(),
        "ideal": options.ideal,
        "n_agents": lap.n,
        "divergence_threshold": options.divergence_threshold,
        "resolution_ulps": RESOLUTION_ULPS,
        **extra_params,
    }
    return LinearSimulation(params=run_params, batched=bool(batched_s or batched_x), **fields)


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
    backend: str = "numpy",
    track_consensus: bool = False,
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
        ``laplacian`` attribute is accepted). Stored as CSR for the products.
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
    backend : {"numpy", "numba", "auto"}
        The numpy reference (default), the compiled kernel, or the kernel when numba
        imports and ``record="summary"`` or the graph has at least 256 agents
        (``"auto"``: a big graph runs the fused one-pass kernel, with a matrix-free
        stencil for rings and grids); bit-identical results
        (:class:`~zihdesign.sim.SimOptions`, ``docs/kernel.md``).
    track_consensus : bool
        Also find each run's ``consensus_attempt``: the attempt from which the consensus
        error stays within ``consensus_tolerance`` (-1 if the run ends out of it).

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
        backend=backend,
        track_consensus=track_consensus,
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
    backend: str = "numpy",
    track_consensus: bool = False,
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
    one_minus_gamma1, record, ideal, consensus_tolerance, divergence_threshold, backend
        As in :func:`simulate_zih_canonical`.
    track_consensus : bool
        As in :func:`simulate_zih_canonical`; the error is that of the user's states.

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
        backend=backend,
        track_consensus=track_consensus,
    )

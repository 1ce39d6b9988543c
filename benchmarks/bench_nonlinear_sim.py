"""Benchmark of the compiled nonlinear closed-loop simulator (not a test).

Scenario: Section V-A's agents (18), N = 5 on the star graph, the low-quantization-level
design of Section V-A (K = 1, c = 0.5, gamma1 = 0.9975, beta0 = 35, T = 0.05,
k = (4, 4), l = (4, 6, 4, 1), M = (10, 10, 10, 100)) with eps = 0.001 and DoS that
alternates free periods U[0, 5] s and attacks U[0, 95] s (about 95 % of the time).

Initial conditions: rho_i(0), z_i(0) uniform in [0, 2] (seed 0).  The paper draws them in
[0, 5], but with its M_4 = 100 most such draws diverge: during the long attacks agent i
settles near y_i = h_i / 4, where F_i = p_i1 y + p_i2 y^3 + ... exceeds M_4 (see
docs/simulation_nonlinear.md); a diverging run would stop early and time nothing.

Measured:
  1. the full 3000 s (60,000 attempts), median wall time of a few runs (compiled library
     cached; the one-off compile time is printed separately) and peak memory;
  2. a short horizon (default 2 s): error of this simulator against a reference (this
     simulator with 16-80x smaller substeps, cross-checked against method="direct", a
     different discretization, with 3200 substeps per interval; the agreement with an
     independent Radau solution at rtol 1e-10 is what tests/unit/sim/test_simulate_nonlinear.py
     checks - a tight scipy solution of this eps = 1e-3 loop takes many minutes: LSODA
     stalls near an error of 1.5e-6 and Radau does not get through 0.5 s), and the time of a
     straightforward scipy implementation (numpy right-hand side, solve_ivp restarted at
     every sampling instant, default Jacobian) at the loosest tolerance of 1e-6..1e-9
     that is at least as accurate; the speed-up is their ratio (a scipy run past --cap
     seconds is stopped and gives a lower bound).

Run:  python benchmarks/bench_nonlinear_sim.py [--reps 3] [--short 2] [--quick]
"""

from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from zihdesign.sim import NonlinearModel, simulate_zih_nonlinear

N = 5
T = 0.05
DESIGN = dict(
    T=T,
    c=0.5,
    gamma1=0.9975,
    beta0=35.0,
    K=1,
    eps=1e-3,
    k=(4.0, 4.0),
    l=[4.0, 6.0, 4.0, 1.0],
    M=(10.0, 10.0, 10.0, 100.0),
)


def paper_model() -> NonlinearModel:
    x = ca.SX.sym("x", 3)
    z = ca.SX.sym("z", 1)
    w = ca.SX.sym("w", 1)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", 3)
    t = ca.SX.sym("t")
    i = ca.SX.sym("i")
    x1, x2, x3 = x[0], x[1], x[2]
    xdot = ca.vertcat(x1 + x2, x3, -p[2] * x3 - p[0] * x2 - p[1] * x2**3 + u + z + w)
    f = ca.Function("f", [x, z, w, u, p], [xdot, -(x3**2 + w**2) * z])
    rho = ca.Function("rho", [x, p], [ca.vertcat(x1, x1 + x2, x1 + x2 + x3)])
    F = ca.Function(
        "F", [x, z, w, p], [x1 + x2 + x3 - p[2] * x3 - p[0] * x2 - p[1] * x2**3 + z + w]
    )
    wf = ca.Function("w", [t, i, p], [ca.sin(i * t) / (2 * i)])
    ii = np.arange(1, N + 1)
    params = np.stack([-1.1 - 0.2 * ii, 1 + 0.2 * ii, 0.4 + 0.1 * ii], axis=1)
    return NonlinearModel(f, rho, F, wf, params, name="paper (18)")


def star() -> np.ndarray:
    A = np.zeros((N, N))
    A[0, 1:] = A[1:, 0] = 1
    return np.diag(A.sum(1)) - A


def dos_pattern(horizon: float, seed: int = 2022) -> np.ndarray:
    """success[k] for k = 0..steps: free U[0, 5] s, attack U[0, 95] s, alternating."""
    steps = round(horizon / T)
    rng = np.random.default_rng(seed)
    success = np.zeros(steps + 1, bool)
    t, attack = 0.0, False
    while t < horizon:
        d = rng.uniform(0, 95) if attack else rng.uniform(0, 5)
        if not attack:
            k0, k1 = math.ceil(t / T - 1e-9), math.ceil((t + d) / T - 1e-9)
            success[k0 : min(k1, steps + 1)] = True
        t += d
        attack = not attack
    success[0] = True
    return success


def initial(model: NonlinearModel):
    rng = np.random.default_rng(0)
    rho0 = rng.uniform(0, 2, (N, 3))
    z0 = rng.uniform(0, 2, (N, 1))
    return model.x_from_rho(rho0), z0


# --------------------------------------------------------------------------------------
# the straightforward scipy implementation (numpy RHS, ESO (10) in rho_hat)
# --------------------------------------------------------------------------------------


class _Deadline(Exception):
    pass


def scipy_closed_loop(
    params,
    L,
    success,
    x0,
    z0,
    *,
    method,
    rtol,
    atol,
    deadline=math.inf,
    T,
    c,
    gamma1,
    beta0,
    K,
    eps,
    k,
    l,  # noqa: E741
    M,
):
    p1, p2, p3 = params.T
    idx = np.arange(1, N + 1)
    k1, k2 = k
    Lg = np.asarray(l) / eps ** np.arange(1, 5)
    Mv = np.asarray(M)[:, None]

    def rhs(t, Y, v):
        if time.perf_counter() > deadline:
            raise _Deadline
        Y = Y.reshape(8, N)
        x1, x2, x3, z = Y[0], Y[1], Y[2], Y[3]
        rh = Y[4:]
        w = np.sin(idx * t) / (2 * idx)
        rb = np.clip(rh, -Mv, Mv)
        u = -k1 * rb[1] - k2 * rb[2] - rb[3] + v
        inn = x1 - rh[0]
        return np.concatenate(
            [
                x1 + x2,
                x3,
                -p3 * x3 - p1 * x2 - p2 * x2**3 + u + z + w,
                -(x3**2 + w**2) * z,
                rh[1] + Lg[0] * inn,
                rh[2] + Lg[1] * inn,
                rh[3] + u + Lg[2] * inn,
                Lg[3] * inn,
            ]
        )

    Y = np.concatenate([x0.T, z0.T, np.zeros((4, N))]).ravel()
    chi = np.zeros(N)
    beta = beta0
    xs = [Y[: 3 * N].copy()]
    for kk in range(len(success) - 1):
        v = -c * (L @ chi) if success[kk] else np.zeros(N)
        try:
            sol = solve_ivp(
                rhs, (kk * T, (kk + 1) * T), Y, method=method, rtol=rtol, atol=atol, args=(v,)
            )
        except _Deadline:
            return None
        Y = sol.y[:, -1]
        if success[kk + 1]:
            rb = np.clip(Y.reshape(8, N)[4:], -Mv, Mv)
            nu = (k1 * rb[0] + k2 * rb[1] + rb[2] - chi) / beta
            chi = chi + beta * np.sign(nu) * np.minimum(K, np.floor(np.abs(nu) + 0.5))
            beta = max(gamma1 * beta, math.sqrt(eps))
        xs.append(Y[: 3 * N].copy())
    return np.array(xs).reshape(-1, 3, N).transpose(0, 2, 1)


# --------------------------------------------------------------------------------------


def timed(fn, reps):
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--horizon", type=float, default=3000.0)
    ap.add_argument("--short", type=float, default=2.0)
    ap.add_argument("--methods", default="LSODA,BDF", help="scipy methods to try")
    ap.add_argument("--cap", type=float, default=120.0, help="wall-time cap per scipy run")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--quick", action="store_true", help="skip the scipy comparison")
    args = ap.parse_args()

    model = paper_model()
    L = star()
    x0, z0 = initial(model)
    success = dos_pattern(args.horizon)
    kw = dict(DESIGN, x0=x0, z0=z0, cache_dir=args.cache_dir)

    # warm-up: compile (or load from the cache) outside the timings
    t0 = time.perf_counter()
    warm = simulate_zih_nonlinear(model, L, success=success[:41], **kw)
    t_first = time.perf_counter() - t0
    md = warm.metadata
    print(
        f"backend {md['backend']}, cache hit {md['cache_hit']}, compile "
        f"{md['compile_seconds']:.2f} s, first call {t_first:.2f} s"
    )

    t_full, res = timed(lambda: simulate_zih_nonlinear(model, L, success=success, **kw), args.reps)
    s = res.summary()
    tracemalloc.start()
    simulate_zih_nonlinear(model, L, success=success, **kw)
    _, py_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    t_dec, _ = timed(
        lambda: simulate_zih_nonlinear(model, L, success=success, decimate=100, **kw), args.reps
    )
    tracemalloc.start()
    simulate_zih_nonlinear(model, L, success=success, decimate=100, **kw)
    _, py_peak_dec = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print()
    print(
        f"scenario: {s['attempts']} attempts over {s['horizon']:.0f} s, DoS fraction "
        f"{s['dos_fraction']:.3f}, max consecutive losses {s['max_consecutive_losses']}"
    )
    print(
        f"outcome: status {s['status']}, final max|y_i - y_j| "
        f"{s['final_consensus_error']:.2e}, quantizer saturations "
        f"{s['quantizer_saturations']}, max |quantizer argument| "
        f"{s['max_quantizer_argument']:.3f}"
    )
    m = res.metadata
    print(
        f"substeps coarse {m['substeps_coarse']}, fine {m['substeps_fine']} for "
        f"{m['fine_intervals']} intervals, refined intervals {m['refined_intervals']}, "
        f"compiled calls {m['compiled_calls']}"
    )
    print()
    print(f"{'quantity':<52}{'median':>12}")
    print(f"{'wall time, 3000 s, every instant recorded [s]':<52}{t_full:>12.2f}")
    print(f"{'wall time, 3000 s, decimate=100 [s]':<52}{t_dec:>12.2f}")
    print(
        f"{'peak Python allocations (tracemalloc), every instant [MB]':<52}{py_peak / 2**20:>12.1f}"
    )
    print(
        f"{'peak Python allocations (tracemalloc), decimate=100 [MB]':<52}"
        f"{py_peak_dec / 2**20:>12.1f}"
    )
    print(f"{'process max RSS [MB]':<52}{rss:>12.1f}")
    if args.quick:
        return

    # ---- short horizon: accuracy and speed against scipy --------------------------
    H = args.short
    ks = round(H / T)
    sh = success[: ks + 1]
    # reference: this simulator with ~16x smaller substeps everywhere (its agreement with
    # an independent Radau solution at rtol 1e-10 is tested in tests/; a tight scipy
    # solution of this eps = 1e-3 loop takes many minutes: LSODA rtol 1e-8 already ~100 s
    # for 5 s, Radau stalls)
    t0 = time.perf_counter()
    fine = simulate_zih_nonlinear(model, L, success=sh, substeps=(6400, 80), **kw)
    t_ref = time.perf_counter() - t0
    x_ref = fine.x
    # cross-check with a different discretization: RK4 on the ESO (10) itself
    cross = simulate_zih_nonlinear(model, L, success=sh, method="direct", substeps=3200, **kw)
    print()
    print(
        f"reference check: method='etd' substeps 6400/80 vs method='direct' substeps "
        f"3200: max |x difference| = {np.max(np.abs(cross.x - x_ref)):.1e}"
    )
    t_ours, ours = timed(
        lambda: simulate_zih_nonlinear(model, L, success=sh, **kw), max(5, args.reps)
    )
    err_ours = float(np.max(np.abs(ours.x - x_ref)))
    print()
    print(
        f"short horizon {H:g} s ({ks} attempts, DoS fraction "
        f"{1 - sh[1:].mean():.2f}); reference (substeps 6400 / 80) took {t_ref:.1f} s"
    )
    print(
        f"this simulator (default substeps): median {t_ours:.3f} s, "
        f"max |x - x_ref| = {err_ours:.2e}"
    )
    print(f"{'scipy method':<14}{'rtol':>8}{'max|x - x_ref|':>16}{'time [s]':>10}{'ratio':>9}")
    best = None
    for method in args.methods.split(","):
        for rtol in (1e-6, 1e-7, 1e-8, 1e-9):
            t0 = time.perf_counter()
            xs = scipy_closed_loop(
                model.params,
                L,
                sh,
                x0,
                z0,
                method=method,
                rtol=rtol,
                atol=rtol * 1e-2,
                deadline=t0 + args.cap,
                **DESIGN,
            )
            t_s = time.perf_counter() - t0
            if xs is None:
                print(
                    f"{method:<14}{rtol:>8.0e}{'(stopped)':>16}{t_s:>10.1f}"
                    f"{t_s / t_ours:>8.0f}+  (over --cap {args.cap:g} s)"
                )
                best = best or ("lower bound", method, rtol, t_s)
                break
            err = float(np.max(np.abs(xs - x_ref)))
            ok = err <= err_ours
            print(
                f"{method:<14}{rtol:>8.0e}{err:>16.2e}{t_s:>10.2f}{t_s / t_ours:>9.0f}"
                f"{'  <- as accurate' if ok else ''}"
            )
            if ok:
                if best is None or best[0] == "lower bound" or t_s < best[3]:
                    best = ("equal", method, rtol, t_s)
                break
    if best is None:
        print("no scipy setting tried reached this simulator's accuracy")
    elif best[0] == "lower bound":
        print(f"speed-up at equal accuracy: more than {best[3] / t_ours:.0f}x")
    else:
        print(
            f"fastest scipy at equal accuracy: {best[1]} rtol {best[2]:.0e}, "
            f"{best[3]:.1f} s -> speed-up {best[3] / t_ours:.0f}x"
        )


if __name__ == "__main__":
    main()

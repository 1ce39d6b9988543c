"""Benchmark of the nonlinear path: the CLI end to end, and the compiled simulator (not a test).

**CLI target (the default run; issue 15 item 3).** The paper's Section V-A example
(``examples/paper_va_nonlinear_k1.toml``: the paper's K = 1 design, its ESO settings
eps = 0.01, l = (4, 6, 4, 1), M = (10, 10, 10, 100), ~95 % DoS) over a 30 s horizon
(``steps = 600``), with the initial box [0, 2] instead of [0, 5] (with the paper's M most
draws from [0, 5] diverge near t = 15 s and the run would stop early; see below).  Timed:

* ``zihdesign simulate SPEC -q`` as a subprocess, start-up included (interpreter, imports,
  spec, synthesis, ESO bounds, simulation, the three files with the figure), the compiled
  model already in the cache (median of --reps runs); and once with an empty cache
  directory (the cold compile, also printed on its own from the library);
* a numpy RK4 reference of the same closed loop (the plant, the ESO (10) with its
  saturations, the protocol; numpy right-hand side vectorised over the agents) with the
  fixed step T / n, n = 5, 10, 20, ... halved until its error is at most the CLI's or a
  run passes --cap seconds.  Fixed-step RK4 converges only at first order on this loop
  (the saturations of the peaking rho_hat put kinks in the right-hand side that a fixed
  step does not locate), so an as accurate step is out of reach: the slowest run tried,
  though less accurate, bounds the time of an as accurate one from below and the ratio
  is printed as "at least";
* scipy ``solve_ivp`` (LSODA and Radau, restarted at every sampling instant) at the loosest
  rtol of 1e-6 .. 1e-10 that is at least as accurate as the CLI (a run past --cap seconds
  is stopped and gives a lower bound the same way).

Errors are ``max |x - x_ref|`` over every sampling instant of the 30 s, x_ref being this
simulator with 80 coarse / 6400 fine substeps per interval (cross-checked against its
other discretisation, method="direct" with 3200 substeps, over the first 2 s).  All use
the CLI's initial states and DoS pattern, read back from the library run of the same
spec (whose trajectories are checked equal to the CLI's file).  The ratio is the other
method's time over the CLI's.

**Library figures (``--library``).** The original benchmark of the compiled simulator:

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

Run:  python benchmarks/bench_nonlinear_sim.py [--reps 3] [--quick] [--library [--short 2]]
("--quick": the CLI and the RK4 reference only, fewer repetitions, no scipy).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from zihdesign.sim import NonlinearModel, simulate_zih_nonlinear

ROOT = Path(__file__).resolve().parents[1]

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
    n_sub: int = 0,
):
    """x at every sampling instant, shape (steps + 1, N, 3), or None past the deadline.

    ``method`` is a solve_ivp method (restarted at every sampling instant) or ``"RK4"``:
    classical RK4 with ``n_sub`` fixed steps of ``T / n_sub`` per interval.
    """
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
            if method == "RK4":
                h = T / n_sub
                for q in range(n_sub):
                    t = kk * T + q * h
                    k1_ = rhs(t, Y, v)
                    k2_ = rhs(t + h / 2, Y + (h / 2) * k1_, v)
                    k3_ = rhs(t + h / 2, Y + (h / 2) * k2_, v)
                    k4_ = rhs(t + h, Y + h * k3_, v)
                    Y = Y + (h / 6) * (k1_ + 2 * k2_ + 2 * k3_ + k4_)
            else:
                sol = solve_ivp(
                    rhs, (kk * T, (kk + 1) * T), Y, method=method, rtol=rtol, atol=atol,
                    args=(v,),
                )
                Y = sol.y[:, -1]
        except _Deadline:
            return None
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


def library_section(args) -> None:
    """The compiled simulator alone: 3000 s, memory, and a short horizon against scipy."""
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


# --------------------------------------------------------------------------------------
# the CLI end to end against numpy RK4 and scipy (issue 15 item 3)
# --------------------------------------------------------------------------------------

SPEC_SRC = ROOT / "examples" / "paper_va_nonlinear_k1.toml"
CLI_STEPS = 600  # 30 s at T = 0.05


def cli_spec(folder: Path) -> Path:
    """The paper's V-A K = 1 spec over 30 s with the initial box [0, 2] (module docstring)."""
    import re

    text = SPEC_SRC.read_text()
    text, n_box = re.subn(r"(?m)^box = .*$", "box = [[0, 2], [0, 2], [0, 2], [0, 2]]", text)
    text, n_steps = re.subn(r"(?m)^steps = .*$", f"steps = {CLI_STEPS}", text)
    if n_box != 1 or n_steps != 1:
        raise SystemExit(f"{SPEC_SRC} changed: cannot set its box and steps")
    path = folder / "paper_va_nonlinear_k1_30s.toml"
    path.write_text(text)
    return path


def run_cli(spec: Path, out: Path, cache_dir: Path) -> float:
    """Wall time of ``python -m zihdesign simulate SPEC -o OUT -q`` (a fresh process)."""
    env = dict(os.environ, ZIHDESIGN_CACHE_DIR=str(cache_dir))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    cmd = [sys.executable, "-m", "zihdesign", "simulate", str(spec), "-o", str(out), "-q"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return wall


def cli_section(args) -> None:
    import zihdesign as z

    reps = 2 if args.quick else args.reps
    with tempfile.TemporaryDirectory(prefix="zih_bench_nl_") as tmp:
        tmp = Path(tmp)
        spec = cli_spec(tmp)
        warm_cache, cold_cache = tmp / "cache", tmp / "cache_cold"
        # 1. the library run of the same spec in an empty cache: the cold compile of the
        #    very model the CLI compiles (same source, same hash), and the run's data
        os.environ["ZIHDESIGN_CACHE_DIR"] = str(warm_cache)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the spec's own M_4 warning, printed by the CLI
            lib = z.simulate(spec)
        res = lib.trace.results[0]
        md = res.metadata
        print(
            f"cold compile of the spec's model: {md['compile_seconds']:.2f} s "
            f"({md['compiler']}; codegen and set-up {md['build_seconds'] - md['compile_seconds']:.2f}"
            f" s more); cached as {Path(md['cache_path']).name} (key: SHA-256 of the source)"
        )
        # 2. the CLI: once with an empty cache, then warm
        t_cold = run_cli(spec, tmp / "out_cold", cold_cache)
        walls = [run_cli(spec, tmp / f"out_{i}", warm_cache) for i in range(reps)]
        t_cli = statistics.median(walls)
        with np.load(tmp / "out_0" / "trajectories.npz") as f:
            x_cli = np.moveaxis(f["states"][0], -1, 0)  # (steps + 1, N, r)
        same = float(np.max(np.abs(x_cli - res.x)))
        print(
            f"CLI `zihdesign simulate` (30 s horizon, start-up included): cold cache "
            f"{t_cold:.2f} s, warm median {t_cli:.2f} s of {reps} ({', '.join(f'{w:.2f}' for w in walls)})"
        )
        print(f"CLI trajectories vs the library run of the same spec: max |dx| = {same:.1e}")

    prm = res.params
    L = np.asarray(prm["laplacian"], dtype=float)
    design = {k: prm[k] for k in ("T", "c", "gamma1", "beta0", "K", "eps", "k", "l", "M")}
    design["k"], design["M"] = tuple(design["k"]), tuple(design["M"])
    x0, z0, success = res.x[0], res.z[0], np.asarray(res.success, dtype=bool)
    model = paper_model()
    t0 = time.perf_counter()
    ref = simulate_zih_nonlinear(
        model, L, success=success, x0=x0, z0=z0, substeps=(6400, 80), **design
    )
    t_ref = time.perf_counter() - t0
    x_ref = ref.x
    err_cli = float(np.max(np.abs(x_cli - x_ref)))
    k2 = round(2.0 / design["T"])
    cross = simulate_zih_nonlinear(
        model, L, success=success[: k2 + 1], x0=x0, z0=z0, method="direct", substeps=3200,
        **design,
    )
    print(
        "reference check: method='direct' (3200 substeps) over the first 2 s: "
        f"max |x difference| = {np.max(np.abs(cross.x - x_ref[: k2 + 1])):.1e}"
    )
    print(
        f"reference: this simulator, substeps 6400 fine / 80 coarse ({t_ref:.1f} s); "
        f"CLI error max |x - x_ref| = {err_cli:.2e}"
    )
    print(
        f"DoS fraction {1 - success[1:].mean():.3f}, eps = {design['eps']:g}, "
        f"final max|y_i - y_j| {res.summary()['final_consensus_error']:.3g}"
    )
    # the simulator alone (library call, compiled model loaded): the CLI less its start-up,
    # spec, synthesis, ESO bounds and files
    t_lib, lib_res = timed(
        lambda: simulate_zih_nonlinear(model, L, success=success, x0=x0, z0=z0, **design), reps
    )
    err_lib = float(np.max(np.abs(lib_res.x - x_ref)))
    print()
    head = f"{'method':<28}{'setting':>14}{'max|x - x_ref|':>16}{'time [s]':>10}{'x CLI':>9}"
    print(head)
    print(f"{'zihdesign simulate (CLI)':<28}{'warm cache':>14}{err_cli:>16.2e}{t_cli:>10.2f}{1:>9.1f}")
    print(f"{'simulate_zih_nonlinear':<28}{'library call':>14}{err_lib:>16.2e}{t_lib:>10.2f}"
          f"{t_lib / t_cli:>9.2f}")
    rows = {}
    # fixed-step RK4 converges only at first order here: the saturations of rho_hat (the
    # peaking) put kinks in the right-hand side that a fixed step cannot locate, so the
    # step is halved until the error is the CLI's or a run passes --cap; every run tried
    # and not as accurate bounds the time of an as accurate one from below
    n_sub, slowest = 5, 0.0
    while True:
        t0 = time.perf_counter()
        xs = scipy_closed_loop(
            model.params, L, success, x0, z0, method="RK4", rtol=0, atol=0, n_sub=n_sub,
            deadline=t0 + args.cap, **design,
        )
        t_s = time.perf_counter() - t0
        slowest = max(slowest, t_s)
        if xs is None:
            print(f"{'numpy RK4':<28}{f'h = T/{n_sub}':>14}{'(stopped)':>16}{t_s:>10.1f}"
                  f"{t_s / t_cli:>8.1f}+  (--cap {args.cap:g} s)")
            rows["numpy RK4"] = ("lower bound", n_sub, slowest)
            break
        err = float(np.max(np.abs(xs - x_ref)))
        ok = err <= err_cli
        print(f"{'numpy RK4':<28}{f'h = T/{n_sub}':>14}{err:>16.2e}{t_s:>10.2f}"
              f"{t_s / t_cli:>9.1f}{'  <- as accurate' if ok else ''}")
        if ok:
            rows["numpy RK4"] = ("equal", n_sub, t_s)
            break
        n_sub *= 2
    if not args.quick:
        for method in ("LSODA", "Radau"):
            slowest = 0.0
            for rtol in (1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
                t0 = time.perf_counter()
                xs = scipy_closed_loop(
                    model.params, L, success, x0, z0, method=method, rtol=rtol,
                    atol=rtol * 1e-2, deadline=t0 + args.cap, **design,
                )
                t_s = time.perf_counter() - t0
                slowest = max(slowest, t_s)
                if xs is None:
                    print(f"{'scipy solve_ivp ' + method:<28}{f'rtol {rtol:.0e}':>14}"
                          f"{'(stopped)':>16}{t_s:>10.1f}{t_s / t_cli:>8.1f}+  (--cap {args.cap:g} s)")
                    rows[method] = ("lower bound", rtol, slowest)
                    break
                err = float(np.max(np.abs(xs - x_ref)))
                ok = err <= err_cli
                print(f"{'scipy solve_ivp ' + method:<28}{f'rtol {rtol:.0e}':>14}{err:>16.2e}"
                      f"{t_s:>10.2f}{t_s / t_cli:>9.1f}{'  <- as accurate' if ok else ''}")
                if ok:
                    rows[method] = ("equal", rtol, t_s)
                    break
    print()
    for name, row in rows.items():
        kind, _setting, t_s = row
        more = "more than " if kind == "lower bound" else ""
        print(f"{name} at matched accuracy: {more}{t_s / t_cli:.1f}x the CLI's time"
              + (" (no run tried was as accurate: the slowest one tried)" if more else ""))
    for name, row in rows.items():
        if row[0] == "equal":
            print(f"{name} at matched accuracy: {row[2] / t_lib:.1f}x the simulator's own time "
                  "(library call)")
    rk = rows.get("numpy RK4")
    if rk is not None:
        ratio = rk[2] / t_cli
        more = "at least " if rk[0] == "lower bound" else ""
        verdict = "met" if ratio >= 10 else f"NOT met (short by {10 / ratio:.2f}x)"
        print(f"target (CLI >= 10x numpy RK4 at matched accuracy): {more}{ratio:.1f}x, {verdict}")
    cold = md["compile_seconds"]
    print(f"target (one cold compile < 1.5 s, or once per model hash): {cold:.2f} s, "
          f"{'under 1.5 s' if cold < 1.5 else 'over 1.5 s, done once per model hash (cached)'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--library", action="store_true",
                    help="the compiled simulator's own figures (3000 s, memory, short horizon)")
    ap.add_argument("--horizon", type=float, default=3000.0)
    ap.add_argument("--short", type=float, default=2.0)
    ap.add_argument("--methods", default="LSODA,BDF", help="scipy methods to try (--library)")
    ap.add_argument("--cap", type=float, default=120.0, help="wall-time cap per scipy run")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, no scipy")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start "
          "(a shared machine: figures are indicative)")
    if args.library:
        library_section(args)
    else:
        cli_section(args)


if __name__ == "__main__":
    main()

"""Throughput of the vectorized linear simulators (a script, not a test).

Run ``python benchmarks/bench_linear_sim.py`` (``--quick`` for a smaller smoke run).

0. The machine's memory bandwidth, measured in this run: a STREAM triad
   ``a = b + s c`` and copy, in numba (one pass) and numpy, on arrays far larger than
   the last-level cache (3 x 512 MiB), and the same triad on arrays the size of the
   10^6-ring's state (what that simulation can at best stream if it stays in cache).
1. A 10,000-agent ring (a built :class:`~zihdesign.graph.Graph`, validated once), r = 3
   (the AUV A of Section V-B, k = (-0.25, 0)), 10,000 attempts, ``record="summary"``: agent-steps per second of
   :func:`simulate_zih_canonical` with ``backend="auto"`` (the fused compiled kernel with
   the ring stencil), with ``backend="numpy"`` (the reference, and the default before
   issue 15), the per-run compiled kernel (``backend="numba"`` before issue 15), and a
   plain hand-vectorized numpy loop of the same protocol (written below), under no DoS
   (every attempt does the full work) and under ~5% random DoS. Target: >= 1.5e8
   agent-steps/s (issue 15; it was 5e7).
2. The same on a 10^6-agent ring (1,000 attempts), with the fused kernel's CSR product
   besides its stencil, and the limit: bandwidth / bytes per agent-step (48 B for the
   stencil, 88 B for CSR; the count is in ``zihdesign/sim/_kernel.py``). Target: >= 50 %
   of the limit (issue 15).
3. A 1,000-run Monte-Carlo of the AUV K = 1 design (c = 0.015, gamma1 = 0.9925,
   beta0 = 130 so that beta0 > max_i |h_i(0)| / (K + 1/2) = 127.3), 4,000 attempts per
   run under ~95% DoS (attack durations U{0..95} alternating with free stretches
   U{0..5}, as in Section V), all runs in one batched call. Target: < 3 s.
4. The Laplacian check of the engines (:func:`zihdesign.graph.validate_laplacian`) on a
   10^6-agent ring and a 10^6-agent random geometric graph (unit square, radius 0.0031,
   average degree ~30; built with scipy's cKDTree: ``family`` refuses its 1.5e7 edges
   under the default budget), given as a built :class:`zihdesign.graph.Graph` (valid by
   construction: taken as it is) and as its CSR Laplacian (checked in full: symmetry,
   signs, row sums). Issue 15 measured 0.29 s on the ring and 3.7 s on the random
   graph, paid at every simulation even for a Graph.

Times are medians of several repetitions (wall clock, ``time.perf_counter``); peak
memory is measured in a separate, untimed call with ``tracemalloc`` (numpy reports its
buffers to it), and the process's peak RSS is printed at the end. The compiled kernels
are called once before timing (compilation or loading from numba's cache is not timed).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from zihdesign.graph import Graph, validate_laplacian
from zihdesign.sim import simulate_zih_canonical

#: Bytes per agent-step the fused kernel must move (see zihdesign/sim/_kernel.py): h read
#: and written, the slot of the one non-zero gain read, the oldest slot written, chi(j)
#: read, chi(j+1) written; the CSR path also reads a row's int32 indices and float64
#: values (3 entries a row on a ring) and its int32 row pointer (the kernel narrows a
#: Graph's int64 index arrays to int32 when they fit).
BYTES_STENCIL = 16 + 8 + 8 + 8 + 8
BYTES_CSR_RING = BYTES_STENCIL + 3 * (4 + 8) + 4

A_AUV = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.216, -1.502, 2.286]])
A_COEF = -A_AUV[2]  # a = (a_1, a_2, a_3): last row of A is [-a_1, -a_2, -a_3]
K_GAIN = np.array([-0.25, 0.0])
X0_AUV = np.array(
    [
        [57.55, 181.56, 113.06],
        [96.21, 32.08, 180.69],
        [26.76, 75.41, 197.66],
        [71.21, 118.11, 79.59],
        [108.91, 50.44, 19.41],
    ]
)


def star_laplacian() -> np.ndarray:
    """Agent 1 linked to agents 2..5 (lambda_2 = 1, lambda_N = 5)."""
    lap = np.zeros((5, 5))
    lap[0, 1:] = lap[1:, 0] = -1.0
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return lap


def dos_pattern(
    rng: np.random.Generator, runs: int, steps: int, attack_max: int = 95, free_max: int = 5
) -> np.ndarray:
    """``(runs, steps+1)`` success flags: attacks of U{0..attack_max} attempts
    alternating with free stretches of U{0..free_max} attempts, vectorized over runs."""
    n = steps + 1
    pairs = 2 * n // max(1, (attack_max + free_max) // 2) + 16
    while True:
        dur = np.empty((runs, 2 * pairs), dtype=np.int64)
        dur[:, 0::2] = rng.integers(0, attack_max + 1, size=(runs, pairs))
        dur[:, 1::2] = rng.integers(0, free_max + 1, size=(runs, pairs))
        ends = np.cumsum(dur, axis=1)
        if np.all(ends[:, -1] >= n):
            break
        pairs *= 2
    # Segment index of attempt t = number of segment ends <= t; even index = attack.
    marks = np.zeros((runs, n + 1), dtype=np.int64)
    np.add.at(marks, (np.repeat(np.arange(runs), ends.shape[1]), np.minimum(ends, n).ravel()), 1)
    segment = np.cumsum(marks, axis=1)[:, :n]
    success = (segment % 2) == 1
    success[:, 0] = True  # v_0 = 0
    return success


def naive_zih(
    lap: Any, x0: np.ndarray, success: np.ndarray, *, T: float, c: float, gamma1: float,
    beta0: float, K: int,
) -> np.ndarray:  # fmt: skip
    """The same protocol written the obvious way: u of (101) applied to (99)."""
    r = x0.shape[1]
    A = np.zeros((r, r))
    A[:-1, 1:] = np.eye(r - 1)
    A[-1] = -A_COEF
    kfull = np.r_[K_GAIN, 1.0]
    x = x0.copy()
    chi = np.zeros(x0.shape[0])
    beta = beta0
    for k in range(success.shape[0] - 1):
        h = x @ kfull
        u = -(x[:, 1:] @ K_GAIN) + x @ A_COEF + h
        if success[k]:
            u -= c * T * (lap @ chi)
        x = x @ A.T
        x[:, -1] += u
        if success[k + 1]:
            nu = (x @ kfull - chi) / beta
            delta = np.sign(nu) * np.minimum(K, np.floor(np.abs(nu) + 0.5))
            chi = chi + beta * delta
            beta *= gamma1
    return x


def median_time(fn: Callable[[], Any], reps: int) -> tuple[float, list[float], Any]:
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def peak_traced(fn: Callable[[], Any]) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def bandwidth(n: int, reps: int) -> dict[str, float]:
    """Best-of-reps GB/s of STREAM kernels on float64 arrays of n elements."""
    import numba

    @numba.njit(nogil=True)
    def triad(a: np.ndarray, b: np.ndarray, c: np.ndarray, s: float) -> None:
        for i in range(a.shape[0]):
            a[i] = b[i] + s * c[i]

    @numba.njit(nogil=True)
    def copy(a: np.ndarray, b: np.ndarray) -> None:
        for i in range(a.shape[0]):
            a[i] = b[i]

    a = np.zeros(n)
    b = np.ones(n)
    c = np.full(n, 2.0)
    triad(a, b, c, 3.0)  # compile, and touch every page
    copy(a, b)
    out = {}
    # STREAM's count: 24 B per element for the triad, 16 for a copy (no write-allocate)
    cases = (
        ("numba triad", lambda: triad(a, b, c, 3.0), 24),
        ("numba copy", lambda: copy(a, b), 16),
        ("numpy copy", lambda: np.copyto(a, b), 16),
        # two passes: c*s into a (16 B), then a + b into a (24 B)
        ("numpy triad", lambda: np.add(np.multiply(c, 3.0, out=a), b, out=a), 40),
    )
    for name, fn, nbytes in cases:
        best = min(median_time(fn, 1)[0] for _ in range(reps))
        out[name] = nbytes * n / best / 1e9
    return out


def kernel_path(lap: Any, x0: np.ndarray, success: np.ndarray, path: str, **kw: Any) -> Any:
    """One compiled path of the engine, forced (``sim._kernel.zih_kernel_final``)."""
    from zihdesign.protocol import log_zoom_rate
    from zihdesign.sim._kernel import zih_kernel_final
    from zihdesign.sim._linear_loop import _resolution_nmax

    L = validate_laplacian(lap).matrix
    lg = log_zoom_rate(kw["one_minus_gamma1"])
    X0 = x0[None]
    nmax = _resolution_nmax((X0 @ np.r_[K_GAIN, 1.0]).T, kw["beta0"], lg, kw["K"], False)
    return zih_kernel_final(K_GAIN, L, kw["c"] * kw["T"], lg, kw["beta0"], kw["K"],
                            success[None], X0, False, nmax, 1e150, None, path=path)


def random_geometric(n: int, radius: float, seed: int) -> Graph:
    """n points uniform in the unit square, linked within ``radius`` (scipy's cKDTree)."""
    from scipy.spatial import cKDTree

    pts = np.random.default_rng(seed).random((n, 2))
    pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    adj = sp.csr_array((np.ones(2 * i.size), (np.r_[i, j], np.r_[j, i])), shape=(n, n))
    return Graph.from_adjacency(adj)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    quick = args.quick
    n_agents, steps_ring = (1_000, 1_000) if quick else (10_000, 10_000)
    n_big, steps_big = (100_000, 100) if quick else (1_000_000, 1_000)
    runs_mc, steps_mc = (100, 1_000) if quick else (1_000, 4_000)
    reps = max(1, args.reps)
    rng = np.random.default_rng(20240712)
    rows: list[tuple[str, str, str, str]] = []

    # ---------------------------------------------------------------- 0. bandwidth
    big = (1 << 23) if quick else (1 << 26)  # 64 MiB or 512 MiB per array (L3: 480 MiB)
    bw_far = bandwidth(big, reps)
    # three arrays of 2 N: 48 N bytes, the big ring's working set (its five vectors of N
    # plus the ring buffer's third slot)
    bw_near = bandwidth(2 * n_big, reps)
    bw = max(bw_far.values())
    bw_cache = max(bw_near.values())
    for label, fig, size in (("out of cache", bw_far, big), ("ring-sized", bw_near, 2 * n_big)):
        rows.append((f"bandwidth, 3 arrays of {size} float64 ({label})", "STREAM kernels",
                     ", ".join(f"{k} {v:.1f}" for k, v in fig.items()) + " GB/s", ""))  # fmt: skip

    def ring_case(n: int, steps: int, slow_reps: int, anchor_steps: int) -> float:
        """Rows of one ring size; returns the fused kernel's agent-steps/s without DoS.

        The ring is a built Graph, as a big graph is given in practice (from a family,
        edges or networkx): validated once, when built, and taken as it is by the
        engine; ``slow_reps`` repetitions of the slower implementations, the plain
        loop timed on the first ``anchor_steps`` attempts.
        """
        graph = Graph.from_edges([(i, i % n + 1) for i in range(1, n + 1)])
        lap = graph.laplacian
        lam2 = 2.0 - 2.0 * np.cos(2.0 * np.pi / n)
        c, T, eps0 = 0.2, 1.0, 0.5
        omg = (1.0 - eps0) * c * T * lam2  # gamma1 = 1 - (1 - eps0) c T lambda_2 (Thm 2)
        x0 = rng.uniform(0.0, 200.0, size=(n, 3))
        kw = dict(T=T, c=c, gamma1=1.0 - omg, one_minus_gamma1=omg, beta0=200.0, K=1600)
        patterns = {
            "no DoS": np.ones(steps + 1, dtype=bool),
            "~5% DoS": np.r_[True, rng.random(steps) > 0.05],
        }
        agent_steps = n * steps
        fused_rate = 0.0

        def rate(t: float) -> str:
            return f"{t:.3f} s  ({agent_steps / t:.3g} agent-steps/s)"

        for label, succ in patterns.items():

            def sim(backend: str, succ: np.ndarray = succ) -> Any:
                return simulate_zih_canonical(A_COEF, K_GAIN, graph, success=succ, x0=x0,
                                              record="summary", backend=backend, **kw)  # fmt: skip

            sim("auto")  # compile or load the kernels: not timed
            kernel_path(lap, x0, succ, "loop", **kw)
            t_ours, times, res = median_time(lambda: sim("auto"), reps)
            mem = peak_traced(lambda: sim("auto"))
            rows.append((f"ring N={n}, {steps} att., {label}",
                         "simulate_zih_canonical, backend='auto' (fused, stencil)",
                         f"{rate(t_ours)}, best {agent_steps / min(times):.3g}",
                         f"{mem:.1f} MiB"))  # fmt: skip
            if label == "no DoS":
                fused_rate = agent_steps / t_ours
                t_csr, _, _ = median_time(lambda s=succ: kernel_path(lap, x0, s, "fused-csr", **kw),
                                          slow_reps)  # fmt: skip
                rows.append(("", "fused kernel, CSR product (forced)", rate(t_csr), ""))
            t_loop, _, _ = median_time(lambda s=succ: kernel_path(lap, x0, s, "loop", **kw),
                                       slow_reps)  # fmt: skip
            rows.append(("", "per-run kernel (backend='numba' before)", rate(t_loop), ""))
            t_np, _, res_np = median_time(lambda: sim("numpy"), slow_reps)
            rows.append(("", "backend='numpy' (the reference)", rate(t_np), ""))
            same = all(np.array_equal(getattr(res, f), getattr(res_np, f), equal_nan=True)
                       for f in ("final_state", "final_h", "final_chi", "final_beta",
                                 "max_quantizer_argument", "quantizer_saturations"))  # fmt: skip

            # the plain loop (~300 B per agent-step, ~15 numpy calls per attempt) on the
            # first anchor_steps attempts only: on the 10^6 ring all of them take minutes
            sub = succ[: anchor_steps + 1]

            def plain(sub: np.ndarray = sub) -> np.ndarray:
                return naive_zih(lap, x0, sub, T=T, c=c, gamma1=1.0 - omg, beta0=200.0,
                                 K=1600)  # fmt: skip

            t_plain, _, x_plain = median_time(plain, slow_reps)
            t_plain *= steps / anchor_steps  # per attempt, scaled to the whole horizon
            note = "" if anchor_steps == steps else f" (timed on {anchor_steps} att.)"
            rows.append(("", f"plain numpy loop (anchor){note}", rate(t_plain), ""))
            ours_sub = res if anchor_steps == steps else sim("auto", sub)
            agree = float(np.max(np.abs(ours_sub.final_state[0] - x_plain)))
            rows.append(("", "  vs plain; vs numpy; bit-identical to numpy; max |x - x_plain|",
                         f"{t_plain / t_ours:.1f}x; {t_np / t_ours:.1f}x; {same}; {agree:.2e}",
                         f"saturations {int(res.quantizer_saturations[0])}"))  # fmt: skip
        return fused_rate

    # ---------------------------------------------------------------- 1. 10^4 ring
    rate_small = ring_case(n_agents, steps_ring, max(1, reps // 2), steps_ring)
    # ---------------------------------------------------------------- 2. 10^6 ring
    rate_big = ring_case(n_big, steps_big, 1, min(steps_big, 100))
    limit = bw * 1e9 / BYTES_STENCIL
    limit_cache = bw_cache * 1e9 / BYTES_STENCIL
    rows.append((f"limit, ring N={n_big}", f"{BYTES_STENCIL} B/agent-step (stencil)",
                 f"{limit:.3g} agent-steps/s at {bw:.1f} GB/s; fused reaches "
                 f"{rate_big / limit:.0%}", ""))  # fmt: skip
    rows.append(("", "  same, at the ring-sized arrays' bandwidth",
                 f"{limit_cache:.3g} at {bw_cache:.1f} GB/s; fused reaches "
                 f"{rate_big / limit_cache:.0%}", f"CSR: {BYTES_CSR_RING} B/agent-step"))  # fmt: skip

    # ---------------------------------------------------------------- 3. Monte-Carlo
    star = star_laplacian()
    succ_mc = dos_pattern(rng, runs_mc, steps_mc)
    mc_kw = dict(T=1.0, c=0.015, gamma1=0.9925, beta0=130.0, K=1)

    def monte_carlo() -> Any:
        return simulate_zih_canonical(
            A_COEF, K_GAIN, star, success=succ_mc, x0=X0_AUV, record="summary", **mc_kw
        )

    t_mc, times_mc, res_mc = median_time(monte_carlo, reps)
    mem_mc = peak_traced(monte_carlo)
    agg = res_mc.summary()["aggregate"]
    rows.append(
        (
            f"AUV K=1 Monte-Carlo {runs_mc} runs x {steps_mc} att.",
            "simulate_zih_canonical (batched)",
            f"{t_mc:.3f} s  (min {min(times_mc):.3f}, max {max(times_mc):.3f})",
            f"{mem_mc:.1f} MiB",
        )
    )
    rows.append(
        (
            "",
            "  DoS fraction; max losses; saturating runs",
            f"{agg['mean_dos_fraction']:.3f}; {agg['max_consecutive_losses']}; "
            f"{agg['runs_with_saturation']}",
            f"worst error {agg['worst_final_consensus_error']:.3g}",
        )
    )

    # ---------------------------------------------------------------- 4. Laplacian check
    n_val = 100_000 if quick else 1_000_000
    ring = Graph.from_edges([(i, i % n_val + 1) for i in range(1, n_val + 1)])
    t0 = time.perf_counter()
    rgg = random_geometric(n_val, 0.01 if quick else 0.0031, seed=7)
    t_build = time.perf_counter() - t0
    for name, g in ((f"ring N={n_val}", ring),
                    (f"random geometric N={n_val}, {g_deg(rgg):.1f} avg. degree", rgg)):  # fmt: skip
        for label, value in (("Graph (as built)", g), ("CSR array (full check)", g.laplacian)):
            t_val, _, _ = median_time(lambda value=value: validate_laplacian(value),
                                      reps if label[0] == "G" else max(1, reps // 2))  # fmt: skip
            rows.append((f"validate_laplacian, {name}" if label[0] == "G" else "", label,
                         f"{t_val * 1e3:.3f} ms", ""))  # fmt: skip
    rows.append(("", "  (building the random graph: cKDTree + Graph.from_adjacency)",
                 f"{t_build:.1f} s", ""))  # fmt: skip

    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    head = ("case", "implementation", f"median of {reps} (wall)", "peak traced")
    widths = [max(w, len(h)) for w, h in zip(widths, head, strict=True)]
    print(" | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    print("-+-".join("-" * w for w in widths))
    for row in rows:
        print(" | ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS of this process: {rss:.0f} MiB; numpy {np.__version__}")
    if quick:
        print("targets: not judged on a --quick run")
        return 0
    frac = rate_big / limit
    print(f"targets: ring 1e4 >= 1.5e8 agent-steps/s: {rate_small >= 1.5e8} ({rate_small:.3g}); "
          f"ring 1e6 >= 50% of the bandwidth limit: {frac >= 0.5} ({frac:.0%} of {limit:.3g}); "
          f"Monte-Carlo < 3 s: {t_mc < 3.0} ({t_mc:.2f} s)")
    return 0


def g_deg(g: Graph) -> float:
    """Average degree."""
    return 2.0 * g.n_edges / g.n


if __name__ == "__main__":
    raise SystemExit(main())

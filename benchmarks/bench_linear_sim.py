"""Throughput of the vectorized linear simulators (a script, not a test).

Run ``python benchmarks/bench_linear_sim.py`` (``--quick`` for a smaller smoke run).

1. A 10,000-agent ring, r = 3 (the AUV A of Section V-B, k = (-0.25, 0)), 10,000
   attempts, ``record="summary"``: agent-steps per second of
   :func:`simulate_zih_canonical`, side by side with a plain hand-vectorized numpy loop
   of the same protocol (written below), under no DoS (every attempt does the full
   work) and under ~5% random DoS. Target: >= 5e7 agent-steps/s.
2. A 1,000-run Monte-Carlo of the AUV K = 1 design (c = 0.015, gamma1 = 0.9925,
   beta0 = 130 so that beta0 > max_i |h_i(0)| / (K + 1/2) = 127.3), 4,000 attempts per
   run under ~95% DoS (attack durations U{0..95} alternating with free stretches
   U{0..5}, as in Section V), all runs in one batched call. Target: < 3 s.
3. The Laplacian check of the engines (:func:`zihdesign.graph.validate_laplacian`) on a
   10^6-agent ring, given as a built :class:`zihdesign.graph.Graph` (valid by
   construction: taken as it is) and as its CSR Laplacian (checked in full: symmetry,
   signs, row sums). Issue 15 measured the symmetry check alone at 0.29 s.

Times are medians of several repetitions (wall clock, ``time.perf_counter``); peak
memory is measured in a separate, untimed call with ``tracemalloc`` (numpy reports its
buffers to it), and the process's peak RSS is printed at the end.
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


def ring_laplacian(n: int) -> sp.csr_array:
    """Laplacian of the n-cycle, built directly in CSR."""
    i = np.arange(n)
    rows = np.r_[i, i, i]
    cols = np.r_[i, (i + 1) % n, (i - 1) % n]
    vals = np.r_[np.full(n, 2.0), -np.ones(n), -np.ones(n)]
    return sp.csr_array((vals, (rows, cols)), shape=(n, n))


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    n_agents, steps_ring = (1_000, 1_000) if args.quick else (10_000, 10_000)
    runs_mc, steps_mc = (100, 1_000) if args.quick else (1_000, 4_000)
    reps = max(1, args.reps)
    rng = np.random.default_rng(20240712)
    rows: list[tuple[str, str, str, str]] = []

    # ---------------------------------------------------------------- 1. the ring
    lap = ring_laplacian(n_agents)
    lam2 = 2.0 - 2.0 * np.cos(2.0 * np.pi / n_agents)
    c, T, eps0 = 0.2, 1.0, 0.5
    omg = (1.0 - eps0) * c * T * lam2  # gamma1 = 1 - (1 - eps0) c T lambda_2, Theorem 2
    x0 = rng.uniform(0.0, 200.0, size=(n_agents, 3))
    ring_kw = dict(T=T, c=c, gamma1=1.0 - omg, one_minus_gamma1=omg, beta0=200.0, K=1600)
    patterns = {
        "no DoS": np.ones(steps_ring + 1, dtype=bool),
        "~5% DoS": np.r_[True, rng.random(steps_ring) > 0.05],
    }
    agent_steps = n_agents * steps_ring
    for label, succ in patterns.items():

        def ours(succ: np.ndarray = succ) -> Any:
            return simulate_zih_canonical(
                A_COEF, K_GAIN, lap, success=succ, x0=x0, record="summary", **ring_kw
            )

        t_ours, _, res = median_time(ours, reps)
        mem = peak_traced(ours)
        rows.append(
            (
                f"ring N={n_agents}, {steps_ring} att., {label}",
                "simulate_zih_canonical",
                f"{t_ours:.3f} s  ({agent_steps / t_ours:.3g} agent-steps/s)",
                f"{mem:.1f} MiB",
            )
        )

        def plain(succ: np.ndarray = succ) -> np.ndarray:
            return naive_zih(lap, x0, succ, T=T, c=c, gamma1=1.0 - omg, beta0=200.0, K=1600)

        t_plain, _, x_plain = median_time(plain, max(1, reps // 2))
        mem_plain = peak_traced(plain)
        rows.append(
            (
                "",
                "plain numpy loop",
                f"{t_plain:.3f} s  ({agent_steps / t_plain:.3g} agent-steps/s)",
                f"{mem_plain:.1f} MiB",
            )
        )
        agree = float(np.max(np.abs(res.final_state[0] - x_plain)))
        rows.append(
            (
                "",
                "  speed-up; max |x_ours - x_plain|",
                f"{t_plain / t_ours:.2f}x; {agree:.2e}",
                f"saturations {int(res.quantizer_saturations[0])}",
            )
        )

    # ---------------------------------------------------------------- 2. Monte-Carlo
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

    # ---------------------------------------------------------------- 3. Laplacian check
    n_big = 100_000 if args.quick else 1_000_000
    ring = Graph.from_edges([(i, i % n_big + 1) for i in range(1, n_big + 1)])
    ring_csr = ring.laplacian
    for label, value in (("Graph (as built)", ring), ("CSR array (full check)", ring_csr)):
        t_val, _, _ = median_time(lambda value=value: validate_laplacian(value), reps)
        rows.append((f"validate_laplacian, ring N={n_big}" if label[0] == "G" else "", label,
                     f"{t_val * 1e3:.3f} ms", ""))  # fmt: skip

    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    head = ("case", "implementation", f"median of {reps} (wall)", "peak traced")
    widths = [max(w, len(h)) for w, h in zip(widths, head, strict=True)]
    print(" | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    print("-+-".join("-" * w for w in widths))
    for row in rows:
        print(" | ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS of this process: {rss:.0f} MiB; numpy {np.__version__}")
    target_ring = agent_steps / t_ours >= 5e7 if not args.quick else True
    target_mc = t_mc < 3.0 if not args.quick else True
    print(f"targets: ring >= 5e7 agent-steps/s: {target_ring}; Monte-Carlo < 3 s: {target_mc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

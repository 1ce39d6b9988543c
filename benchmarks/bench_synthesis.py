"""Synthesis benchmarks (issue 2 targets), run as a script on the 2-core machine.

* one synthesis for N = 5 (Theorem 1, K = 1): target < 0.5 s
* the Pareto table K = 1..16 for N = 5: target < 5 s
* spectrum + synthesis for a 100,000-agent ring and a 316 x 316 grid: target < 30 s each
* the closed-form Theorem 1 frontier beside its anchor, the cvxpy + Clarabel bisection
  it replaced (kept as the cross-check), on the same graph in the same run

Reports medians over repetitions and peak memory (tracemalloc), and checks every
design against the certificate and the frontier against the convex program.

    python benchmarks/bench_synthesis.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

from zihdesign.graph import family
from zihdesign.synthesis import ClosedForm1, Theorem1Frontier, pareto_table, synthesize


def timed(fn, repeat):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def peak_mib(fn):
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    star = family("star", 5).spectrum()
    rows = []

    med, s = timed(lambda: synthesize(star, theorem="1", T=0.05, C_h=45, K=1), args.repeat)
    assert s.certificate.certified
    rows.append(
        ("synthesis N=5, Thm 1, K=1", med, 0.5, f"gamma1 = 1 - {s.parameters.one_minus_gamma1:.6g}")
    )

    args5 = (5, 1.0, 5.0, 4.0, 0.05)
    for K in (1, 10, 1600):
        med_cf, (_, dc) = timed(lambda K=K: ClosedForm1(*args5).frontier(K), args.repeat)
        med_cv, (_, dv) = timed(lambda K=K: Theorem1Frontier(*args5).min_gamma1(K), args.repeat)
        rows.append(
            (
                f"Thm 1 frontier N=5, K={K}: closed form",
                med_cf,
                0.5,
                f"anchor cvxpy bisection {med_cv:.3f} s ({med_cv / med_cf:.0f}x), "
                f"rel. diff {abs(dv / dc - 1):.1e}",
            )
        )

    med, t = timed(lambda: pareto_table(star, theorem="1", T=0.05, C_h=45, K_max=16), args.repeat)
    rows.append(("Pareto table N=5, K=1..16", med, 5.0, f"K=16: gamma1 = {t.rows[-1].gamma1:.6g}"))

    for name, build in (
        ("ring N=100000", lambda: family("ring", 100_000)),
        ("grid 316x316", lambda: family("grid", [316, 316])),
    ):

        def job(build=build):
            spec = build().spectrum()
            return spec, synthesize(spec, theorem="1", T=1.0, C_h=1.0, K=1)

        med, (spec, s) = timed(job, max(1, args.repeat // 2))
        fr = Theorem1Frontier(
            spec.n, spec.lambda2_bounds[0], spec.lambda_max_bounds[1], spec.max_degree, 1.0
        )
        # the design keeps the default margin: compare with the convex program's supremum
        rel = abs(s.parameters.one_minus_gamma1 / fr.min_gamma1(1)[1] - 1)
        assert s.certificate.certified
        rows.append(
            (
                f"spectrum + synthesis, {name}",
                med,
                30.0,
                f"lambda2 = {spec.lambda2:.6e}, 1 - gamma1 = {s.parameters.one_minus_gamma1:.6e} "
                f"(below the cvxpy supremum by {rel:.1e}: the margin), peak {peak_mib(job):.0f} MiB",
            )
        )

    print(f"{'benchmark':<42} {'median s':>9} {'target s':>9}  result")
    for name, med, target, note in rows:
        flag = "ok" if med < target else "SLOW"
        print(f"{name:<42} {med:>9.3g} {target:>9.1f}  {flag}  {note}")


if __name__ == "__main__":
    main()

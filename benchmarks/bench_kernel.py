"""The compiled kernel against the numpy engine on the AUV K = 1 Monte-Carlo (a script).

Run ``python benchmarks/bench_kernel.py`` (``--runs``/``--steps`` to change the size;
default 1,000 runs x 4,000 attempts of ``examples/auv_k1.toml``: its synthesized
design, its initial box and its sustained ~95 % DoS, drawn as ``zihdesign simulate``
draws them). Three ways to run the same final-only Monte-Carlo (``record="summary"``):

1. today's CLI path: chunks of 100 runs, one numpy-engine call per chunk;
2. one batched numpy call over all runs;
3. the compiled kernel (``backend="numba"``), one run at a time in compiled code.

Each is timed (wall clock and process CPU time, best of ``--repeat``); the kernel's
first call in this process is timed separately, as it includes loading (or, on a fresh
install, compiling) the machine code. The three results are checked to be identical
field by field before anything is printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zihdesign as z  # noqa: E402
from zihdesign.sim import LinearSimulation, simulate_zih_linear  # noqa: E402


def setup(runs: int, steps: int) -> tuple[Any, dict[str, Any]]:
    design = z.design(ROOT / "examples" / "auv_k1.toml")
    problem = design.problem
    p = design.parameters
    T = p.T
    success = problem.dos.sample_batch(runs, steps + 1, T=T, rng=np.random.default_rng([1, 0]))
    x0 = problem.initial.draw(problem.graph.n, runs, np.random.default_rng([0, 1]))
    kw = dict(
        canonical=problem.canonical,
        k=p.k,
        laplacian=problem.graph.laplacian,
        T=T,
        c=p.c,
        gamma1=p.gamma1,
        one_minus_gamma1=p.one_minus_gamma1,
        beta0=p.beta0,
        K=p.K,
        record="summary",
    )
    return (success, x0), kw


def timed(fn) -> tuple[float, float, Any]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def best(fn, repeat: int) -> tuple[float, float, Any]:
    runs = [timed(fn) for _ in range(repeat)]
    return min(r[0] for r in runs), min(r[1] for r in runs), runs[-1][2]


def same(a: LinearSimulation, b: LinearSimulation) -> None:
    for f in dataclasses.fields(LinearSimulation):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=f.name)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    (success, x0), kw = setup(args.runs, args.steps)
    runs = args.runs

    def chunked() -> LinearSimulation:
        parts = [
            simulate_zih_linear(x0_user=x0[a : a + 100], success=success[a : a + 100], **kw)
            for a in range(0, runs, 100)
        ]
        return LinearSimulation.concat(parts, batched=True)

    def batched() -> LinearSimulation:
        return simulate_zih_linear(x0_user=x0, success=success, **kw)

    def kernel() -> LinearSimulation:
        return simulate_zih_linear(x0_user=x0, success=success, backend="numba", **kw)

    first = timed(lambda: simulate_zih_linear(
        x0_user=x0[:1], success=success[:1], backend="numba", **kw))  # fmt: skip
    rows = [
        ("CLI path: 100-run numpy chunks", best(chunked, args.repeat)),
        ("one batched numpy call", best(batched, args.repeat)),
        ("compiled kernel (backend='numba')", best(kernel, args.repeat)),
    ]
    ref = rows[0][1][2]
    for _, (_, _, res) in rows[1:]:
        same(ref, res)
    print(f"AUV K = 1 (examples/auv_k1.toml), {runs} runs x {args.steps} attempts, "
          f"record='summary'; results identical field by field")  # fmt: skip
    print(f"kernel first call (load or compile, 1 run): {first[0]:.3f} s wall")
    print(f"{'path':36s} {'wall s':>8s} {'CPU s':>8s} {'runs/s':>10s} {'vs CLI':>7s}")
    cli_cpu = rows[0][1][1]
    for name, (wall, cpu, _) in rows:
        print(f"{name:36s} {wall:8.3f} {cpu:8.3f} {runs / wall:10.0f} {cli_cpu / cpu:6.1f}x")


if __name__ == "__main__":
    main()

"""Monte-Carlo throughput and peak memory of the AUV design: CLI path, kernel, campaign.

Run ``python benchmarks/bench_campaign.py`` (``--quick`` for the 1,000 x 4,000 size
only). For each size (runs x attempts of examples/auv_k1.toml under its ~95 % sustained
DoS) three ways are measured side by side, each in a fresh process so that its peak
memory is its own:

* ``cli``: today's ``zihdesign simulate SPEC --runs R --steps S --record final`` path:
  the function the command calls, :func:`zihdesign.simulate` (runs chunked by 100 in
  numpy, all DoS patterns drawn at once), timed without the synthesis (the design is
  made first), with the process's peak RSS;
* ``kernel``: the numba kernel in one process (``simulate_zih_linear(...,
  backend="numba", record="summary")``), runs in chunks of ``--chunk`` with each chunk's
  DoS patterns drawn just before it (memory O(chunk x steps), never O(runs x steps));
  time of the simulation loop only (the design is made first, the kernel compiled by a
  warm-up call), peak RSS of the process (``resource.getrusage``);
* ``serial``: :func:`zihdesign.campaign` with ``workers=1``, in this process: the
  campaign's whole work (each run's own streams, the compiled one-run DoS sampler, the
  kernel with the time to consensus tracked, a Parquet file per chunk) on one core, the
  "one" of the issue's "2 workers >= 1.7x one";
* ``campaign``: :func:`zihdesign.campaign` on a LocalCluster of 2 single-threaded
  worker processes made here (127.0.0.1) and passed as ``scheduler=``, so that after the
  campaign the workers' own peak RSS can be read (``getrusage`` on each worker through
  ``Client.run``); time of the campaign call after a tiny warm-up campaign on the same
  workers (timed apart: imports, machine code, the Problem), peak RSS of the driver and
  of each worker.

Every figure is printed beside its anchor from issue 12 (measured on this machine before
the kernel: CLI 17.8 s for 1,000 x 40,000 and 178 s, 7.2 GB peak for 10,000 x 40,000;
1,000 x 4,000: kernel 0.078 s against 1.21 s CPU for the CLI's chunked path) and the
targets (kernel >= 10x the CLI path per core; 2 workers >= 1.7x one; 10,000 x 40,000
under 1 GB in the driver and in each worker). The machine's 2 cores may be shared: the
wall times are what this run saw, not a controlled measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SPEC = ROOT / "examples" / "auv_k1.toml"
SIZES = [(1_000, 4_000), (10_000, 40_000)]
MODES = ("cli", "kernel", "serial", "campaign")
#: issue 12's anchors, seconds (None: not measured there)
ANCHORS = {
    (1_000, 4_000): {"cli": 1.21, "kernel": 0.078},
    (1_000, 40_000): {"cli": 17.8},
    (10_000, 40_000): {"cli": 178.0},
}
ANCHOR_PEAK = {(10_000, 40_000): {"cli": 7.2e9}}
MiB = 2**20


def _peak_self() -> int:
    """This process's peak RSS in bytes (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _worker_peak() -> int:  # runs inside a Dask worker (Client.run)
    import resource as r

    return r.getrusage(r.RUSAGE_SELF).ru_maxrss * 1024


def _cpu_self() -> float:  # also inside a worker: user + system CPU seconds so far
    import resource as r

    u = r.getrusage(r.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def run_kernel(runs: int, steps: int, chunk: int) -> dict:
    import numpy as np

    from zihdesign.sim import simulate_zih_linear
    from zihdesign.workflow._make import synthesized_design
    from zihdesign.workflow._problem import as_problem

    problem = as_problem(str(SPEC))
    p = synthesized_design(problem).parameters
    n = problem.graph.n
    kw = dict(T=p.T, c=p.c, gamma1=p.gamma1, one_minus_gamma1=p.one_minus_gamma1,
              beta0=p.beta0, K=p.K, record="summary", backend="numba")

    def one_chunk(size, seq):
        rng = np.random.default_rng(seq)
        x0 = problem.initial.draw(n, size, rng)
        success = problem.dos.sample_batch(size, steps + 1, T=p.T, rng=rng)
        return simulate_zih_linear(problem.canonical, p.k, problem.graph.laplacian,
                                   x0_user=x0, success=success, **kw)

    one_chunk(2, np.random.SeedSequence(99))  # compile (or load the cache) untimed
    seqs = np.random.SeedSequence(0).spawn(-(-runs // chunk))
    t0 = time.perf_counter()
    reached = 0
    for i, seq in enumerate(seqs):
        size = min(chunk, runs - i * chunk)
        reached += int(np.sum(one_chunk(size, seq).consensus_reached))
    sec = time.perf_counter() - t0
    return {"seconds": sec, "peak_driver": _peak_self(), "reached": reached}


def run_serial(runs: int, steps: int, chunk: int) -> dict:
    import zihdesign as z

    with tempfile.TemporaryDirectory() as tmp:
        # the chunk size the campaign mode uses with 2 workers: the same files
        chunk = max(1, min(chunk, -(-runs // 8)))
        # compile (or load the cache) untimed
        z.campaign(str(SPEC), out=Path(tmp) / "warm", runs=2, steps=10, workers=1)
        cpu0 = _cpu_self()
        t0 = time.perf_counter()
        c = z.campaign(str(SPEC), out=Path(tmp) / "out", runs=runs, steps=steps, chunk=chunk,
                       workers=1)
        sec = time.perf_counter() - t0
        cpu = _cpu_self() - cpu0
        reached = _reached(c)
    return {"seconds": sec, "chunk_seconds": c.chunks.seconds, "peak_driver": _peak_self(),
            "reached": reached, "cpu_driver": cpu}


def run_campaign(runs: int, steps: int, chunk: int, workers: int) -> dict:
    from distributed import Client, LocalCluster

    import zihdesign as z

    with tempfile.TemporaryDirectory() as tmp, LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None, silence_logs=40,
    ) as lc, Client(lc) as client:
        # at least 4 chunks per worker: one chunk of all runs would keep one worker busy
        chunk = max(1, min(chunk, -(-runs // (4 * workers))))
        # warm the workers as the serial mode warms its process (imports, the kernels'
        # machine code, the Problem): timed apart, it is a campaign's fixed start-up cost
        t0 = time.perf_counter()
        z.campaign(str(SPEC), out=Path(tmp) / "warm", runs=4 * workers, steps=10, chunk=1,
                   scheduler=lc.scheduler_address)
        warm = time.perf_counter() - t0
        cpu_w0 = client.run(_cpu_self)
        cpu_d0 = _cpu_self()
        t0 = time.perf_counter()
        c = z.campaign(str(SPEC), out=Path(tmp) / "out", runs=runs, steps=steps, chunk=chunk,
                       scheduler=lc.scheduler_address)
        sec = time.perf_counter() - t0
        cpu_d = _cpu_self() - cpu_d0
        cpu_w = sorted(v - cpu_w0[k] for k, v in client.run(_cpu_self).items())
        peaks = sorted(client.run(_worker_peak).values())
        reached = _reached(c)
    # the chunks alone (the engine's own clock), without the driver's synthesis of the
    # design and the cluster's first contact
    return {"seconds": sec, "chunk_seconds": c.chunks.seconds, "peak_driver": _peak_self(),
            "peak_workers": peaks, "reached": reached, "warm_up": warm,
            "cpu_driver": cpu_d, "cpu_workers": cpu_w}


def _reached(c) -> int | None:
    try:
        return int(sum(e["zihdesign"]["consensus"] for e in c.summary_dict()["points"]
                       if e["zihdesign"]))
    except (KeyError, TypeError, AttributeError):
        return None


def run_cli(runs: int, steps: int) -> dict:
    import zihdesign as z
    from zihdesign.workflow._make import synthesized_design
    from zihdesign.workflow._problem import as_problem

    problem = as_problem(str(SPEC))
    d = synthesized_design(problem)
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    v = z.simulate(problem, design=d, runs=runs, steps=steps, record="final")
    sec, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    return {"seconds": sec, "cpu": cpu, "peak_driver": _peak_self(),
            "consensus_rate": v.summary().get("consensus_rate")}


def measure(mode: str, runs: int, steps: int, chunk: int, workers: int) -> dict:
    """One mode in a fresh interpreter (its peak memory is its own)."""
    cmd = [sys.executable, __file__, "--one", mode, "--runs", str(runs), "--steps", str(steps),
           "--chunk", str(chunk), "--workers", str(workers)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    if out.returncode:
        return {"error": (out.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _fmt_anchor(size, mode, sec, runs) -> str:
    a = ANCHORS.get(size, {}).get(mode)
    return f"(anchor {a:g} s, {runs / a:,.0f} runs/s)" if a else "(no anchor)"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,000 x 4,000 only")
    ap.add_argument("--large", action="store_true", help="10,000 x 40,000 only")
    ap.add_argument("--modes", default=",".join(MODES), help="comma-separated subset of "
                    + ", ".join(MODES))
    ap.add_argument("--chunk", type=int, default=1000,
                    help="runs per chunk (kernel; the campaign uses at most runs / (4 workers))")
    ap.add_argument("--workers", type=int, default=2, help="campaign workers")
    ap.add_argument("--json", type=Path, help="also write the figures to this file")
    ap.add_argument("--one", choices=MODES, help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one:  # a child: one measurement, one JSON line
        if args.one == "cli":
            res = run_cli(args.runs, args.steps)
        elif args.one == "kernel":
            res = run_kernel(args.runs, args.steps, args.chunk)
        elif args.one == "serial":
            res = run_serial(args.runs, args.steps, args.chunk)
        else:
            res = run_campaign(args.runs, args.steps, args.chunk, args.workers)
        print(json.dumps(res))
        return 0
    modes = [m for m in args.modes.split(",") if m]
    sizes = SIZES[:1] if args.quick else SIZES[1:] if args.large else SIZES
    table = []
    for runs, steps in sizes:
        row = {"runs": runs, "steps": steps}
        for mode in modes:
            res = measure(mode, runs, steps, args.chunk, args.workers)
            row[mode] = res
            if "error" in res:
                print(f"{runs:>6} x {steps:<6} {mode:<9} failed: {res['error']}", flush=True)
                continue
            sec = res["seconds"]
            peak = res["peak_driver"] / MiB
            extra = ""
            if "chunk_seconds" in res:
                extra += f", chunks alone {res['chunk_seconds']:.2f} s"
            if "cpu_driver" in res and "cpu_workers" not in res:
                extra += f", CPU {res['cpu_driver']:.2f} s"
            if "cpu_workers" in res:
                extra += (f", CPU s: driver {res['cpu_driver']:.2f}, workers "
                          + ", ".join(f"{w:.2f}" for w in res["cpu_workers"]))
            if "warm_up" in res:
                extra += f", workers' warm-up before it {res['warm_up']:.2f} s"
            if "peak_workers" in res:
                extra += ", workers " + ", ".join(f"{w / MiB:,.0f}" for w in res["peak_workers"])
                extra += " MiB"
            ap_ = ANCHOR_PEAK.get((runs, steps), {}).get(mode)
            peak_anchor = f" (anchor {ap_ / 2**30:.1f} GiB)" if ap_ else ""
            print(f"{runs:>6} x {steps:<6} {mode:<9} {sec:8.2f} s  {runs / sec:>10,.0f} runs/s "
                  f"{_fmt_anchor((runs, steps), mode, sec, runs)}  peak {peak:,.0f} MiB"
                  f"{peak_anchor}{extra}", flush=True)
        ok = {m: row[m] for m in modes if "error" not in row[m]}
        if "cli" in ok and "kernel" in ok:
            print(f"    kernel / CLI: {ok['cli']['seconds'] / ok['kernel']['seconds']:.1f}x "
                  "(target >= 10x per core)")
        if "serial" in ok and "campaign" in ok:
            one, two = ok["serial"], ok["campaign"]
            print(f"    campaign {args.workers} workers / 1 worker: "
                  f"{one['seconds'] / two['seconds']:.2f}x whole call, "
                  f"{one['chunk_seconds'] / two['chunk_seconds']:.2f}x chunks alone "
                  "(target >= 1.7x)")
        if "kernel" in ok and "campaign" in ok:
            print(f"    campaign ({args.workers} workers) / kernel in one process (batch "
                  f"DoS draws, no time to consensus): "
                  f"{ok['kernel']['seconds'] / ok['campaign']['seconds']:.2f}x")
        table.append(row)
    if args.json:
        args.json.write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

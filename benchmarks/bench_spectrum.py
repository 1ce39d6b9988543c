"""Spectra at a million agents (issue 15, item 1), beside scipy's eigsh, in one run.

Cases (each in a fresh subprocess, so peak RSS is the case's own):

* ring, N = 10^6;  grid 1000 x 1000;
* random geometric graph in the unit square, N = 10^5, radius 0.01 (average degree ~31);
* random geometric graph, N = 10^6, radius 0.0031 (average degree ~30).

For each: the graph's build time (not counted), ``Graph.spectrum()`` (the method it
picks, whether its enclosures are proofs, lambda2 and the relative width of its
enclosure), ``synthesize`` on it (Theorem 1, K = 1), and the peak RSS of the process.
Targets: spectrum under 30 s and the process under 4 GB. Anchors, in the same run, each
in its own subprocess stopped at ``--cap`` seconds: scipy ``eigsh`` shift-invert
(``sigma = -1e-6 lambda_N``, ``k = 2``: lambda2 is the second) and plain ``eigsh``
(``which = "SA"``, ``k = 2``); neither gives an enclosure.

    python benchmarks/bench_spectrum.py [--cap 120] [--only ring,grid,rgg1e5,rgg1e6]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "ring": ("ring N=1e6", "family('ring', 1_000_000)"),
    "grid": ("grid 1000x1000", "family('grid', [1000, 1000])"),
    "rgg1e5": ("RGG N=1e5 r=0.01", "family('random-geometric', 100_000, seed=0, radius=0.01)"),
    "rgg1e6": ("RGG N=1e6 r=0.0031",
               "family('random-geometric', 1_000_000, seed=0, radius=0.0031)"),
}

_CHILD = """
import json, resource, sys, time, warnings
sys.path.insert(0, {root!r})
warnings.simplefilter("ignore")
from zihdesign.graph import family
t = time.perf_counter(); g = {build}; build = time.perf_counter() - t
out = {{"build": build, "n": g.n, "edges": g.n_edges}}
if {mode!r} == "zihdesign":
    from zihdesign.synthesis import synthesize
    t = time.perf_counter(); s = g.spectrum(); out["spectrum"] = time.perf_counter() - t
    t = time.perf_counter()
    d = synthesize(s, theorem="1", T=1.0, C_h=1.0, K=1)
    out["synthesis"] = time.perf_counter() - t
    out.update(method=s.method, proven=s.proven, lambda2=s.lambda2,
               width=(s.lambda2_bounds[1] - s.lambda2_bounds[0]) / s.lambda2,
               lambda_max=s.lambda_max, lambda_max_hi=s.lambda_max_bounds[1],
               certified=d.certificate.certified)
else:
    import numpy as np, scipy.sparse.linalg as spla
    from threadpoolctl import threadpool_limits
    lap = g.laplacian.tocsc()
    v0 = np.random.default_rng(0).standard_normal(g.n)
    t = time.perf_counter()
    with threadpool_limits(1):
        if {mode!r} == "shift-invert":
            w = spla.eigsh(lap, k=2, sigma=-1e-6 * 2 * g.max_degree, which="LM", v0=v0,
                           return_eigenvectors=False)
        else:
            w = spla.eigsh(lap, k=2, which="SA", v0=v0, return_eigenvectors=False,
                           maxiter=100_000)
    out["spectrum"] = time.perf_counter() - t
    out["lambda2"] = float(sorted(w)[1])
out["rss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print("RESULT " + json.dumps(out))
"""


def run(case: str, mode: str, cap: float) -> dict:
    code = _CHILD.format(root=str(ROOT), build=CASES[case][1], mode=mode)
    t = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=cap)
    except subprocess.TimeoutExpired:
        return {"stopped": cap}
    wall = time.perf_counter() - t
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            d = json.loads(line[7:])
            d["wall"] = wall
            return d
    return {"error": (p.stderr.strip().splitlines() or ["no output"])[-1]}


def fmt_anchor(d: dict) -> str:
    if "stopped" in d:
        return f"> {d['stopped']:.0f} s (stopped)"
    if "error" in d:
        return f"failed: {d['error'][:60]}"
    return f"{d['spectrum']:.2f} s, {d['rss'] / 2**30:.2f} GB"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cap", type=float, default=120.0, help="seconds before an anchor is stopped")
    ap.add_argument("--only", default=",".join(CASES))
    ap.add_argument("--no-anchors", action="store_true")
    args = ap.parse_args()
    print(f"{'case':<20} {'spectrum':>9} {'target':>7} {'peak':>8} {'method':<12} result")
    for case in args.only.split(","):
        name = CASES[case][0]
        z = run(case, "zihdesign", max(args.cap, 600.0))
        if "spectrum" not in z:
            print(f"{name:<20} {fmt_anchor(z)}")
            continue
        ok_t = z["spectrum"] < 30
        ok_m = z["rss"] < 4 * 2**30
        flag = "met" if ok_t and ok_m and z["proven"] else "NOT MET"
        why = []
        if not ok_t:
            why.append(f"{z['spectrum'] / 30:.1f}x the 30 s")
        if not ok_m:
            why.append(f"{z['rss'] / 2**30:.1f} GB")
        if not z["proven"]:
            why.append("lambda2 lower end not proven")
        print(
            f"{name:<20} {z['spectrum']:>8.2f}s {'30 s':>7} {z['rss'] / 2**30:>6.2f}GB "
            f"{z['method']:<12} {flag}{' (' + ', '.join(why) + ')' if why else ''}; "
            f"lambda2 = {z['lambda2']:.9e} (enclosure {z['width']:.1e} rel.), lambda_N in "
            f"[{z['lambda_max']:.6g}, {z['lambda_max_hi']:.6g}], synthesis {z['synthesis']:.2f} s "
            f"(certified: {z['certified']}), build {z['build']:.2f} s, {z['edges']:,} edges"
        )
        if args.no_anchors:
            continue
        for mode in ("shift-invert", "plain"):
            a = run(case, mode, args.cap)
            extra = ""
            if "lambda2" in a:
                extra = f", lambda2 = {a['lambda2']:.9e} (rel. diff {abs(a['lambda2'] / z['lambda2'] - 1):.1e})"
                if "spectrum" in a:
                    extra += f"; zihdesign {a['spectrum'] / z['spectrum']:.1f}x faster"
            print(f"{'':<20}   anchor eigsh {mode:<12} {fmt_anchor(a)}{extra}")
    print(f"machine: peak RSS of this driver {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GB")


if __name__ == "__main__":
    main()

"""Start-up time of the CLI and of ``import zihdesign``, beside ``python -c "import numpy"``.

Issue 10's goal: ``zihdesign --help`` and ``certify`` of a linear spec are start-up bound by
numpy alone (``--help`` within 2x of importing numpy), and ``import zihdesign`` loads none of
cvxpy, casadi, sympy, scipy.stats or matplotlib.

Each figure is the median wall time of ``--repeat`` fresh interpreters (``python -m
zihdesign`` from a checkout's root, so the checkout's package is the one imported). The
anchor, ``python -c "import numpy"``, is measured in the same run. ``--before REF`` also
measures a git revision of this repository (checked out into a temporary worktree, removed
afterwards), e.g. ``--before cf9eb56`` for 0.1.0::

    python benchmarks/bench_startup.py --before cf9eb56
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("cvxpy", "casadi", "sympy", "scipy.stats", "matplotlib")


def _median_wall(cmd: list[str], cwd: Path, repeat: int, ok: tuple[int, ...] = (0,)) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
        times.append(time.perf_counter() - t0)
        if proc.returncode not in ok or "Traceback" in proc.stderr:
            raise SystemExit(f"{' '.join(cmd)} failed in {cwd}:\n{proc.stderr[-2000:]}")
    return statistics.median(times)


def _heavy_loaded(cwd: Path) -> list[str]:
    probe = (
        "import zihdesign, sys\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=cwd, capture_output=True, text=True, timeout=300
    )
    return [m for m in out.stdout.strip().split(",") if m]


def measure(checkout: Path, repeat: int) -> dict[str, float | list[str]]:
    py = sys.executable
    spec = str(checkout / "examples" / "paper_vb_k1.toml")
    return {
        "--help": _median_wall([py, "-m", "zihdesign", "--help"], checkout, repeat),
        # paper_vb_k1 is the paper's AUV design, which zihdesign's certificate refutes (exit 3)
        "certify paper_vb_k1": _median_wall(
            [py, "-m", "zihdesign", "certify", spec], checkout, repeat, ok=(0, 1, 3)
        ),
        "import zihdesign": _median_wall([py, "-c", "import zihdesign"], checkout, repeat),
        "heavy after import": _heavy_loaded(checkout),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="interpreters per figure (median)")
    ap.add_argument("--before", metavar="REF", help="also measure this git revision")
    args = ap.parse_args(argv)
    if not 1 <= args.repeat <= 50:
        ap.error("--repeat must be between 1 and 50")
    if args.before and subprocess.run(
        ["git", "rev-parse", "--verify", "--quiet", f"{args.before}^{{commit}}"],
        cwd=ROOT, capture_output=True,
    ).returncode != 0:  # checked before anything is measured
        ap.error(f"--before {args.before}: not a revision of this repository")

    anchor = _median_wall([sys.executable, "-c", "import numpy"], Path(tempfile.gettempdir()),
                          args.repeat)
    rows = [("this checkout", measure(ROOT, args.repeat))]
    if args.before:
        with tempfile.TemporaryDirectory() as tmp:
            wt = Path(tmp) / "before"
            added = subprocess.run(["git", "worktree", "add", "--detach", str(wt), args.before],
                                   cwd=ROOT, capture_output=True, text=True)
            if added.returncode != 0:
                ap.error(f"--before {args.before}: git worktree add failed: "
                         f"{added.stderr.strip()[-300:]}")
            try:
                rows.insert(0, (f"before ({args.before})", measure(wt, args.repeat)))
            finally:
                subprocess.run(["git", "worktree", "remove", "--force", str(wt)], cwd=ROOT,
                               capture_output=True)

    print(f"anchor: python -c 'import numpy'  {anchor:.3f} s  (median of {args.repeat})")
    for label, m in rows:
        print(f"{label}:")
        for key in ("--help", "certify paper_vb_k1", "import zihdesign"):
            v = m[key]
            print(f"  {key:<18} {v:.3f} s   {v / anchor:5.1f}x numpy")
        print(f"  heavy modules after `import zihdesign`: {', '.join(m['heavy after import']) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

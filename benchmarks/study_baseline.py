"""The three-way comparison of docs/baseline.md: zihdesign, the paper's baseline, a tuned one.

``python benchmarks/study_baseline.py`` (about 7 s on one core) tunes the Feng-Ishii
baseline on ``examples/auv_bursts.toml`` (bursts of 4 losses every 25 attempts), then
runs the DoS-level sweep (Bernoulli losses) for the three schemes at the paper's bits and
at equal bits, and writes ``docs/figures/baseline-comparison.png`` and
``docs/figures/baseline-study.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

import zihdesign as z
from zihdesign._core.io import to_jsonable, write_atomic
from zihdesign.workflow import dos_level_sweep

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "auv_bursts.toml"
FIG = ROOT / "docs" / "figures"
LEVELS = [round(v, 2) for v in np.arange(0.0, 0.31, 0.02)]


def main() -> None:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    tuning = z.tune_baseline(SPEC)
    at_equal = z.tune_baseline(SPEC, equal_bits=True)
    print("\n".join(tuning.lines() + at_equal.lines()))
    paper = dos_level_sweep(SPEC, LEVELS, runs=40, steps=300, tuned=tuning)
    equal = dos_level_sweep(SPEC, LEVELS, runs=40, steps=300, tuned=tuning, equal_bits=True)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), layout="constrained", sharey=True)
    paper.plot(ax=axes[0])
    equal.plot(ax=axes[1])
    axes[0].set_title("the paper's bits", fontsize=10)
    axes[1].set_title(f"equal bits ({equal.zih_bits} per link and attempt)", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    FIG.mkdir(parents=True, exist_ok=True)
    write_atomic(FIG / "baseline-comparison.png", buf.getvalue())
    doc = {"tuning": tuning.to_dict(), "tuning_equal_bits": at_equal.to_dict(),
           "sweep_paper_bits": paper.to_dict(), "sweep_equal_bits": equal.to_dict(),
           "seconds": round(time.perf_counter() - t0, 1)}
    write_atomic(FIG / "baseline-study.json",
                 json.dumps(to_jsonable(doc), indent=1) + "\n")
    for name, s in (("paper's bits", paper), ("equal bits", equal)):
        print(f"{name}: bits zih {s.zih_bits}, baseline {s.baseline_bits}, tuned "
              f"{s.tuned_bits}; breakdown zih {s.breakdown('zih')}, baseline "
              f"{s.breakdown('baseline')}, tuned {s.breakdown('tuned')}")
    print(json.dumps({"seconds": doc["seconds"]}))


if __name__ == "__main__":
    main()

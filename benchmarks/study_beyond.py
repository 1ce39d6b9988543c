"""The study of docs/beyond.md: the certified AUV design under per-link DoS and switching graphs.

Runs small verification campaigns (in this process, a few hundred runs in all) and draws
the two figures of docs/beyond.md:

* ``docs/figures/beyond-per-link.png``: consensus and saturation rates against the loss
  probability, per-link against network-wide losses of the same probability, on the
  paper's star (examples/auv_k1.toml) and on the 5-cycle, i.i.d. (Bernoulli) and
  bursty (Gilbert-Elliott) losses, with the Feng-Ishii baseline of the paper (network-
  wide, on the star) beside them;
* ``docs/figures/beyond-switching.png``: the same rates when the attempts switch at
  random between the star and the complete graph with weight w on every link.

Usage::

    python benchmarks/study_beyond.py [--runs 40] [--steps 60000] [--out docs/figures]

The numbers are also written to ``OUT/beyond-study.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import tomllib

import zihdesign as z

ROOT = Path(__file__).resolve().parents[1]
STAR = [[1, 2], [1, 3], [1, 4], [1, 5]]
CYCLE = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 1]]
K5 = [[i, j] for i in range(1, 6) for j in range(i + 1, 6)]
LEVELS = [0.5, 0.8, 0.9, 0.95, 0.98]
BURSTS = [10, 30, 100]  # mean length of a bad (jammed) period, in attempts
WEIGHTS = [1, 5, 10, 20, 30, 40]
#: the baseline breaks near 0.07 (the paper; Remark 8: 0.063): levels around it too
BASELINE_LEVELS = [0.0, 0.04, 0.08, 0.12, 0.2, 0.5, 0.8, 0.9, 0.95, 0.98]
#: the baseline's horizon: its common mode grows like A^k (spectral radius 1.087), so its
#: consensus is judged relative to the state after 200 attempts (as dos_level_sweep does);
#: 60,000 attempts would overflow
BASELINE_STEPS = 200


def _base() -> dict:
    spec = tomllib.loads((ROOT / "examples" / "auv_k1.toml").read_text())
    spec.pop("baseline")
    return spec


def _rates(camp) -> list[dict]:
    """Per point: its values, consensus rate and the fraction of runs that saturated."""
    rows = camp.runs_table()
    out = []
    for pid, g in rows.groupby("point_id"):
        out.append({"point_id": int(pid), "runs": len(g),
                    "consensus_rate": float(g["consensus_reached"].mean()),
                    "saturation_rate": float((g["saturations"] > 0).mean()),
                    "worst_error": float(g["final_consensus_error"].max())})
    return out


def _campaign(spec: dict, tmp: Path, tag: str, *, runs: int, steps: int, sweep=None):
    return z.campaign(spec, out=tmp / tag, runs=runs, chunk=runs, workers=1, steps=steps,
                      sweep=sweep, seed=0)


def per_link_study(tmp: Path, runs: int, steps: int) -> dict:
    res: dict = {}
    for gname, edges in (("star", STAR), ("cycle", CYCLE)):
        for per_link in (True, False):
            spec = _base()
            spec["graph"] = {"edges": edges}
            spec["dos"] = {"model": "bernoulli", "p": 0.5, **({"per_link": True} if per_link
                                                                else {})}
            tag = f"bern-{gname}-{'link' if per_link else 'net'}"
            camp = _campaign(spec, tmp, tag, runs=runs, steps=steps,
                             sweep={"dos_level": LEVELS})
            res[tag] = [dict(r, p=LEVELS[r["point_id"]]) for r in _rates(camp)]
            for burst in BURSTS:
                # Gilbert-Elliott: bad periods of mean length `burst` (all lost), good
                # ones of mean 4 x burst (none lost): 20 % of the attempts jammed
                spec["dos"] = {"model": "gilbert-elliott", "p_gb": 1.0 / (4 * burst),
                               "p_bg": 1.0 / burst,
                               **({"per_link": True} if per_link else {})}
                tag2 = f"ge{burst}-{gname}-{'link' if per_link else 'net'}"
                camp = _campaign(spec, tmp, tag2, runs=runs, steps=steps)
                res[tag2] = [dict(r, burst=burst) for r in _rates(camp)]
    return res


def _baseline_rates(camp) -> list[dict]:
    rows = camp.runs_table()
    return [{"point_id": int(pid), "runs": len(g),
             "consensus_rate": float(g["baseline_consensus_reached"].mean()),
             "saturation_rate": float((g["baseline_saturations"] > 0).mean())}
            for pid, g in rows.groupby("point_id")]


def baseline_study(tmp: Path, runs: int, steps: int) -> dict:
    """The Feng-Ishii baseline (the paper's AUV values: K = 1600, 3 x 12 = 36 bits a link
    and attempt) on the star under the network-wide attacks of the study: it is defined
    for one graph under a network-wide attack, so it has no per-link or switching run."""
    res: dict = {}
    spec = tomllib.loads((ROOT / "examples" / "auv_k1.toml").read_text())
    camp = z.campaign(spec, out=tmp / "bl-bern", runs=runs, chunk=runs, workers=1,
                      steps=steps, sweep={"dos_level": BASELINE_LEVELS}, seed=0,
                      baseline="feng-ishii")
    res["bern"] = [dict(r, p=BASELINE_LEVELS[r["point_id"]]) for r in _baseline_rates(camp)]
    for burst in BURSTS:
        spec["dos"] = {"model": "gilbert-elliott", "p_gb": 1.0 / (4 * burst),
                       "p_bg": 1.0 / burst}
        camp = z.campaign(spec, out=tmp / f"bl-ge{burst}", runs=runs, chunk=runs, workers=1,
                          steps=steps, seed=0, baseline="feng-ishii")
        res[f"ge{burst}"] = [dict(r, burst=burst) for r in _baseline_rates(camp)]
    return res


def switching_study(tmp: Path, runs: int, steps: int) -> dict:
    res: dict = {}
    for w in WEIGHTS:
        spec = _base()
        spec["graph"] = {"edges": STAR, "switching": {
            "graphs": [STAR, [[i, j, float(w)] for i, j in K5]], "mode": "random", "seed": 1}}
        spec["dos"] = {"model": "bernoulli", "p": 0.5}
        camp = _campaign(spec, tmp, f"switch-{w}", runs=runs, steps=steps)
        res[f"switch-{w}"] = [dict(r, w=w) for r in _rates(camp)]
    return res


def draw(data: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    for gname, color in (("star", "C0"), ("cycle", "C1")):
        for mode, ls in (("link", "-"), ("net", "--")):
            pts = data["per_link"][f"bern-{gname}-{mode}"]
            label = f"{gname}, {'per-link' if mode == 'link' else 'network-wide'}"
            ax.plot([p["p"] for p in pts], [p["consensus_rate"] for p in pts], ls,
                    color=color, marker="o", label=f"{label}: consensus")
            ax.plot([p["p"] for p in pts], [p["saturation_rate"] for p in pts], ls,
                    color=color, marker="x", alpha=0.5, label=f"{label}: saturated")
    bl = data.get("baseline")
    if bl:
        ax.plot([p["p"] for p in bl["bern"]], [p["consensus_rate"] for p in bl["bern"]], ":",
                color="k", marker="s", label="Feng-Ishii baseline (36 bits), star, "
                "network-wide: consensus")
    ax.set_xlabel("loss probability p (Bernoulli, per link or network-wide)")
    ax.set_ylabel("fraction of runs")
    ax.set_title("i.i.d. losses")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(fontsize=7)
    ax = axes[1]
    for gname, color in (("star", "C0"), ("cycle", "C1")):
        for mode, ls in (("link", "-"), ("net", "--")):
            pts = [data["per_link"][f"ge{b}-{gname}-{mode}"][0] for b in BURSTS]
            label = f"{gname}, {'per-link' if mode == 'link' else 'network-wide'}"
            ax.plot(BURSTS, [p["consensus_rate"] for p in pts], ls, color=color, marker="o",
                    label=f"{label}: consensus")
            ax.plot(BURSTS, [p["saturation_rate"] for p in pts], ls, color=color,
                    marker="x", alpha=0.5, label=f"{label}: saturated")
    if bl:
        pts = [bl[f"ge{b}"][0] for b in BURSTS]
        ax.plot(BURSTS, [p["consensus_rate"] for p in pts], ":", color="k", marker="s",
                label="Feng-Ishii baseline, star, network-wide: consensus")
    ax.set_xscale("log")
    ax.set_xlabel("mean burst length (attempts), Gilbert-Elliott, 20 % jammed")
    ax.set_title("bursty losses")
    ax.set_ylim(-0.05, 1.05)
    fig.suptitle("Certified AUV design (K = 1), per-link against network-wide DoS")
    fig.tight_layout()
    paths.append(out / "beyond-per-link.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    pts = [data["switching"][f"switch-{w}"][0] for w in WEIGHTS]
    ax.plot(WEIGHTS, [p["consensus_rate"] for p in pts], "-o", label="consensus")
    ax.plot(WEIGHTS, [p["saturation_rate"] for p in pts], "--x", label="saturated")
    ax.set_xlabel("weight w of the complete graph's links (lambda_N = 5 w)")
    ax.set_ylabel("fraction of runs")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("Switching at random: star / complete graph with weight w")
    ax.legend()
    fig.tight_layout()
    paths.append(out / "beyond-switching.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--steps", type=int, default=60000)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    warnings.simplefilter("ignore")  # the campaigns' horizon hints
    with tempfile.TemporaryDirectory() as tmp:
        data = {"runs": args.runs, "steps": args.steps,
                "per_link": per_link_study(Path(tmp), args.runs, args.steps),
                "baseline": baseline_study(Path(tmp), args.runs, BASELINE_STEPS),
                "switching": switching_study(Path(tmp), args.runs, args.steps // 3)}
    data["seconds"] = time.perf_counter() - t0
    (args.out / "beyond-study.json").write_text(json.dumps(data, indent=1) + "\n")
    for p in draw(data, args.out):
        print(f"wrote {p}")
    print(f"{data['seconds']:.0f} s")


if __name__ == "__main__":
    main()

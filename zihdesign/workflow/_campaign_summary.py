"""What a campaign's rows say, per sweep point: consensus rates with Wilson intervals, figures.

:func:`campaign_summary` reduces the per-run rows (``OUT/runs/*.parquet``, one row per
run) to one entry per sweep point and scheme (zihdesign and, when the rows carry it, the
Feng-Ishii baseline):

* ``consensus_rate`` = k / n, the runs that reached consensus over the runs, with the
  **Wilson score interval** at 95 % (:func:`wilson_interval`): with z = 1.959963984540054
  (the 97.5 % normal quantile),

  ``centre = (p + z^2 / (2 n)) / (1 + z^2 / n)``,
  ``half = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))``;

  unlike the normal interval it stays inside [0, 1] and is not empty at k = 0 or k = n
  (0 of 1,000 runs gives [0, 0.0038]);
* ``saturation_rate``: runs with at least one quantizer saturation;
* the 5 / 50 / 95 % quantiles (numpy's linear interpolation) of the final consensus error
  over the runs where it is finite (``non_finite`` counts the others: diverged runs), and
  of the attempts (and seconds) to consensus over the runs that reached it, when the rows
  carry the ``attempts_to_consensus`` (``time_to_consensus``) column: the attempt from
  which the run's consensus error stays within tolerance to its end (None otherwise).

:func:`summary_lines` prints the result; :func:`plot_summary` draws the consensus rate
and its interval against the swept parameter (a curve for a Monte-Carlo or a 1-D sweep, a
heat map per scheme for a 2-D sweep), with the paper's ~0.07 breakdown of the baseline and
Remark 8's bound marked on a ``dos_level`` axis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from zihdesign._core.fmt import Summary, number
from zihdesign._core.plot import ResultPlot, subplots
from zihdesign.errors import SimulationError

__all__ = [
    "PAPER_BASELINE_BREAKDOWN",
    "QUANTILES",
    "WILSON_Z",
    "campaign_summary",
    "plot_summary",
    "summary_lines",
    "wilson_interval",
]

#: The 97.5 % quantile of the standard normal distribution (a two-sided 95 % interval).
WILSON_Z = 1.959963984540054
#: Quantiles reported for the final error and the attempts to consensus.
QUANTILES = (0.05, 0.5, 0.95)
#: The DoS level at which the paper's simulations see the baseline break down (Section
#: V-B, high-level DoS: "the consensus cannot be achieved if the level of DoS attacks
#: increases to ~0.07").
PAPER_BASELINE_BREAKDOWN = 0.07

# The row columns read, per scheme: (reached consensus, saturations, final error, attempts
# to consensus). The baseline's carry the prefix "baseline_".
_COLUMNS = ("consensus_reached", "saturations", "final_consensus_error", "attempts_to_consensus")
_SCHEMES = (("zihdesign", ""), ("baseline", "baseline_"))


def wilson_interval(successes: int, runs: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / runs``.

    Parameters
    ----------
    successes, runs : int
        ``0 <= successes <= runs``, ``runs >= 1``.
    z : float
        The normal quantile (default: a two-sided 95 % interval).

    Returns
    -------
    (float, float)
        Lower and upper bound, inside [0, 1].
    """
    k, n = int(successes), int(runs)
    if n < 1 or not 0 <= k <= n:
        raise SimulationError(f"a proportion needs 0 <= successes <= runs and runs >= 1, got "
                              f"{k} of {n}", field="runs")
    p = k / n
    z2 = z * z
    den = 1 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z / den * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # clip the rounding of the ends (k = 0 or k = n give exactly 0 or 1 in exact arithmetic)
    return max(0.0, centre - half), min(1.0, centre + half)


def linear_row(res: Any, j: int, *, run: int, seed: int, steps: int, T: float,
               wall: float) -> dict[str, Any]:
    """The columns of run ``j`` of a linear zooming-in-and-holding result (a
    ``LinearSimulation`` simulated with ``track_consensus=True``), as a campaign row
    (docs/campaign.md lists them)."""
    row: dict[str, Any] = {
        "index": run,
        "seed": int(seed),
        "steps": int(steps),
        "success_fraction": float(1.0 - res.dos_fraction[j]),
        "longest_loss_run": int(res.max_consecutive_losses[j]),
        "saturations": int(res.quantizer_saturations[j]),
        "max_quantizer_argument": float(res.max_quantizer_argument[j]),
        "final_consensus_error": float(res.final_consensus_error[j]),
    }
    for m, v in enumerate(np.asarray(res.final_mean_state[j], float)):
        row[f"final_mean_state_{m}"] = float(v)
    row["diverged"] = bool(res.diverged_at[j] >= 0)
    row["consensus_reached"] = bool(res.consensus_reached[j])
    # from this attempt on the error stays within tolerance (-1: never to the end)
    att = int(res.consensus_attempt[j])
    row["attempts_to_consensus"] = att
    row["time_to_consensus"] = att * float(T) if att >= 0 else math.nan
    row["wall_time"] = wall
    return row


def _quantiles(values: np.ndarray) -> dict[str, float] | None:
    if values.size == 0:
        return None
    q = np.quantile(values, QUANTILES)
    return {f"q{round(100 * a):02d}": float(v) for a, v in zip(QUANTILES, q, strict=True)}


def _scheme(rows: Any, prefix: str) -> dict[str, Any] | None:
    reached, sats, err, att = (prefix + c for c in _COLUMNS)
    if reached not in rows.columns:
        return None
    ok = np.asarray(rows[reached], dtype=bool)
    n = int(ok.size)
    k = int(ok.sum())
    out: dict[str, Any] = {"runs": n, "consensus": k}
    if n:
        lo, hi = wilson_interval(k, n)
        out["consensus_rate"] = k / n
        out["consensus_interval"] = [lo, hi]
    else:
        out["consensus_rate"] = None
        out["consensus_interval"] = None
    if sats in rows.columns:
        s = np.asarray(rows[sats], dtype=float)
        out["saturation_rate"] = float(np.mean(s >= 1)) if n else None
    else:
        out["saturation_rate"] = None
    e = np.asarray(rows[err], dtype=float) if err in rows.columns else np.zeros(0)
    finite = e[np.isfinite(e)]
    out["final_consensus_error"] = _quantiles(finite)
    out["non_finite_final_errors"] = int(e.size - finite.size)
    for col, key in ((att, "attempts_to_consensus"), (prefix + "time_to_consensus",
                                                       "time_to_consensus")):
        if col in rows.columns:
            a = np.asarray(rows[col], dtype=float)[ok]
            out[key] = _quantiles(a[np.isfinite(a) & (a >= 0)])
        else:
            out[key] = None
    return out


def campaign_summary(rows: Any, points: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Per sweep point, the consensus rate (Wilson 95 %), saturation rate and quantiles.

    Parameters
    ----------
    rows : pandas.DataFrame
        One row per run (:meth:`Campaign.runs_table <zihdesign.Campaign.runs_table>`):
        ``point_id``, ``consensus_reached``, ``saturations``, ``final_consensus_error``
        and optionally ``attempts_to_consensus``; the baseline's columns carry the
        prefix ``baseline_`` (module docstring).
    points : sequence of dict
        The sweep points, each with ``point_id``, ``values`` (``{}`` for a plain
        Monte-Carlo) and ``certified``.

    Returns
    -------
    dict
        ``{"runs": total rows, "confidence": 0.95, "interval": "wilson", "quantiles":
        [...], "parameters": [swept names], "points": [{"point_id", "values",
        "certified", "runs", "consensus_rate", "saturation_rate", "zihdesign": {...},
        "baseline": {...} or None}, ...]}``, JSON-ready. The point's own
        ``consensus_rate`` and ``saturation_rate`` are zihdesign's; a point without rows
        (not certified, or not computed yet) has None there and ``"zihdesign": None``.
    """
    points = [dict(p) for p in points]
    params: list[str] = []
    for p in points:
        params.extend(k for k in p.get("values", {}) if k not in params)
    known = {int(p["point_id"]) for p in points}
    ids = (np.asarray(rows["point_id"], dtype=np.int64) if "point_id" in rows.columns
           else np.zeros(len(rows), dtype=np.int64))
    bad = sorted(set(ids.tolist()) - known)
    if bad:
        raise SimulationError(f"rows name sweep points {bad[:5]} that the campaign does not "
                              f"have (points {sorted(known)[:5]}...)", field="point_id")
    out = []
    for p in points:
        pid = int(p["point_id"])
        sub = rows[ids == pid]
        n = len(sub)
        entry: dict[str, Any] = {
            "point_id": pid,
            "values": dict(p.get("values", {})),
            "certified": bool(p.get("certified", True)),
            "runs": n,
        }
        for name, prefix in _SCHEMES:
            entry[name] = _scheme(sub, prefix) if n else None
        z = entry["zihdesign"] or {}
        entry["consensus_rate"] = z.get("consensus_rate")
        entry["saturation_rate"] = z.get("saturation_rate")
        out.append(entry)
    return {
        "runs": len(rows),
        "confidence": 0.95,
        "interval": "wilson",
        "quantiles": list(QUANTILES),
        "parameters": params,
        "points": out,
    }


def _rate(s: Mapping[str, Any] | None) -> str:
    if not s or s.get("consensus_rate") is None:
        return "—"
    lo, hi = s["consensus_interval"]
    return (f"{s['consensus']}/{s['runs']} = {number(s['consensus_rate'], 4)} "
            f"[{number(lo, 4)}, {number(hi, 4)}]")


def summary_lines(summary: Mapping[str, Any], *, title: str = "campaign") -> Summary:
    """The printable :class:`~zihdesign._core.fmt.Summary` of :func:`campaign_summary`'s dict.

    One line per sweep point: its values, then per scheme the consensus count and rate with
    its 95 % interval, the saturation rate, the median final error and, when known, the
    median time to consensus with its 5-95 % range.
    """
    lines = []
    for e in summary["points"]:
        where = ", ".join(f"{k} = {number(v)}" for k, v in e["values"].items()) or "all runs"
        if not e.get("certified", True):
            lines.append(f"{where}: not certified, not simulated")
            continue
        parts = [f"{where}: {e['runs']} runs"]
        for name, _ in _SCHEMES:
            s = e.get(name)
            if not s:
                continue
            med = (s.get("final_consensus_error") or {}).get("q50")
            text = (f"{name} consensus {_rate(s)}, saturated "
                    f"{number(s.get('saturation_rate'), 4)}, median final error "
                    f"{number(med, 4)}")
            ttc = s.get("time_to_consensus")
            if ttc and ttc.get("q50") is not None:
                text += (f", time to consensus {number(ttc['q50'], 4)} s "
                         f"[{number(ttc['q05'], 4)}, {number(ttc['q95'], 4)}]")
            parts.append(text)
        lines.append("; ".join(parts))
    lines.append(f"{summary.get('runs', 0)} runs; intervals: Wilson score, 95 %")
    return Summary(summary, lines, title=title)


def _series(summary: Mapping[str, Any], name: str):
    rate, lo, hi = [], [], []
    for e in summary["points"]:
        s = e.get(name) or {}
        r = s.get("consensus_rate")
        iv = s.get("consensus_interval") or [math.nan, math.nan]
        rate.append(math.nan if r is None else r)
        lo.append(iv[0])
        hi.append(iv[1])
    return np.asarray(rate, float), np.asarray(lo, float), np.asarray(hi, float)


def _schemes_present(summary: Mapping[str, Any]) -> list[str]:
    return [n for n, _ in _SCHEMES if any(e.get(n) for e in summary["points"])]


def plot_summary(summary: Mapping[str, Any], *, ax: Any = None,
                 baseline_bound: float | None = None) -> ResultPlot:
    """Consensus rate with its 95 % interval against the swept parameter.

    A plain Monte-Carlo or a 1-D sweep is a curve per scheme with its interval as error
    bars (the sweep points in their order on a categorical axis when the values are not
    numbers); a 2-D sweep is one heat map per scheme, zihdesign and the baseline side by
    side. On a ``dos_level`` axis the paper's ~0.07 breakdown of the baseline
    (:data:`PAPER_BASELINE_BREAKDOWN`) and Remark 8's bound ``baseline_bound`` (see
    :func:`~zihdesign.workflow.feng_ishii_level_bound`) are marked.

    Parameters
    ----------
    summary : dict
        :func:`campaign_summary`'s result.
    ax : matplotlib Axes or array of them, optional
        Draw there (one for a curve; one per scheme for a heat map).
    baseline_bound : float, optional
        Remark 8's tolerable DoS level of the baseline.

    Returns
    -------
    ResultPlot
    """
    params = list(summary.get("parameters", []))
    schemes = _schemes_present(summary) or ["zihdesign"]
    if len(params) == 2:
        return _heat_maps(summary, params, schemes, ax)
    if len(params) > 2:
        raise SimulationError(f"a figure shows at most 2 swept parameters, got {params}",
                              field="campaign.sweep")
    fig, grid = subplots(1, 1, ax=ax, figsize=(6.0, 3.4))
    a = grid[0, 0]
    pts = summary["points"]
    par = params[0] if params else None
    xs = [e["values"].get(par) for e in pts] if par else list(range(len(pts)))
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xs)
    x = np.asarray(xs, float) if numeric else np.arange(len(xs), dtype=float)
    styles = {"zihdesign": ("o-", "zooming-in and holding"), "baseline": ("s--", "Feng-Ishii baseline")}
    for name in schemes:
        rate, lo, hi = _series(summary, name)
        fmt, label = styles[name]
        a.errorbar(x, rate, yerr=np.vstack([rate - lo, hi - rate]), fmt=fmt, capsize=3,
                   label=f"{label} (95 % Wilson)")
    if not numeric:
        a.set_xticks(x, [str(v) for v in xs])
    if par == "dos_level":
        a.axvline(PAPER_BASELINE_BREAKDOWN, color="0.4", ls=":",
                  label=f"paper: baseline breaks down near {PAPER_BASELINE_BREAKDOWN:g}")
        if baseline_bound is not None:
            a.axvline(baseline_bound, color="0.5", ls="--",
                      label=f"Remark 8 bound ({baseline_bound:.3g})")
    a.set_xlabel(par or "sweep point")
    a.set_ylabel("consensus rate")
    a.set_ylim(-0.05, 1.05)
    a.legend(fontsize=8)
    return ResultPlot.of(fig, grid)


def _heat_maps(summary, params, schemes, ax) -> ResultPlot:
    px, py = params
    xs = sorted({e["values"][px] for e in summary["points"]})
    ys = sorted({e["values"][py] for e in summary["points"]})
    fig, grid = subplots(1, len(schemes), ax=ax, figsize=(4.6 * len(schemes), 3.6))
    image = None
    for j, name in enumerate(schemes):
        a = grid[0, j]
        Z = np.full((len(ys), len(xs)), np.nan)
        for e in summary["points"]:
            s = e.get(name) or {}
            if s.get("consensus_rate") is not None:
                Z[ys.index(e["values"][py]), xs.index(e["values"][px])] = s["consensus_rate"]
        image = a.imshow(Z, origin="lower", vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        a.set_xticks(range(len(xs)), [number(v, 4) for v in xs])
        a.set_yticks(range(len(ys)), [number(v, 4) for v in ys])
        a.set_xlabel(px)
        a.set_ylabel(py)
        a.set_title(name, fontsize=9)
        for (r, c), v in np.ndenumerate(Z):
            if math.isfinite(v):
                a.text(c, r, f"{v:.2f}", ha="center", va="center", fontsize=7,
                       color="white" if v < 0.5 else "black")
    if image is not None:
        fig.colorbar(image, ax=list(grid.flat), label="consensus rate")
    return ResultPlot.of(fig, grid)

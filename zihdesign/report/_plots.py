"""Figures of the report: certificate margins and verification traces.

Computing lives elsewhere; this module only draws. The traces are drawn through the one
simulation-result interface (:class:`zihdesign.sim.SimulationResult`): time in seconds
(``t = k T``, the horizon ``steps * T``), failure spans from
:func:`zihdesign.dos.failure_spans` shaded with one legend entry, signals by name, long
runs through their min/max envelope (:func:`zihdesign._core.plot.envelope`, every peak
kept), whatever engine made them. Every function returns a
:class:`~zihdesign.ResultPlot` on a pyplot figure (Jupyter displays it), or draws on the
caller's ``ax``; the report closes the figures it renders to PNG. ``_figure`` is the
pyplot-free figure the report draws the graph and the Pareto table on (``Graph.plot``,
``ParetoTable.plot`` with ``ax=``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from zihdesign._core.plot import ResultPlot, envelope, shade_dos, subplots

__all__ = [
    "plot_beta",
    "plot_design",
    "plot_eso",
    "plot_monte_carlo",
    "plot_quantizer",
]


def _figure(figsize, ncols: int = 1, nrows: int = 1, **kw):
    """A pyplot-free figure and its axes (the report draws the graph and the Pareto table on it)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def plot_design(design, ax=None):
    """Certificate margins of a design (relative to the bound), one bar per condition.

    Returns
    -------
    ResultPlot
    """
    conds = design.certificate.conditions
    fig, grid = subplots(1, 1, ax=ax, figsize=(7.0, 0.35 * len(conds) + 1.2))
    ax = grid[0, 0]
    rel = [c.margin / max(abs(c.bound), abs(c.value), 1e-300) for c in conds]
    colors = ["C2" if c.holds else "C3" for c in conds]
    ax.barh(range(len(conds)), rel, color=colors)
    ax.set_yticks(range(len(conds)), [f"{c.equation} {c.name[:40]}" for c in conds], fontsize=7)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("relative margin (positive: holds)")
    ax.set_title(f"Theorem {design.certificate.theorem}: {design.status}")
    return ResultPlot.of(fig, grid)


# ---------------------------------------------------------------------------- traces
def _shade(ax, trace: Any, run: int = 0) -> None:
    """Gray bands where attempts failed (DoS), in seconds, one legend entry."""
    shade_dos(ax, trace.failure_spans(run), color="0.88")


def _time_axis(ax, trace: Any) -> None:
    """Seconds from 0 to the horizon ``steps * T``, the attempt index named in the label."""
    ax.set_xlim(0.0, trace.steps * float(trace.dt))
    ax.set_xlabel(f"t = kT (s), T = {float(trace.dt):g} s")


def _recorded(trace: Any, name: str, run: int) -> np.ndarray:
    values = trace.signal(name, run)
    if values is None or trace.time.size == 0:
        raise ValueError(f"the trace has no {name.replace('_', ' ')} recorded")
    return np.asarray(values, dtype=float)


def plot_beta(trace: Any, baseline: Any = None, *, run: int = 0, ax: Any = None):
    """The scaling function beta against time (log scale), DoS shaded.

    Parameters
    ----------
    trace : SimulationResult
        A run with recorded trajectories.
    baseline : SimulationResult, optional
        The Feng-Ishii run on the same attack (its beta zooms out under DoS); drawn on
        ``trace``'s time axis (the baseline engine counts attempts).
    run : int
        Which run.
    ax : matplotlib Axes, optional
        Draw there; a new pyplot figure otherwise.

    Returns
    -------
    ResultPlot
    """
    fig, grid = subplots(1, 1, ax=ax, figsize=(6.4, 2.8))
    ax = grid[0, 0]
    x = trace.time
    beta = _recorded(trace, "beta", run)
    _shade(ax, trace, run)
    ax.semilogy(*envelope(x, beta), color="C0", lw=1.4, label=r"$\beta$, zooming-in and holding")
    bb = baseline.signal("beta", run) if baseline is not None else None
    if bb is not None:
        bx = baseline.recorded_attempts * trace.dt
        bb = np.asarray(bb, dtype=float)
        ok = np.isfinite(bb) & (bb > 0)
        ax.semilogy(*envelope(bx[ok], bb[ok]), color="C1", lw=1.2, ls="--",
                    label=r"$\beta$, Feng–Ishii")
    _time_axis(ax, trace)
    ax.set_ylabel(r"$\beta$")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return ResultPlot.of(fig, grid)


def plot_quantizer(trace: Any, K: int, *, run: int = 0, max_agents: int = 20, ax: Any = None):
    """Quantizer arguments of the delivered samples against the range ±(K + 1/2).

    With at most ``max_agents`` agents every agent's signed argument is drawn; otherwise
    the largest ``|argument|`` of each recorded instant. When the arguments stay far
    inside the range (below 1/20 of it), ``|argument|`` is drawn on a log axis so that
    both the data and the range stay readable. Long runs are drawn through each
    agent's min/max envelope, so the largest argument is always on the figure.

    Returns
    -------
    ResultPlot
    """
    fig, grid = subplots(1, 1, ax=ax, figsize=(6.4, 2.8))
    ax = grid[0, 0]
    bound = K + 0.5
    _shade(ax, trace, run)
    vals = _recorded(trace, "quantizer_argument", run)
    x = trace.time
    vals = vals.reshape(vals.shape[0], -1)  # a vector quantizer's components side by side
    signed = True
    if vals.shape[1] > max_agents:
        with np.errstate(invalid="ignore"):
            vals = np.nanmax(np.abs(vals), axis=1, initial=-np.inf)[:, None]
        vals[~np.isfinite(vals)] = np.nan
        signed = False
    finite = np.abs(vals[np.isfinite(vals)])
    top = float(finite.max()) if finite.size else 0.0
    n = vals.shape[1]
    if top > 0 and bound / top > 20:
        # Far inside the range: |argument| on a log axis keeps both the data and the
        # range readable.
        vals = np.abs(vals)
        vals = np.where(vals > 0, vals, np.nan)
        signed = False
        ax.set_yscale("log")
    for i in range(n):
        ax.plot(*envelope(x, vals[:, i]), ".", ms=2.5, color=f"C{i % 10}",
                label=(f"i = {i + 1}" if n <= 10 else None))
    if n > 10 or vals.shape[1] == 1:
        ax.lines[-1].set_label(r"$\max_i$ |argument|" if n == 1 else "agents")
    ax.axhline(bound, color="C3", ls="--", lw=1.0,
               label=r"$\pm(K + 1/2)$" if signed else r"$K + 1/2$")
    if signed:
        ax.axhline(-bound, color="C3", ls="--", lw=1.0)
    _time_axis(ax, trace)
    ax.set_ylabel("quantizer argument" if signed else "|quantizer argument|")
    ax.set_title(f"K = {K}: largest |argument| {top:.3g} against the range {bound:g}", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return ResultPlot.of(fig, grid)


def plot_eso(trace: Any, *, tau0: float | None = None, run: int = 0, ax: Any = None):
    """ESO errors ``max_i |[rho; F] - rho_hat|`` per component against t (log scale).

    ``tau0``, the end of the ESO transient, is marked when given.

    Returns
    -------
    ResultPlot
    """
    err = np.abs(_recorded(trace, "eso_error", run))
    t = trace.time
    m = err.shape[2]
    fig, grid = subplots(1, 1, ax=ax, figsize=(6.4, 2.9))
    ax = grid[0, 0]
    _shade(ax, trace, run)
    for j in range(m):
        lab = (rf"$\rho_{{{j + 1}}} - \hat\rho_{{{j + 1}}}$" if j < m - 1
               else rf"$F - \hat\rho_{{{m}}}$")
        e = err[:, :, j].max(axis=1)
        e = np.where(e > 0, e, np.nan)
        ax.semilogy(*envelope(t, e), lw=1.1, color=f"C{j}", label=lab)
    if tau0 is not None:
        ax.axvline(float(tau0), color="k", ls=":", lw=1.0, label=r"$\tau_0$ (end of transient)")
    _time_axis(ax, trace)
    ax.set_ylabel(r"$\max_i$ |ESO error|")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    return ResultPlot.of(fig, grid)


def plot_monte_carlo(final_errors, tolerance: float | None = None, *, ax: Any = None):
    """Histogram of the final consensus errors of a Monte-Carlo batch (log bins).

    Returns
    -------
    ResultPlot
    """
    e = np.asarray(final_errors, dtype=float).ravel()
    fig, grid = subplots(1, 1, ax=ax, figsize=(6.4, 2.6))
    ax = grid[0, 0]
    finite = e[np.isfinite(e) & (e > 0)]
    if finite.size:
        lo, hi = np.log10(finite.min()), np.log10(finite.max())
        if hi - lo < 1e-9:
            lo, hi = lo - 0.5, hi + 0.5
        ax.hist(finite, bins=np.logspace(lo, hi, 30), color="C0")
        ax.set_xscale("log")
    if tolerance is not None and tolerance > 0:
        ax.axvline(tolerance, color="C3", ls="--", lw=1.0, label="consensus tolerance")
        ax.legend(fontsize=8)
    bad = int(e.size - finite.size)
    ax.set_xlabel("final consensus error" + (f" ({bad} runs zero or non-finite)" if bad else ""))
    ax.set_ylabel("runs")
    ax.set_title(f"{e.size} Monte-Carlo runs", fontsize=9)
    ax.grid(True, alpha=0.3)
    return ResultPlot.of(fig, grid)

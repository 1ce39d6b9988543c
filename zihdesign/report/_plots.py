"""Figures for designs, Pareto tables, graphs and verification traces.

Computing lives elsewhere; this module only draws. The functions that predate the
report (``plot_pareto``, ``plot_design``) make a pyplot figure when no axes are given;
the report's own figures (``plot_graph``, ``plot_beta``, ``plot_quantizer``,
``plot_eso``, ``plot_monte_carlo``) build a bare :class:`matplotlib.figure.Figure`, so
they never touch pyplot's global state (no window, nothing shown twice in notebooks).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from zihdesign.dos import failure_spans

__all__ = [
    "plot_beta",
    "plot_design",
    "plot_eso",
    "plot_graph",
    "plot_monte_carlo",
    "plot_pareto",
    "plot_quantizer",
]

#: Above this many agents the graph is summarized by its degree histogram.
MAX_DRAWN_AGENTS = 200


def _axes(ax, ncols: int = 1, figsize=(6.4, 3.6)):
    import matplotlib.pyplot as plt

    if ax is not None:
        first = ax[0] if isinstance(ax, (Sequence, np.ndarray)) else ax
        return first.figure, ax
    fig, ax = plt.subplots(1, ncols, figsize=figsize, constrained_layout=True)
    return fig, ax


def _figure(figsize, ncols: int = 1, nrows: int = 1, **kw):
    """A pyplot-free figure and its axes."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axes


def plot_pareto(table, ax=None, *, mark_K: int | None = None, paper: tuple | None = None,
                chosen: tuple | None = None):
    """Bits per link against 1 - gamma1* (left) and against transmissions (right).

    Parameters
    ----------
    table : ParetoTable
    ax : pair of matplotlib Axes, optional
    mark_K : int, optional
        The chosen design's K, drawn as a star at that row of the table.
    paper : (bits, one_minus_gamma1, transmissions, label), optional
        A reference point, e.g. the paper's hand-picked design (a square).
    chosen : (bits, one_minus_gamma1, transmissions, label), optional
        The design itself, drawn as a star at its own values (use this instead of
        ``mark_K`` when the design is not the table's optimum for its K, e.g. given
        parameters or a K beyond the table).
    """
    fig, axes = _axes(ax, 2, figsize=(9.0, 3.4))
    bits = [r.bits for r in table.rows]
    d = [r.one_minus_gamma1 for r in table.rows]
    tx = [r.transmissions for r in table.rows]
    front = [r.pareto for r in table.rows]
    for a, y, lab in ((axes[0], d, r"$1 - \gamma_1^*$ (fastest certified)"),
                      (axes[1], tx, rf"successful transmissions for $\beta$ to shrink by {table.shrink:g}")):
        a.plot(y, bits, "o", color="0.6", label=f"K = 1..{table.rows[-1].K}")
        a.plot([v for v, f in zip(y, front, strict=True) if f],
               [b for b, f in zip(bits, front, strict=True) if f],
               "o-", color="C0", label="Pareto front")
        a.set_xlabel(lab)
        a.set_ylabel("bits per link and attempt")
        a.set_xscale("log")
        from matplotlib.ticker import MaxNLocator, NullFormatter

        a.xaxis.set_minor_formatter(NullFormatter())
        a.yaxis.set_major_locator(MaxNLocator(integer=True))
        a.grid(True, alpha=0.3)
    if mark_K is not None:
        row = next((r for r in table.rows if r.K == mark_K), None)
        if row is not None:
            axes[0].plot(row.one_minus_gamma1, row.bits, "*", ms=14, color="C3", label=f"design K = {mark_K}")
            axes[1].plot(row.transmissions, row.bits, "*", ms=14, color="C3")
    if chosen is not None:
        cb, cd, ctx, clab = chosen
        if cd is not None and math.isfinite(cd) and cd > 0:
            axes[0].plot(cd, cb, "*", ms=15, color="C3", mec="k", mew=0.5, label=clab, zorder=5)
        if ctx is not None and math.isfinite(ctx) and ctx > 0:
            axes[1].plot(ctx, cb, "*", ms=15, color="C3", mec="k", mew=0.5, zorder=5)
    if paper is not None:
        pb, pd, ptx, plab = paper
        if pd is not None and math.isfinite(pd) and pd > 0:
            axes[0].plot(pd, pb, "s", ms=8, color="C1", mec="k", mew=0.5, label=plab, zorder=4)
        if ptx is not None and math.isfinite(ptx) and ptx > 0:
            axes[1].plot(ptx, pb, "s", ms=8, color="C1", mec="k", mew=0.5, zorder=4)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Theorem {table.theorem}, N = {table.spectrum.n}")
    return fig


def plot_design(design, ax=None):
    """Certificate margins of a design (relative to the bound), one bar per condition."""
    fig, ax = _axes(ax, figsize=(7.0, 0.35 * len(design.certificate.conditions) + 1.2))
    conds = design.certificate.conditions
    rel = [c.margin / max(abs(c.bound), abs(c.value), 1e-300) for c in conds]
    colors = ["C2" if c.holds else "C3" for c in conds]
    ax.barh(range(len(conds)), rel, color=colors)
    ax.set_yticks(range(len(conds)), [f"{c.equation} {c.name[:40]}" for c in conds], fontsize=7)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("relative margin (positive: holds)")
    ax.set_title(f"Theorem {design.certificate.theorem}: {design.status}")
    return fig


# ---------------------------------------------------------------------------- graph
def _layout(g, n: int) -> dict:
    import networkx as nx

    if g.number_of_edges() == 0:
        return nx.circular_layout(g)
    if n <= 60 and nx.is_connected(g):
        return nx.kamada_kawai_layout(g)
    return nx.spring_layout(g, seed=0)


def plot_graph(graph, ax=None, *, max_nodes: int = MAX_DRAWN_AGENTS):
    """The communication graph (networkx layout), or its degree histogram when large.

    Parameters
    ----------
    graph : Graph
    ax : matplotlib Axes, optional
    max_nodes : int
        Graphs with more agents are summarized by the histogram of their degrees.

    Returns
    -------
    matplotlib.figure.Figure
    """
    n = graph.n
    if ax is None:
        fig, axes = _figure((4.6, 3.4) if n <= max_nodes else (5.0, 3.0))
        ax = axes[0, 0]
    fig = ax.figure
    if n > max_nodes:
        deg = np.asarray(graph.degrees, dtype=float)
        values, counts = np.unique(np.round(deg, 12), return_counts=True)
        if values.size <= 40:
            step = float(np.min(np.diff(values))) if values.size > 1 else 1.0
            ax.bar(values, counts, width=0.8 * step, color="C0")
            if values.size <= 12:
                ax.set_xticks(values, [f"{v:g}" for v in values])
            if values.size == 1:
                ax.set_xlim(values[0] - 2.5 * step, values[0] + 2.5 * step)
        else:
            ax.hist(deg, bins=40, color="C0")
        ax.set_xlabel("weighted degree $d_i$")
        ax.set_ylabel("agents")
        ax.set_yscale("log" if counts.max() > 50 * max(counts.min(), 1) else "linear")
        ax.set_title(f"degree histogram, N = {n} (too many agents to draw)", fontsize=9)
        ax.grid(True, alpha=0.3)
        return fig
    import networkx as nx

    g = graph.to_networkx()
    pos = _layout(g, n)
    weights = [d.get("weight", 1.0) for _, _, d in g.edges(data=True)]
    wmax = max(weights) if weights else 1.0
    widths = [0.6 + 1.6 * w / wmax for w in weights] if len(set(weights)) > 1 else 1.2
    nx.draw_networkx_edges(g, pos, ax=ax, width=widths, edge_color="0.45")
    size = 380 if n <= 20 else 160 if n <= 60 else 40
    nx.draw_networkx_nodes(g, pos, ax=ax, node_size=size, node_color="C0", edgecolors="k",
                           linewidths=0.6)
    if n <= 40:
        nx.draw_networkx_labels(g, pos, ax=ax, font_size=8 if n <= 20 else 6, font_color="w")
    ax.set_axis_off()
    ax.set_title(f"N = {n} agents, {g.number_of_edges()} edges", fontsize=9)
    ax.margins(0.08)
    return fig


# ---------------------------------------------------------------------------- traces
def _is_linear(trace) -> bool:
    return getattr(trace, "record_steps", None) is not None


def _shade(ax, trace, run: int = 0) -> None:
    """Gray bands where attempts failed (DoS), in the trace's own time axis."""
    if _is_linear(trace):
        spans = failure_spans(trace.success[run])
    else:
        spans = [(a, b - a) for a, b in trace.failed_intervals()]
    if spans:
        ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color="0.88", lw=0,
                       zorder=0, label="DoS (failed attempts)")


def _time_axis(trace, run: int = 0):
    if _is_linear(trace):
        return np.asarray(trace.record_steps), "attempt k"
    return np.asarray(trace.t), "t (s)"


def plot_beta(trace, baseline=None, *, run: int = 0):
    """The scaling function beta against time (log scale), DoS shaded.

    Parameters
    ----------
    trace : LinearSimulation or NonlinearSimulationResult
        A run with recorded trajectories.
    baseline : LinearSimulation, optional
        The Feng-Ishii run on the same attack (its beta zooms out under DoS).
    """
    fig, axes = _figure((6.4, 2.8))
    ax = axes[0, 0]
    x, xlabel = _time_axis(trace, run)
    beta = np.asarray(trace.beta)
    beta = beta[:, run] if beta.ndim == 2 else beta
    _shade(ax, trace, run)
    ax.semilogy(x, beta, color="C0", lw=1.4, label=r"$\beta$, zooming-in and holding")
    if baseline is not None and getattr(baseline, "beta", None) is not None:
        bx, _ = _time_axis(baseline, run)
        bb = np.asarray(baseline.beta)
        bb = bb[:, run] if bb.ndim == 2 else bb
        ok = np.isfinite(bb) & (bb > 0)
        ax.semilogy(bx[ok], bb[ok], color="C1", lw=1.2, ls="--", label=r"$\beta$, Feng–Ishii")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(r"$\beta$")
    ax.set_xlim(x[0], x[-1])
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return fig


def plot_quantizer(trace, K: int, *, run: int = 0, max_agents: int = 20):
    """Quantizer arguments of the delivered samples against the range ±(K + 1/2).

    With at most ``max_agents`` agents every agent's signed argument is drawn; otherwise
    the largest ``|argument|`` of each attempt. When the arguments stay far inside the
    range (below 1/20 of it), ``|argument|`` is drawn on a log axis so that both the data
    and the range stay readable.
    """
    fig, axes = _figure((6.4, 2.8))
    ax = axes[0, 0]
    bound = K + 0.5
    _shade(ax, trace, run)
    if _is_linear(trace):
        arg = getattr(trace, "argument", None)
        per = getattr(trace, "max_argument_per_attempt", None)
        if arg is not None and arg.ndim == 3 and arg.shape[2] <= max_agents:
            x = np.asarray(trace.record_steps)
            vals = arg[:, run, :]
            signed = True
        elif per is not None:
            vals = np.asarray(per)[:, run][:, None]
            x = np.arange(vals.shape[0])
            signed = False
        else:
            raise ValueError("the trace has no quantizer arguments recorded")
        xlabel = "attempt k"
    else:
        q = getattr(trace, "q_arg", None)
        if q is None:
            raise ValueError("the trace has no quantizer arguments recorded")
        k = np.asarray(trace.k)
        delivered = np.asarray(trace.success)[k] & (k > 0)
        vals = np.where(delivered[:, None], np.asarray(q, dtype=float), np.nan)
        x = np.asarray(trace.t)
        signed = True
        if vals.shape[1] > max_agents:
            vals = np.nanmax(np.abs(vals), axis=1, initial=-np.inf)[:, None]
            vals[~np.isfinite(vals)] = np.nan
            signed = False
        xlabel = "t (s)"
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
        ax.plot(x, vals[:, i], ".", ms=2.5, color=f"C{i % 10}",
                label=(f"i = {i + 1}" if n <= 10 else None))
    if n > 10 or vals.shape[1] == 1:
        ax.lines[-1].set_label(r"$\max_i$ |argument|" if n == 1 else "agents")
    ax.axhline(bound, color="C3", ls="--", lw=1.0,
               label=r"$\pm(K + 1/2)$" if signed else r"$K + 1/2$")
    if signed:
        ax.axhline(-bound, color="C3", ls="--", lw=1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("quantizer argument" if signed else "|quantizer argument|")
    ax.set_title(f"K = {K}: largest |argument| {top:.3g} against the range {bound:g}", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    return fig


def plot_eso(trace):
    """ESO errors ``max_i |[rho; F] - rho_hat|`` per component against t (log scale)."""
    err = getattr(trace, "eso_error", None)
    if err is None:
        raise ValueError("the trace has no ESO errors recorded")
    err = np.abs(np.asarray(err, dtype=float))
    t = np.asarray(trace.t)
    m = err.shape[2]
    fig, axes = _figure((6.4, 2.9))
    ax = axes[0, 0]
    _shade(ax, trace)
    for j in range(m):
        lab = (rf"$\rho_{{{j + 1}}} - \hat\rho_{{{j + 1}}}$" if j < m - 1
               else rf"$F - \hat\rho_{{{m}}}$")
        e = err[:, :, j].max(axis=1)
        e = np.where(e > 0, e, np.nan)
        ax.semilogy(t, e, lw=1.1, color=f"C{j}", label=lab)
    tau0 = (getattr(trace, "params", None) or {}).get("tau0")
    if tau0 is not None:
        ax.axvline(float(tau0), color="k", ls=":", lw=1.0, label=r"$\tau_0$ (end of transient)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"$\max_i$ |ESO error|")
    ax.set_xlim(t[0], t[-1])
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    return fig


def plot_monte_carlo(final_errors, tolerance: float | None = None):
    """Histogram of the final consensus errors of a Monte-Carlo batch (log bins)."""
    e = np.asarray(final_errors, dtype=float).ravel()
    fig, axes = _figure((6.4, 2.6))
    ax = axes[0, 0]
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
    return fig


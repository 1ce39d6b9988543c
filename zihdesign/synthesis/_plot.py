"""The figure of a Pareto table: bits per link against the zooming speed (matplotlib).

matplotlib is imported when a figure is drawn, never with the package.
"""

from __future__ import annotations

import math

from zihdesign._core.plot import ResultPlot, subplots

__all__ = ["plot_pareto"]


def plot_pareto(table, ax=None, *, mark_K: int | None = None, paper: tuple | None = None,
                chosen: tuple | None = None):
    """Bits per link against 1 - gamma1* (left) and against transmissions (right).

    Parameters
    ----------
    table : ParetoTable
    ax : pair of matplotlib Axes, optional
        Draw there; a new pyplot figure otherwise.
    mark_K : int, optional
        The chosen design's K, drawn as a star at that row of the table.
    paper : (bits, one_minus_gamma1, transmissions, label), optional
        A reference point, e.g. the paper's hand-picked design (a square).
    chosen : (bits, one_minus_gamma1, transmissions, label), optional
        The design itself, drawn as a star at its own values (use this instead of
        ``mark_K`` when the design is not the table's optimum for its K, e.g. given
        parameters or a K beyond the table).

    Returns
    -------
    ResultPlot
        The figure and its ``(1, 2)`` axes.
    """
    fig, grid = subplots(1, 2, ax=ax, figsize=(9.0, 3.4))
    axes = grid[0]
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
    result = ResultPlot.of(fig, grid)
    result.set_plot_title(f"Theorem {table.theorem}, N = {table.spectrum.n}")
    return result

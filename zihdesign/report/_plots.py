"""Figures for designs and Pareto tables (computing lives elsewhere; this only draws)."""

from __future__ import annotations

import math

__all__ = ["plot_design", "plot_pareto"]


def _axes(ax, ncols: int = 1, figsize=(6.4, 3.6)):
    import matplotlib.pyplot as plt

    if ax is not None:
        return ax.figure, ax
    fig, ax = plt.subplots(1, ncols, figsize=figsize, constrained_layout=True)
    return fig, ax


def plot_pareto(table, ax=None, *, mark_K: int | None = None, paper: tuple | None = None):
    """Bits per link against 1 - gamma1* (left) and against transmissions (right).

    Parameters
    ----------
    table : ParetoTable
    ax : pair of matplotlib Axes, optional
    mark_K : int, optional
        The chosen design's K, drawn as a star.
    paper : (bits, one_minus_gamma1, transmissions, label), optional
        A reference point, e.g. the paper's hand-picked design.
    """
    fig, axes = _axes(ax, 2, figsize=(9.0, 3.4))
    bits = [r.bits for r in table.rows]
    d = [r.one_minus_gamma1 for r in table.rows]
    tx = [r.transmissions for r in table.rows]
    front = [r.pareto for r in table.rows]
    for a, y, lab in ((axes[0], d, "1 - gamma1* (certified)"),
                      (axes[1], tx, f"successful transmissions to shrink beta by {table.shrink:g}")):
        a.plot(y, bits, "o", color="0.6", label="K = 1..%d" % table.rows[-1].K)
        a.plot([v for v, f in zip(y, front) if f], [b for b, f in zip(bits, front) if f],
               "o-", color="C0", label="Pareto front")
        a.set_xlabel(lab)
        a.set_ylabel("bits per link and attempt")
        a.set_xscale("log")
        from matplotlib.ticker import NullFormatter

        a.xaxis.set_minor_formatter(NullFormatter())
        a.grid(True, alpha=0.3)
    if mark_K is not None:
        row = next((r for r in table.rows if r.K == mark_K), None)
        if row is not None:
            axes[0].plot(row.one_minus_gamma1, row.bits, "*", ms=14, color="C3", label=f"design K = {mark_K}")
            axes[1].plot(row.transmissions, row.bits, "*", ms=14, color="C3")
    if paper is not None:
        pb, pd, ptx, plab = paper
        axes[0].plot(pd, pb, "s", ms=8, color="C1", label=plab)
        if ptx is not None and math.isfinite(ptx):
            axes[1].plot(ptx, pb, "s", ms=8, color="C1")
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

"""The figure of a communication graph (networkx layout, matplotlib).

networkx and matplotlib are imported when a figure is drawn, never with the package.
"""

from __future__ import annotations

import numpy as np

from zihdesign._core.plot import ResultPlot, subplots

__all__ = ["MAX_DRAWN_AGENTS", "plot_graph"]

#: Above this many agents the graph is summarized by its degree histogram.
MAX_DRAWN_AGENTS = 200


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
        Draw there; a new pyplot figure otherwise.
    max_nodes : int
        Graphs with more agents are summarized by the histogram of their degrees.

    Returns
    -------
    ResultPlot
        The figure and its one axes (the nodes and edges are collections, not lines).
    """
    n = graph.n
    fig, grid = subplots(1, 1, ax=ax, figsize=(4.6, 3.4) if n <= max_nodes else (5.0, 3.0))
    ax = grid[0, 0]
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
        return ResultPlot.of(fig, grid)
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
    return ResultPlot.of(fig, grid)

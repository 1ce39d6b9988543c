"""Plots of linear simulations in the style of the paper's Figs. 5-6.

Kept apart from the computing modules so that matplotlib is imported only here, and
only when a plot is asked for. Time is in seconds (``t = k T``), the attempt index k on
the top axis; the figure is pyplot's, returned as a :class:`~zihdesign.ResultPlot`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from zihdesign._core.plot import ResultPlot, attempts_axis, envelope, shade_dos, subplots
from zihdesign.errors import SimulationError

__all__ = ["MAX_AGENT_CURVES", "plot_consensus"]

#: Above this many agents a panel draws the smallest and largest delta over all agents and
#: ``_SHOWN_AGENTS`` of them, not one curve per agent.
MAX_AGENT_CURVES = 50
_SHOWN_AGENTS = 8

_TITLES = {
    "zih": "zooming-in and holding (this paper)",
    "zih-ideal": "unquantized reference",
    "feng-ishii": "zooming-in/zooming-out (Feng-Ishii)",
}


def _draw(ax: Any, res: Any, run: int, component: int, title: str | None, T: float) -> None:
    # ``res`` is any SimulationResult (zihdesign.sim._interface): only its members are used.
    disagreement = res.signal("disagreement", run)
    if disagreement is None or res.recorded_attempts.size == 0:
        raise SimulationError(
            "plotting needs recorded trajectories; simulate with record='full' or a decimation",
            field="simulate.record",
        )
    order = disagreement.shape[-1]
    if not 0 <= component < order:
        raise SimulationError(
            f"component must be in 0..{order - 1}, got {component}", field="plot.component"
        )
    # T is the period of the panel's time axis: the baseline engine counts attempts
    # (dt = 1), so a baseline is drawn on the time axis of the result beside it
    scale = T / float(res.dt)
    ks = res.recorded_attempts
    delta = disagreement[:, :, component]
    stop = res.stopped_at(run)
    if stop is not None:  # a stopped run is drawn up to the attempt where it stopped
        keep = ks <= stop
        ks, delta = ks[keep], delta[keep]
    t = ks * T  # seconds, t = k T; the attempt index is the top axis (the paper's Figs. 5-6)
    shade_dos(ax, [(a * scale, w * scale) for a, w in res.failure_spans(run)])
    n = delta.shape[1]
    if n > MAX_AGENT_CURVES:
        # a curve per agent of a 10^5-agent graph took a minute to draw and save: draw the
        # smallest and largest delta over all agents (every extreme kept)
        # and a few agents through it
        ax.plot(*envelope(t, delta.min(axis=1)), color="0.55", lw=0.8,
                label=f"min, max over {n} agents")
        ax.plot(*envelope(t, delta.max(axis=1)), color="0.55", lw=0.8)
        shown = np.unique(np.linspace(0, n - 1, _SHOWN_AGENTS).round().astype(int))
    else:
        shown = np.arange(n)
    for i in shown:
        # min/max envelope: a 40,000-attempt run draws fast and keeps every peak
        ax.plot(*envelope(t, delta[:, i]), lw=1.0,
                label=f"i = {i + 1}" if shown.size <= 10 else None)
    ax.set_xlim(0, res.steps * T)
    ax.set_xlabel("t = kT (s)")
    attempts_axis(ax, T)
    ax.set_ylabel(rf"$\delta_{{i{component + 1}}}(kT)$")
    label = title if title is not None else _TITLES.get(res.scheme, res.scheme)
    if stop is not None:
        label += f" (stopped at k = {stop})"
    ax.set_title(label, fontsize=10)
    handles, _ = ax.get_legend_handles_labels()
    if handles:
        ax.legend(fontsize=8, loc="upper right", ncol=2 if len(handles) > 6 else 1)


def plot_consensus(
    result: Any,
    baseline: Any = None,
    *,
    run: int = 0,
    component: int = 0,
    axes: Sequence[Any] | Any | None = None,
    titles: Sequence[str] | None = None,
    ax: Sequence[Any] | Any | None = None,
) -> ResultPlot:
    """Draw ``delta_il(kT) = x_il(kT) - (1/N) sum_j x_jl(kT)`` against t = kT in seconds.

    The attempt index k is the top axis; failed attempts are shaded with one legend
    entry; long runs are drawn through their min/max envelope
    (:func:`zihdesign._core.plot.envelope`: every peak kept).

    Parameters
    ----------
    result : SimulationResult
        A run with recorded trajectories (any result of the interface of
        :mod:`zihdesign.sim._interface`).
    baseline : SimulationResult, optional
        Drawn on the left, ``result`` on the right (the layout of Fig. 5).
    run : int
        Which Monte-Carlo run to draw.
    component : int
        State component ``l - 1`` (0 draws ``delta_i1`` as in the paper).
    axes, ax : matplotlib Axes or sequence of them, optional
        Where to draw (one per panel); a new pyplot figure is made otherwise.
    titles : sequence of str, optional
        Panel titles, in panel order.

    Returns
    -------
    ResultPlot
        The figure, a ``(1, panels)`` array of axes and the lines on each.
    """
    panels = [baseline, result] if baseline is not None else [result]
    where = ax if ax is not None else axes
    if where is not None:
        n_given = np.asarray(where, dtype=object).size
        if n_given != len(panels):
            raise SimulationError(
                f"needs {len(panels)} axes, got {n_given}", field="plot.axes"
            )
    names = list(titles) if titles is not None else [None] * len(panels)
    if len(names) != len(panels):
        raise SimulationError(f"needs {len(panels)} titles, got {len(names)}", field="plot.titles")
    fig, ax_arr = subplots(1, len(panels), ax=where, figsize=(5.5 * len(panels), 4.0))
    for a, res, title in zip(ax_arr.flat, panels, names, strict=True):
        _draw(a, res, run, component, title, float(result.dt))
    return ResultPlot.of(fig, ax_arr)

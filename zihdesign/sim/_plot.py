"""Plots of linear simulations in the style of the paper's Figs. 5-6.

Kept apart from the computing modules so that matplotlib is imported only here, and
only when a plot is asked for.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from zihdesign.errors import SimulationError

__all__ = ["plot_consensus"]

_TITLES = {
    "zih": "zooming-in and holding (this paper)",
    "zih-ideal": "unquantized reference",
    "feng-ishii": "zooming-in/zooming-out (Feng-Ishii)",
}


def _draw(ax: Any, res: Any, run: int, component: int, title: str | None) -> None:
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
    ks = res.recorded_attempts
    delta = disagreement[:, :, component]
    stop = res.stopped_at(run)
    if stop is not None:  # a stopped run is drawn up to the attempt where it stopped
        keep = ks <= stop
        ks, delta = ks[keep], delta[keep]
    # the spans are in seconds; this figure counts attempts (as the paper's Figs. 5-6)
    spans = [(a / res.dt, w / res.dt) for a, w in res.failure_spans(run)]
    if spans:
        # One collection for all spans: thousands of attempts under 95% DoS stay cheap.
        ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color="0.85", lw=0)
    for i in range(delta.shape[1]):
        ax.plot(ks, delta[:, i], lw=1.0, label=f"i = {i + 1}" if delta.shape[1] <= 10 else None)
    ax.set_xlim(0, res.steps)
    ax.set_xlabel("k")
    ax.set_ylabel(rf"$\delta_{{i{component + 1}}}(kT)$")
    label = title if title is not None else _TITLES.get(res.scheme, res.scheme)
    if stop is not None:
        label += f" (stopped at k = {stop})"
    ax.set_title(label, fontsize=10)
    if delta.shape[1] <= 10:
        ax.legend(fontsize=8, loc="upper right")


def plot_consensus(
    result: Any,
    baseline: Any = None,
    *,
    run: int = 0,
    component: int = 0,
    axes: Sequence[Any] | Any | None = None,
    titles: Sequence[str] | None = None,
) -> Any:
    """Draw ``delta_il(k) = x_il(kT) - (1/N) sum_j x_jl(kT)`` against k.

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
    axes : matplotlib Axes or sequence of them, optional
        Where to draw (one per panel); a new figure is made otherwise.
    titles : sequence of str, optional
        Panel titles, in panel order.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure  # lazy: simulating never needs matplotlib

    panels = [baseline, result] if baseline is not None else [result]
    if axes is None:
        fig = Figure(figsize=(5.5 * len(panels), 4.0), layout="constrained")
        ax_list = list(np.atleast_1d(fig.subplots(1, len(panels))))
    else:
        ax_list = list(np.atleast_1d(np.asarray(axes, dtype=object)))
        if len(ax_list) != len(panels):
            raise SimulationError(
                f"needs {len(panels)} axes, got {len(ax_list)}", field="plot.axes"
            )
        fig = ax_list[0].figure
    names = list(titles) if titles is not None else [None] * len(panels)
    if len(names) != len(panels):
        raise SimulationError(f"needs {len(panels)} titles, got {len(names)}", field="plot.titles")
    for ax, res, title in zip(ax_list, panels, names, strict=True):
        _draw(ax, res, run, component, title)
    return fig

"""What every ``.plot()`` returns: a pyplot figure with its axes and lines (python-control's ``ControlPlot``).

Every result's ``plot()`` draws on a figure made with :func:`matplotlib.pyplot.subplots`,
so Jupyter's inline backend (and any interactive backend) shows it with no extra code,
and returns a :class:`ResultPlot`: the figure, a 2-D array of its axes, the lines drawn
on each axes and the legend, as python-control's ``ControlPlot`` does. Given ``ax=``, a
plot draws there and makes no figure.

The helpers here are shared by the plotting modules of every layer: :func:`subplots`
(the figure or the caller's axes), :func:`envelope` (the min/max decimation that draws a
40,000-attempt run in a fraction of a second without losing a peak), :func:`shade_dos`
(failed attempts shaded with one legend entry) and :func:`attempts_axis` (the attempt
index ``k = t / T`` on a secondary top axis). matplotlib is imported only when a figure
is drawn. This module imports nothing from zihdesign but :mod:`zihdesign.errors`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from zihdesign.errors import SimulationError

__all__ = [
    "DOS_LABEL",
    "ENVELOPE_BINS",
    "ResultPlot",
    "attempts_axis",
    "envelope",
    "shade_dos",
    "subplots",
]

#: The one legend entry of the shaded failed attempts.
DOS_LABEL = "DoS (failed attempts)"

#: Bins of the min/max envelope: a curve with more points than twice this is drawn
#: through the smallest and the largest value of each bin (about two points per pixel
#: column of a 10-inch figure at 100 dpi), so every peak of the full signal is kept.
ENVELOPE_BINS = 1000


def _as_axes_array(ax: Any, shape: tuple[int, int] | None) -> np.ndarray:
    arr = np.asarray(ax, dtype=object) if isinstance(ax, (Sequence, np.ndarray)) else None
    if arr is None:
        arr = np.empty((1, 1), dtype=object)
        arr[0, 0] = ax
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1) if shape is None or shape[0] == 1 else arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise SimulationError(f"ax must be one Axes or a 1-D/2-D array of them, got shape {arr.shape}",
                              field="plot.ax")
    if shape is not None and arr.size != shape[0] * shape[1]:
        raise SimulationError(f"this plot needs {shape[0] * shape[1]} axes, got {arr.size}",
                              field="plot.ax")
    if shape is not None:
        arr = arr.reshape(shape)
    return arr


def subplots(nrows: int = 1, ncols: int = 1, *, ax: Any = None,
             figsize: tuple[float, float] = (6.4, 3.6), **kw: Any) -> tuple[Any, np.ndarray]:
    """``(figure, axes)``: the caller's axes and their figure, else a new pyplot figure.

    Parameters
    ----------
    nrows, ncols : int
        The grid of axes the plot draws on.
    ax : matplotlib Axes or array of them, optional
        Draw there (``nrows * ncols`` of them); no figure is made.
    figsize : (float, float)
        Inches, for a new figure.
    **kw
        Passed to :func:`matplotlib.pyplot.subplots` (e.g. ``sharex``).

    Returns
    -------
    figure : matplotlib.figure.Figure
    axes : numpy.ndarray
        ``(nrows, ncols)`` object array of Axes.
    """
    if ax is not None:
        arr = _as_axes_array(ax, (nrows, ncols))
        return arr[0, 0].figure, arr
    import matplotlib.pyplot as plt  # lazy: computing never needs matplotlib

    # pyplot-managed, so that Jupyter's inline backend displays it with no extra code
    fig, axes = plt.subplots(nrows, ncols, figsize=figsize, squeeze=False,
                             layout="constrained", **kw)
    return fig, axes


@dataclass(frozen=True, eq=False, repr=False)
class ResultPlot:
    """A drawn figure: the pyplot figure, its axes, the lines on them and the legend.

    What every ``plot()`` of zihdesign returns, after python-control's ``ControlPlot``.
    Attributes a Figure has and a ResultPlot does not (``suptitle``, ``tight_layout``,
    ...) are the figure's, so ``fig = v.plot(); fig.savefig(path)`` works as it did when
    ``plot()`` returned the Figure itself. Close it with :meth:`close` (pyplot's
    ``plt.close`` wants ``.figure``).

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure (pyplot-managed unless the caller's axes were on a bare Figure).
    axes : numpy.ndarray
        2-D object array of the Axes drawn on, in the plot's layout.
    lines : numpy.ndarray
        Same shape as ``axes``; each entry the list of ``Line2D`` drawn on that axes.
    legend : matplotlib.legend.Legend or numpy.ndarray or None
        The legend, or an array of them (None where an axes has none) when several
        axes carry one.
    """

    figure: Any
    axes: np.ndarray
    lines: np.ndarray
    legend: Any = None

    @classmethod
    def of(cls, figure: Any, axes: Any) -> ResultPlot:
        """The ResultPlot of ``axes`` as drawn: their lines and legends read back.

        Parameters
        ----------
        figure : matplotlib.figure.Figure
        axes : Axes or array of Axes
            Reshaped to 2-D (a 1-D array is one row).
        """
        arr = _as_axes_array(axes, None)
        lines = np.empty(arr.shape, dtype=object)
        legends = np.empty(arr.shape, dtype=object)
        for idx, a in np.ndenumerate(arr):
            lines[idx] = list(a.get_lines())
            legends[idx] = a.get_legend()
        found = [g for g in legends.flat if g is not None]
        if len(found) == 0 and figure.legends:
            legend: Any = figure.legends[0]
        elif len(found) <= 1:
            legend = found[0] if found else None
        else:
            legend = legends
        return cls(figure, arr, lines, legend)

    # ---------------------------------------------------------------- the figure's
    def savefig(self, *args: Any, **kwargs: Any) -> None:
        """Save the figure (:meth:`matplotlib.figure.Figure.savefig`)."""
        self.figure.savefig(*args, **kwargs)

    def set_plot_title(self, title: str, frame: str = "axes", **kwargs: Any) -> None:
        """Title of the whole plot, centred over the axes (``frame="axes"``) or the figure.

        Parameters
        ----------
        title : str
        frame : {"axes", "figure"}
            ``"axes"`` centres the title over the axes, which looks better when a
            legend or colour bar sits beside them (python-control's default).
        **kwargs
            Passed to :meth:`matplotlib.figure.Figure.suptitle`.
        """
        if frame not in ("axes", "figure"):
            raise SimulationError(f"frame must be 'axes' or 'figure', got {frame!r}",
                                  field="plot.frame")
        if frame == "axes":
            if self.figure.get_layout_engine() is not None:
                # the positions the layout engine gives, not the initial ones
                self.figure.draw_without_rendering()
            boxes = [a.get_position() for a in self.axes.flat]
            kwargs.setdefault("x", (min(b.x0 for b in boxes) + max(b.x1 for b in boxes)) / 2)
        self.figure.suptitle(title, **kwargs)

    def close(self) -> None:
        """Forget the figure in pyplot (frees it; the object still saves)."""
        import matplotlib.pyplot as plt

        plt.close(self.figure)

    def __getattr__(self, name: str) -> Any:
        # only reached for names a ResultPlot does not have: the figure's methods, so code
        # written when plot() returned the Figure keeps working (never private names, which
        # copy and pickle probe)
        if name.startswith("_") or name in _FIELDS:  # a field not set yet: no recursion
            raise AttributeError(name)
        return getattr(self.figure, name)

    def __repr__(self) -> str:
        n = sum(len(v) for v in self.lines.flat)
        titles = [a.get_title() for a in self.axes.flat if a.get_title()]
        head = f"ResultPlot({self.axes.shape[0]}x{self.axes.shape[1]} axes, {n} lines"
        return head + (f", {titles[0]!r}" if titles else "") + ")"


_FIELDS = frozenset(("figure", "axes", "lines", "legend"))


def envelope(x: Any, y: Any, bins: int = ENVELOPE_BINS) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``(x, y)`` to draw: all of them, or each bin's smallest and largest.

    A curve of more than ``2 * bins`` points is cut into ``bins`` runs of consecutive
    points; from each the point with the smallest and the one with the largest ``y`` are
    kept, in their order, with the first and last points of the curve. Drawn as a line,
    this is the curve's min/max envelope at about two points per bin: every extreme of
    the full signal is on it (``max |y|`` is kept exactly), and a 40,000-attempt run
    draws as about 2,000 points. NaN values are skipped when a bin has finite ones.

    Parameters
    ----------
    x, y : array_like
        1-D, the same length (``x`` ascending).
    bins : int
        Number of bins (at least 1).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The kept ``x`` and ``y``.
    """
    x = np.asarray(x)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or y.ndim != 1:
        raise SimulationError(f"x and y must be 1-D of one length, got {x.shape} and {y.shape}",
                              field="plot.signal")
    n = y.size
    if n <= 2 * max(int(bins), 1):
        return x, y
    m = -(-n // int(bins))  # points per bin, rounded up
    pad = m * -(-n // m) - n
    hi = np.concatenate([np.where(np.isnan(y), -np.inf, y), np.full(pad, -np.inf)]).reshape(-1, m)
    lo = np.concatenate([np.where(np.isnan(y), np.inf, y), np.full(pad, np.inf)]).reshape(-1, m)
    start = np.arange(hi.shape[0]) * m
    keep = np.concatenate([[0, n - 1], start + hi.argmax(axis=1), start + lo.argmin(axis=1)])
    keep = np.unique(keep[keep < n])
    return x[keep], y[keep]


def shade_dos(ax: Any, spans: Sequence[tuple[float, float]], *, color: str = "0.85",
              label: str | None = DOS_LABEL) -> Any:
    """Shade the failed attempts: one collection for all spans, one legend entry.

    Parameters
    ----------
    ax : matplotlib Axes
    spans : sequence of (start, width)
        In the units of the x axis (seconds), e.g. ``result.failure_spans(run)``.
    color : str
    label : str or None
        The legend entry (None for none).

    Returns
    -------
    matplotlib.collections.PolyCollection or None
        None when there is no span.
    """
    spans = [(float(a), float(w)) for a, w in spans]
    if not spans:
        return None
    # One collection for all spans: thousands of failed runs under 95% DoS stay cheap.
    return ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color=color,
                          lw=0, zorder=0, label=label)


def attempts_axis(ax: Any, T: float, label: str = "attempt k") -> Any:
    """The attempt index ``k = t / T`` on a secondary x axis at the top of ``ax``."""
    T = float(T)
    sec = ax.secondary_xaxis("top", functions=(lambda t: t / T, lambda k: k * T))
    sec.set_xlabel(label, fontsize=8)
    sec.tick_params(labelsize=7)
    return sec

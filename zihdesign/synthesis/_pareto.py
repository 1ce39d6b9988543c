"""The Pareto table: bits per link against the fastest certified zooming, K = 1..Kmax."""

from __future__ import annotations

import csv
import io
from dataclasses import asdict, dataclass

from zihdesign._core.progress import track
from zihdesign.graph import Spectrum
from zihdesign.synthesis._plot import plot_pareto
from zihdesign.synthesis._synthesize import DEFAULT_BETA0_MARGIN, DEFAULT_MARGIN, synthesize

__all__ = ["ParetoRow", "ParetoTable", "pareto_table"]


@dataclass(frozen=True)
class ParetoRow:
    """One K of the Pareto table."""

    K: int
    levels: int
    bits: int
    gamma1: float
    one_minus_gamma1: float
    c: float
    eps0: float | None
    beta0: float
    transmissions: float
    pareto: bool

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class ParetoTable:
    """Certified trade-off between quantizer levels and zooming speed.

    ``transmissions`` is the number of successful transmissions for beta to shrink by
    ``shrink`` (default 10^3): ``ceil(ln(shrink) / -ln(gamma1))``. ``pareto`` marks the
    rows no other row beats on both bits and speed (for equal bits, the largest K).
    """

    theorem: str
    rows: tuple[ParetoRow, ...]
    shrink: float
    spectrum: Spectrum

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "theorem": self.theorem,
            "shrink": self.shrink,
            "graph": self.spectrum.to_dict(),
            "rows": [r.to_dict() for r in self.rows],
        }

    def to_csv(self) -> str:
        """The rows as CSV text."""
        buf = io.StringIO()
        fields = list(ParetoRow.__dataclass_fields__)
        w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
        w.writeheader()
        for r in self.rows:
            w.writerow(
                {
                    k: ("" if v is None else repr(v) if isinstance(v, float) else v)
                    for k, v in r.to_dict().items()
                }
            )
        return buf.getvalue()

    def plot(
        self,
        ax=None,
        *,
        mark_K: int | None = None,
        paper: tuple | None = None,
        chosen: tuple | None = None,
    ):
        """Bits against 1 - gamma1* and against transmissions (see :func:`plot_pareto`).

        Parameters
        ----------
        ax : pair of matplotlib Axes, optional
            Draw into these (e.g. a report's figure); default: a new pyplot figure.
        mark_K, paper, chosen :
            As in :func:`~zihdesign.synthesis.plot_pareto`.

        Returns
        -------
        ResultPlot
            A pyplot figure (Jupyter displays it) and its ``(1, 2)`` axes; ``savefig``
            works as on the figure.
        """
        return plot_pareto(self, ax=ax, mark_K=mark_K, paper=paper, chosen=chosen)

    def __repr__(self) -> str:
        return f"ParetoTable(theorem={self.theorem!r}, K=1..{self.rows[-1].K}, N={self.spectrum.n})"


def pareto_table(
    spectrum: Spectrum,
    *,
    theorem: str,
    T: float,
    C_h: float,
    k=(),
    K_max: int = 16,
    shrink: float = 1e3,
    beta0_margin: float = DEFAULT_BETA0_MARGIN,
    margin: float = DEFAULT_MARGIN,
    progress: bool = False,
) -> ParetoTable:
    """Synthesize the fastest certified design (with ``margin``) for every K = 1..K_max.

    ``progress`` shows a bar (one step per K) on a terminal.
    """
    rows = []
    for K in track(range(1, K_max + 1), f"Pareto table, K = 1..{K_max}", progress=progress):
        s = synthesize(
            spectrum,
            theorem=theorem,
            T=T,
            C_h=C_h,
            k=k,
            K=K,
            beta0_margin=beta0_margin,
            margin=margin,
        )
        p = s.parameters
        tx = p.transmissions_to_shrink(shrink)  # the one home of this count
        rows.append(
            [K, p.levels, p.bits, p.gamma1, p.one_minus_gamma1, p.c, p.eps0, p.beta0, float(tx)]
        )
    out = []
    for i, r in enumerate(rows):
        dominated = any(o[2] <= r[2] and o[4] > r[4] for j, o in enumerate(rows) if j != i)
        out.append(ParetoRow(*r, pareto=not dominated))
    return ParetoTable(str(theorem), tuple(out), float(shrink), spectrum)

"""Design reports and figures: renders the objects it is given.

:func:`write_report` writes ``report.html`` (self-contained, opens offline),
``report.md`` (with its figures as PNG files beside it) and ``report.pdf``;
:func:`build_report` returns the same in memory as a :class:`Report` (it displays
itself in notebooks); :func:`render_html` is the short HTML summary (parameters and
certificate) behind ``Design._repr_html_``. The report reads no spec and computes no
design: the caller passes the graph, the Pareto table and the plant equations
(:func:`zihdesign.workflow.report_inputs` gathers them). See ``docs/reports.md``.
"""

from zihdesign.report._model import PlantEquations
from zihdesign.report._plots import (
    plot_beta,
    plot_design,
    plot_eso,
    plot_monte_carlo,
    plot_quantizer,
)
from zihdesign.report._report import (
    FORMATS,
    Report,
    ReportFigure,
    build_report,
    render_html,
    write_report,
)

__all__ = [
    "FORMATS",
    "PlantEquations",
    "Report",
    "ReportFigure",
    "build_report",
    "plot_beta",
    "plot_design",
    "plot_eso",
    "plot_monte_carlo",
    "plot_quantizer",
    "render_html",
    "write_report",
]

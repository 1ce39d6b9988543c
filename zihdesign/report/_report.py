"""Design reports: one self-contained HTML page, Markdown with PNG figures, and its PDF.

:func:`build_report` renders what it is given — the design (parameters, certificate,
plant), its verification (any :class:`~zihdesign.sim.SimulationResult`), the
communication graph, the Pareto table and the plant's equations — into a
:class:`Report`; :func:`write_report` saves it. The report computes nothing itself and
reads no spec: :func:`zihdesign.workflow.report_inputs` (or ``Design.report``) gathers
those objects.

Design choices:

* **Offline.** The HTML has its CSS inline and every figure and formula embedded as a
  base64 PNG; it has no scripts and no external URL, so it opens anywhere.
* **No user text is evaluated.** Strict-feedback equations arrive as LaTeX built by the
  caller with the project's whitelist parser (:class:`PlantEquations`); without them
  the text is shown verbatim (escaped). Linear plants are rendered from their numbers.
* **Formulas** are drawn with matplotlib's mathtext (no TeX installation); matrices are
  tables.
* **One document.** report.pdf is report.html printed by WeasyPrint with the print
  stylesheet (``_templates/print.css``), and report.md is rendered from the same
  context: the three carry the same section, figure and equation numbers.
* **One output set.** The report files are staged and published with design.json,
  which is renamed in last and records their sha256 (:mod:`zihdesign._core.io`).

The pieces live in ``_model`` (tables, figures), ``_latex`` (formulas), ``_plant`` and
``_sections`` (the sections), ``_plots`` (figures) and ``_pdf`` (printing the HTML).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from zihdesign._core.io import lock, stage
from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import SpecError
from zihdesign.report._model import (
    _RC,
    DESIGN_JSON,
    FIG_DPI,
    FORMATS,
    PlantEquations,
    ReportFigure,
    _check_formats,
)
from zihdesign.report._pdf import PANGO_HINT, pdf_available, render_pdf
from zihdesign.report._sections import _Builder

__all__ = ["FORMATS", "Report", "ReportFigure", "build_report", "render_html", "write_report"]


@dataclass(frozen=True, eq=False)
class Report:
    """A rendered design report.

    Attributes
    ----------
    title : str
    html : str
        The complete, self-contained HTML document.
    markdown : str
        Markdown that links its figures as ``report-<name>.png`` (see :meth:`save`).
    figures : tuple of ReportFigure
    fragment : str
        The HTML body (scoped CSS included) for embedding, e.g. in a notebook.
    context : dict
        The tables, formulas and notes the templates were rendered from.
    """

    title: str
    html: str
    markdown: str
    figures: tuple[ReportFigure, ...]
    fragment: str = field(repr=False, default="")
    context: dict = field(repr=False, default_factory=dict)

    def _repr_html_(self) -> str:
        return self.fragment

    def figure(self, name: str) -> ReportFigure:
        """The figure called ``name`` (``graph``, ``pareto``, ``consensus``, ...)."""
        for f in self.figures:
            if f.name == name:
                return f
        raise KeyError(f"no figure {name!r}; figures: {', '.join(f.name for f in self.figures)}")

    def pdf_bytes(self) -> bytes:
        """The PDF version: :attr:`html` printed on A4 pages by WeasyPrint.

        Raises
        ------
        OutputError
            WeasyPrint cannot load the Pango library it needs.
        """
        return render_pdf(self)

    def save(self, out_dir: str | Path, formats: Sequence[str] = FORMATS, *,
             index: dict | None = None) -> dict[str, Path]:
        """Write ``report.html``, ``report.md`` (+ figure PNGs) and ``report.pdf`` as one set.

        The files are staged and published together with ``design.json`` (the index,
        renamed in last, whose ``outputs`` block records the sha256 of every report
        file); see :mod:`zihdesign._core.io`. If anything fails, ``out_dir`` keeps its old
        design.json and report set.

        report.pdf needs WeasyPrint's Pango library: without it, the other formats asked
        for are written and a ``ZihWarning`` says why the PDF is
        not; asked alone, the PDF raises :class:`~zihdesign.errors.OutputError`.

        Parameters
        ----------
        out_dir : path
        formats : sequence of {"html", "md", "pdf"}
        index : dict, optional
            The design.json content to publish (default: the rendered design's
            ``to_dict()``).

        Returns
        -------
        dict
            ``{"html": path, "md": path, "pdf": path, "design": path}`` for the files
            written, plus ``"figure:<name>"`` for each PNG written next to report.md.
        """
        formats = _check_formats(formats)
        why = pdf_available() if "pdf" in formats else None
        if why is not None and len(formats) > 1:
            # the other formats are still worth writing; asked alone, the PDF raises
            warnings.warn(f"report.pdf not written: {PANGO_HINT} ({why})", ZihWarning,
                          stacklevel=2)
            formats = tuple(f for f in formats if f != "pdf")
        if index is None:
            design = self.context.get("design_object")
            if design is None:
                raise SpecError("a report set needs the design.json it renders",
                                field="report.index")
            index = design.to_dict()
        keys: dict[str, str] = {}
        with lock(out_dir), stage(out_dir, DESIGN_JSON) as st:
            if "md" in formats:
                for f in self.figures:
                    st.write(f.filename, f.png)
                    keys[f"figure:{f.name}"] = f.filename
                st.write("report.md", self.markdown.encode("utf-8"))
                keys["md"] = "report.md"
            if "html" in formats:
                st.write("report.html", self.html.encode("utf-8"))
                keys["html"] = "report.html"
            if "pdf" in formats:
                st.write("report.pdf", self.pdf_bytes())
                keys["pdf"] = "report.pdf"
            published = st.publish({k: v for k, v in index.items() if k != "outputs"})
        out = {k: published[name] for k, name in keys.items()}
        out["design"] = published[DESIGN_JSON]
        return out

    def __repr__(self) -> str:
        return f"Report({self.title!r}, figures={[f.name for f in self.figures]})"


def _env(kind: str):
    import jinja2

    loader = jinja2.FileSystemLoader(str(Path(__file__).with_name("_templates")))
    env = jinja2.Environment(loader=loader, autoescape=(kind == "html"),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True)
    env.filters["mdcell"] = _md_cell
    env.filters["fence"] = _fence
    env.filters["slug"] = lambda s: re.sub(r"[^a-z0-9]+", "-", str(s).lower()).strip("-")
    return env


def _fence(text: str) -> str:
    """A code fence longer than any run of backticks in ``text``."""
    runs = [len(m) for m in re.findall(r"`+", str(text))]
    return "`" * max(3, max(runs, default=0) + 1)


def _md_cell(s: Any) -> str:
    """Text for a Markdown table cell or paragraph, shown literally.

    Markdown is not HTML: ``&lt;`` would be shown as typed by viewers that do not decode
    entities in text, so markup characters get CommonMark backslash escapes instead
    (``\\<`` can start no tag, so user text still cannot inject HTML).
    """
    s = str(s).replace("\\", "\\\\").replace("\n", " ")
    return re.sub(r"([|*_<>`\[\]&])", r"\\\1", s)


def _css(name: str = "report.css") -> str:
    return (Path(__file__).with_name("_templates") / name).read_text(encoding="utf-8")


def _figref(figures: Sequence[ReportFigure]):
    """``figref(figs)``: "Figure 3", "Figures 3 and 4" or "Figures 3–5", numbered as the
    captions are (the order of ``figures``), for the text that cites them."""
    number = {id(f): i for i, f in enumerate(figures, 1)}

    def ref(figs: Sequence[ReportFigure]) -> str:
        ns = sorted(number[id(f)] for f in figs)
        if len(ns) == 1:
            return f"Figure {ns[0]}"
        if ns == list(range(ns[0], ns[-1] + 1)):
            return (f"Figures {ns[0]} and {ns[1]}" if len(ns) == 2
                    else f"Figures {ns[0]}–{ns[-1]}")
        return "Figures " + ", ".join(map(str, ns[:-1])) + f" and {ns[-1]}"

    return ref


def build_report(design: Any, *, verification: Any = None, graph: Any = None,
                 graph_source: str | None = None, pareto: Any = None, pareto_note: str = "",
                 paper: tuple | None = None,
                 equations: PlantEquations | None = None,
                 campaign: Mapping[str, Any] | None = None) -> Report:
    """Render the report of a design in memory (HTML, Markdown, figures).

    Everything drawn is passed in; the report computes and looks up nothing (use
    :func:`zihdesign.workflow.report_inputs` to gather the inputs from a spec).

    Parameters
    ----------
    design : Design
    verification : Verification, optional
        The result of :func:`zihdesign.simulate` (a :class:`~zihdesign.sim.SimulationResult`);
        its trajectories are drawn. Without it, ``design.verification`` (a summary) is
        shown as tables.
    graph : Graph, optional
        The communication graph, drawn with ``graph.plot(ax=...)``. Without it the
        section shows the spectrum only.
    graph_source : str, optional
        Where the graph came from, shown in the graph table.
    pareto : ParetoTable, optional
        The certified trade-off, drawn with ``pareto.plot(ax=...)`` and tabulated.
    pareto_note : str
        A note on the table (how it was computed, or why there is none).
    paper : (bits, one_minus_gamma1, transmissions, label), optional
        A reference design drawn beside this one on the Pareto plot.
    equations : PlantEquations, optional
        The strict-feedback plant's equations as LaTeX; without them they are shown as
        the design.json text.
    campaign : dict, optional
        ``{"summary": dict, "figure": ResultPlot or None, "source": str}``: a campaign's
        summary (:func:`zihdesign.workflow._campaign_summary.campaign_summary`) and its
        figure, shown as a section (a table per sweep point and the figure).

    Returns
    -------
    Report
    """
    import matplotlib

    with matplotlib.rc_context(_RC):
        b = _Builder(design, verification=verification, graph=graph, graph_source=graph_source,
                     pareto=pareto, pareto_note=pareto_note, paper=paper, equations=equations,
                     campaign=campaign)
        head = b.header()
        ctx = {
            **head,
            "css": _css(),
            "graph": b.graph_section(),
            "plant": b.plant_section(),
            "gains": b.gains_section(),
            "network": b.network_section(),
            "certificate": b.certificate_section(),
            "pareto": b.pareto_section(),
            "verification": b.verification_section(),
            "campaign": b.campaign_section(),
            "reproducibility": b.reproducibility_section(),
        }
        ctx["report_notes"] = list(b.notes)
        if head.get("forged"):
            ctx["report_notes"].insert(0, f"FORGED/UNVERIFIED: {head['trust_reason']}")
        ctx["figures"] = tuple(b.figures)
    ctx["fig_dpi"] = FIG_DPI
    ctx["print_css"] = _css("print.css")
    ctx["figref"] = _figref(b.figures)
    env = _env("html")
    fragment = env.get_template("fragment.html.j2").render(inline_css=True, **ctx)
    body = env.get_template("fragment.html.j2").render(inline_css=False, **ctx)
    html = env.get_template("report.html.j2").render(body=body, **ctx)
    md = _env("md").get_template("report.md.j2").render(**ctx)
    ctx["design_object"] = design  # for Report.save, which publishes design.json with the set
    return Report(head["title"], html, md, tuple(b.figures), fragment, ctx)


def write_report(design: Any, out_dir: str | Path, *, verification: Any = None,
                 graph: Any = None, graph_source: str | None = None, pareto: Any = None,
                 pareto_note: str = "", paper: tuple | None = None,
                 equations: PlantEquations | None = None, formats: Sequence[str] = FORMATS,
                 index: dict | None = None,
                 campaign: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """Write the design report into ``out_dir``, with design.json, as one output set.

    Files: ``report.html`` (self-contained: inline CSS, embedded PNGs, no scripts or
    URLs), ``report.md`` with its figures as ``report-<name>.png`` beside it,
    ``report.pdf``, and ``design.json``, the index of the set, published last with the
    sha256 of each report file in its ``outputs`` block. Files of an older set that the
    new one does not have are removed; if anything fails, the old set is kept whole.

    Parameters
    ----------
    design : Design
    out_dir : path
    verification, graph, graph_source, pareto, pareto_note, paper, equations, campaign
        See :func:`build_report`.
    formats : sequence of {"html", "md", "pdf"}
    index : dict, optional
        The design.json content to publish (default ``design.to_dict()``); the CLI
        passes the file it read so that its content is kept as it was.

    Returns
    -------
    dict
        ``{"html": Path, "md": Path, "pdf": Path, "design": Path,
        "figure:<name>": Path, ...}``.
    """
    formats = _check_formats(formats)
    rep = build_report(design, verification=verification, graph=graph,
                       graph_source=graph_source, pareto=pareto, pareto_note=pareto_note,
                       paper=paper, equations=equations, campaign=campaign)
    try:
        return rep.save(out_dir, formats, index=index)
    finally:
        _release(rep)


def _release(rep: Report) -> None:
    for f in rep.figures:
        if f.figure is not None:
            try:
                f.figure.clear()
            except Exception:  # pragma: no cover
                pass


def render_html(design: Any) -> str:
    """A short HTML fragment (parameters and certificate), e.g. for ``Design._repr_html_``.

    No figures, so it is fast; the CSS is scoped to the fragment.
    """
    b = _Builder(design)
    ctx = {**b.header(), "css": _css(), "network": b.network_section(),
           "certificate": b.certificate_section()}
    return _env("html").get_template("short.html.j2").render(**ctx)

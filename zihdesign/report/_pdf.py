"""The PDF version of a report: tables and formulas flowed onto A4 pages, figures as
vector pages (matplotlib's PDF backend; no TeX installation needed)."""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

from zihdesign.report._model import _RC, Formula, Matrix, Table

__all__ = ["render_pdf"]

_A4 = (8.27, 11.69)
#: TrueType (42) embeds fonts journals accept (Type 3 is often refused).
_PDF_FONTTYPE = 42


def render_pdf(rep: Any) -> bytes:
    """The PDF of a :class:`~zihdesign.report.Report` (tables as text pages, figures as
    vector pages)."""
    import logging

    import matplotlib
    from matplotlib.backends.backend_pdf import PdfPages

    ctx = rep.context
    buf = io.BytesIO()
    ft = logging.getLogger("fontTools")
    level = ft.level
    ft.setLevel(logging.ERROR)  # font subsetting chatters about DejaVu's head timestamps
    try:
        return _pdf_pages(rep, ctx, buf, matplotlib, PdfPages)
    finally:
        ft.setLevel(level)


def _pdf_pages(rep, ctx, buf, matplotlib, PdfPages) -> bytes:
    with matplotlib.rc_context({**_RC, "pdf.fonttype": _PDF_FONTTYPE}):
        with PdfPages(buf, metadata={"Title": rep.title, "Creator": f"zihdesign {ctx['version']}",
                                     "Producer": None, "CreationDate": None}) as pdf:
            w = _PdfWriter(pdf, rep.title)
            w.title_block(ctx)
            w.table(ctx["key"], "Key figures")
            w.table(ctx["network"], "Network, quantizer and protocol parameters")
            w.table(ctx["graph"]["table"], "Communication graph")
            w.table(ctx["certificate"]["table"], "Certificate — " + ctx["certificate"]["verdict"],
                    widths=(3, 12, 32, 12, 4, 13, 8, 8, 6, 11), drop=(10,))
            cert_notes = [c for c in ctx["certificate"]["table"].rows if c[10].text]
            for r in cert_notes:
                w.paragraph(f"Condition {r[0].text} {r[1].text}: {r[10].text}", size=7)
            for n in ctx["certificate"]["notes"]:
                w.paragraph(n, size=7)
            pl = ctx["plant"]
            if pl:
                w.heading(pl["title"])
                for f in pl["formulas"]:
                    w.formula(f)
                for m in pl["matrices"]:
                    w.formula(Formula(None, _matrix_text(m)))
                for f in pl.get("params", []):
                    w.formula(f)
                for t in pl["tables"]:
                    w.table(t, None)
                can = pl["canonical"]
                if can["formulas"] or can["matrices"]:
                    w.heading(can["title"], size=10)
                    for f in can["formulas"]:
                        w.formula(f)
                    for m in can["matrices"]:
                        w.formula(Formula(None, _matrix_text(m)))
                for n in pl["notes"]:
                    w.paragraph(n)
            g = ctx["gains"]
            if g:
                w.heading("Gains k and the eigenvalues of Ã")
                for f in g["formulas"]:
                    w.formula(f)
                w.table(g["table"], None)
                w.table(g["eigen"], None)
            if ctx["pareto"] and ctx["pareto"].get("table") is not None:
                w.table(ctx["pareto"]["table"], "Pareto table")
            ver = ctx["verification"]
            if ver:
                for i, t in enumerate(ver["tables"]):
                    w.table(t, "Verification under DoS" if i == 0 else None)
                for n in ver["notes"]:
                    w.paragraph(n)
            w.table(ctx["reproducibility"], "Reproducibility")
            for n in ctx["report_notes"]:
                w.paragraph(n)
            w.flush()
            for f in rep.figures:
                fig = f.figure
                if fig is None:
                    continue
                w.figure_page(fig, f.caption)
    return buf.getvalue()


def _matrix_text(m: Matrix) -> str:
    width = max((len(c) for r in m.rows for c in r), default=1)
    lines = ["[" + "  ".join(c.rjust(width) for c in r) + "]" for r in m.rows]
    pad = " " * (len(m.name) + 3)
    return "\n".join((f"{m.name} = " if i == len(lines) // 2 else pad) + ln
                     for i, ln in enumerate(lines))


class _PdfWriter:
    """Flows headings, paragraphs, formulas and tables onto A4 pages."""

    MARGIN = 0.6  # inches
    LINE = 0.155  # inches per line at 7.5 pt

    def __init__(self, pdf, title: str):
        self.pdf = pdf
        self.title = title
        self.fig = None
        self.y = 0.0
        self.page = 0

    # ---------------------------------------------------------------- pages
    def _new_page(self):
        from matplotlib.figure import Figure

        self.flush()
        self.fig = Figure(figsize=_A4)
        self.page += 1
        self.y = _A4[1] - self.MARGIN
        self.fig.text(self.MARGIN / _A4[0], 0.4 / _A4[1], f"{self.title} — zihdesign report",
                      fontsize=6.5, color="0.4")
        self.fig.text(1 - self.MARGIN / _A4[0], 0.4 / _A4[1], str(self.page), fontsize=6.5,
                      color="0.4", ha="right")

    def flush(self):
        if self.fig is not None:
            self.pdf.savefig(self.fig)
            self.fig = None

    def _need(self, h: float):
        if self.fig is None or self.y - h < self.MARGIN + 0.3:
            self._new_page()

    def _text(self, x_in: float, text: str, **kw):
        return self.fig.text(x_in / _A4[0], self.y / _A4[1], text, va="top", **kw)

    def _rule(self, lw=0.8, width: float | None = None):
        from matplotlib.lines import Line2D

        y = self.y / _A4[1]
        right = self.MARGIN + (width if width is not None else _A4[0] - 2 * self.MARGIN)
        self.fig.add_artist(Line2D([self.MARGIN / _A4[0], right / _A4[0]], [y, y],
                                   lw=lw, color="k", transform=self.fig.transFigure))

    # ---------------------------------------------------------------- blocks
    def title_block(self, ctx):
        self._new_page()
        self._text(self.MARGIN, ctx["title"], fontsize=15, weight="bold")
        self.y -= 0.35
        color = "#1a7f37" if ctx["certified"] else "#b42318"
        self._text(self.MARGIN, ctx["verdict"], fontsize=11, weight="bold", color=color)
        self.y -= 0.25
        for f in ctx["failed"]:
            self._text(self.MARGIN + 0.15, "fails: " + f, fontsize=8, color=color)
            self.y -= 0.17
        if ctx.get("forged"):
            import textwrap

            for ln in textwrap.wrap(ctx["trust_reason"], 110):
                self._text(self.MARGIN + 0.15, ln, fontsize=7.5, color=color)
                self.y -= 0.15
        self.y -= 0.1

    def heading(self, text: str, size: float = 11):
        self._need(0.6)
        self.y -= 0.1
        self._text(self.MARGIN, text, fontsize=size, weight="bold")
        self.y -= 0.3

    def paragraph(self, text: str, size: float = 8):
        import textwrap

        chars = int((_A4[0] - 2 * self.MARGIN) * 72 / (size * 0.5))
        lines = textwrap.wrap(text, chars) or [""]
        for ln in lines:
            self._need(size / 72 * 1.5)
            self._text(self.MARGIN, ln, fontsize=size)
            self.y -= size / 72 * 1.45
        self.y -= 0.05

    def formula(self, f: Formula):
        if f.latex is not None:  # set only when mathtext rendered it for the HTML
            self._need(0.35)
            self._text(self.MARGIN + 0.2, f"${f.latex}$", fontsize=10)
            if f.label:
                self._text(_A4[0] - self.MARGIN, f.label, fontsize=9, ha="right")
            self.y -= 0.34
            return
        lines = f.text.split("\n")
        self._need(0.15 * len(lines) + 0.1)
        self._text(self.MARGIN + 0.2, f.text, fontsize=7.5, family="monospace")
        self.y -= 0.15 * len(lines) + 0.1

    FONT = 7.0  # table text, pt
    EM = 0.62  # conservative average glyph width of DejaVu Sans, in em

    def table(self, t: Table, heading: str | None, widths: Sequence[float] | None = None,
              drop: Sequence[int] = ()):
        """Draw a table with wrapped cells; rows that do not fit go to the next page."""
        import textwrap

        keep = [i for i in range(len(t.header)) if i not in drop]
        header = [t.header[i] for i in keep]
        rows = [[r[i] for i in keep] for r in t.rows]
        char_in = self.FONT * self.EM / 72
        usable = _A4[0] - 2 * self.MARGIN
        total_chars = int(usable / char_in)
        if widths is None:
            longest = [max([len(header[j])] + [len(r[j].text) for r in rows]) for j in range(len(keep))]
            widths = [min(max(w, 3), 56) + 2 for w in longest]
        widths = [float(w) for w in list(widths)[: len(keep)]]
        scale = min(1.0, total_chars / sum(widths))
        chars = [max(3, int(w * scale)) for w in widths]
        x = [self.MARGIN]
        for c in chars[:-1]:
            x.append(x[-1] + c * char_in)
        table_w = min(usable, sum(chars) * char_in)
        if heading:
            self.heading(heading, size=10)
        self._need(self.LINE * 3)
        line = self.FONT / 72 * 1.3

        def wrap(s, n):
            out = []
            for part in str(s).split("\n"):
                out += textwrap.wrap(part, max(n - 1, 2), break_long_words=True) or [""]
            return out

        def draw_header():
            self._rule(1.0, table_w)
            self.y -= 0.04
            cells = [wrap(h, chars[j]) for j, h in enumerate(header)]
            n = max(len(c) for c in cells)
            for j, c in enumerate(cells):
                self._text(x[j], "\n".join(c), fontsize=self.FONT, weight="bold", linespacing=1.2)
            self.y -= n * line + 0.04
            self._rule(0.5, table_w)
            self.y -= 0.04

        if any(header):
            draw_header()
        else:
            self._rule(1.0, table_w)
            self.y -= 0.04
        for r in rows:
            cells = [wrap(c.text, chars[j]) for j, c in enumerate(r)]
            n = max(len(c) for c in cells)
            if self.y - n * line < self.MARGIN + 0.35:
                self._rule(1.0, table_w)
                self._new_page()
                if any(header):
                    draw_header()
            for j, c in enumerate(cells):
                color = {"pass": "#1a7f37", "fail": "#b42318"}.get(r[j].cls, "k")
                extra = {"family": "monospace"} if r[j].cls in ("code",) else {}
                if r[j].cls == "fail":
                    extra["weight"] = "bold"
                self._text(x[j], "\n".join(c), fontsize=self.FONT, color=color, linespacing=1.2,
                           **extra)
            self.y -= n * line + 0.035
        self._rule(1.0, table_w)
        self.y -= 0.08
        if t.caption:
            self.paragraph(t.caption, size=7)

    def figure_page(self, fig, caption: str):
        """The figure as vectors on a page of its own, its caption below it."""
        import textwrap

        self.flush()
        width = fig.get_size_inches()[0]
        text = "\n".join(textwrap.wrap(caption, max(40, int(width * 72 / (7.5 * 0.5)))))
        cap = fig.text(0.0, -0.02, text, fontsize=7.5, va="top", ha="left")
        try:
            self.pdf.savefig(fig, bbox_inches="tight", pad_inches=0.25)
        finally:
            cap.remove()

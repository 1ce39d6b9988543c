"""The pieces a report is made of: tables, formulas, matrices, figures, and the plant
equations a caller hands in (rendered elsewhere, never parsed here)."""

from __future__ import annotations

import base64
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from zihdesign.errors import SpecError

__all__ = [
    "DESIGN_JSON",
    "FORMATS",
    "Cell",
    "Formula",
    "Matrix",
    "PlantEquations",
    "ReportFigure",
    "Table",
]

#: The index of a report set (the rendered design, written last).
DESIGN_JSON = "design.json"
#: The formats :func:`write_report` can write.
FORMATS = ("html", "md", "pdf")
#: Above this many agents the graph is summarized by its degree histogram.
MAX_DRAWN_AGENTS = 200

FIG_DPI = 150
MATH_DPI = 200
MATH_FONTSIZE = 11
MAX_LATEX = 600  # longer formulas are shown as text (mathtext gets unreadable)

_RC = {
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "mathtext.fontset": "cm",
    "savefig.facecolor": "white",
    "figure.facecolor": "white",
    "svg.hashsalt": "zihdesign",
}


@dataclass(frozen=True)
class Cell:
    """One table cell: text and a CSS class (``pass``, ``fail``, ``num``, ``code``)."""

    text: str
    cls: str = ""


@dataclass(frozen=True)
class Table:
    """A table of formatted strings."""

    header: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    caption: str = ""
    kind: str = ""  # CSS class of the table ("kv" for two-column key/value tables)

    @classmethod
    def make(cls, header: Sequence[str], rows: Sequence[Sequence[Any]], caption: str = "",
             kind: str = "") -> Table:
        return cls(tuple(header),
                   tuple(tuple(c if isinstance(c, Cell) else Cell(str(c)) for c in r) for r in rows),
                   caption, kind)

    @classmethod
    def kv(cls, rows: Sequence[tuple[str, Any]], caption: str = "",
           header: tuple[str, str] = ("quantity", "value")) -> Table:
        return cls.make(header, [(k, v if isinstance(v, Cell) else Cell(str(v), "val"))
                                 for k, v in rows], caption, "kv")


def _latex_name(name: str) -> str:
    """``A`` -> ``A``, ``P_inv`` -> ``P^{-1}``, ``x1`` -> ``x_{1}``."""
    if name == "P_inv":
        return "P^{-1}"
    m = re.fullmatch(r"([A-Za-z]+)(\d+)", name)
    return rf"{m.group(1)}_{{{m.group(2)}}}" if m else name


def _png_size(png: bytes) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")


@dataclass(frozen=True)
class Formula:
    """A displayed equation: LaTeX (for Markdown and the PDF), a PNG (for HTML), and
    the plain text shown when LaTeX is not available."""

    latex: str | None
    text: str
    png: bytes | None = field(default=None, repr=False)
    label: str = ""

    @property
    def data_uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")

    @property
    def css_size(self) -> tuple[float, float]:
        w, h = _png_size(self.png)
        return round(w * 96 / MATH_DPI, 1), round(h * 96 / MATH_DPI, 1)


@dataclass(frozen=True)
class Matrix:
    """A named numeric matrix (rendered as a bracketed table, never as an image)."""

    name: str
    rows: tuple[tuple[str, ...], ...]
    note: str = ""

    @property
    def latex(self) -> str:
        body = r" \\ ".join(" & ".join(r) for r in self.rows)
        return rf"{_latex_name(self.name)} = \begin{{bmatrix}} {body} \end{{bmatrix}}"


@dataclass(frozen=True, eq=False)
class ReportFigure:
    """A figure of the report: PNG bytes (embedded in the HTML, and so in the PDF printed
    from it; written next to the Markdown) and the matplotlib figure they were drawn from."""

    name: str
    caption: str
    png: bytes = field(repr=False)
    figure: Any = field(default=None, repr=False)

    @property
    def filename(self) -> str:
        """File name next to report.md."""
        return f"report-{self.name}.png"

    @property
    def data_uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")

    @property
    def size(self) -> tuple[int, int]:
        """Pixel width and height."""
        return _png_size(self.png)

    def _repr_png_(self) -> bytes:
        return self.png


@dataclass(frozen=True)
class PlantEquations:
    """A strict-feedback plant's equations as the report shows them, made by the caller.

    The report never parses user text: whoever hands these in has built the LaTeX with a
    whitelist parser (see :func:`zihdesign.workflow.report_inputs`). Each entry is
    ``(latex, text)``: the LaTeX is drawn, ``text`` is shown where it cannot be (and as
    the image's alternative text); a ``None`` LaTeX shows the text only.

    Attributes
    ----------
    equations : tuple of (str or None, str)
        The agent model ``dx_j/dt = ...`` and the zero dynamics.
    parameters : tuple of (str or None, str)
        The parameter laws and disturbance signals.
    normal_form : tuple of (str or None, str)
        ``rho_j``, the chain, ``F`` and ``F0`` of (32).
    notes : tuple of str
        Why something is shown as text only.
    """

    equations: tuple[tuple[str | None, str], ...] = ()
    parameters: tuple[tuple[str | None, str], ...] = ()
    normal_form: tuple[tuple[str | None, str], ...] = ()
    notes: tuple[str, ...] = ()


def _check_formats(formats: Sequence[str] | str) -> tuple[str, ...]:
    if isinstance(formats, str):
        formats = (formats,)
    out = []
    for f in formats:
        key = str(f).lower().lstrip(".")
        key = {"markdown": "md", "htm": "html"}.get(key, key)
        if key not in FORMATS:
            raise SpecError(f"unknown report format {f!r}; valid: {', '.join(FORMATS)}",
                            field="report.formats")
        if key not in out:
            out.append(key)
    if not out:
        raise SpecError(f"no format given; valid: {', '.join(FORMATS)}", field="report.formats")
    return tuple(out)

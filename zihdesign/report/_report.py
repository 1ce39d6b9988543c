"""Design reports: one self-contained HTML page, Markdown with PNG figures, and a PDF.

:func:`build_report` gathers everything a reader needs to check a design — the spec
(graph, agent model, gains), the network and protocol parameters, the graph spectrum,
every certificate condition, the bits/speed trade-off and, when given, the simulation
under attack — into a :class:`Report`; :func:`write_report` saves it.

Design choices:

* **Offline.** The HTML has its CSS inline and every figure and formula embedded as a
  base64 PNG; it has no scripts and no external URL, so it opens anywhere.
* **No user text is evaluated.** Equations of a strict-feedback plant are rebuilt with
  the project's whitelist parser (:func:`zihdesign.plant._equations.parse_expression`,
  which never calls ``eval``/``sympify``/``parse_expr``) and printed with
  :func:`sympy.latex`; if that fails the text is shown verbatim (escaped). Linear plants
  are rendered from their numbers.
* **Formulas** are drawn with matplotlib's mathtext (no TeX installation); matrices are
  tables.
* **One output set.** The report files are staged and published with design.json,
  which is renamed in last and records their sha256 (:mod:`zihdesign._core.io`).
"""

from __future__ import annotations

import base64
import io
import math
import re
import shlex
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zihdesign.errors import SpecError, ZihError

__all__ = ["FORMATS", "Report", "ReportFigure", "build_report", "render_html", "write_report"]

#: The index of a report set (the rendered design, written last).
DESIGN_JSON = "design.json"
#: The formats :func:`write_report` can write.
FORMATS = ("html", "md", "pdf")
#: Above this many agents the graph is summarized by its degree histogram.
MAX_DRAWN_AGENTS = 200
#: Above this many agents the Pareto table stops at K = 8.
LARGE_N = 10_000
#: Graphs are rebuilt from a spec for drawing only up to this many agents.
MAX_REBUILT_AGENTS = 2_000_000

FIG_DPI = 150
MATH_DPI = 200
MATH_FONTSIZE = 11
_MAX_LATEX = 600  # longer formulas are shown as text (mathtext gets unreadable)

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


# ============================================================================ pieces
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
    """A figure of the report: PNG bytes (embedded in HTML, written next to the Markdown)
    and the matplotlib figure (drawn as vectors into the PDF)."""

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
        """The PDF version (tables as text pages, figures as vector pages)."""
        return _pdf(self)

    def save(self, out_dir: str | Path, formats: Sequence[str] = FORMATS, *,
             index: dict | None = None) -> dict[str, Path]:
        """Write ``report.html``, ``report.md`` (+ figure PNGs) and ``report.pdf`` as one set.

        The files are staged and published together with ``design.json`` (the index,
        renamed in last, whose ``outputs`` block records the sha256 of every report
        file); see :mod:`zihdesign._core.io`. If anything fails, ``out_dir`` keeps its old
        design.json and report set.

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
        from zihdesign._core.io import lock, stage

        formats = _check_formats(formats)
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


# ============================================================================ formatting
def fmt(v: Any, digits: int = 6) -> str:
    """A number (or list of numbers) for a table."""
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v == 0:
            return "0"
        return f"{v:.{digits}g}"
    if isinstance(v, complex):
        if abs(v.imag) <= 1e-12 * max(abs(v.real), 1e-300):
            return fmt(v.real, digits)
        sign = "+" if v.imag >= 0 else "−"
        return f"{fmt(v.real, digits)} {sign} {fmt(abs(v.imag), digits)}j"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(fmt(x, digits) for x in v) + "]"
    return str(v)


def _gamma1_text(p, short: bool = False) -> str:
    """gamma1, honest when 1 - gamma1 is below double resolution near 1."""
    omg = p.one_minus_gamma1
    if 0 < omg < 1e-9:
        return f"1 − {fmt(omg, 6)}" + ("" if short else " (1 in float64; 1 − γ₁ is kept exactly)")
    if short:
        return fmt(p.gamma1, 15)
    return f"{fmt(p.gamma1, 12)} (1 − γ₁ = {fmt(omg, 6)})"


_REL = {"<": "<", ">": ">", "<=": "≤", ">=": "≥", "=": "=", "==": "="}


def _latex_num(v: float, digits: int = 6) -> str:
    s = fmt(float(v), digits)
    m = re.fullmatch(r"(-?[\d.]+)e([+-]\d+)", s)
    if m:
        mant, ex = m.group(1), int(m.group(2))
        return (rf"10^{{{ex}}}" if mant == "1" else rf"{mant}\times 10^{{{ex}}}")
    return s


def _latex_name(name: str) -> str:
    """``A`` -> ``A``, ``P_inv`` -> ``P^{-1}``, ``x1`` -> ``x_{1}``."""
    if name == "P_inv":
        return "P^{-1}"
    m = re.fullmatch(r"([A-Za-z]+)(\d+)", name)
    return rf"{m.group(1)}_{{{m.group(2)}}}" if m else name


def _poly_latex(coeffs: Sequence[float], var: str) -> str:
    """``coeffs`` highest power first, e.g. [1, -2.286, 1.502, -0.216]."""
    deg = len(coeffs) - 1
    parts: list[str] = []
    for i, c in enumerate(coeffs):
        p = deg - i
        c = float(c)
        if c == 0 and p != deg:
            continue
        mono = "" if p == 0 else var if p == 1 else f"{var}^{{{p}}}"
        mag = abs(c)
        num = "" if (mag == 1 and p > 0) else _latex_num(mag)
        term = num + (r"\," if num and mono else "") + mono
        sign = "-" if c < 0 else "+"
        if not parts:
            parts.append(("-" if c < 0 else "") + term)
        else:
            parts.append(f" {sign} {term}")
    return "".join(parts) or "0"


def _lin_comb_latex(coeffs: Sequence[float], names: Sequence[str]) -> str:
    parts: list[str] = []
    for c, n in zip(coeffs, names, strict=True):
        c = float(c)
        if c == 0:
            continue
        mag = abs(c)
        num = "" if mag == 1 else _latex_num(mag) + r"\,"
        if not parts:
            parts.append(("-" if c < 0 else "") + num + n)
        else:
            parts.append((" - " if c < 0 else " + ") + num + n)
    return "".join(parts) or "0"


def _text_from_latex(latex: str) -> str:
    """A readable plain-text fallback of a simple formula."""
    s = latex
    for a, b in ((r"\,", " "), (r"\quad", "  "), (r"\dots", "..."), (r"\ldots", "..."),
                 (r"\left", ""), (r"\right", ""), (r"\cdot", "·"), (r"\times", "×")):
        s = s.replace(a, b)
    s = re.sub(r"\\dot\{([^{}]*)\}", r"d\1/dt", s)
    s = re.sub(r"\\(mathrm|operatorname|text)\{([^{}]*)\}", r"\2", s)
    s = re.sub(r"\\([A-Za-z]+)", r"\1", s)
    return s.replace("{", "").replace("}", "")


class _Math:
    """Renders LaTeX with matplotlib's mathtext, caching and tolerating failures."""

    def __init__(self) -> None:
        self.cache: dict[str, bytes | None] = {}

    def png(self, latex: str) -> bytes | None:
        if latex in self.cache:
            return self.cache[latex]
        out = None
        if len(latex) <= _MAX_LATEX:
            from matplotlib.font_manager import FontProperties
            from matplotlib.mathtext import math_to_image

            buf = io.BytesIO()
            try:
                import matplotlib

                with matplotlib.rc_context({"mathtext.fontset": "cm"}):
                    math_to_image(f"${latex}$", buf, prop=FontProperties(size=MATH_FONTSIZE),
                                  dpi=MATH_DPI, format="png")
                out = buf.getvalue() or None
            except Exception:  # mathtext cannot parse it: the text fallback is shown
                out = None
        self.cache[latex] = out
        return out

    def formula(self, latex: str | None, text: str | None = None, label: str = "") -> Formula:
        if text is None:
            text = _text_from_latex(latex) if latex else ""
        png = self.png(latex) if latex else None
        return Formula(latex if png is not None else None, text, png, label)


def _figure_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=FIG_DPI, metadata={"Software": None})
    return buf.getvalue()


def _detach(fig) -> None:
    """Close a pyplot-managed figure (no-op for bare Figures)."""
    try:
        import matplotlib.pyplot as plt

        if fig.number in plt.get_fignums() if hasattr(fig, "number") else False:
            plt.close(fig)
    except Exception:  # pragma: no cover - pyplot unavailable
        pass


# ============================================================================ sections
class _Builder:
    def __init__(self, design, *, verification, pareto, paper, graph, spec):
        self.d = design
        self.verification = verification
        self.pareto = pareto
        self.paper = paper
        self.graph_in = graph
        self.spec_in = spec
        self.math = _Math()
        self.figures: list[ReportFigure] = []
        self.notes: list[str] = []  # problems drawing the report (shown at the end)

    # ---------------------------------------------------------------- helpers
    def add_figure(self, name: str, caption: str, make) -> ReportFigure | None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fig = make()
                png = _figure_png(fig)
        except Exception as exc:
            msg = f"figure '{name}' could not be drawn: {type(exc).__name__}: {exc}"
            self.notes.append(msg)
            from zihdesign._core.warnings import ZihWarning

            warnings.warn(msg, ZihWarning, stacklevel=4)
            return None
        _detach(fig)
        f = ReportFigure(name, caption, png, fig)
        self.figures.append(f)
        return f

    # ---------------------------------------------------------------- header
    def header(self) -> dict:
        d, p = self.d, self.d.parameters
        cert = d.certificate
        title = d.name or "zihdesign design"
        tx = p.transmissions_to_shrink()
        key = [
            ("agents N", fmt(d.spectrum.n)),
            ("quantizer", f"K = {p.K}: {p.levels} levels, {p.bits} bits per link and attempt"),
            ("sampling period T", f"{fmt(p.T)} s"),
            ("gain c", fmt(p.c, 10)),
            ("zooming rate γ₁", _gamma1_text(p)),
            ("β₀", fmt(p.beta0, 8)),
            ("successful transmissions for β to shrink by 10³", fmt(tx)),
        ]
        verdict = f"Theorem {cert.theorem}: {'CERTIFIED' if cert.certified else 'NOT CERTIFIED'}"
        trust = getattr(d, "trust", None)
        forged = bool(trust is not None and trust.forged)
        if forged:
            # a forged design.json rendered --as-stored: say so on every page (the title
            # is in every PDF page footer and the HTML/Markdown heading), and show the
            # re-derived certificate beside the stored claim
            claim = trust.stored
            title = f"FORGED/UNVERIFIED — {title}"
            verdict = (
                f"FORGED/UNVERIFIED — re-derived Theorem {cert.theorem}: "
                f"{'CERTIFIED' if cert.certified else 'NOT CERTIFIED'}; the file claims "
                f"{'CERTIFIED' if claim is not None and claim.certified else 'NOT CERTIFIED'}"
            )
        return {
            "title": title,
            "theorem": cert.theorem,
            "certified": bool(cert.certified) and not forged,
            "forged": forged,
            "trust_reason": trust.reason if forged else "",
            "status": "certified" if cert.certified else "not certified",
            "verdict": verdict,
            "failed": [f"{c.equation} {c.name}" for c in cert.failed],
            "key": Table.kv(key),
            "version": d.version,
        }

    # ---------------------------------------------------------------- graph
    def _graph(self):
        g = self.graph_in
        if g is not None:
            from zihdesign.graph import Graph

            if isinstance(g, Graph):
                return g, "given"
            return Graph.from_networkx(g), "given"  # a networkx graph
        if self.d.spectrum.n > MAX_REBUILT_AGENTS:
            return None, None
        candidates: list[Any] = []
        if self.spec_in is not None:
            candidates.append(("given", self.spec_in, None))
        repro = self.d.extras.get("reproducibility") or {}
        want = repro.get("spec_sha256")
        for arg in repro.get("command") or []:
            if isinstance(arg, str) and arg.endswith(".toml") and Path(arg).is_file() and want:
                candidates.append(("command", arg, want))
        for how, spec, want_hash in candidates:
            try:
                from zihdesign.spec import load_spec, spec_hash
                from zihdesign.workflow._api import build_graph

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    s = spec if hasattr(spec, "graph") and hasattr(spec, "network") else load_spec(spec)
                    if want_hash is not None and spec_hash(s) != want_hash:
                        continue
                    graph = build_graph(s.graph)
                if graph.n != self.d.spectrum.n:
                    continue
                src = ("the spec given" if how == "given"
                       else f"the spec {spec} (same SHA-256 as when designed)")
                return graph, src
            except (ZihError, OSError, ValueError):
                continue
        return None, None

    def graph_section(self) -> dict:
        s = self.d.spectrum
        graph, source = self._graph()
        fig = None
        note = ""
        if graph is not None:
            if graph.n > MAX_DRAWN_AGENTS:
                note = (f"N = {graph.n} agents is too many to draw (more than {MAX_DRAWN_AGENTS}): "
                        "the histogram of the agents' degrees is shown instead.")
                cap = f"Degree histogram of the {graph.n}-agent communication graph."
            else:
                cap = f"The communication graph ({graph.n} agents, {graph.n_edges} edges)."
            fig = self.add_figure("graph", cap, lambda: _plots().plot_graph(graph))
        else:
            note = ("The graph is not drawn: design.json records only its spectrum, and the spec "
                    "it came from was not found. Pass graph= or spec= to draw it.")
        rows = [("agents N", fmt(s.n))]
        if graph is not None:
            deg = np.asarray(graph.degrees, dtype=float)
            rows += [("edges", fmt(graph.n_edges)),
                     ("degree min / mean / max", f"{fmt(deg.min())} / {fmt(deg.mean(), 4)} / {fmt(deg.max())}")]
        rows += [
            ("λ₂ (algebraic connectivity)", fmt(s.lambda2, 12)),
            ("λ₂ enclosure", f"[{fmt(s.lambda2_bounds[0], 15)}, {fmt(s.lambda2_bounds[1], 15)}]"),
            ("λ_N (largest Laplacian eigenvalue)", fmt(s.lambda_max, 12)),
            ("λ_N enclosure", f"[{fmt(s.lambda_max_bounds[0], 15)}, {fmt(s.lambda_max_bounds[1], 15)}]"),
            ("d* (largest degree)", fmt(s.max_degree, 12)),
            ("eigenvalue method", s.method),
        ]
        if source and source != "given":
            rows.append(("graph drawn from", source))
        return {"figure": fig, "note": note,
                "table": Table.kv(rows, "Graph spectrum. The certificate evaluates every "
                                        "condition at the worst corner of the enclosures.")}

    # ---------------------------------------------------------------- plant
    def plant_section(self) -> dict | None:
        plant = self.d.plant
        nf = self.d.extras.get("normal_form")
        if not plant and not nf:
            return None
        kind = (plant or {}).get("type") or ("linear" if plant and "A" in plant else
                                             "strict-feedback" if nf else None)
        if kind == "linear" or (plant and "A" in plant):
            return self._linear_plant(plant)
        return self._strict_feedback(plant or {}, nf)

    def _linear_plant(self, plant: dict) -> dict:
        A = np.atleast_2d(np.asarray(plant["A"], dtype=float))
        B = np.asarray(plant["B"], dtype=float).reshape(-1)
        r = A.shape[0]
        M = self.math
        formulas = [M.formula(r"x_i(k+1) = A\,x_i(k) + B\,u_i(k),\quad i = 1,\dots,N",
                              label="(99)")]
        mats = [Matrix("A", tuple(tuple(fmt(v, 8) for v in row) for row in A)),
                Matrix("B", tuple((fmt(v, 8),) for v in B))]
        tables = []
        eig = np.linalg.eigvals(A)
        eig = eig[np.lexsort((eig.imag, -np.abs(eig)))]
        tables.append(Table.make(("eigenvalue of A", "|λ|"),
                                 [(Cell(fmt(complex(v), 8), "num"), Cell(fmt(abs(v), 8), "num"))
                                  for v in eig],
                                 "Open-loop eigenvalues (spectral radius "
                                 f"{fmt(float(np.max(np.abs(eig))), 8)})."))
        canon = plant.get("canonical") or {}
        canon_formulas: list[Formula] = []
        canon_mats: list[Matrix] = []
        notes = []
        if "a" in canon:
            a = [float(v) for v in canon["a"]]
            canon_formulas.append(M.formula(r"\det(sI - A) = " + _poly_latex([1.0, *a[::-1]], "s"),
                                            label="(99)"))
            P = np.asarray(canon.get("P", np.eye(r)), dtype=float)
            if np.array_equal(P, np.eye(r)):
                notes.append("(A, B) is already in the controllable canonical form (99): P = I.")
            else:
                canon_formulas.append(M.formula(r"x^{c}_i = P\,x_i", label="(99)"))
                canon_mats.append(Matrix("P", tuple(tuple(fmt(v, 8) for v in row) for row in P)))
                if "A_c" in canon:
                    Ac = np.asarray(canon["A_c"], dtype=float)
                    canon_mats.append(Matrix("A_c", tuple(tuple(fmt(v, 8) for v in row) for row in Ac)))
        if plant.get("schur_stable"):
            notes.append("A is Schur stable: consensus is trivial with u = 0 (Section IV).")
        else:
            notes.append("A is not Schur stable: the agents need the protocol to agree.")
        return {"kind": "linear", "title": "Agent model: known linear agents (99)",
                "formulas": formulas, "matrices": mats, "tables": tables, "params": [],
                "canonical": {"title": "Controllable canonical form", "formulas": canon_formulas,
                              "matrices": canon_mats},
                "notes": notes, "T": plant.get("T")}

    def _strict_feedback(self, plant: dict, nf: dict | None) -> dict:
        M = self.math
        notes: list[str] = []
        formulas: list[Formula] = []
        params: list[Formula] = []
        nform: list[Formula] = []
        sf = None
        if plant.get("equations"):
            try:
                from zihdesign.plant._strict_feedback import StrictFeedbackPlant

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    sf = StrictFeedbackPlant.from_dict(plant)
            except Exception as exc:  # shown verbatim below
                notes.append(f"The equations are shown as text ({type(exc).__name__}: {exc}).")
        if sf is not None:
            import sympy

            sym = sf.symbols
            for name in (*sf.states, *sf.zero_states):
                lhs = _dot(sympy.latex(sym[name]))
                formulas.append(M.formula(f"{lhs} = {sympy.latex(sf.rhs[name])}",
                                          f"d{name}/dt = {plant['equations'][name]}"))
            for name in sf.parameter_names:
                e = sf.parameter_expression(name)
                if e is not None:
                    params.append(M.formula(f"{sympy.latex(sym[name])}(i) = {sympy.latex(e)}",
                                            f"{name}(i) = {plant['parameters'][name]}"))
                else:
                    vals = plant["parameters"][name]
                    params.append(Formula(None, f"{name} = {fmt(vals)}  (agent i takes entry i)"))
            for name, e in zip(sf.disturbances, sf.signal_expressions, strict=True):
                params.append(M.formula(f"{sympy.latex(sym[name])}(t) = {sympy.latex(e)}",
                                        f"{name}(t) = {plant['signals'][name]}"))
            r = len(sf.states)
            for j, e in enumerate(sf.rho):
                nform.append(M.formula(rf"\rho_{{{j + 1}}} = {sympy.latex(e)}",
                                       f"rho{j + 1} = {(nf or {}).get('rho', [''] * r)[j]}"))
            for j in range(r - 1):
                nform.append(M.formula(rf"\dot{{\rho}}_{{{j + 1}}} = \rho_{{{j + 2}}}"))
            nform.append(M.formula(rf"\dot{{\rho}}_{{{r}}} = F + u,\quad F = {sympy.latex(sf.F)}",
                                   f"drho{r}/dt = F + u, F = {(nf or {}).get('F', '')}"))
            for name, e in zip(sf.zero_states, sf.F0, strict=True):
                nform.append(M.formula(f"{_dot(sympy.latex(sym[name]))} = {sympy.latex(e)}",
                                       f"d{name}/dt = {e}"))
        else:
            for name, rhs in (plant.get("equations") or {}).items():
                formulas.append(Formula(None, f"d{name}/dt = {rhs}"))
            for name, law in (plant.get("parameters") or {}).items():
                params.append(Formula(None, f"{name} = {fmt(law) if not isinstance(law, str) else law}"))
            for name, law in (plant.get("signals") or {}).items():
                params.append(Formula(None, f"{name}(t) = {law}"))
            if nf:
                for j, txt in enumerate(nf.get("rho", [])):
                    nform.append(Formula(None, f"rho{j + 1} = {txt}"))
                if nf.get("F"):
                    nform.append(Formula(None, f"d rho{len(nf.get('rho', []))}/dt = F + u, F = {nf['F']}"))
                for j, txt in enumerate(nf.get("F0", [])):
                    nform.append(Formula(None, f"zero dynamics {j + 1}: {txt}"))
        n_agents = plant.get("n_agents")
        desc = []
        if plant.get("states"):
            desc.append(("states", ", ".join(plant["states"])))
        if plant.get("zero_states"):
            desc.append(("zero dynamics", ", ".join(plant["zero_states"])))
        if plant.get("disturbances"):
            desc.append(("disturbances", ", ".join(plant["disturbances"])))
        if plant.get("input"):
            desc.append(("input", plant["input"]))
        if n_agents is not None:
            desc.append(("agents", f"i = 1..{n_agents}"))
        return {"kind": "strict-feedback",
                "title": "Agent model: uncertain strict-feedback agents (1)",
                "formulas": formulas, "matrices": [], "params": params,
                "tables": [Table.kv(desc, header=("", ""))] if desc else [],
                "canonical": {"title": "Normal form (32)", "formulas": nform, "matrices": []},
                "notes": notes}

    # ---------------------------------------------------------------- gains
    def gains_section(self) -> dict | None:
        p = self.d.parameters
        k = [float(v) for v in p.k]
        g = self.d.extras.get("gains") or {}
        if not k:
            return None
        r = len(k) + 1
        discrete = self.d.certificate.theorem == "3"
        linear = self.d.plant is not None and "A" in (self.d.plant or {})
        if linear:
            names = [rf"x^{{c}}_{{i{j}}}" for j in range(1, r + 1)]
            where = "canonical coordinates x^c = P x"
        elif self.d.plant is not None or self.d.extras.get("normal_form"):
            names = [rf"\rho_{{i{j}}}" for j in range(1, r + 1)]
            where = "normal-form coordinates"
        else:
            names = [rf"x_{{i{j}}}" for j in range(1, r + 1)]
            where = "the agents' coordinates"
        M = self.math
        formulas = [M.formula("h_i = " + _lin_comb_latex([*k, 1.0], names), label="(16)" if linear else "(2)")]
        # A~ of (132) is the companion matrix of lambda^(r-1) + k_{r-1} lambda^(r-2) + ... + k_1
        coeffs = [1.0, *k[::-1]]
        formulas.append(M.formula(r"\det(\lambda I - \tilde A) = " + _poly_latex(coeffs, r"\lambda"),
                                  label="(132)"))
        roots = np.roots(coeffs) if r > 1 else np.array([])
        rows = []
        for v in sorted(roots, key=lambda z: (-abs(z), z.imag)):
            v = complex(v)
            if discrete:
                ok = abs(v) < 1
                rows.append((Cell(fmt(v, 8), "num"), Cell(fmt(abs(v), 8), "num"),
                             Cell("yes" if ok else "no", "pass" if ok else "fail")))
            else:
                ok = v.real < 0
                rows.append((Cell(fmt(v, 8), "num"), Cell(fmt(v.real, 8), "num"),
                             Cell("yes" if ok else "no", "pass" if ok else "fail")))
        header = (("eigenvalue of Ã", "|λ|", "inside the unit circle") if discrete
                  else ("eigenvalue of Ã", "Re λ", "in the open left half-plane"))
        eig = Table.make(header, rows, ("Lemma 3 needs Ã Schur stable." if discrete
                                        else "Lemma 1 needs the polynomial Hurwitz."))
        info = [("k", fmt(k, 8)), ("coordinates", where),
                ("chosen by", g.get("method", "—") if g else "—")]
        if g.get("poles"):
            info.append(("poles", fmt([complex(*q) if isinstance(q, list) else q for q in g["poles"]], 8)))
        if g.get("criterion"):
            info.append((str(g["criterion"]), fmt(g.get("criterion_value"), 8)))
        return {"formulas": formulas, "table": Table.kv(info), "eigen": eig}

    # ---------------------------------------------------------------- network
    def network_section(self) -> Table:
        d, p = self.d, self.d.parameters
        syn = set(d.synthesized)

        def how(name):
            return Cell("synthesized" if name in syn else "given", "")

        omg = p.one_minus_gamma1
        ch = d.C_h or {}
        rows = [
            ("T", "sampling period (s)", fmt(p.T), Cell("given")),
            ("K", "quantizer range (20)", fmt(p.K), how("K")),
            ("2K + 1", "quantization levels", fmt(p.levels), Cell("")),
            ("bits", "per link and attempt, ⌈log₂(2K + 1)⌉", fmt(p.bits), Cell("")),
            ("c", "consensus gain", fmt(p.c, 12), how("c")),
            ("γ₁", "zooming rate of β (82)", _gamma1_text(p, short=True), how("gamma1")),
            ("1 − γ₁", "kept exactly", fmt(omg, 12), how("gamma1")),
        ]
        if p.eps0 is not None:
            rows.append(("ε₀", "existence variable of (98)", fmt(p.eps0, 10), how("eps0")))
        rows += [
            ("β₀", "initial scaling β(0)", fmt(p.beta0, 12), how("beta0")),
            ("C_h", f"bound on max_i |h_i(0)| ({ch.get('source') or 'given'})", fmt(p.C_h, 10),
             Cell("given" if ch.get("source") == "given" else "computed")),
        ]
        if ch.get("true_bound") is not None:
            over = ch.get("true_bound_over") or "the initial states"
            rows.append(("sup |h_i(0)|", f"true bound over {over}", fmt(ch["true_bound"], 10),
                         Cell("computed")))
        rows.append(("", "successful transmissions for β to shrink by 10³",
                     fmt(p.transmissions_to_shrink()), Cell("")))
        cells = [(Cell(a, "sym"), b, Cell(c, "num"), e) for a, b, c, e in rows]
        return Table.make(("symbol", "meaning", "value", "source"), cells,
                          "Network, quantizer and protocol parameters.")

    def solver_rows(self) -> list[tuple[str, str]]:
        s = self.d.solver or {}
        if not s:
            return []
        st = s.get("statuses") or {}
        return [("solver calls", fmt(s.get("calls"))),
                ("solver statuses", ", ".join(f"{k}: {v}" for k, v in st.items()) or "—"),
                ("retries / fallbacks", f"{fmt(s.get('retries'))} / {fmt(s.get('fallbacks'))}")]

    # ---------------------------------------------------------------- certificate
    def certificate_section(self) -> dict:
        cert = self.d.certificate
        rows = []
        req = cert.required_margin
        for i, c in enumerate(cert.conditions, 1):
            ok = c.meets(req)
            verdict = "pass" if ok else ("thin" if c.holds else "FAIL")
            own = c.origin != "paper"
            rows.append((
                Cell(str(i), "num"), Cell(c.equation + (" *" if own else ""), "ref"),
                Cell(c.name, "cond"),
                Cell(fmt(c.value, 10), "num"), Cell(_REL.get(c.relation, c.relation), "rel"),
                Cell(fmt(c.bound, 10), "num"), Cell(fmt(c.margin, 3), "num"),
                Cell(fmt(c.rel_margin, 3) if c.strict else "—", "num"),
                Cell(verdict, "pass" if ok else "fail"),
                Cell(c.decided_by, ""), Cell(c.note or "", "note"),
            ))
        caption = (
            f"Theorem {cert.theorem}: every condition, decided independently of the optimizer. "
            "The margin is in the units of the inequality (positive: it holds); the relative "
            "margin is over the condition's scale"
            + (f", and every strict condition must keep at least {fmt(req, 3)}" if req > 0 else "")
            + "."
        )
        if any(c.origin != "paper" for c in cert.conditions):
            caption += (" * zihdesign's own condition: the first interval of the proof, derived "
                        "in docs/proofs.md (not among the paper's).")
        table = Table.make(("#", "eq.", "condition", "value", "rel.", "bound", "margin",
                            "rel. margin", "holds", "decided by", "note"), rows, caption, "cert")
        notes = list(cert.notes)
        if cert.eso_headroom is not None:
            notes.append(cert.eso_headroom.describe() + " (docs/proofs.md, step 5)")
        obj = (self.d.extras or {}).get("objective") or {}
        if obj.get("supremum"):
            notes.append("margin 0: this design is the supremum and sits on a bound; its "
                         "parameters rounded for printing may not be certified.")
        return {"table": table, "notes": notes, "verdict": self.header()["verdict"],
                "n": len(cert.conditions), "n_failed": len(cert.failed)}

    # ---------------------------------------------------------------- pareto
    def pareto_section(self) -> dict | None:
        d, p = self.d, self.d.parameters
        table = self.pareto
        note = ""
        if table is None:
            from zihdesign.synthesis import pareto_table

            ch = d.C_h or {}
            C_h = ch.get("true_bound")
            C_h = float(C_h) if C_h is not None else float(p.C_h)
            if C_h < p.C_h:
                C_h = float(p.C_h)
            K_max = 8 if d.spectrum.n > LARGE_N else 16
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    table = pareto_table(d.spectrum, theorem=d.certificate.theorem, T=p.T,
                                         C_h=C_h, k=p.k, K_max=K_max)
            except (ZihError, ArithmeticError, ValueError) as exc:
                return {"figure": None, "table": None,
                        "note": f"The Pareto table could not be computed: {exc}"}
            note = (f"Computed for this report: Theorem {d.certificate.theorem}, K = 1..{K_max}, "
                    f"C_h = {fmt(C_h, 8)}"
                    + (" (the true bound, not the given C_h)" if C_h != p.C_h else "") + ".")
        label = f"this design, K = {p.K} ({d.status})"
        chosen = (p.bits, p.one_minus_gamma1, p.transmissions_to_shrink(table.shrink), label)
        paper = self.paper

        def make():
            _fig, axes = _plots()._figure((9.0, 3.4), ncols=2)
            return _plots().plot_pareto(table, ax=list(axes[0]), chosen=chosen, paper=paper)

        fig = self.add_figure(
            "pareto",
            "Certified trade-off: bits per link against the fastest certified zooming rate "
            "1 − γ₁* (left) and against the successful transmissions for β to shrink by "
            f"{table.shrink:g} (right). Star: this design"
            + ("; square: " + str(paper[3]) if paper is not None else "") + ".", make)
        rows = [(Cell(fmt(r.K), "num"), Cell(fmt(r.levels), "num"), Cell(fmt(r.bits), "num"),
                 Cell(fmt(r.one_minus_gamma1, 6), "num"), Cell(fmt(r.c, 6), "num"),
                 Cell(fmt(r.eps0, 4), "num"), Cell(fmt(r.beta0, 6), "num"),
                 Cell(fmt(r.transmissions), "num"), Cell("★" if r.pareto else "", "pass"))
                for r in table.rows]
        t = Table.make(("K", "levels", "bits", "1 − γ₁*", "c*", "ε₀", "β₀", "transmissions", "Pareto"),
                       rows, f"Fastest certified design for each K (transmissions: successful "
                             f"transmissions for β to shrink by {table.shrink:g}).")
        return {"figure": fig, "table": t, "note": note}

    # ---------------------------------------------------------------- verification
    def verification_section(self) -> dict | None:
        v = self.verification
        if v is None and not self.d.verification:
            return None
        summary = v.summary() if v is not None else dict(self.d.verification)
        figs: list[ReportFigure] = []
        notes: list[str] = []
        if v is not None:
            trace = v.trace
            linear = _plots()._is_linear(trace)
            what = "δ_i1(kT) = x_i1 − mean_j x_j1" if linear else "the outputs y_i(t)"
            cap = (f"Consensus under attack: {what}; failed attempts (DoS) shaded"
                   + ("; left: the Feng–Ishii baseline on the same attack and initial states."
                      if v.baseline_trace is not None else "."))
            for f in (self.add_figure("consensus", cap, v.plot),
                      self.add_figure("beta", "The scaling function β; under DoS it is held "
                                      "(zooming-in and holding)"
                                      + (" while the baseline's zooms out" if v.baseline_trace is not None else "")
                                      + ".", lambda: _plots().plot_beta(trace, v.baseline_trace)),
                      self.add_figure("quantizer", "Quantizer arguments of the delivered samples "
                                      "against the quantizer range ±(K + 1/2): no saturation "
                                      "while they stay inside.",
                                      lambda: _plots().plot_quantizer(trace, self.d.parameters.K))):
                if f is not None:
                    figs.append(f)
            if getattr(trace, "eso_error", None) is not None:
                f = self.add_figure("eso", "Extended-state-observer errors, largest over the "
                                    "agents, per estimated state.", lambda: _plots().plot_eso(trace))
                if f is not None:
                    figs.append(f)
            res = v.result
            runs = int(getattr(res, "runs", 1) or 1) if hasattr(res, "runs") else int(summary.get("runs", 1) or 1)
            if runs > 1:
                errs = getattr(res, "final_consensus_error", None)
                if errs is None:
                    errs = summary.get("final_consensus_error")
                tol = summary.get("consensus_tolerance")
                f = self.add_figure("montecarlo", f"Final consensus errors of the {runs} "
                                    "Monte-Carlo runs.",
                                    lambda: _plots().plot_monte_carlo(errs, tol))
                if f is not None:
                    figs.append(f)
        else:
            notes.append("design.json keeps the simulation summary only: pass the Verification "
                         "(zihdesign.simulate(...)) to draw the trajectories.")
        tables = [_outcome_table(summary)]
        if summary.get("aggregate"):
            agg = summary["aggregate"]
            tables.append(Table.kv([(_label(k), fmt(val, 6)) for k, val in agg.items()],
                                   f"Monte-Carlo summary over {summary.get('runs', '?')} runs."))
        dos = summary.get("dos")
        if dos:
            tables.append(Table.kv([(_label(k), fmt(val) if not isinstance(val, str) else val)
                                    for k, val in dos.items()],
                                   "Attack model, seeds and horizon of the simulation."))
        return {"figures": figs, "tables": tables, "notes": notes,
                "certified": summary.get("certified", self.d.certified)}

    # ---------------------------------------------------------------- reproducibility
    def reproducibility_section(self) -> Table:
        from zihdesign._version import __version__

        rep = self.d.extras.get("reproducibility") or {}
        rows: list[tuple[str, Any]] = [("zihdesign (design)", self.d.version),
                                       ("zihdesign (report)", __version__)]
        if rep.get("spec_sha256"):
            rows.append(("spec SHA-256", Cell(rep["spec_sha256"], "code")))
        cmd = rep.get("command")
        if cmd:
            rows.append(("command", Cell(shlex.join(str(c) for c in cmd)
                                         if isinstance(cmd, list) else str(cmd), "code")))
        if rep.get("python"):
            rows.append(("Python", rep["python"]))
        pk = rep.get("packages") or {}
        if pk:
            rows.append(("packages", ", ".join(f"{k} {v}" for k, v in pk.items())))
        summary = None
        if self.verification is not None:
            summary = self.verification.summary()
        elif self.d.verification:
            summary = self.d.verification
        if summary and summary.get("dos"):
            dos = summary["dos"]
            for key, lab in (("seed", "DoS pattern seed"), ("initial_states_seed", "initial states seed"),
                             ("runs", "Monte-Carlo runs"), ("steps", "attempts simulated")):
                if key in dos:
                    rows.append((lab, fmt(dos[key])))
        rows += self.solver_rows()
        rows.append(("synthesized", ", ".join(self.d.synthesized) or "nothing (given parameters)"))
        return Table.kv([(k, v if isinstance(v, Cell) else Cell(str(v), "")) for k, v in rows],
                        "What it takes to make this design again.")


def _dot(latex_symbol: str) -> str:
    r"""``x_{1}`` -> ``\dot{x}_{1}``."""
    m = re.fullmatch(r"([A-Za-z]+|\\[A-Za-z]+)_\{(.+)\}", latex_symbol)
    if m:
        return rf"\dot{{{m.group(1)}}}_{{{m.group(2)}}}"
    return rf"\dot{{{latex_symbol}}}"


_LABELS = {
    "status": "status",
    "diverged_at": "diverged at",
    "horizon": "horizon (s)",
    "final_time": "final time (s)",
    "attempts": "transmission attempts",
    "successful_transmissions": "successful transmissions",
    "dos_fraction": "DoS fraction (failed attempts)",
    "max_consecutive_losses": "longest run of losses",
    "bits_per_link_per_attempt": "bits per link and attempt",
    "quantizer_saturations": "quantizer saturations (|argument| > K + 1/2)",
    "max_quantizer_argument": "largest |quantizer argument|",
    "final_consensus_error": "final consensus error max_ij ‖x_i − x_j‖∞",
    "final_consensus_error_rho": "final consensus error in ρ",
    "consensus_tolerance": "consensus tolerance",
    "consensus_reached": "consensus reached",
    "final_mean_state": "final mean state",
    "predicted_consensus_state": "predicted consensus state (127)",
    "final_mean_rho": "final mean ρ",
    "eso_transient_tau0": "ESO transient τ₀ (s)",
    "eso_error_after_transient": "largest ESO error after τ₀",
    "eso_error_after_transient_by_state": "largest ESO error after τ₀, per state",
    "eso_saturation_after_transient": "ESO saturation after τ₀",
    "eso_saturation_count_after_transient": "ESO saturations after τ₀",
    "consensus_rate": "consensus rate",
    "runs_reaching_consensus": "runs reaching consensus",
    "worst_final_consensus_error": "worst final consensus error",
    "median_final_consensus_error": "median final consensus error",
    "runs_with_saturation": "runs with quantizer saturation",
    "diverged_runs": "diverged runs",
    "mean_dos_fraction": "mean DoS fraction",
}
_SKIP = {"dos", "baseline", "aggregate", "scheme", "certified", "runs"}


def _label(key: str) -> str:
    return _LABELS.get(key, key.replace("_", " "))


def _summary_value(v: Any) -> str:
    if isinstance(v, list) and v and all(isinstance(x, (bool, np.bool_)) for x in v):
        return f"{sum(bool(x) for x in v)} of {len(v)} runs"
    if isinstance(v, list) and len(v) > 6 and all(isinstance(x, (int, float)) or x is None for x in v):
        xs = [x for x in v if x is not None]
        if not xs:
            return "—"
        return f"{fmt(min(xs))} … {fmt(max(xs))} over {len(v)} runs"
    if isinstance(v, list) and v and isinstance(v[0], list) and len(v) > 3:
        return f"per run ({len(v)} runs; see simulation.json)"
    return fmt(v, 8)


def _outcome_table(summary: dict) -> Table:
    base = summary.get("baseline")
    keys = [k for k in _LABELS if k in summary or (base and k in base)]
    keys += [k for k in summary if k not in _LABELS and k not in _SKIP]
    keys = [k for k in keys if k not in _SKIP]
    rows = []
    for k in keys:
        row = [_label(k), Cell(_summary_value(summary.get(k)), "num")]
        if base is not None:
            row.append(Cell(_summary_value(base.get(k)), "num"))
        rows.append(row)
    ours = "zooming-in and holding"
    if base is not None:
        header = ("figure", ours, "Feng–Ishii baseline")
        cap = ("Simulation outcome beside the Feng–Ishii zooming-in/zooming-out baseline on the "
               "same attack and initial states.")
    else:
        header = ("figure", ours)
        cap = "Simulation outcome."
    if summary.get("certified") is False:
        cap += " The simulated design is not certified: a good run does not prove it."
    return Table.make(header, rows, cap, "kv")


def _plots():
    from zihdesign.report import _plots as p

    return p


# ============================================================================ rendering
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


def _css() -> str:
    return (Path(__file__).with_name("_templates") / "report.css").read_text(encoding="utf-8")


def build_report(design, *, verification=None, pareto=None, paper: tuple | None = None,
                 graph=None, spec=None) -> Report:
    """Render the report of a design in memory (HTML, Markdown, figures).

    Parameters
    ----------
    design : Design
    verification : Verification, optional
        The result of :func:`zihdesign.simulators`; its trajectories are drawn. Without
        it, ``design.verification`` (a summary) is shown as tables.
    pareto : ParetoTable, optional
        Computed with :func:`zihdesign.pareto_table` when not given (K = 1..16, or
        1..8 beyond 10^4 agents).
    paper : (bits, one_minus_gamma1, transmissions, label), optional
        A reference design drawn beside this one on the Pareto plot.
    graph : Graph or networkx.Graph, optional
        The communication graph to draw. design.json keeps only the spectrum; without
        ``graph`` or ``spec`` the spec is looked up from the recorded command and used
        only if its SHA-256 matches.
    spec : Spec, path or TOML text, optional
        The spec the design came from (for the graph).

    Returns
    -------
    Report
    """
    import matplotlib

    if verification is not None and design is None:
        design = verification.design
    with matplotlib.rc_context(_RC):
        b = _Builder(design, verification=verification, pareto=pareto, paper=paper,
                     graph=graph, spec=spec)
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
            "reproducibility": b.reproducibility_section(),
        }
        ctx["report_notes"] = list(b.notes)
        if head.get("forged"):
            ctx["report_notes"].insert(0, f"FORGED/UNVERIFIED: {head['trust_reason']}")
        ctx["figures"] = tuple(b.figures)
    ctx["fig_dpi"] = FIG_DPI
    env = _env("html")
    fragment = env.get_template("fragment.html.j2").render(inline_css=True, **ctx)
    body = env.get_template("fragment.html.j2").render(inline_css=False, **ctx)
    html = env.get_template("report.html.j2").render(body=body, **ctx)
    md = _env("md").get_template("report.md.j2").render(**ctx)
    ctx["design_object"] = design  # for Report.save, which publishes design.json with the set
    return Report(head["title"], html, md, tuple(b.figures), fragment, ctx)


def write_report(design, out_dir: str | Path, *, verification=None, pareto=None,
                 paper: tuple | None = None, formats: Sequence[str] = FORMATS,
                 graph=None, spec=None, index: dict | None = None) -> dict[str, Path]:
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
    verification, pareto, paper, graph, spec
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
    rep = build_report(design, verification=verification, pareto=pareto, paper=paper,
                       graph=graph, spec=spec)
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


def render_html(design) -> str:
    """A short HTML fragment (parameters and certificate), e.g. for ``Design._repr_html_``.

    No figures and no Pareto computation, so it is fast; the CSS is scoped to the
    fragment.
    """
    b = _Builder(design, verification=None, pareto=None, paper=None, graph=None, spec=None)
    ctx = {**b.header(), "css": _css(), "network": b.network_section(),
           "certificate": b.certificate_section()}
    return _env("html").get_template("short.html.j2").render(**ctx)


# ============================================================================ PDF
_A4 = (8.27, 11.69)
#: TrueType (42) embeds fonts journals accept (Type 3 is often refused).
_PDF_FONTTYPE = 42


def _pdf(rep: Report) -> bytes:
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

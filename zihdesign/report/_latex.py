"""Formulas for the report: LaTeX from numbers, drawn with matplotlib's mathtext.

No user text is parsed here; plant equations arrive as LaTeX built by the caller
(:class:`~zihdesign.report._model.PlantEquations`).
"""

from __future__ import annotations

import io
import re
from collections.abc import Sequence

from zihdesign._core.fmt import number as fmt
from zihdesign.report._model import MATH_DPI, MATH_FONTSIZE, MAX_LATEX, Formula

__all__ = ["fmt"]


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
        if len(latex) <= MAX_LATEX:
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

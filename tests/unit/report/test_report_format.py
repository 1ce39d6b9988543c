"""What the report prints: enclosures as value ± half-width, designs on a bound flagged,
and report.pdf when WeasyPrint cannot load Pango."""

from __future__ import annotations

import math
import re
import warnings
from decimal import Decimal

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign._core.fmt import plus_minus
from zihdesign.errors import OutputError
from zihdesign.report import build_report
from zihdesign.theorems import Condition

pytestmark = pytest.mark.report

_PM = re.compile(r"^(-?[0-9.]+(?:e[-+][0-9]+)?) ± ([0-9.]+(?:e[-+]?[0-9]+)?)$")


def _parse(s: str) -> tuple[Decimal, Decimal]:
    m = _PM.match(s)
    assert m, s
    return Decimal(m.group(1)), Decimal(m.group(2))


# ---------------------------------------------------------------------------- plus_minus
@pytest.mark.parametrize(("lo", "hi", "text"), [
    (0.99999999999998, 1.00000000000002, "1 ± 2e-14"),  # the issue's lambda2
    (0.4832, 0.4834, "0.4833 ± 0.0001"),
    (123.4, 125.6, "124 ± 2"),  # 124.5 printed as 124: the width grows by the 0.5
    (10.0, 30.0, "20 ± 10"),
    (-5.0, -4.0, "-4.5 ± 0.5"),
    (-1e-3, 1e-3, "0 ± 0.001"),
    (2.5, 2.5, "2.5 ± 0"),
])
def test_plus_minus_examples(lo, hi, text):
    assert plus_minus(lo, hi) == text


def test_plus_minus_contains_the_enclosure():
    """Against exact decimal arithmetic: the printed interval holds [lo, hi] (up to the
    documented millionth of its width), with one significant digit of half-width, and
    is never more than ~2.5 times wider than needed (rounding up a digit, and the value
    rounded to that digit or to 15 significant digits)."""
    rng = np.random.default_rng(11)
    for _ in range(3000):
        mid = float(rng.choice([-1, 1]) * 10.0 ** rng.uniform(-8, 8))
        half = abs(mid) * 10.0 ** rng.uniform(-15, 0.5)
        lo, hi = mid - half, mid + half
        if not lo < hi:
            continue
        v, w = _parse(plus_minus(lo, hi))
        assert len(str(w).replace(".", "").replace("0", "").split("E")[0]) <= 1  # one digit
        slack = (Decimal(hi) - Decimal(lo)) * Decimal("1e-6")
        assert v - w <= Decimal(lo) + slack and v + w >= Decimal(hi) - slack, (lo, hi)
        true_half = (Decimal(hi) - Decimal(lo)) / 2
        # the value has at most 15 significant digits: its rounding may widen the width
        digits15 = Decimal(10) ** (math.floor(math.log10(abs(mid))) - 14)
        assert w <= true_half * Decimal("2.5") + 2 * digits15 + slack, (lo, hi, w)


def test_plus_minus_bad_input():
    with pytest.raises(ValueError, match="not an enclosure"):
        plus_minus(2.0, 1.0)
    with pytest.raises(ValueError, match="digits"):
        plus_minus(1.0, 2.0, digits=0)
    assert plus_minus(-math.inf, 1.0) == "[−∞, 1]"


# ---------------------------------------------------------------------------- at_bound
def _cond(value, bound, relation, margin, rel, strict, holds=True):
    return Condition("x", "(1)", value, bound, relation, margin, holds, rel_margin=rel,
                     strict=strict)


def test_condition_at_bound():
    assert _cond(0.999999, 1.0, "<", 1e-6, 1.6e-9, True).at_bound  # the issue's 1.6e-9
    assert _cond(0.99, 1.0, "<", 0.01, 1e-6, True).at_bound  # the threshold itself
    assert not _cond(0.99, 1.0, "<", 0.01, 2e-6, True).at_bound
    # non-strict, no relative margin: the margin over the larger side decides
    assert _cond(190.97, 190.97, ">=", 0.0, math.nan, False).at_bound
    assert not _cond(191.0, 190.0, ">=", 1.0, math.nan, False).at_bound
    assert _cond(0.0, 0.0, ">=", 0.0, math.nan, False).at_bound
    # equalities are never "on the bound"; failing conditions are not either
    assert not _cond(1.0, 1.0, "=", 0.0, math.nan, False).at_bound
    assert not _cond(1.0, 0.5, "<", -0.5, -0.5, True, holds=False).at_bound
    # a property, not a field: design.json does not change
    assert "at_bound" not in _cond(1.0, 2.0, "<", 1.0, 0.5, True).to_dict()


# ---------------------------------------------------------------------------- the report
@pytest.fixture(scope="module")
def supremum_design():
    """The AUV design with margin 0: the supremum, on the bound of c < c_m(eps0)."""
    spec = z.load_spec(EXAMPLES / "auv_k1.toml").model_dump()
    spec["design"]["margin"] = 0.0
    for key in ("simulate", "baseline"):
        spec.pop(key, None)
    return z.design(spec)


def test_report_flags_a_design_on_its_bound(supremum_design):
    d = supremum_design
    on = [c for c in d.certificate.conditions if c.strict and c.rel_margin <= 1e-6]
    assert on, "a margin-0 design sits on a strict bound"
    rep = build_report(d)
    assert f"Supremum, margin 0: the design sits on the bound of {on[0].equation}" in rep.html
    assert rep.html.count(">supremum, margin 0</td>") == len(on)
    assert "| supremum, margin 0 |" in rep.markdown
    # enclosures as value ± half-width, never as [lo, hi]
    lo, hi = d.spectrum.lambda2_bounds
    assert f"<td class=\"val\">{plus_minus(lo, hi)}</td>" in rep.html
    assert "[0.99999" not in rep.html


def test_report_without_a_bound_says_nothing(tmp_path):
    d = z.design(EXAMPLES / "auv_k1.toml")  # margin 0.001: no strict condition at its bound
    assert not any(c.strict and c.at_bound for c in d.certificate.conditions)
    rep = build_report(d)
    assert "Supremum, margin 0" not in rep.html and "On the bound:" not in rep.html
    assert ">supremum, margin 0<" not in rep.html


def test_pdf_without_pango(monkeypatch, tmp_path, supremum_design):
    """No Pango: the other formats are written with a warning; the PDF alone raises."""
    import zihdesign.report._pdf as pdf
    import zihdesign.report._report as report

    why = "OSError: cannot load library 'libpango-1.0-0'"
    monkeypatch.setattr(pdf, "pdf_available", lambda: why)
    monkeypatch.setattr(report, "pdf_available", lambda: why)
    rep = build_report(supremum_design)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        paths = rep.save(tmp_path / "set")
    assert "pdf" not in paths and {"html", "md", "design"} <= set(paths)
    assert not (tmp_path / "set" / "report.pdf").exists()
    assert any("report.pdf not written" in str(w.message) and "libpango" in str(w.message)
               for w in caught)
    with pytest.raises(OutputError, match="Pango"):
        rep.save(tmp_path / "alone", ("pdf",))
    assert not (tmp_path / "alone" / "design.json").exists()


def test_a_wrapped_figure_is_drawn(supremum_design):
    """``add_figure`` takes a Figure or an object holding one in ``.figure`` (a plot
    result), and draws the same PNG for both."""
    from matplotlib.figure import Figure

    from zihdesign.report._sections import _Builder

    def make():
        fig = Figure(figsize=(2, 1))
        fig.add_subplot().plot([0, 1], [1, 0])
        return fig

    class Wrapped:  # the ControlPlot pattern: figure, axes, lines
        def __init__(self):
            self.figure = make()
            self.axes = self.figure.axes

    b = _Builder(supremum_design)
    bare, wrapped = b.add_figure("bare", "a", make), b.add_figure("wrapped", "b", Wrapped)
    assert wrapped is not None and wrapped.png[:8] == b"\x89PNG\r\n\x1a\n"
    assert wrapped.png == bare.png and isinstance(wrapped.figure, Figure)
    assert b.notes == []

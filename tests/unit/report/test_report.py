"""Design reports: report.html (self-contained), report.md (+ PNGs), report.pdf."""

from __future__ import annotations

import base64
import dataclasses
import json
import re
from html.parser import HTMLParser

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign.errors import SpecError
from zihdesign.report import Report, build_report, render_html, write_report
from zihdesign.workflow import report_inputs

pytestmark = pytest.mark.report


PNG = b"\x89PNG\r\n\x1a\n"

SF_PLANT = {  # Section V-A, eq. (18)
    "type": "strict-feedback",
    "states": ["x1", "x2", "x3"],
    "zero_states": ["z"],
    "disturbances": ["w"],
    "input": "u",
    "equations": {"x1": "x1 + x2", "x2": "x3",
                  "x3": "-p3*x3 - p1*x2 - p2*x2^3 + u + z + w", "z": "-(x3^2 + w^2)*z"},
    "parameters": {"p1": "-1.1 - 0.2*i", "p2": "1 + 0.2*i", "p3": "0.4 + 0.1*i"},
    "signals": {"w": "sin(i*t)/(2*i)"},
}


# ---------------------------------------------------------------------------- helpers
class _Doc(HTMLParser):
    """Collects <img> attributes, <script>/<link> tags and the rows of every table."""

    def __init__(self):
        super().__init__()
        self.imgs: list[dict] = []
        self.tags: list[str] = []
        self.tables: list[dict] = []  # {"cls": ..., "rows": [[cell text, ...], ...]}
        self._stack: list[dict] = []
        self._in_body = False
        self._cell: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        if tag == "img":
            self.imgs.append(a)
        elif tag == "table":
            self._stack.append({"cls": a.get("class", ""), "rows": [], "body": False})
        elif tag == "tbody" and self._stack:
            self._stack[-1]["body"] = True
        elif tag == "tr" and self._stack and self._stack[-1]["body"]:
            self._stack[-1]["rows"].append([])
        elif tag == "td" and self._stack and self._stack[-1]["body"]:
            self._cell = []

    def handle_endtag(self, tag):
        if tag == "td" and self._cell is not None and self._stack:
            self._stack[-1]["rows"][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table" and self._stack:
            self.tables.append(self._stack.pop())

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def parse(html: str) -> _Doc:
    doc = _Doc()
    doc.feed(html)
    return doc


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def assert_offline(html: str) -> None:
    low = html.lower()
    for bad in ("http://", "https://", 'src="/', "src='/", "<script", "<link", "<iframe",
                "@import", "file://"):
        assert bad not in low, bad
    # CSS may only reference data: URLs (it references none today)
    assert not re.search(r"url\((?!\s*['\"]?data:)", low)
    doc = parse(html)
    assert doc.imgs, "the report embeds its figures"
    for img in doc.imgs:
        src = img["src"]
        assert src.startswith("data:image/png;base64,"), src[:40]
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        w, h = png_size(data)
        assert w > 0 and h > 0 and len(data) > 100


def strict_feedback_design(**plant_changes):
    """A Theorem 2 design for the paper's strict-feedback agents (18), built by hand.

    ``plant_changes`` overwrite keys of the design's plant block (as a hand-edited or
    hostile design.json could).
    """
    from zihdesign.plant import StrictFeedbackPlant
    from zihdesign.theorems import certify

    spectrum = z.family("star", 5).spectrum()
    params = z.ProtocolParameters(T=0.05, K=10, c=0.05, one_minus_gamma1=0.0005, beta0=50.0,
                                  C_h=10.0, k=(2.0, 3.0), eps0=0.8)
    sf = StrictFeedbackPlant.from_table(SF_PLANT, n_agents=5)
    plant = {**sf.to_dict(), **plant_changes}
    extras = {"normal_form": sf.normal_form_dict(),
              "gains": {"k": [2.0, 3.0], "poles": [-1.0, -2.0], "method": "place"}}
    return z.Design("Section V-A plant, K = 10", spectrum, params,
                    certify(params, spectrum, theorem="2"), (), {"value": 10.0, "source": "given"},
                    {}, plant, None, extras)


def nonlinear_verification(design):
    """A real Verification around a synthetic nonlinear run (ESO errors included)."""
    from zihdesign.sim import NonlinearSimulationResult
    from zihdesign.workflow._results import NonlinearRuns

    n, N, r = 121, 5, 3
    t = np.arange(n) * 0.05
    rng = np.random.default_rng(0)
    success = rng.random(n) > 0.3
    success[0] = True
    y = np.exp(-t)[:, None] * rng.normal(size=(1, N))
    arrays = {"t": t, "k": np.arange(n), "y": y,
              "beta": 50 * np.exp(-t), "dos": ~success, "q_arg": rng.uniform(-3, 3, (n, N)),
              "eso_error": np.exp(-3 * t)[:, None, None] * rng.normal(size=(1, N, r + 1))}
    final = {"y": y[-1].tolist(), "rho": np.zeros((N, r)).tolist(),
             "x": np.zeros((N, r)).tolist()}
    stats = {"last_valid_step": n - 1, "final": final, "quantizer_saturations": 0,
             "max_quantizer_argument": 3.0, "eso_saturation_count_after_transient": 0,
             "eso_error_after_transient_by_state": [0.01] * (r + 1)}
    trace = NonlinearSimulationResult.from_arrays(
        arrays=arrays, success=success, stats=stats,
        params={"T": 0.05, "K": 10, "tau0": 1.0, "steps": n - 1, "sigma": 0.1}, status="ok",
        diverged_at=None, metadata={})
    runs = NonlinearRuns((trace,), False, {"eps": 0.01, "l": [1.0] * (r + 1), "M": [1.0] * (r + 1)})
    return z.Verification(design, runs, None, runs, None,
                          {"model": "bernoulli", "p": 0.3, "seed": 3, "runs": 1, "steps": n - 1})


def expected_verdict(c, required: float, supremum: bool) -> str:
    """The certificate row's verdict, from the condition's numbers (not its properties)."""
    if not c.meets(required):
        return "thin" if c.holds else "FAIL"
    rel = c.rel_margin
    if rel != rel:  # no relative margin (non-strict): the margin over the larger side
        scale = max(abs(c.value), abs(c.bound))
        rel = c.margin / scale if scale else c.margin
    if c.relation not in ("=", "==") and rel <= 1e-6:
        return "supremum, margin 0" if supremum and c.strict else "on the bound"
    return "pass"


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def certified(tmp_path_factory):
    spec = EXAMPLES / "auv_k1.toml"
    d = z.design(spec)
    out = tmp_path_factory.mktemp("certified")
    return d, d.report(out, spec=spec), out


@pytest.fixture(scope="module")
def uncertified(tmp_path_factory):
    spec = EXAMPLES / "paper_vb_k1.toml"
    d = z.check(spec)
    out = tmp_path_factory.mktemp("uncertified")
    paper = (d.parameters.bits, d.parameters.one_minus_gamma1,
             d.parameters.transmissions_to_shrink(), "paper, Sec. V-B")
    return d, d.report(out, spec=spec, paper=paper), out


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    spec = EXAMPLES / "paper_vb_k1600.toml"
    v = z.simulate(spec, baseline="feng-ishii")
    out = tmp_path_factory.mktemp("verified")
    return v, v.design.report(out, verification=v, spec=spec, formats=("html", "md")), out


@pytest.fixture(params=["certified", "uncertified"])
def case(request):
    return request.getfixturevalue(request.param)


# ---------------------------------------------------------------------------- files
def test_report_files_exist(case):
    _d, paths, out = case
    assert {"html", "md", "pdf"} <= set(paths)
    for key in ("html", "md", "pdf"):
        assert paths[key] == out / f"report.{'md' if key == 'md' else key}"
        assert paths[key].stat().st_size > 1000
    # atomic writes leave no temporary files behind (the advisory lock file stays)
    assert not [p.name for p in out.iterdir()
                if p.name.startswith(".") and p.name != ".zihdesign.lock"]


def test_html_is_self_contained(case):
    _d, paths, _out = case
    html = paths["html"].read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>")
    assert '<meta charset="utf-8">' in html
    assert_offline(html)


def test_certificate_table_has_one_row_per_condition(case):
    d, paths, _out = case
    doc = parse(paths["html"].read_text(encoding="utf-8"))
    cert = [t for t in doc.tables if "cert" in t["cls"].split()]
    assert len(cert) == 1
    rows = cert[0]["rows"]
    conds = d.certificate.conditions
    assert len(rows) == len(conds)
    req = d.certificate.required_margin
    supremum = bool((d.extras.get("objective") or {}).get("supremum"))
    for row, c in zip(rows, conds, strict=True):
        own = "" if c.origin == "paper" else " *"
        assert row[1] == c.equation + own and row[2] == c.name
        assert row[8] == expected_verdict(c, req, supremum)
        assert row[9] == c.decided_by
    assert sum(r[8] in ("FAIL", "thin") for r in rows) == len(d.certificate.failed)
    md = paths["md"].read_text(encoding="utf-8")
    assert md.count("| **FAIL** |") == sum(not c.holds for c in conds)


def test_verdict_and_failed_conditions(certified, uncertified):
    d, paths, _ = certified
    assert "Theorem 3: CERTIFIED" in paths["html"].read_text(encoding="utf-8")
    d, paths, _ = uncertified
    html = paths["html"].read_text(encoding="utf-8")
    assert "Theorem 3: NOT CERTIFIED" in html
    assert d.certificate.failed
    for c in d.certificate.failed:
        assert f"fails {c.equation}" in html
    # the given C_h = 150 is not a bound: the report says so and shows the true one
    assert "190.97" in html


def test_markdown_numbers_as_the_html(case):
    """report.md has the HTML's section headings, figure numbers and equation numbers."""
    _d, paths, _out = case
    html = paths["html"].read_text(encoding="utf-8")
    md = paths["md"].read_text(encoding="utf-8")
    html_heads = [re.sub(r"<[^>]+>", "", h).strip()
                  for h in re.findall(r"<h[23]>(.*?)</h[23]>", html)]
    md_heads = re.findall(r"^#{2,3} (.+)$", md, flags=re.M)
    assert [h.replace("\\", "") for h in md_heads] == html_heads
    assert html_heads[0] == "1. Specification" and html_heads[1] == "1.1 Communication graph"
    html_figs = re.findall(r"<b>Figure ([0-9]+)\.</b>", html)
    assert html_figs == [str(i) for i in range(1, len(html_figs) + 1)] and html_figs
    assert re.findall(r"^\*Figure ([0-9]+)\. ", md, flags=re.M) == html_figs
    eqnos = set(re.findall(r'<span class="eqno">\(([0-9]+)\)</span>', html))
    assert {"99", "132"} <= eqnos
    assert eqnos <= set(re.findall(r"\\text\{\(([0-9]+)\)\}", md))


def test_markdown_links_resolve(case):
    _d, paths, _out = case
    md = paths["md"].read_text(encoding="utf-8")
    links = re.findall(r"!?\[[^\]]*\]\(([^)\s]+)\)", md)
    assert links
    for link in links:
        assert not re.match(r"[a-z]+:", link) and not link.startswith("/"), link
        target = (paths["md"].parent / link).resolve()
        assert target.is_file(), link
        assert target.read_bytes()[:8] == PNG
    figs = {k for k in paths if k.startswith("figure:")}
    assert {"figure:graph", "figure:pareto"} <= figs
    assert "$$" in md and r"\det(sI - A)" in md  # formulas stay LaTeX in Markdown


def test_pdf(case):
    """report.pdf is report.html printed (WeasyPrint), deterministically.

    The page layout, its text and its numbering are checked in test_report_browser.py
    (pdftotext, pdftoppm).
    """
    _d, paths, _out = case
    data = paths["pdf"].read_bytes()
    assert data.startswith(b"%PDF-")
    assert data.rstrip().endswith(b"%%EOF")
    html = paths["html"].read_text(encoding="utf-8")
    # the same document: printing the written report.html again gives the same bytes
    assert Report("reprint", html, "", ()).pdf_bytes() == data


def test_spec_sections(certified):
    d, paths, _out = certified
    html = paths["html"].read_text(encoding="utf-8")
    for text in ("Communication graph", "known linear agents (99)", "Controllable canonical form",
                 "eigenvalues of Ã", "λ₂ enclosure", "Pareto", "Reproducibility",
                 d.extras["reproducibility"]["spec_sha256"], "synthesized"):
        assert text in html, text
    doc = parse(html)
    # A and B are tables of numbers, not images
    mats = [t for t in doc.tables if t["cls"] == "matrix"]
    assert [len(m["rows"]) for m in mats] == [3, 3]
    assert mats[0]["rows"][2] == ["0.216", "-1.502", "2.286"]
    # the gains' eigenvalues: k = (-0.25, 0) gives lambda^2 - 0.25, roots +-0.5
    eig = [t for t in doc.tables if t["rows"] and t["rows"][0][-1] in ("yes", "no")]
    assert sorted(float(r[0]) for r in eig[0]["rows"]) == [-0.5, 0.5]


# ---------------------------------------------------------------------------- verification
def test_verification_report(verified):
    _v, paths, out = verified
    assert "pdf" not in paths and not (out / "report.pdf").exists()
    html = paths["html"].read_text(encoding="utf-8")
    assert_offline(html)
    for name in ("consensus", "beta", "quantizer"):
        assert f"figure:{name}" in paths and paths[f"figure:{name}"].is_file()
        assert f'id="fig-{name}"' in html
    assert "Feng–Ishii baseline" in html  # the comparison table
    assert "could not be drawn" not in html
    assert "not certified; the simulation shows one scenario" in html
    doc = parse(html)
    outcome = [t for t in doc.tables if t["rows"] and t["rows"][0][0] == "transmission attempts"]
    assert outcome and len(outcome[0]["rows"][0]) == 3  # figure, ours, baseline
    seeds = [r for t in doc.tables for r in t["rows"] if r and r[0] == "DoS pattern seed"]
    assert seeds
    # one run: its figures, not simulation.json's lists of one (a Verification's summary()
    # is a read-only Mapping, design.json's a dict: both are shown as figures)
    figures = {r[0]: r[1:] for r in outcome[0]["rows"]}
    s = z.sim.run_figures(_v.summary())
    assert figures["transmission attempts"][0] == str(s["attempts"])
    assert figures["successful transmissions"][0] == str(s["successful_transmissions"])
    assert not any(c.startswith("[") and "," not in c for cells in figures.values() for c in cells)
    assert "format version" not in figures


def test_summary_only_verification(tmp_path, verified):
    v, _, _ = verified
    d = dataclasses.replace(v.design, verification=v.summary())
    rep = build_report(d, pareto=z.pareto(EXAMPLES / "paper_vb_k1600.toml", K_max=3))
    assert not {"consensus", "beta", "quantizer"} & {f.name for f in rep.figures}
    assert "keeps the simulation summary only" in rep.html
    assert "Feng–Ishii baseline" in rep.html
    # the given Pareto table is used as is
    pareto = [t for t in parse(rep.html).tables if t["rows"] and t["rows"][0][0] == "1"
              and len(t["rows"][0]) == 9]
    assert len(pareto[0]["rows"]) == 3


def test_monte_carlo_summary(tmp_path):
    v = z.simulate(EXAMPLES / "auv_k1.toml", runs=6, steps=300)
    rep = build_report(v.design, verification=v, graph=z.family("star", 5))
    names = {f.name for f in rep.figures}
    assert {"consensus", "beta", "quantizer", "montecarlo"} <= names
    assert "Monte-Carlo summary over 6 runs" in rep.html
    assert "consensus rate" in rep.html


# ---------------------------------------------------------------------------- nonlinear
def test_strict_feedback_plant_and_eso(tmp_path):
    d = strict_feedback_design()
    v = nonlinear_verification(d)
    paths = d.report(tmp_path, verification=v, formats=("html", "md"))
    rep_html = paths["html"].read_text(encoding="utf-8")
    assert_offline(rep_html)
    assert "eso" in {k.split(":", 1)[1] for k in paths if k.startswith("figure:")}
    assert "uncertain strict-feedback agents (1)" in rep_html and "Normal form (32)" in rep_html
    md = paths["md"].read_text(encoding="utf-8")
    # equations rendered from sympy as LaTeX (Markdown) and mathtext images (HTML)
    assert r"\dot{x}_{3} = - p_{1} x_{2} - p_{2} x_{2}^{3}" in md
    assert r"\rho_{3} = x_{1} + x_{2} + x_{3}" in md
    doc = parse(rep_html)
    alts = [i.get("alt", "") for i in doc.imgs]
    assert "dx3/dt = -p3*x3 - p1*x2 - p2*x2^3 + u + z + w" in alts
    assert any(a.startswith("rho3 = ") for a in alts)
    # the continuous-time gains: lambda^2 + 3 lambda + 2 = (lambda + 1)(lambda + 2)
    assert "open left half-plane" in rep_html


def test_hostile_equation_text_is_never_evaluated(tmp_path):
    marker = tmp_path / "pwned"
    evil = f"__import__('os').system('touch {marker}')"
    d = strict_feedback_design(equations=dict(SF_PLANT["equations"], x2=evil))
    d = dataclasses.replace(d, name="<script>alert(1)</script> & co")
    table = z.pareto_table(d.spectrum, theorem="2", T=0.05, C_h=10.0, k=(2.0, 3.0), K_max=2)
    rep = build_report(d, **report_inputs(d, pareto=table))
    assert not marker.exists()
    assert_offline(rep.html)
    assert "&lt;script&gt;alert(1)&lt;/script&gt; &amp; co" in rep.html
    assert "__import__(&#39;os&#39;)" in rep.html  # shown as escaped text only
    assert "<script>" not in rep.markdown


# ---------------------------------------------------------------------------- API
def test_build_report_object(certified):
    d, _, _ = certified
    rep = build_report(d, pareto=z.pareto(EXAMPLES / "auv_k1.toml", K_max=4))
    assert isinstance(rep, Report)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rep.html = ""
    assert rep._repr_html_() == rep.fragment
    assert rep.fragment.lstrip().startswith('<div class="zihreport">')
    assert "<style>" in rep.fragment and "<html" not in rep.fragment
    assert rep.figure("pareto").png[:8] == PNG
    with pytest.raises(KeyError, match="figures: "):
        rep.figure("nope")
    assert rep.pdf_bytes()[:5] == b"%PDF-"


def test_render_html_is_short(certified, uncertified):
    for d, _, _ in (certified, uncertified):
        frag = render_html(d)
        assert "<img" not in frag and "<script" not in frag.lower()
        assert "http" not in frag
        doc = parse(frag)
        cert = [t for t in doc.tables if "cert" in t["cls"].split()]
        assert len(cert[0]["rows"]) == len(d.certificate.conditions)
        assert d.status.upper() in frag


def test_formats(tmp_path, uncertified):
    d, _, _ = uncertified
    pareto = z.pareto(EXAMPLES / "paper_vb_k1.toml", K_max=2)
    paths = write_report(d, tmp_path / "a", formats=("html",), pareto=pareto)
    assert set(paths) == {"html", "design"}  # design.json indexes the report set
    names = sorted(p.name for p in (tmp_path / "a").iterdir() if p.name != ".zihdesign.lock")
    assert names == ["design.json", "report.html"]
    index = json.loads((tmp_path / "a" / "design.json").read_text(encoding="utf-8"))
    assert set(index["outputs"]) == {"report.html"}
    with pytest.raises(SpecError, match="unknown report format 'docx'"):
        write_report(d, tmp_path / "b", formats=("html", "docx"), pareto=pareto)
    assert not (tmp_path / "b").exists()


def test_graph_from_recorded_command(tmp_path, monkeypatch):
    """design.json keeps only the spectrum; the spec is found again through the
    recorded command when its SHA-256 still matches."""
    monkeypatch.chdir(EXAMPLES.parent)
    d = z.design("examples/auv_k1.toml", argv=["zihdesign", "design", "examples/auv_k1.toml"])
    back = z.Design.from_json(d.to_json())
    pareto = z.pareto("examples/auv_k1.toml", K_max=2)
    rep = build_report(back, **report_inputs(back, pareto=pareto))
    assert "graph" in {f.name for f in rep.figures}
    # a spec that changed since is not used
    changed = dict(back.extras)
    changed["reproducibility"] = dict(changed["reproducibility"], spec_sha256="0" * 64)
    changed_design = dataclasses.replace(back, extras=changed)
    rep = build_report(changed_design, **report_inputs(changed_design, pareto=pareto))
    assert "graph" not in {f.name for f in rep.figures}
    assert "The graph is not drawn" in rep.html


def test_large_graph_draws_degree_histogram():
    spec = {"name": "ring, N = 300", "graph": {"family": "ring", "n": 300},
            "network": {"T": 1.0, "K": 1}, "initial": {"C_h": 1.0}, "design": {"theorem": "1"}}
    d = z.design(spec)
    rep = build_report(d, **report_inputs(d, spec=spec, pareto=z.pareto(spec, K_max=2)))
    assert "graph" in {f.name for f in rep.figures}
    assert "too many to draw" in rep.html and "degree histogram" in rep.html.lower()


def test_render_html_of_design_json(tmp_path, certified):
    d, _, _ = certified
    back = z.Design.from_json(d.to_json())
    assert render_html(back) == render_html(d)
    assert list(tmp_path.iterdir()) == []  # nothing written

"""report.html in a real browser: headless Chromium, driven over the DevTools protocol.

Chromium is started with ``--remote-debugging-pipe`` (JSON messages separated by NUL on
file descriptors 3 and 4), so no Python package beyond the standard library is needed.
The test fails on any console error, uncaught exception or browser log error (failed
loads, CSP violations), on any ``<img>`` that is broken or has zero natural size, and
on any network request; it saves a full-page screenshot to ``artifacts/`` in the repo.

Without Chromium the test is skipped, except when the ``CI`` environment variable is
set: CI must run it (Debian: ``apt-get install -y chromium``). ``ZIHDESIGN_CHROMIUM``
names another binary.

report.pdf (report.html printed by WeasyPrint) is checked with poppler's tools:
``pdftotext`` for the section, figure and equation numbers of the HTML and for numbers
broken across lines, ``pdftoppm`` for pages left mostly blank.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import re
import select
import shutil
import subprocess
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from paper_data import ROOT

import zihdesign as z

pytestmark = pytest.mark.report


EXAMPLES = ROOT / "examples"
ARTIFACTS = ROOT / "artifacts"
TIMEOUT = 60.0


def _find_chromium() -> str | None:
    env = os.environ.get("ZIHDESIGN_CHROMIUM")
    if env:
        return env if shutil.which(env) or Path(env).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def chromium() -> str:
    path = _find_chromium()
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("CI is set but chromium is not installed: the report browser test must "
                        "run in CI (apt-get install -y chromium)")
        pytest.skip("chromium is not installed (apt-get install -y chromium); set CI=1 to make "
                    "this a failure")
    return path


class DevTools:
    """A minimal Chrome DevTools Protocol client over ``--remote-debugging-pipe``."""

    def __init__(self, binary: str, profile: Path):
        to_child_r, self._to_child_w = os.pipe()  # non-inheritable (PEP 446)
        self._from_child_r, from_child_w = os.pipe()
        args = [
            binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--no-default-browser-check", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--disable-extensions",
            "--disable-default-apps", "--mute-audio", "--hide-scrollbars", "--disable-dev-shm-usage",
            f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank",
        ]

        def child_fds():  # runs in the child before exec: the protocol uses fds 3 and 4
            os.dup2(to_child_r, 3)  # dup2 makes the copies inheritable
            os.dup2(from_child_w, 4)

        # close_fds=False, or the fds set up in child_fds would be closed again; every
        # other fd of ours is non-inheritable and closes on exec anyway.
        self.proc = subprocess.Popen(args, preexec_fn=child_fds, close_fds=False,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child_w, json.dumps(msg).encode() + b"\0")
        reply = self.wait(lambda m: m.get("id") == self._id)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def wait(self, pred, timeout: float = TIMEOUT) -> dict:
        end = time.monotonic() + timeout
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                msg = json.loads(raw)
                if "method" in msg:
                    self.events.append(msg)
                if pred(msg):
                    return msg
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium did not answer in time")
            ready, _, _ = select.select([self._from_child_r], [], [], left)
            if ready:
                chunk = os.read(self._from_child_r, 1 << 20)
                if not chunk:
                    err = self.proc.stderr.read().decode(errors="replace")[-2000:]
                    raise RuntimeError(f"chromium closed the pipe:\n{err}")
                self._buf += chunk

    def close(self) -> None:
        try:
            self.send("Browser.close")
        except Exception:
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._to_child_w, self._from_child_r):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.proc.stderr:
            self.proc.stderr.close()


_IMAGES_JS = """JSON.stringify(Array.from(document.images).map(i => ({
    alt: (i.alt || '').slice(0, 80), complete: i.complete,
    w: i.naturalWidth, h: i.naturalHeight, data: i.src.startsWith('data:image/png;base64,')})))"""
_RESOURCES_JS = """JSON.stringify(performance.getEntriesByType('resource').map(e => e.name)
    .filter(n => !n.startsWith('data:')))"""


def _errors(events: list[dict], session: str) -> list[str]:
    out = []
    for e in events:
        if e.get("sessionId") != session:
            continue
        m, p = e["method"], e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert", "warning"):
            out.append(f"console.{p['type']}: " + " ".join(str(a.get("value", a.get("description")))
                                                          for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            det = p.get("exceptionDetails", {})
            out.append(f"exception: {det.get('text', '')} "
                       f"{(det.get('exception') or {}).get('description', '')}".strip())
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") in ("error", "warning"):
            out.append(f"log {p['entry'].get('source')}: {p['entry'].get('text')}")
    return out


def render(binary: str, html: Path, screenshot: Path, profile: Path, width: int = 1100) -> dict:
    """Open ``html``; return console errors, image states, requests; save a screenshot."""
    dt = DevTools(binary, profile)
    try:
        target = dt.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        sid = dt.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for m in ("Page.enable", "Runtime.enable", "Log.enable", "Network.enable"):
            dt.send(m, session=sid)
        dt.send("Emulation.setDeviceMetricsOverride",
                {"width": width, "height": 1200, "deviceScaleFactor": 1, "mobile": False},
                session=sid)
        nav = dt.send("Page.navigate", {"url": html.resolve().as_uri()}, session=sid)
        assert not nav.get("errorText"), nav
        dt.wait(lambda m: m.get("method") == "Page.loadEventFired" and m.get("sessionId") == sid)
        dt.send("Runtime.evaluate", {"expression": "new Promise(r => requestAnimationFrame(() => "
                                     "setTimeout(r, 100)))", "awaitPromise": True}, session=sid)

        def js(expr):
            res = dt.send("Runtime.evaluate", {"expression": expr, "returnByValue": True},
                          session=sid)
            return json.loads(res["result"]["value"])

        images = js(_IMAGES_JS)
        resources = js(_RESOURCES_JS)
        requests = [e["params"]["request"]["url"] for e in dt.events
                    if e.get("method") == "Network.requestWillBeSent"
                    and e.get("sessionId") == sid
                    and not e["params"]["request"]["url"].startswith(("data:", "about:"))
                    and e["params"]["request"]["url"] != html.resolve().as_uri()]
        size = dt.send("Page.getLayoutMetrics", session=sid)["cssContentSize"]
        w, h = int(size["width"]), int(min(size["height"], 16000))
        shot = dt.send("Page.captureScreenshot",
                       {"format": "png", "captureBeyondViewport": True,
                        "clip": {"x": 0, "y": 0, "width": w, "height": h, "scale": 1}},
                       session=sid)
        screenshot.parent.mkdir(parents=True, exist_ok=True)
        screenshot.write_bytes(base64.b64decode(shot["data"]))
        return {"errors": _errors(dt.events, sid), "images": images, "resources": resources,
                "requests": requests, "height": h}
    finally:
        dt.close()


@pytest.fixture(scope="module")
def verified_set(tmp_path_factory):
    spec = EXAMPLES / "paper_vb_k1600.toml"
    v = z.simulate(spec, baseline="feng-ishii")
    out = tmp_path_factory.mktemp("browser")
    return v.design.report(out, verification=v, spec=spec, formats=("html", "pdf"))


@pytest.fixture(scope="module")
def certified_set(tmp_path_factory):
    spec = EXAMPLES / "auv_k1.toml"
    out = tmp_path_factory.mktemp("browser-certified")
    return z.design(spec).report(out, spec=spec, formats=("html", "pdf"))


@pytest.fixture(scope="module")
def verified_report(verified_set):
    return verified_set["html"]


@pytest.fixture(scope="module")
def certified_report(certified_set):
    return certified_set["html"]


def _check(result: dict, min_images: int) -> None:
    assert result["errors"] == [], result["errors"]
    assert result["requests"] == [] and result["resources"] == [], (result["requests"],
                                                                     result["resources"])
    images = result["images"]
    assert len(images) >= min_images
    bad = [i for i in images if not (i["complete"] and i["w"] > 0 and i["h"] > 0 and i["data"])]
    assert bad == [], bad


def test_report_renders_in_chromium(chromium, verified_report, tmp_path):
    shot = ARTIFACTS / "report-screenshot.png"
    result = render(chromium, verified_report, shot, tmp_path / "profile")
    _check(result, min_images=5)  # graph, Pareto, consensus, beta, quantizer (+ formulas)
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert w >= 1000 and h >= 2000 and h == result["height"]


def test_certified_report_renders_in_chromium(chromium, certified_report, tmp_path):
    shot = ARTIFACTS / "report-certified-screenshot.png"
    result = render(chromium, certified_report, shot, tmp_path / "profile")
    _check(result, min_images=2)


def test_checker_catches_a_broken_page(chromium, tmp_path):
    """The checks above are not vacuous: a broken page trips every one of them."""
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>'
                    '<img alt="bad data" src="data:image/png;base64,AAAA">'
                    '<img alt="missing" src="missing.png">'
                    '<script>console.error("boom"); undefinedFunction();</script>'
                    "</body></html>", encoding="utf-8")
    result = render(chromium, page, tmp_path / "broken.png", tmp_path / "profile")
    text = "\n".join(result["errors"])
    assert "console.error: boom" in text and "undefinedFunction" in text
    assert {i["alt"] for i in result["images"] if i["w"] == 0} == {"bad data", "missing"}
    assert any(u.endswith("missing.png") for u in result["requests"] + result["resources"])


# ---------------------------------------------------------------------------- report.pdf
# report.pdf is report.html printed by WeasyPrint. Its text (pdftotext) must carry the
# HTML's section, figure and equation numbers, no number may be broken across lines, and
# no page but the last may be mostly blank (pdftoppm). poppler-utils is needed; without
# it the tests are skipped, except under CI.

_NUMBER = r"[-−]?[0-9]+(?:\.[0-9]+)?(?:e[-+][0-9]+)?"
_NUMBER_RE = re.compile(rf"(?<![0-9A-Za-z_.]){_NUMBER}(?![0-9A-Za-z_])")
_EQNO_RE = re.compile(r"\(([0-9]{1,3})\)")
_HEADING_RE = re.compile(r"^[0-9]+(?:\.[0-9]+)*\.? ")
_FIGURE_RE = re.compile(r"Figure ([0-9]+)\.")


@pytest.fixture(scope="module")
def poppler() -> dict[str, str]:
    tools = {name: shutil.which(name) for name in ("pdftotext", "pdftoppm")}
    if not all(tools.values()):
        if os.environ.get("CI"):
            pytest.fail("CI is set but poppler-utils is not installed: the report's PDF test "
                        "must run in CI (apt-get install -y poppler-utils)")
        pytest.skip("pdftotext/pdftoppm are not installed (apt-get install -y poppler-utils)")
    return tools


class _Visible(HTMLParser):
    """The text a reader sees: no <head>, <style> or image alternatives; headings and
    figure captions apart."""

    def __init__(self):
        super().__init__()
        self.chunks: list[str] = []
        self.headings: list[str] = []
        self._skip = 0
        self._heading: list[str] | None = None

    def handle_starttag(self, tag, attrs):
        if tag in ("head", "style", "script", "nav"):  # nav.toc is not printed
            self._skip += 1
        elif tag in ("h2", "h3"):
            self._heading = []

    def handle_endtag(self, tag):
        if tag in ("head", "style", "script", "nav"):
            self._skip -= 1
        elif tag in ("h2", "h3") and self._heading is not None:
            self.headings.append(" ".join("".join(self._heading).split()))
            self._heading = None

    def handle_data(self, data):
        if self._skip:
            return
        self.chunks.append(data)
        if self._heading is not None:
            self._heading.append(data)

    @property
    def text(self) -> str:
        return " ".join(" ".join(self.chunks).split())


def _visible(html_path: Path) -> _Visible:
    v = _Visible()
    v.feed(html_path.read_text(encoding="utf-8"))
    return v


def _pdf_text(tools: dict, pdf: Path) -> list[str]:
    """The text of each page (pdftotext's reading order), whitespace collapsed."""
    out = subprocess.run([tools["pdftotext"], str(pdf), "-"], capture_output=True, check=True,
                         timeout=TIMEOUT).stdout.decode("utf-8")
    return [" ".join(page.split()) for page in out.split("\f")[:-1]]


def _pdf_lines(tools: dict, pdf: Path) -> list[list[list[str]]]:
    """Per text block (``pdftotext -bbox-layout``), its lines as lists of words."""
    import xml.etree.ElementTree as ET

    out = subprocess.run([tools["pdftotext"], "-bbox-layout", str(pdf), "-"],
                         capture_output=True, check=True, timeout=TIMEOUT).stdout
    ns = {"x": "http://www.w3.org/1999/xhtml"}
    root = ET.fromstring(out)
    return [[[w.text or "" for w in line.findall("x:word", ns)]
             for line in block.findall("x:line", ns)]
            for block in root.iter("{http://www.w3.org/1999/xhtml}block")]


def broken_numbers(html_text: str, pdf_text: str, blocks: list[list[list[str]]]) -> list[str]:
    """Numbers of the HTML that the PDF breaks across lines.

    Two checks: (1) every number token the HTML shows (5 characters or more) is a token
    of the PDF's text (a number cut in two is not); (2) no line of a text block ends with
    a digit while the next starts with one where the two pieces join into (part of) a
    number of the HTML and one of them is no number the HTML shows by itself.
    """
    shown = {m for m in _NUMBER_RE.findall(html_text)}
    printed = set(_NUMBER_RE.findall(pdf_text))
    bad = sorted(n for n in shown if len(n) >= 5 and n not in printed)
    for lines in blocks:
        for a, b in itertools.pairwise(lines):
            if not (a and b):
                continue
            last, first = a[-1], b[0]
            if not (last[-1:].isdigit() and first[:1].isdigit()):
                continue
            head = re.search(r"[-−]?[0-9.e+-]*$", last).group()
            tail = re.match(r"[0-9.e+-]*", first).group()
            joined = head + tail
            # a piece of a number of the HTML, cut where one piece is no number it shows
            # (rows of a table column, "1" over "5", are numbers it shows: not flagged)
            if (head not in shown or tail not in shown) and any(joined in n for n in shown):
                bad.append(f"{head}|{tail}")
    return bad


def blank_pages(tools: dict, pdf: Path, tmp: Path) -> list[tuple[int, float]]:
    """Pages (all but the last) whose content ends above 55 % of the page body, with that
    fraction; rendered with ``pdftoppm -r 50``; the body excludes the footer margin."""
    from PIL import Image

    subprocess.run([tools["pdftoppm"], "-r", "50", "-png", str(pdf), str(tmp / "page")],
                   check=True, timeout=TIMEOUT)
    pages = sorted(tmp.glob("page-*.png"))
    assert pages, "pdftoppm wrote no page"
    bad = []
    for i, png in enumerate(pages[:-1], 1):
        img = np.asarray(Image.open(png).convert("L"))
        body = img[: int(img.shape[0] * (1 - 17 / 297))]  # above the 17 mm bottom margin
        ink_rows = np.nonzero((body < 200).sum(axis=1) >= 2)[0]
        filled = (ink_rows.max() + 1) / body.shape[0] if ink_rows.size else 0.0
        if filled < 0.55:
            bad.append((i, round(float(filled), 2)))
    return bad


@pytest.fixture(params=["certified_set", "verified_set"])
def report_set(request):
    return request.getfixturevalue(request.param)


def test_pdf_carries_the_html_numbers(poppler, report_set):
    """Section headings, figure captions and the paper's equation numbers: the PDF has
    every one the HTML has, in the same order."""
    html = _visible(report_set["html"])
    pages = _pdf_text(poppler, report_set["pdf"])
    text = " ".join(pages)
    headings = [h for h in html.headings if _HEADING_RE.match(h)]
    assert len(headings) >= 6 and headings[0].startswith("1. ")
    at = 0
    for h in headings:  # in order
        at = text.find(h, at)
        assert at >= 0, f"heading {h!r} is not in the PDF (or out of order)"
    figures = _FIGURE_RE.findall(html.text)
    assert figures == [str(i) for i in range(1, len(figures) + 1)] and len(figures) >= 2
    assert _FIGURE_RE.findall(text) == figures
    eqnos = set(_EQNO_RE.findall(html.text))
    assert {"99", "132"} <= eqnos  # the agent model and det(lambda I - A~) are numbered
    assert eqnos <= set(_EQNO_RE.findall(text)), eqnos - set(_EQNO_RE.findall(text))
    # a figure is printed on the page of the sentence that cites it, or on the next one
    for n in figures:
        cite = next(i for i, p in enumerate(pages) if re.search(rf"Figures? (?:[0-9]+–)?{n}\b", p))
        caption = next(i for i, p in enumerate(pages) if f"Figure {n}." in p)
        assert 0 <= caption - cite <= 1, (n, cite + 1, caption + 1)


def test_pdf_breaks_no_number(poppler, report_set):
    html = _visible(report_set["html"])
    pdf = report_set["pdf"]
    assert broken_numbers(html.text, " ".join(_pdf_text(poppler, pdf)),
                          _pdf_lines(poppler, pdf)) == []
    # enclosures are printed as value ± half-width, whole
    assert re.search(r"λ₂ enclosure 1 ± [0-9]e-[0-9]+", " ".join(_pdf_text(poppler, pdf)))


def test_pdf_has_no_mostly_blank_page(poppler, report_set, tmp_path):
    assert blank_pages(poppler, report_set["pdf"], tmp_path) == []
    # every page is A4 (210 x 297 mm at 50 dpi), figures included: none is a page of its own size
    from PIL import Image

    sizes = {Image.open(p).size for p in tmp_path.glob("page-*.png")}
    assert len(sizes) == 1, sizes
    (w, h), = sizes
    assert abs(w - 210 / 25.4 * 50) <= 1 and abs(h - 297 / 25.4 * 50) <= 1, sizes


def test_pdf_checks_catch_a_bad_layout(poppler, tmp_path):
    """The checks above can fail: a number forced to break, a page cut after one line."""
    from zihdesign.report import Report

    number = "0.0159551234567"
    html = ('<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>'
            '<p style="width: 12mm; word-break: break-all; font-size: 12pt">'
            f"{number}</p><p style=\"break-after: page\">alone on its page</p>"
            "<p>last page</p></body></html>")
    pdf = tmp_path / "bad.pdf"
    pdf.write_bytes(Report("bad", html, "", ()).pdf_bytes())
    vis = _Visible()
    vis.feed(html)
    found = broken_numbers(vis.text, " ".join(_pdf_text(poppler, pdf)), _pdf_lines(poppler, pdf))
    assert number in found and any("|" in f for f in found), found
    bad = blank_pages(poppler, pdf, tmp_path)
    assert [p for p, _ in bad] == [1]

"""report.html in a real browser: headless Chromium, driven over the DevTools protocol.

Chromium is started with ``--remote-debugging-pipe`` (JSON messages separated by NUL on
file descriptors 3 and 4), so no Python package beyond the standard library is needed.
The test fails on any console error, uncaught exception or browser log error (failed
loads, CSP violations), on any ``<img>`` that is broken or has zero natural size, and
on any network request; it saves a full-page screenshot to ``artifacts/`` in the repo.

Without Chromium the test is skipped, except when the ``CI`` environment variable is
set: CI must run it (Debian: ``apt-get install -y chromium``). ``ZIHDESIGN_CHROMIUM``
names another binary.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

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
def verified_report(tmp_path_factory):
    spec = EXAMPLES / "paper_vb_k1600.toml"
    v = z.simulate(spec, baseline="feng-ishii")
    out = tmp_path_factory.mktemp("browser")
    return v.design.report(out, verification=v, spec=spec, formats=("html",))["html"]


@pytest.fixture(scope="module")
def certified_report(tmp_path_factory):
    spec = EXAMPLES / "auv_k1.toml"
    out = tmp_path_factory.mktemp("browser-certified")
    return z.design(spec).report(out, spec=spec, formats=("html",))["html"]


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

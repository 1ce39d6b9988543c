"""Forged and malformed design.json files: loads re-derive the certificate, report refuses.

Each case edits a genuine design.json the way a careless or hostile user would and
asserts the specific outcome: the trust status of the API load, and the exit code and
the one line of ``zihdesign report``.
"""

from __future__ import annotations

import copy
import json
import os
import re
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

import zihdesign as z

ROOT = Path(__file__).resolve().parents[2]
SPEC = ROOT / "examples" / "auv_k1.toml"


@pytest.fixture(scope="module")
def genuine() -> dict:
    return z.design(SPEC, argv=["test"]).to_dict()


def _edit(d: dict, fn) -> dict:
    e = copy.deepcopy(d)
    fn(e)
    return e


def _set_params(**kw):
    return lambda e: e["parameters"].update(kw)


def _flip_holds(e):
    e["certificate"]["conditions"][0]["holds"] = False


def _uncertify(e):
    e["certificate"]["certified"] = False


def _spectrum(e):
    e["graph"].update(lambda2=0.5, lambda2_bounds=[0.5, 0.5])


def _cli(*args, timeout=60):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "zihdesign", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


# (name, edit, expected failing equations in the one line, or None for "stored" only)
FORGERIES = [
    ("c", _set_params(c=100.0), "NOT CERTIFIED, failing (97)"),
    (
        "c-gamma1-beta0",
        _set_params(c=100.0, gamma1=0.5, beta0=0.001),
        "gamma1 = 0.5 disagrees with one_minus_gamma1",
    ),
    ("gamma1-only", _set_params(gamma1=0.5), "gamma1 = 0.5 disagrees"),
    ("beta0", _set_params(beta0=0.001), "NOT CERTIFIED, failing (134)"),
    ("holds", _flip_holds, "stored certified = true beside failing"),
    ("certified-flag", _uncertify, "stored certified = false, re-derived CERTIFIED"),
    ("spectrum", _spectrum, "re-certified NOT CERTIFIED"),
]


@pytest.mark.parametrize(("name", "edit", "needle"), FORGERIES, ids=[f[0] for f in FORGERIES])
def test_api_load_marks_forged(genuine, name, edit, needle):
    d = z.Design.from_dict(_edit(genuine, edit))
    assert d.trust.status == "forged"
    assert needle in d.trust.reason
    # the certificate a loaded design carries is the re-derived one, never the claim
    fresh = z.certify(d.parameters, d.spectrum, theorem="3", C_h_true=genuine["C_h"]["true_bound"])
    assert d.certified == fresh.certified
    assert d.trust.stored.certified == _edit(genuine, edit)["certificate"]["certified"]


def test_api_genuine_is_verified(genuine):
    d = z.Design.from_dict(copy.deepcopy(genuine))
    assert d.trust.status == "verified" and d.certified
    assert d.trust.mismatches == ()
    with_graph = z.Design.from_json(json.dumps(genuine), spec=SPEC)
    assert with_graph.trust.status == "verified" and with_graph.trust.spectrum_checked


def test_api_spectrum_recomputed_from_spec(genuine):
    # a spectrum edit that keeps the certificate consistent: only the graph exposes it
    e = copy.deepcopy(genuine)
    e["graph"]["lambda_max"] = e["graph"]["lambda_max"] * (1 - 1e-3)
    e["graph"]["lambda_max_bounds"] = [e["graph"]["lambda_max"]] * 2
    d0 = z.Design.from_dict(copy.deepcopy(e))
    d = z.Design.from_dict(e, spec=SPEC)
    assert d.trust.forged
    assert any(m.startswith("spectrum: stored lambda_N") for m in d.trust.mismatches)
    assert d0.trust.status in ("verified", "forged")  # without the graph: conditions only


# the CLI runs one subprocess each (a few seconds): a subset, the API covers every case
# (the first in the default run, the others marked slow: they still run in CI)
CLI_FORGERIES = [
    pytest.param(*FORGERIES[i], id=FORGERIES[i][0], marks=() if i == 1 else pytest.mark.slow)
    for i in (1, 4, 5)
]


@pytest.mark.parametrize(("name", "edit", "needle"), CLI_FORGERIES)
def test_cli_report_refuses(tmp_path, genuine, name, edit, needle):
    p = tmp_path / "design.json"
    p.write_text(json.dumps(_edit(genuine, edit)), encoding="utf-8")
    r = _cli("report", str(p), "--format", "md")
    assert r.returncode == 3, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(
        "error: the stored certificate does not match its parameters: re-certified"
    )
    assert needle in lines[0]
    assert not (tmp_path / "report.md").exists()


def test_cli_as_stored_marks_every_format(tmp_path, genuine):
    p = tmp_path / "design.json"
    p.write_text(json.dumps(_edit(genuine, _set_params(c=100.0))), encoding="utf-8")
    r = _cli("report", str(p), "--as-stored", timeout=120)
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    html = (tmp_path / "report.html").read_text(encoding="utf-8")
    for text in (md, html):
        assert "FORGED/UNVERIFIED — AUV diving" in text  # the title
        assert "re-derived Theorem 3: NOT CERTIFIED; the file claims CERTIFIED" in text
        assert "Theorem 3: CERTIFIED" not in text
    pdf = (tmp_path / "report.pdf").read_bytes()
    # the title (which every PDF page footer repeats) is in the document info and the
    # outline, which WeasyPrint keeps in compressed object streams
    for m in re.finditer(rb"stream\r?\n", pdf):
        try:
            pdf += zlib.decompressobj().decompress(pdf[m.end():m.end() + 4_000_000])
        except zlib.error:
            continue
    utf16 = "FORGED/UNVERIFIED".encode("utf-16-be")
    assert (b"FORGED/UNVERIFIED" in pdf or utf16 in pdf
            or utf16.hex().encode() in pdf.lower())  # a <feff...> hex string


def test_report_of_forged_design_in_process(genuine):
    from zihdesign.report import build_report

    d = z.Design.from_dict(_edit(genuine, _set_params(c=100.0)))
    rep = build_report(d, pareto=None)
    assert rep.title.startswith("FORGED/UNVERIFIED")
    assert rep.context["certified"] is False
    assert "FORGED/UNVERIFIED" in rep.context["report_notes"][0]
    assert "FORGED/UNVERIFIED" in rep.markdown.splitlines()[0]


MALFORMED = [
    ("N=-5", lambda e: e["graph"].update(N=-5), "design.json:graph.N: must be an integer in [2,"),
    ("N=float", lambda e: e["graph"].update(N=5.0), "design.json:graph.N: must be an integer"),
    (
        "lambda2-outside",
        lambda e: e["graph"].update(lambda2=10.0),
        "design.json:graph.lambda2_bounds: must enclose lambda2",
    ),
    (
        "lambda2-negative",
        lambda e: e["graph"].update(lambda2=-1.0),
        "design.json:graph.lambda2: must be > 0",
    ),
    ("K=0", _set_params(K=0), "design.json:parameters.K: must be an integer >= 1"),
    ("T=nan", _set_params(T=float("nan")), "design.json:parameters.T: must be finite"),
    (
        "huge-k",
        _set_params(k=[0.5] * 100_000),
        "design.json:parameters.k: has 100000 entries > budget 31",
    ),
    (
        "holds-string",
        lambda e: e["certificate"]["conditions"][0].update(holds="yes"),
        "design.json:certificate.conditions[0].holds: must be true or false",
    ),
]


@pytest.mark.parametrize(("name", "edit", "line"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_api_malformed(genuine, name, edit, line):
    with pytest.raises(z.SpecError) as info:
        z.Design.from_dict(_edit(genuine, edit))
    assert f"{info.value}".startswith(line.split(": ", 1)[0])
    assert line.split(": ", 1)[1] in str(info.value)


@pytest.mark.parametrize(
    ("name", "edit", "line"),
    [
        pytest.param(*MALFORMED[0], id="N=-5"),
        pytest.param(*MALFORMED[6], id="huge-k", marks=pytest.mark.slow),
    ],
)
def test_cli_malformed(tmp_path, genuine, name, edit, line):
    p = tmp_path / "design.json"
    p.write_text(json.dumps(_edit(genuine, edit)), encoding="utf-8")
    r = _cli("report", str(p), "--format", "md")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {line}"), r.stderr


def test_oversized_file_refused_before_parsing(tmp_path):
    p = tmp_path / "design.json"
    with p.open("w") as fh:  # 17 MiB of whitespace: never parsed
        fh.write("{" + " " * (17 * 2**20) + "}")
    with pytest.raises(z.SpecError, match=r"design.json: .* bytes > budget 16777216"):
        z.Design.from_json(p)


_PATHS = [
    ("graph", "N"),
    ("graph", "lambda2"),
    ("graph", "lambda_max"),
    ("graph", "max_degree"),
    ("graph", "lambda2_bounds"),
    ("graph", "method"),
    ("parameters", "T"),
    ("parameters", "K"),
    ("parameters", "c"),
    ("parameters", "gamma1"),
    ("parameters", "one_minus_gamma1"),
    ("parameters", "beta0"),
    ("parameters", "C_h"),
    ("parameters", "k"),
    ("parameters", "eps0"),
    ("certificate", "theorem"),
    ("certificate", "certified"),
    ("certificate", "conditions"),
    ("certificate", "required_margin"),
    ("C_h", "true_bound"),
    ("C_h", "value"),
    (None, "graph"),
    (None, "parameters"),
    (None, "certificate"),
    (None, "C_h"),
]


def test_fuzzed_design_json_is_typed(genuine):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    values = st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-10, 10**7),
        st.text(max_size=4),
        st.floats(allow_nan=True, allow_infinity=True),
        st.lists(st.floats(), max_size=3),
        st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    )

    @settings(
        max_examples=150,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(st.lists(st.tuples(st.sampled_from(_PATHS), values), min_size=1, max_size=3))
    def run(edits):
        e = copy.deepcopy(genuine)
        for (table, key), v in edits:
            if table is None:
                e[key] = v
            elif isinstance(e.get(table), dict):
                e[table][key] = v
        try:
            d = z.Design.from_dict(e)
        except z.ZihError:
            return
        # loaded: either every re-check matched, or it says why not; never a false claim
        assert d.trust.status in ("verified", "forged")
        assert d.certified == d.trust.recertified.certified

    run()

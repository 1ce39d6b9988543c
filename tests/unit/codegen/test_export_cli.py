"""``zihdesign export`` and ``Design.export_c``: the file set, the refusals, the CLI lines."""

from __future__ import annotations

import json
import re

import pytest
from paper_data import EXAMPLES
from typer.testing import CliRunner

import zihdesign as z
from zihdesign._core.io import file_digest
from zihdesign.codegen import BITS_MAX, CExport, c_library
from zihdesign.errors import SpecError
from zihdesign.parameters import ProtocolParameters

runner = CliRunner()

FILES = ("zih_agent.h", "zih_agent.c", "zih_test.c", "Makefile", "README.md", "zih_sim.c",
         "zih_agent_udp.c")


@pytest.fixture(scope="module")
def auv_json(tmp_path_factory):
    folder = tmp_path_factory.mktemp("auv")
    d = z.design(EXAMPLES / "auv_k1.toml")
    d.to_json(folder / "design.json")
    return folder / "design.json"


@pytest.fixture(scope="module")
def uncertified_json(tmp_path_factory):
    text = (EXAMPLES / "auv_k1.toml").read_text().replace(
        "k = [-0.25, 0.0]", "k = [-0.25, 0.0]\nc = 0.5\ngamma1 = 0.5\nbeta0 = 100.0")
    d = z.check(text)
    assert not d.certified
    path = tmp_path_factory.mktemp("unc") / "design.json"
    d.to_json(path)
    return path


def _cli(*args):
    from zihdesign.cli import app

    return runner.invoke(app, [str(a) for a in args])


def test_export_writes_the_set_with_digests(auv_json, tmp_path):
    res = _cli("export", auv_json, "-o", tmp_path / "agent")
    assert res.exit_code == 0, res.output
    out = tmp_path / "agent"
    for f in FILES:
        assert f"wrote {out / f}" in res.output
    index = json.loads((out / "export.json").read_text())
    assert sorted(index["outputs"]) == sorted(FILES)
    for f in FILES:
        assert index["outputs"][f] == file_digest(out / f)
    rec = CExport.from_dict(index)
    assert (rec.n_agents, rec.order, rec.K, rec.bits, rec.kind) == (5, 3, 1, 2, "linear")
    assert CExport.from_dict(json.loads(json.dumps(rec.to_dict()))) == rec
    header = (out / "zih_agent.h").read_text()
    d = z.Design.from_json(auv_json)
    # the comment block: spec hash, version, status; the contract's constants
    assert d.provenance.spec_sha256 in header
    assert f"zihdesign version: {z.__version__}" in header
    assert "status: certified" in header
    for name, value in [("ZIH_N", 5), ("ZIH_R", 3), ("ZIH_BITS", 2), ("ZIH_MAX_DEGREE", 4),
                        ("ZIH_DATAGRAM_BYTES", 7)]:
        assert re.search(rf"#define {name} {value}\b", header), name
    assert re.search(r"#define ZIH_K 1L\b", header)
    # no allocation, no I/O and no mutable file-scope variable in the library
    src = (out / "zih_agent.c").read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free|printf|fopen|stdio)\b", src)
    assert not re.findall(r"^static (?!const)(?!double zih|long zih|void zih|int zih)\w+",
                          src, re.M)


def test_export_json_flag_and_quiet(auv_json, tmp_path):
    res = _cli("export", auv_json, "-o", tmp_path / "a", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["certified"] is True and doc["export"]["datagram_bytes"] == 7
    res = _cli("export", auv_json, "-o", tmp_path / "b", "--quiet")
    assert res.exit_code == 0 and res.output == ""


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("missing.json", "-o", "OUT"), "missing.json: no such file"),
        (("DESIGN", "-o", "OUT", "--target", "rust"), "--target: unknown target 'rust'; valid: c"),
        (("UNCERTIFIED", "-o", "OUT"), "export.status: the design is not certified"),
    ],
)
def test_export_refusals_are_one_line_exit_2(auv_json, uncertified_json, tmp_path, args,
                                            message):
    subst = {"DESIGN": auv_json, "UNCERTIFIED": uncertified_json, "OUT": tmp_path / "out",
             "missing.json": tmp_path / "missing.json"}
    res = _cli("export", *[subst.get(a, a) for a in args])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], res.output
    assert not (tmp_path / "out").exists()  # a refused export leaves no folder behind


def test_allow_uncertified_exports_and_says_so(uncertified_json, tmp_path):
    res = _cli("export", uncertified_json, "-o", tmp_path / "u", "--allow-uncertified")
    assert res.exit_code == 0, res.output
    assert "(not certified)" in res.output
    assert "status: not certified" in (tmp_path / "u" / "zih_agent.h").read_text()


def test_export_c_refuses_a_k_wider_than_the_documented_bits(tmp_path):
    d = z.design(EXAMPLES / "auv_k1.toml")
    p = d.parameters
    wide = ProtocolParameters(T=p.T, K=2**30, c=p.c, one_minus_gamma1=p.one_minus_gamma1,
                              beta0=p.beta0, C_h=p.C_h, k=p.k)
    assert wide.bits == BITS_MAX + 1
    with pytest.raises(SpecError, match=r"export\.K: K = 1073741824 needs 32 bits"):
        c_library(wide, d.problem.graph.laplacian, canonical=d.problem.canonical)
    widest = wide.replace(K=2**30 - 1)
    assert widest.bits == BITS_MAX
    files = c_library(widest, d.problem.graph.laplacian, canonical=d.problem.canonical)
    assert "#define ZIH_BITS 31" in files["zih_agent.h"]


def test_export_c_refuses_a_growing_scaling_and_bad_plain_inputs():
    d = z.design(EXAMPLES / "auv_k1.toml")
    pr = d.problem
    with pytest.raises(SpecError, match=r"export\.gamma1: .*grows"):
        c_library(d.parameters.replace(one_minus_gamma1=-0.1), pr.graph.laplacian,
                  canonical=pr.canonical)
    with pytest.raises(SpecError, match=r"export\.plant"):
        c_library(d.parameters, pr.graph.laplacian)
    with pytest.raises(SpecError, match=r"export\.parameters\.k"):
        c_library(d.parameters.replace(k=(0.5,)), pr.graph.laplacian, canonical=pr.canonical)
    with pytest.raises(SpecError, match=r"export\.info"):
        c_library(d.parameters, pr.graph.laplacian, canonical=pr.canonical, info={"x": "y"})

"""Spec validation and the CLI: every bad input is one line, exit 2, no traceback."""

import json
import os
import re
import subprocess
import sys

import pytest
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.cli import app
from zihdesign.errors import SpecError

runner = CliRunner()

BASE = """
[graph]
edges = [[1, 2], [1, 3], [1, 4], [1, 5]]
[network]
T = 0.05
K = 1
[initial]
C_h = 45
[design]
theorem = "1"
"""


def write(tmp_path, text, name="spec.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD_SPECS = [
    (BASE + "bogus = 1\n", "design.bogus: unknown key 'bogus'"),
    (BASE.replace("[graph]", "[graph]\nfoo = 2"), "graph.foo: unknown key"),
    (BASE + "[extra]\na = 1\n", "extra: unknown key"),
    (BASE.replace("K = 1", "K = 1\nlevels = 3"), "at most one of K, levels, bits"),
    (BASE.replace("K = 1", "levels = 4"), "levels = 2K + 1 must be odd"),
    (BASE.replace("T = 0.05", "T = -1.0"), "network.T: T must be > 0"),
    (BASE.replace("T = 0.05\n", ""), "network.T: required key is missing"),
    (BASE.replace('theorem = "1"', 'theorem = "7"'), "design.theorem"),
    (BASE.replace("edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", 'family = "ring"\nn = 1'), "n >= 3"),
    (
        BASE.replace("edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "edges = [[1, 2], [3, 4]]"),
        "disconnected: 2 components of sizes 2, 2",
    ),
    (
        BASE.replace("edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "adjacency = [[0, 1], [0, 0]]"),
        "directed graphs are outside the theory",
    ),
    (
        BASE.replace("edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "adjacency = [[0, -1], [-1, 0]]"),
        "negative weight",
    ),
    (
        BASE.replace("edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "adjacency = [[1, 1], [1, 0]]"),
        "self-loop",
    ),
    (
        BASE.replace(
            "edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "adjacency = [[0, 1, 0], [1, 0, 1]]"
        ),
        "must be square",
    ),
    (
        BASE.replace(
            "edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "adjacency = [[0, nan], [nan, 0]]"
        ),
        "non-finite",
    ),
    (BASE.replace("edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "edges = [[1, 1]]"), "self-loop"),
    (
        BASE.replace(
            "edges = [[1, 2], [1, 3], [1, 4], [1, 5]]", "edges = [[1, 2]]\nadjacency = [[0]]"
        ),
        "exactly one of edges, adjacency, family or spectral_box",
    ),
    (BASE.replace("C_h = 45", "C_h = -1"), "initial.C_h"),
    (BASE + "beta0_margin = 1.0\n", "beta0_margin must be > 1"),
    (BASE + "gamma1 = 0.99\n", "smallest certified gamma1 for K = 1"),
    (BASE + 'c = "fast"\n', "design.c: must be a number"),
    ("[graph\nedges = 1", "invalid TOML"),
]


@pytest.mark.parametrize("text, message", BAD_SPECS)
def test_bad_specs_one_line_exit_2(tmp_path, text, message):
    p = write(tmp_path, text)
    with pytest.raises(ValueError, match=re.escape(message)):
        z.design(p)
    res = runner.invoke(app, ["design", str(p), "-o", str(tmp_path / "out")])
    assert res.exit_code == 2, res.output
    err = res.stderr if hasattr(res, "stderr") else res.output
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert "Traceback" not in res.output
    assert not (tmp_path / "out").exists()  # nothing half-written


def test_console_script_prints_no_traceback(tmp_path):
    p = write(tmp_path, BASE + "bogus = 1\n")
    res = subprocess.run(
        [sys.executable, "-m", "zihdesign", "design", str(p)], capture_output=True, text=True
    )
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "Traceback" not in res.stderr
    assert "unknown key 'bogus'" in res.stderr


def test_design_writes_design_json(tmp_path, examples_dir):
    out = tmp_path / "out"
    res = runner.invoke(app, ["design", os.path.join(examples_dir, "auv_k1.toml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    d = json.loads((out / "design.json").read_text())
    assert d["graph"]["N"] == 5 and d["graph"]["lambda2"] == pytest.approx(1.0, rel=1e-12)
    assert (
        d["parameters"]["K"] == 1
        and d["parameters"]["levels"] == 3
        and d["parameters"]["bits"] == 2
    )
    assert set(d["synthesized"]) == {"c", "gamma1", "eps0", "beta0"}
    assert d["certificate"]["theorem"] == "3" and d["certificate"]["certified"] is True
    assert {"name", "equation", "value", "bound", "relation", "margin", "holds"} <= set(
        d["certificate"]["conditions"][0]
    )
    assert d["C_h"]["true_bound"] == pytest.approx(
        190.97, abs=1e-9
    )  # agent 3: -0.25*26.76 + 197.66
    back = z.Design.from_dict(d)
    assert back.to_dict()["parameters"] == d["parameters"]
    assert "CERTIFIED" in res.output


def test_certify_exit_codes(examples_dir):
    ok = runner.invoke(app, ["certify", os.path.join(examples_dir, "paper_va_k10.toml")])
    assert ok.exit_code == 0 and "(25)" in ok.output and "smallest K = 8" in ok.output
    bad = runner.invoke(app, ["certify", os.path.join(examples_dir, "paper_vb_k1.toml")])
    assert bad.exit_code == 3 and "FAIL" in bad.output and "(134)" in bad.output
    cb = runner.invoke(
        app, ["certify", os.path.join(examples_dir, "paper_vb_k1600.toml"), "--json"]
    )
    assert cb.exit_code == 3
    cert = json.loads(cb.output)
    failed = [c for c in cert["conditions"] if not c["holds"]]
    assert [c["equation"] for c in failed] == ["Sec. III-B"] and "190.97" in failed[0]["note"]
    missing = runner.invoke(app, ["certify", os.path.join(examples_dir, "auv_k1.toml")])
    assert missing.exit_code == 2


def test_check_is_certify(examples_dir):
    """``check`` (the API's name) is the same command as ``certify``; --help lists both."""
    for name in ("paper_va_k10.toml", "paper_vb_k1.toml"):
        spec = os.path.join(examples_dir, name)
        a, b = (runner.invoke(app, [cmd, spec]) for cmd in ("certify", "check"))
        assert a.exit_code == b.exit_code and a.output == b.output
    assert {a.exit_code, b.exit_code} == {3}
    listed = runner.invoke(app, ["--help"]).output
    assert re.search(r"^\s+certify\s", listed, re.M) and re.search(r"^\s+check\s", listed, re.M)


def test_flag_values_are_blamed_on_the_flag(tmp_path, examples_dir):
    """A library error about a value a flag gave names the flag, not the spec file."""
    spec = os.path.join(examples_dir, "auv_k1.toml")
    res = runner.invoke(app, ["simulate", spec, "-o", str(tmp_path / "o"), "--runs", "0"])
    assert res.exit_code == 2
    assert res.output.strip() == "error: --runs: must be >= 1, got 0"
    res = runner.invoke(app, ["simulate", spec, "-o", str(tmp_path / "o"), "--steps", "0"])
    assert res.output.strip() == "error: --steps: must be >= 1, got 0"
    assert not (tmp_path / "o").exists()


def test_pareto_outputs(examples_dir):
    spec = os.path.join(examples_dir, "design_va_k1.toml")
    j = runner.invoke(app, ["pareto", spec, "--k-max", "4", "--json"])
    assert j.exit_code == 0
    rows = json.loads(j.output)["rows"]
    assert [r["K"] for r in rows] == [1, 2, 3, 4]
    c = runner.invoke(app, ["pareto", spec, "--k-max", "3", "--csv"])
    assert c.output.splitlines()[0].startswith("K,levels,bits,gamma1")
    t = runner.invoke(app, ["pareto", spec, "--k-max", "2"])
    assert "transmissions" in t.output
    bad = runner.invoke(app, ["pareto", spec, "--k-max", "0"])
    assert bad.exit_code == 2


def test_every_example_runs(examples_dir):
    for name in sorted(os.listdir(examples_dir)):
        if not name.endswith(".toml") or name == "ring_large.toml":
            continue
        if "nonlinear" in name:  # eps tuning runs Monte-Carlo sets: tests/paper/test_va_reproduction.py
            continue
        d = z.design(os.path.join(examples_dir, name))
        if name.startswith("paper_vb"):
            assert not d.certified, name  # the paper's own V-B choices (NOTES.md)
        else:
            assert d.certified, name


def test_bits_and_levels_map_to_K():
    assert z.load_spec(BASE.replace("K = 1", "bits = 3")).network.quantizer_K == 3
    assert z.load_spec(BASE.replace("K = 1", "levels = 7")).network.quantizer_K == 3


def test_gamma1_target_gives_smallest_K():
    from zihdesign.synthesis import Theorem1Frontier

    d = z.design(BASE.replace("K = 1\n", "") + "gamma1 = 0.96\n")
    # independent check: the smallest K whose frontier, found by the cvxpy bisection with
    # (25) tightened by the default margin (K + 1/2 -> (1 - 1e-3)(K + 1/2)), lies beyond 0.04
    fr = Theorem1Frontier(5, 1.0, 5.0, 4.0, 0.05)
    expected = next(
        K for K in range(1, 100) if fr.min_gamma1((1 - 1e-3) * (K + 0.5) - 0.5)[1] > 0.04
    )
    assert d.parameters.K == expected and "K" in d.synthesized and d.certified


def test_spec_error_is_value_error():
    with pytest.raises(SpecError):
        z.load_spec({"graph": {"edges": [[1, 2]]}})


SMALL_SF = os.path.join(os.path.dirname(__file__), "..", "unit", "workflow", "data",
                        "small_strict_feedback.toml")


@pytest.mark.parametrize("extra", [[], ["--verify"]], ids=["report", "report --verify"])
def test_report_of_a_design_json_builds_each_piece_once(tmp_path, monkeypatch, extra):
    """``zihdesign report design.json --spec S [--verify]`` reads the spec, builds the
    graph, solves its spectrum and derives the normal form once each (the spectrum
    check, the simulation and the report share them)."""
    import collections
    import functools

    import zihdesign.graph._graph as graph_module
    import zihdesign.plant._strict_feedback as sf_module
    from zihdesign.graph import Graph
    from zihdesign.spec import Spec

    out = tmp_path / "out"
    assert runner.invoke(app, ["design", SMALL_SF, "-o", str(out)]).exit_code == 0
    counts: collections.Counter = collections.Counter()

    def spy(name, fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            counts[name] += 1
            return fn(*args, **kwargs)

        return wrapper

    monkeypatch.setattr(Spec, "model_validate",
                        classmethod(spy("spec", Spec.model_validate.__func__)))
    monkeypatch.setattr(Graph, "__post_init__", spy("graph", Graph.__post_init__))
    monkeypatch.setattr(graph_module, "laplacian_spectrum",
                        spy("spectrum", graph_module.laplacian_spectrum))
    monkeypatch.setattr(sf_module, "derive_normal_form",
                        spy("normal form", sf_module.derive_normal_form))
    res = runner.invoke(app, ["report", str(out / "design.json"), "--spec", SMALL_SF,
                              "--format", "md", *extra])
    assert res.exit_code == 0, res.output
    assert (out / "report.md").is_file()
    assert dict(counts) == {"spec": 1, "graph": 1, "spectrum": 1, "normal form": 1}

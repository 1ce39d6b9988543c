"""Every hostile or careless input gets one line on stderr and a typed exit status.

The families are the red team's findings of issue 9 (part 4): encodings, graph sizes
and weights, quantizer sizes, seeds, output paths, nesting depth, [dos] tables, the
CLI framework's usage errors and hand-edited design.json files. Most cases run the real
console-script entry point in-process (fast); a few run ``python -m zihdesign`` as a
subprocess with a timeout.
"""

from __future__ import annotations

import json
import os
import re

import pytest
from _cli import EXAMPLES, assert_one_line, run_inprocess, run_subprocess
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

BASE = (EXAMPLES / "paper_vb_k1600.toml").read_text(encoding="utf-8")
EDGES = "edges = [[1, 2], [1, 3], [1, 4], [1, 5]]"
assert EDGES in BASE and "K = 1600\n\n[plant]" in BASE and 'model = "instants"' in BASE


def spec(tmp_path, text: str | bytes, name: str = "spec.toml"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def edges(new: str) -> str:
    return BASE.replace(EDGES, new)


def network(new: str) -> str:
    return BASE.replace("K = 1600\n\n[plant]", new + "\n\n[plant]")


# ---------------------------------------------------------------- family: encodings
ENCODINGS = {
    "latin-1": BASE.replace("—", "-").replace("Section", "Séction").encode("latin-1"),
    "utf-16 with BOM": BASE.encode("utf-16"),
    "utf-16-be with BOM": b"\xfe\xff" + BASE.encode("utf-16-be"),
    "binary garbage": bytes(range(256)) * 4,
}


@pytest.mark.parametrize("name", ENCODINGS)
def test_encodings(tmp_path, capfd, name):
    p = spec(tmp_path, ENCODINGS[name])
    res = run_inprocess(["certify", p], capfd)
    assert_one_line(res, {2})
    assert "UTF-8" in res.stderr or "invalid TOML" in res.stderr


# ---------------------------------------------------------------- family: graph
GRAPHS = {
    "node 10^15": (edges("edges = [[1, 1000000000000000]]"), "graph.edges[0]"),
    "node 1e300": (edges("edges = [[1, 1e300]]"), "graph.edges[0]"),
    "node inf": (edges("edges = [[1, inf]]"), "graph.edges[0]"),
    "node 2.5": (edges("edges = [[1, 2.5]]"), "graph.edges[0]"),
    "node 0": (edges("edges = [[0, 1]]"), "graph.edges[0]"),
    "weight 1e308": (edges("edges = [[1, 2, 1e308], [1, 3, 1e308], [1, 4], [1, 5]]"),
                     "graph.edges[0]"),
    "weight nan": (edges("edges = [[1, 2, nan], [1, 3], [1, 4], [1, 5]]"), "graph.edges[0]"),
    "adjacency 1e308": (edges("adjacency = [[0, 1e308], [1e308, 0]]"), "graph.adjacency"),
    "n = 10^12 with 4 edges": (edges(EDGES + "\nn = 1000000000000"), "graph.n"),
    "random-geometric seed -1": (
        edges('family = "random-geometric"\nn = 5\nseed = -1\nradius = 0.9'), "graph.seed"),
}


@pytest.mark.parametrize("name", GRAPHS)
def test_graph_inputs(tmp_path, capfd, name):
    text, field = GRAPHS[name]
    res = run_inprocess(["certify", spec(tmp_path, text)], capfd)
    assert_one_line(res, {2}, contains=field)


# ---------------------------------------------------------------- family: quantizer
QUANTIZER = {
    "bits = 4000": ("bits = 4000", "network.bits"),
    "bits = 1": ("bits = 1", "network.bits"),
    "K = 10^12": ("K = 1000000000000", "network.K"),
    "levels = 10^12 + 1": ("levels = 1000000000001", "network.levels"),
    "K = 0": ("K = 0", "network.K"),
}


@pytest.mark.parametrize("name", QUANTIZER)
def test_quantizer_sizes(tmp_path, capfd, name):
    line, field = QUANTIZER[name]
    res = run_inprocess(["certify", spec(tmp_path, network(line))], capfd)
    assert_one_line(res, {2}, contains=field)


# ---------------------------------------------------------------- family: design values
PARAMS = {  # found by the fuzzer below: c = 0 divided by zero in the (134) bound
    "c = 0": ("c = 0.2", "c = 0", "design.c"),
    "c = inf": ("c = 0.2", "c = inf", "design.c"),
    "beta0 = -1": ("beta0 = 100.0", "beta0 = -1", "design.beta0"),
}


@pytest.mark.parametrize("name", PARAMS)
def test_design_values(tmp_path, capfd, name):
    old, new, field = PARAMS[name]
    assert old in BASE
    res = run_inprocess(["certify", spec(tmp_path, BASE.replace(old, new, 1))], capfd)
    assert_one_line(res, {2}, contains=field)


# ---------------------------------------------------------------- family: seeds
SEEDS = {
    "simulate --seed -5": (["simulate", "{spec}", "--seed", "-5", "-o", "{out}"], None, "--seed"),
    "design --verify --seed -5": (["design", "{spec}", "--verify", "--seed", "-5"], None,
                                  "--seed"),
    "[simulate] seed = -1": (["simulate", "{spec}", "-o", "{out}"],
                             BASE.replace("steps = 200", "steps = 200\nseed = -1"),
                             "simulate.seed"),
    "[dos] seed = -1": (["certify", "{spec}"],
                        BASE.replace('model = "instants"', 'model = "instants"\nseed = -1'),
                        "dos.seed"),
    "[tuning] seed = -1": (["certify", "{spec}"], BASE + "\n[tuning]\nseed = -1\n",
                           "tuning.seed"),
}


@pytest.mark.parametrize("name", SEEDS)
def test_seeds(tmp_path, capfd, name):
    args, text, field = SEEDS[name]
    p = spec(tmp_path, text or BASE)
    argv = [a.format(spec=p, out=tmp_path / "out") for a in args]
    res = run_inprocess(argv, capfd)
    assert_one_line(res, {2}, contains=field)
    assert not (tmp_path / "out").exists()  # a refused run leaves no folder behind


# ---------------------------------------------------------------- family: output paths
def _existing_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    return f


def _dangling(tmp_path):
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "nowhere" / "x")
    return link


def _json_is_folder(name):
    def make(tmp_path):
        out = tmp_path / "o"
        (out / name).mkdir(parents=True)
        return out
    return make


def _read_only(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    return out


OUTPUTS = {
    "design -o existing file": ("design", _existing_file, "not a folder"),
    "simulate -o existing file": ("simulate", _existing_file, "not a folder"),
    "design -o dangling symlink": ("design", _dangling, "dangling symlink"),
    "simulate -o under /proc": ("simulate", lambda t: "/proc/zihdesign-robustness/x",
                                "cannot create"),
    "design: design.json is a folder": ("design", _json_is_folder("design.json"), "is a folder"),
    "simulate: simulation.json is a folder": ("simulate", _json_is_folder("simulation.json"),
                                              "is a folder"),
    "simulate -o read-only folder": ("simulate", _read_only, "not writable"),
}


@pytest.mark.parametrize("name", OUTPUTS)
def test_output_paths(tmp_path, capfd, name):
    command, make, words = OUTPUTS[name]
    if name.endswith("read-only folder") and os.geteuid() == 0:
        pytest.skip("root can write into a read-only folder")
    out = make(tmp_path)
    example = "auv_k1.toml" if command == "design" else "paper_vb_k1600.toml"
    res = run_inprocess([command, EXAMPLES / example, "-o", out], capfd)
    assert_one_line(res, {2}, contains=words)
    leftovers = [p for p in tmp_path.rglob("*") if ".staging-" in p.name or p.suffix == ".tmp"]
    assert not leftovers


# ---------------------------------------------------------------- family: nesting depth
def test_deep_toml_array(tmp_path, capfd):
    p = spec(tmp_path, BASE + "\n[extra]\nx = " + "[" * 5000 + "]" * 5000 + "\n")
    assert_one_line(run_inprocess(["certify", p], capfd), {2}, contains="nested deeper")


def test_deep_toml_inline_table(tmp_path, capfd):
    p = spec(tmp_path, BASE + "\n[extra]\nx = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n")
    assert_one_line(run_inprocess(["certify", p], capfd), {2}, contains="nested deeper")


def test_deep_json_design(tmp_path, capfd):
    p = spec(tmp_path, "[" * 100_000 + "]" * 100_000, name="design.json")
    assert_one_line(run_inprocess(["report", p], capfd), {2}, contains="nested too deeply")


def test_brackets_inside_strings_are_not_nesting(tmp_path, capfd):
    # the depth check must not refuse a legal spec whose strings hold many brackets
    p = spec(tmp_path, BASE.replace('name = "', 'name = "' + "[" * 200, 1))
    res = run_inprocess(["certify", p], capfd)
    assert res.code == 3, res.stderr  # the paper's V-B parameters are not certified


# ---------------------------------------------------------------- family: [dos]
DOS = {
    "certify: model zzz": ("certify", BASE.replace('model = "instants"', 'model = "zzz"'),
                           "dos.model"),
    "design: model zzz": ("design", BASE.replace('model = "instants"', 'model = "zzz"'),
                          "dos.model"),
    "certify: dos without model": ("certify", BASE.replace('model = "instants"\n', ""),
                                   "dos.model"),
    "design: unknown dos key": ("design", BASE.replace('model = "instants"',
                                                       'model = "instants"\nbogus = 1'),
                                "dos"),
}


@pytest.mark.parametrize("name", DOS)
def test_dos_validated_by_certify_and_design(tmp_path, capfd, name):
    command, text, field = DOS[name]
    res = run_inprocess([command, spec(tmp_path, text)], capfd)
    assert_one_line(res, {2}, contains=field)


# ---------------------------------------------------------------- family: usage errors
USAGE = {
    "missing argument": (["simulate"], "Missing argument"),
    "unknown flag": (["certify", "x.toml", "--bogus"], "No such option"),
    "bad integer": (["simulate", "x.toml", "--runs", "abc"], "--runs"),
    "unknown command": (["bogus"], "No such command"),
    "option without value": (["pareto", "x.toml", "--k-max"], "--k-max"),
}


@pytest.mark.parametrize("name", USAGE)
def test_usage_errors(capfd, name):
    args, words = USAGE[name]
    res = run_inprocess(args, capfd)
    assert_one_line(res, {2}, contains=words)
    assert "╭" not in res.stderr and "│" not in res.stderr  # no boxed panels


# ---------------------------------------------------------------- family: design.json
def _design(**changes):
    d = {"zihdesign_version": "0.1.0", "name": "x",
         "graph": {"N": 5, "lambda2": 1.0, "lambda_max": 5.0, "max_degree": 4.0,
                   "lambda2_bounds": [1.0, 1.0], "lambda_max_bounds": [5.0, 5.0],
                   "method": "dense"}}
    d["graph"].update(changes)
    return json.dumps(d)


DESIGNS = {
    "N = -5": (_design(N=-5), "graph.N"),
    "N = 'five'": (_design(N="five"), "graph.N"),
    "lambda2 = inf (JSON Infinity)": (_design(lambda2=float("inf")), "graph.lambda2"),
    "not JSON": ("{not json", "not valid JSON"),
    "a JSON list": ("[1, 2]", "JSON object"),
    "utf-16": (_design().encode("utf-16"), "UTF-16"),
    "missing keys": ("{}", "design.json:graph: required object is missing"),
}


@pytest.mark.parametrize("name", DESIGNS)
def test_bad_design_json(tmp_path, capfd, name):
    text, words = DESIGNS[name]
    p = spec(tmp_path, text, name="design.json")
    res = run_inprocess(["report", p], capfd)
    assert_one_line(res, {2}, contains=words)
    assert not list(tmp_path.glob("report*"))


def test_missing_design_json(tmp_path, capfd):
    res = run_inprocess(["report", tmp_path / "nope.json"], capfd)
    assert_one_line(res, {2}, contains="no such file")


# ---------------------------------------------------------------- family: internal error
def test_internal_error_is_one_line_and_says_bug(tmp_path, capfd, monkeypatch):
    import zihdesign

    def broken(*a, **k):
        raise KeyError("boom")

    monkeypatch.setattr(zihdesign, "check", broken)
    res = run_inprocess(["certify", EXAMPLES / "paper_vb_k1600.toml"], capfd)
    assert_one_line(res, {1}, contains="internal error (KeyError: 'boom')")
    assert "this is a bug in zihdesign, rerun with --debug" in res.stderr
    from zihdesign.cli import main

    for argv in (["--debug", "certify", "{spec}"], ["certify", "{spec}", "--debug"]):
        with pytest.raises(KeyError):  # --debug, before or after the command, shows it
            main([a.format(spec=EXAMPLES / "paper_vb_k1600.toml") for a in argv])


def test_third_party_warnings_summarised_in_one_line(tmp_path, capfd, monkeypatch):
    import warnings

    import zihdesign

    real = zihdesign.check

    def noisy(*a, **k):
        for i in range(3):
            warnings.warn(f"third-party noise {i}", RuntimeWarning, stacklevel=1)
        return real(*a, **k)

    monkeypatch.setattr(zihdesign, "check", noisy)
    res = run_inprocess(["certify", EXAMPLES / "paper_va_k10.toml"], capfd)
    assert res.code == 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: 3 warnings from ")
    assert "suppressed (rerun with --debug)" in lines[0] and "noise" not in lines[0]


# ---------------------------------------------------------------- family: real processes
SUBPROCESS = {
    "latin-1 spec": (["certify", "{latin}"], {2}),
    "node 10^15": (["certify", "{bignode}"], {2}),
    "unknown flag": (["simulate", "x.toml", "--bogus"], {2}),
    "not certified": (["certify", str(EXAMPLES / "paper_vb_k1.toml")], {3}),
}


@pytest.mark.parametrize("name", SUBPROCESS)
def test_console_script(tmp_path, name):
    args, codes = SUBPROCESS[name]
    files = {"latin": spec(tmp_path, ENCODINGS["latin-1"], "latin.toml"),
             "bignode": spec(tmp_path, GRAPHS["node 10^15"][0], "bignode.toml")}
    res = run_subprocess([a.format(**files) for a in args])
    if codes == {3}:  # a certificate table on stdout, nothing on stderr
        assert res.code == 3 and "Traceback" not in res.stderr + res.stdout
        assert res.stderr.strip() == ""
    else:
        assert_one_line(res, codes)


@pytest.mark.parametrize("fails", [True, False], ids=["then fails", "then succeeds"])
def test_c_level_prints_do_not_leak(capfd, monkeypatch, fails):
    """Output written straight to file descriptor 2 (as CasADi and IPOPT do) is held
    back: before an error only the error line shows; after success one warning line."""
    import zihdesign
    from zihdesign.errors import SpecError

    real = zihdesign.check

    def chatty(*a, **k):
        os.write(2, b"CasADi - 2026-01-01 WARNING(\"solver noise\") [.../casadi.cpp:1]\n" * 3)
        if fails:
            raise SpecError("must be a number", field="design.c")
        return real(*a, **k)

    monkeypatch.setattr(zihdesign, "check", chatty)
    res = run_inprocess(["certify", EXAMPLES / "paper_va_k10.toml"], capfd)
    lines = res.stderr.strip().splitlines()
    assert "CasADi" not in res.stderr and len(lines) == 1
    if fails:
        assert_one_line(res, {2}, contains="design.c: must be a number")
    else:
        assert res.code == 0 and lines[0].startswith("warning: 3 lines of output from compiled")


# ---------------------------------------------------------------- family: fuzzed values
_LINES = BASE.splitlines()
_KEYED = [i for i, line in enumerate(_LINES) if re.match(r"^[A-Za-z_0-9]+ = ", line)]
_SCALARS = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1).map(str),
    st.sampled_from(["inf", "-inf", "nan", "1e308", "-1e308", "1e-320", "0", "-0.0",
                     "true", '"zzz"', '""', "[]", "{}", "2000000000000000"]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
)
_VALUES = st.recursive(_SCALARS, lambda inner: st.lists(inner, max_size=4).map(
    lambda xs: "[" + ", ".join(xs) + "]"), max_leaves=8)


@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(_KEYED), _VALUES), min_size=1, max_size=3))
def test_fuzzed_spec_values_give_one_line(tmp_path, capfd, changes):
    """Random values for random keys of a real spec: exit 0, 2 or 3; a failure is one
    line without a traceback; nothing hangs."""
    lines = list(_LINES)
    for i, value in changes:
        key = lines[i].split(" = ", 1)[0]
        lines[i] = f"{key} = {value}"
    p = spec(tmp_path, "\n".join(lines) + "\n", name="fuzz.toml")
    res = run_inprocess(["certify", p], capfd)
    assert res.code in (0, 2, 3), (res.code, res.stderr[-2000:], changes)
    assert "Traceback" not in res.stderr + res.stdout and res.seconds < 60
    if res.code == 2:
        assert_one_line(res, {2})

"""A quick self-test of tools/mutation.py on a tiny sample package (the real runs are not
part of CI's time budget; docs/testing.md)."""

from __future__ import annotations

import ast
import importlib.util
import os
import sys
import textwrap

from paper_data import ROOT as _ROOT

ROOT = str(_ROOT)


def _tool():
    spec = importlib.util.spec_from_file_location(
        "zih_mutation_tool", os.path.join(ROOT, "tools", "mutation.py"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _sample(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "mod.py").write_text(textwrap.dedent('''\
        def clip(v, k):
            """v clipped to k from above."""
            if v > k:  # at v == k both branches return k: `>=` is an equivalent mutant
                return k
            return v
        '''))
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_mod.py").write_text(textwrap.dedent('''\
        from pkg.mod import clip

        def test_clip():
            assert clip(5, 3) == 3
            assert clip(1, 3) == 1
        '''))


def test_mutation_tool_kills_and_reports_survivors(tmp_path):
    tool = _tool()
    _sample(tmp_path)
    muts = tool.generate("pkg/mod.py", None, tmp_path)
    assert sorted((m.op, m.after.split(":")[0]) for m in muts) == [
        ("compare", "v >= k"), ("drop-if-body", "if v > k"), ("negate", "if not v > k")]
    res = tool.run("pkg/mod.py", None, ["tests"], root=tmp_path, equivalent={},
                   verbose=False, dirs=("pkg", "tests"), fork=False, timeout=60)
    status = {m.op: m.status for m in res["mutants"]}
    assert status == {"compare": "survived", "negate": "killed", "drop-if-body": "killed"}
    assert res["score"] == 2 / 3
    # the working tree is never touched
    assert "if v > k:" in (tmp_path / "pkg" / "mod.py").read_text()
    # listed as equivalent, the survivor no longer counts against the score
    key = next(m.key for m in res["mutants"] if m.op == "compare")
    res = tool.run("pkg/mod.py", None, ["tests"], root=tmp_path, equivalent={key: "v == k"},
                   verbose=False, dirs=("pkg", "tests"), fork=False, timeout=60)
    assert res["equivalent"] == 1 and res["score"] == 1.0


def test_equivalent_list_parses():
    tool = _tool()
    eq = tool.load_equivalent()
    assert all(reason for reason in eq.values())
    for key in eq:
        assert key.split(" | ")[0] in {t["file"] for t in tool.TARGETS.values()}


def test_no_module_level_load_profile_in_tests():
    # a module-level settings.load_profile overrides the suite's profile for every test
    # collected after it (issue 8, item 7); only tests/conftest.py may load one
    for dirpath, _, files in os.walk(os.path.join(ROOT, "tests")):
        for f in files:
            if f.endswith(".py") and f != "conftest.py":
                with open(os.path.join(dirpath, f)) as fh:
                    tree = ast.parse(fh.read())
                for node in tree.body:  # module level only
                    for call in ast.walk(node):
                        if isinstance(call, ast.Call) and isinstance(call.func, ast.Attribute):
                            assert call.func.attr != "load_profile", f"{f}:{call.lineno}"

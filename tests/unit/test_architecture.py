"""The layers of docs/architecture.md hold: no import cycle, imports only downward,
function-level imports only where they defer a heavy dependency, every module documented."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys

import pytest
from paper_data import ROOT

sys.path.insert(0, str(ROOT / "tools"))
import imports as graph_tool


def test_the_tool_finds_a_planted_cycle(tmp_path):
    """tools/imports.py sees top-level, function-level and lazy-map (PEP 562) edges."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text('_LAZY = {"thing": ".a"}\n')
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "b.py").write_text("def f():\n    from pkg import thing\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    edges = graph_tool.graph(tmp_path, "pkg")
    assert edges["pkg.a"] == {"pkg.sub.b"}
    assert edges["pkg.sub.b"] == {"pkg.a"}  # resolved through the lazy map
    assert graph_tool.cycles(edges) == [["pkg.a", "pkg.sub.b"]]


def test_no_import_cycle():
    found = graph_tool.cycles(graph_tool.graph())
    assert found == [], "import cycles: " + "; ".join(", ".join(c) for c in found)


def test_function_level_imports_only_defer_heavy_dependencies():
    """A zihdesign module imported inside a function must be one whose import loads a
    heavy third-party package (tools/imports.py HEAVY); anything else belongs at the top."""
    mods = graph_tool.modules()
    eager = graph_tool.eager_externals()
    offenders = []
    for module, line, target in graph_tool.deferred_imports():
        if not target.startswith("zihdesign"):
            continue
        t = target
        while t not in mods:
            t = t.rpartition(".")[0]
        if not graph_tool.loads_heavy(eager[t]):
            offenders.append(f"{module}:{line} imports {target}")
    assert offenders == [], "\n".join(offenders)


@pytest.mark.skipif(shutil.which("lint-imports") is None, reason="import-linter not installed")
def test_layers_contract():
    """The import-linter contracts of pyproject.toml (layers, report, Spec) are kept."""
    res = subprocess.run(["lint-imports"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    assert re.search(r"Contracts: \d+ kept, 0 broken", res.stdout), res.stdout[-2000:]


def test_architecture_doc_lists_every_module():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing = [m for m in graph_tool.modules() if f"`{m.removeprefix('zihdesign.')}`" not in text
               and f"`{m}`" not in text]
    assert missing == [], f"docs/architecture.md does not list: {missing}"


def test_the_deprecated_simulators_alias_warns_and_re_exports_the_new_homes():
    """``zihdesign.simulators`` (0.1.0's home of the engines) stays for one release."""
    code = (
        "import warnings\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    import zihdesign.simulators as old\n"
        "import zihdesign as z, zihdesign.sim as sim, zihdesign.protocol as protocol\n"
        "assert any(issubclass(x.category, DeprecationWarning) and 'zihdesign.sim' in str(x.message)"
        " for x in w), [str(x.message) for x in w]\n"
        "assert old.simulate_zih_linear is sim.simulate_zih_linear\n"
        "assert old.simulate_feng_ishii is sim.simulate_feng_ishii\n"
        "assert old.quantize is protocol.quantize and old.consensus_limit is sim.consensus_limit\n"
        "assert old.simulate is z.simulate and old.Verification is z.Verification\n"
        "assert old.dos_level_sweep is z.dos_level_sweep and old.empirical_margins is z.empirical_margins\n"
        "assert set(old.__all__) <= set(dir(old))\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]

"""Heavy dependencies load only where they are needed (start-up of every command)."""

from __future__ import annotations

import subprocess
import sys

from paper_data import EXAMPLES

HEAVY = ("cvxpy", "casadi", "sympy", "scipy.stats", "matplotlib", "pandas", "xarray", "weasyprint", "numba", "dask", "distributed", "pyarrow")


def _loaded_after(code: str) -> set[str]:
    """The heavy packages a fresh interpreter has loaded after running ``code``."""
    probe = (
        f"{code}\nimport sys\nprint('loaded:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    res = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=True
    )
    last = res.stdout.strip().splitlines()[-1]
    assert last.startswith("loaded:"), res.stdout
    return set(filter(None, last.removeprefix("loaded:").split(",")))


def test_import_loads_no_heavy_package():
    assert _loaded_after("import zihdesign") == set()


def test_a_linear_design_needs_neither_sympy_nor_casadi_nor_cvxpy():
    code = (
        "import zihdesign as z\n"
        f"d = z.design({str(EXAMPLES / 'auv_k1.toml')!r})\n"
        "assert d.certified\n"
    )
    assert _loaded_after(code) == set()


def test_a_strict_feedback_spec_loads_them_when_it_needs_them():
    spec = str(EXAMPLES / "design_va_nonlinear_k1.toml")
    # The normal form is sympy work; CasADi loads only once the plant is lowered to it.
    loaded = _loaded_after(f"import zihdesign as z\nz.normal_form({spec!r})\n")
    assert "sympy" in loaded
    assert "casadi" not in loaded
    code = (
        "from zihdesign.workflow import build_problem\n"
        f"build_problem({spec!r}).plant.casadi_functions()\n"
    )
    assert {"sympy", "casadi"} <= _loaded_after(code)


def test_linear_designs_work_when_casadi_and_sympy_cannot_be_imported():
    """A user with only linear agents needs neither casadi nor sympy installed: block both
    (an import of either raises ImportError) and design, certify, simulate and report."""
    code = (
        "import sys, tempfile\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('casadi', 'sympy'):\n"
        "            raise ImportError(f'{name} is blocked by the test')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import zihdesign as z\n"
        f"d = z.design({str(EXAMPLES / 'auv_k1.toml')!r})\n"
        "assert d.certified\n"
        f"c = z.check({str(EXAMPLES / 'paper_vb_k1.toml')!r})\n"
        f"v = z.simulate({str(EXAMPLES / 'auv_k1.toml')!r}, design=d, runs=2, steps=200)\n"
        "assert v.summary()['runs'] == 2\n"
        "print('ok')\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
        env={**__import__("os").environ, "MPLBACKEND": "Agg"},
    )
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]


def test_the_nonlinear_simulate_command_loads_only_what_it_uses(tmp_path):
    """`zihdesign simulate` of the paper's strict-feedback example: sympy (the plant),
    casadi (the compiled model) and matplotlib (the figure), nothing else heavy."""
    spec = str(EXAMPLES / "paper_va_nonlinear_k1.toml")
    code = (
        "from zihdesign.cli import main\n"
        "try:\n"
        f"    main(['simulate', {spec!r}, '--steps', '20', '-o', {str(tmp_path / 'out')!r}, '-q'])\n"
        "except SystemExit as exc:\n"
        "    assert not exc.code, exc.code\n"
    )
    assert _loaded_after(code) == {"casadi", "sympy", "matplotlib"}
    assert (tmp_path / "out" / "consensus.png").exists()

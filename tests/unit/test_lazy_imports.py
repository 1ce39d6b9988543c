"""Heavy dependencies load only where they are needed (start-up of every command)."""

from __future__ import annotations

import subprocess
import sys

from paper_data import EXAMPLES

HEAVY = ("cvxpy", "casadi", "sympy", "scipy.stats", "matplotlib")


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

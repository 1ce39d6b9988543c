"""Strict-feedback specs through the public API and the CLI (issue: nonlinear agents)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.cli import app

runner = CliRunner()

NONLINEAR_CHANGE = """
[graph]
edges = [[1, 2], [2, 3]]
[network]
T = 0.05
K = 3
[plant]
type = "strict-feedback"
states = ["x1", "x2", "x3"]
input = "u"
[plant.equations]
x1 = "x1^2 + x2"
x2 = "x3 - x1*x2"
x3 = "cos(x1) + u"
[initial]
box = [[-1, 1], [-1, 1], [-1, 1]]
[design]
theorem = "1"
k = [2.0, 3.0]
eps = 0.01
"""


def test_normal_form_cli_json(examples_dir):
    res = runner.invoke(app, ["normal-form", f"{examples_dir}/paper_va_nonlinear_k10.toml", "--json"])
    assert res.exit_code == 0, res.output
    nf = json.loads(res.output)
    assert nf["rho"] == ["x1", "x1 + x2", "x1 + x2 + x3"]  # (26)
    assert set(nf) >= {"rho", "F", "F0", "inverse"}


def test_injection_is_one_line_exit_2(tmp_path, examples_dir):
    text = open(f"{examples_dir}/paper_va_nonlinear_k10.toml").read()
    sentinel = tmp_path / "pwned"
    bad = text.replace('x2 = "x3"', f'x2 = "x3 + __import__(\'os\').system(\'touch {sentinel}\')"')
    p = tmp_path / "bad.toml"
    p.write_text(bad)
    for cmd in (["normal-form", str(p)], ["certify", str(p)], ["design", str(p)]):
        res = runner.invoke(app, cmd)
        assert res.exit_code == 2 and "plant.equations.x2" in res.output, res.output
        assert "Traceback" not in res.output
    assert not sentinel.exists()


def test_C_h_over_a_box_in_original_coordinates_with_a_nonlinear_change():
    problem = z.build_problem(NONLINEAR_CHANGE)
    # rho = (x1, x1^2 + x2, 2 x1 (x1^2 + x2) + x3 - x1 x2); h = 2 rho1 + 3 rho2 + rho3
    g = np.linspace(-1, 1, 41)
    x1, x2, x3 = np.meshgrid(g, g, g, indexing="ij")
    h = 2 * x1 + 3 * (x1**2 + x2) + 2 * x1 * (x1**2 + x2) + x3 - x1 * x2
    sampled = np.abs(h).max()
    assert problem.C_h_true >= sampled * (1 - 1e-12)  # an upper bound ...
    assert problem.C_h_true <= sampled * 1.01  # ... and a tight one
    assert "interval" in problem.C_h_source


def test_check_nonlinear_spec_reports_eso_block(examples_dir):
    d = z.check(f"{examples_dir}/paper_va_nonlinear_k10.toml")
    assert d.certified
    eso = d.extras["eso"]
    assert eso["eps"] == pytest.approx(0.01) and eso["l"] == [4.0, 6.0, 4.0, 1.0]
    assert "normal_form" in d.extras

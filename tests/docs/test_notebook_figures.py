"""The notebooks display their figures: no forced backend, figure cells end with the plot.

The static checks read each notebook's cells: no ``matplotlib.use``, no private zihdesign
module, no figure bound to a name (``fig = v.plot()`` swallows the figure in a script and
hides it from the reader), every cell that draws ends with the drawing call (or
``plt.show()``). Then each notebook is EXECUTED here (nbclient, the kernel Jupyter uses,
in the notebook's folder; a cell that raises fails the test, as nbmake would) and every
figure cell of the executed copy must hold a PNG image: what a reader sees in Jupyter.
``ZIH_EXECUTED_NOTEBOOKS`` may point at a folder of already executed copies instead.
"""

from __future__ import annotations

import ast
import json
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

# what draws: a result's .plot(...), plt.subplots/figure, pyplot's own drawing
_DRAWS = re.compile(r"\.plot\(|\bplt\.(subplots|figure)\(")


def _code_cells(path: Path) -> list[tuple[int, str, list]]:
    nb = json.loads(path.read_text(encoding="utf-8"))
    cells = []
    for i, c in enumerate(nb["cells"]):
        if c["cell_type"] == "code":
            src = c["source"] if isinstance(c["source"], str) else "".join(c["source"])
            cells.append((i, src, c.get("outputs", [])))
    return cells


def _figure_cells(path: Path) -> list[tuple[int, str, list]]:
    return [(i, src, out) for i, src, out in _code_cells(path) if _DRAWS.search(src)]


def _last_statement(src: str) -> ast.stmt:
    return ast.parse(src).body[-1]


def _is_drawing_call(stmt: ast.stmt) -> bool:
    """``x.plot(...)`` / ``plt.show()`` as a bare expression (what Jupyter displays)."""
    if not isinstance(stmt, ast.Expr) or not isinstance(stmt.value, ast.Call):
        return False
    func = stmt.value.func
    return isinstance(func, ast.Attribute) and func.attr in ("plot", "show")


def _binds_a_plot(src: str) -> list[str]:
    """Assignments whose value is a ``.plot(...)`` call (``fig = v.plot()``)."""
    bound = []
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Call):
            f = node.value.func
            if isinstance(f, ast.Attribute) and f.attr == "plot":
                bound.append(ast.unparse(node))
    return bound


def test_the_checks_catch_what_they_look_for():
    assert _binds_a_plot("fig = v.plot()\n") == ["fig = v.plot()"]
    assert _binds_a_plot("v.plot(ax=axes[0])\nv2.plot()\n") == []
    assert _is_drawing_call(_last_statement("x = 1\nv.plot()\n"))
    assert _is_drawing_call(_last_statement("plt.show()"))
    assert not _is_drawing_call(_last_statement("fig = v.plot()"))
    assert not _is_drawing_call(_last_statement("v.plot()\nprint(1)"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_no_backend_is_forced_and_no_private_module_is_imported(path):
    for i, src, _ in _code_cells(path):
        assert "matplotlib.use(" not in src, f"{path.name} cell {i} forces a backend"
        for node in ast.walk(ast.parse(src)):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            private = [n for n in names if n.startswith("zihdesign") and "._" in n]
            assert not private, f"{path.name} cell {i} imports {private}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_every_figure_cell_ends_with_the_drawing_call(path):
    cells = _figure_cells(path)
    assert cells, f"{path.name} draws no figure"
    for i, src, _ in cells:
        assert _binds_a_plot(src) == [], f"{path.name} cell {i} binds its figure"
        assert _is_drawing_call(_last_statement(src)), (
            f"{path.name} cell {i} does not end with the plot call:\n{src}")


def test_the_paper_notebooks_draw_figs_2_to_6():
    text = {}
    for p in NOTEBOOKS:
        nb = json.loads(p.read_text(encoding="utf-8"))
        text[p.stem[:2]] = "\n".join(
            c["source"] if isinstance(c["source"], str) else "".join(c["source"])
            for c in nb["cells"])
    for fig in ("Fig. 2", "Fig. 3", "Fig. 4"):
        assert f"## {fig}" in text["02"], fig
    for fig in ("Fig. 5", "Fig. 6"):
        assert f"## {fig}" in text["03"], fig
    assert '"eso", agent=1' in text["02"]  # Fig. 3 is the ESO plot
    assert "40_000" in text["03"]  # Fig. 6 over the full horizon
    # the loaded specs are used
    assert "z.simulate(spec10" in text["02"] and "z.simulate(spec1" in text["02"]


def _executed_copy(path: Path, tmp: Path) -> Path:
    """``path`` executed in its own folder (as Jupyter would), written to ``tmp``."""
    folder = os.environ.get("ZIH_EXECUTED_NOTEBOOKS")
    if folder:
        return Path(folder) / path.name
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # CellExecutionError (the failing cell and its traceback) fails the test
    out = tmp / path.name
    nbformat.write(nb, out)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_executed_notebooks_hold_an_image_in_every_figure_cell(path, tmp_path):
    executed = _executed_copy(path, tmp_path)
    cells = _figure_cells(executed)
    assert cells, f"{path.name} draws nothing"
    for i, _src, outputs in cells:
        images = [o for o in outputs if o.get("output_type") in ("display_data", "execute_result")
                  and "image/png" in o.get("data", {})]
        assert images, f"{path.name} cell {i} displays no figure"

"""The README's Python snippet: the AUV design of Section V-B from python-control and
networkx objects (issue 11). SNIPPET is the text the README shows; it is run here so it
cannot rot, and the README's copy is checked against it once the README holds it."""

from __future__ import annotations

import contextlib
import io
import re
import warnings

import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign.spec import load_spec

README = EXAMPLES.parent / "README.md"

SNIPPET = '''\
import control
import networkx as nx
import numpy as np

import zihdesign

# Section V-B of the paper: five AUVs diving, a 3-level quantizer, a sustained DoS attack
A = np.array([[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]])
B = np.array([[0], [0], [1]])
auv = control.ss(A, B, np.eye(3), np.zeros((3, 1)), dt=1.0)  # the outputs play no part
x0 = np.array([[57.55, 181.56, 113.06], [96.21, 32.08, 180.69], [26.76, 75.41, 197.66],
               [71.21, 118.11, 79.59], [108.91, 50.44, 19.41]])

d = zihdesign.design(
    graph=nx.star_graph(4),  # 5 agents; node 0, the centre, is agent 1
    plant=auv, T=1.0, K=1, initial=x0,
    design={"theorem": "3", "k": [-0.25, 0.0]},
    dos={"model": "sustained", "attack": [0, 95], "free": [0, 5], "seed": 1},
)
print(d.summary())

# verify under the attack, from the same spec as TOML (`zihdesign design` makes it again)
v = zihdesign.simulate(d.spec_toml(), design=d, steps="auto")
print(v.summary())
v.plot()  # shows in Jupyter; a script adds matplotlib.pyplot.show()
'''


def _run(code: str) -> tuple[dict, str]:
    out = io.StringIO()
    scope: dict = {"__name__": "__readme__"}
    with warnings.catch_warnings(), contextlib.redirect_stdout(out):
        warnings.simplefilter("error")  # the snippet runs clean
        exec(compile(code, "README.md", "exec"), scope)  # our own snippet, not user text
    return scope, out.getvalue()


def test_snippet_prints_a_certified_design_equal_to_the_example():
    scope, printed = _run(SNIPPET)
    d = scope["d"]
    assert d.certified
    assert "Theorem 3: CERTIFIED" in printed
    # the same design as the TOML example (a different path: file -> tables)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = z.design(EXAMPLES / "auv_k1.toml")
    assert d.parameters.to_dict() == ref.parameters.to_dict()
    assert d.certificate.to_dict() == ref.certificate.to_dict()
    # the simulation ran long enough to reach consensus and drew a pyplot figure
    v = scope["v"]
    assert bool(v.consensus_reached.all())
    import matplotlib.pyplot as plt

    assert plt.get_fignums(), "v.plot() left no pyplot figure to show"
    plt.close("all")
    # the TOML is the example's spec for every table the snippet gave
    text = d.spec_toml()
    spec, example = load_spec(text), load_spec(EXAMPLES / "auv_k1.toml")
    for table in ("network", "plant", "initial", "design", "dos"):
        assert getattr(spec, table) == getattr(example, table), table
    assert z.build_problem(text).graph.laplacian.toarray().tolist() == (
        z.build_problem(example).graph.laplacian.toarray().tolist()
    )


def test_readme_shows_the_snippet():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    native = [b for b in blocks if "star_graph" in b]
    if not native:  # the coordinator moves SNIPPET into the README (issue 11)
        pytest.skip("README does not show the native-objects snippet yet")
    assert native[0] == SNIPPET

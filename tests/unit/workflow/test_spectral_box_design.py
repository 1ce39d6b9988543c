"""``[graph] spectral_box`` through the workflow and the CLI (issue 14, item 2).

A box design must certify every concrete graph whose spectrum lies in the box: checked
here on every connected labelled 5-agent graph with unit weights that falls in the box
(each spectrum from numpy's ``eigvalsh``), and on seeded random weighted ones.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign.cli._app import main
from zihdesign.errors import SpecError
from zihdesign.graph import Graph
from zihdesign.theorems import certify

STAR = "edges = [[1, 2], [1, 3], [1, 4], [1, 5]]"
BOX = "spectral_box = {N = 5, lambda2_min = 0.38, lambda_max_max = 5.0, max_degree_max = 4.0}"


def _spec(box: str = BOX, extra: str = "") -> str:
    text = (EXAMPLES / "auv_k1.toml").read_text()
    return text.replace(STAR, box).replace('theorem = "3"\n', f'theorem = "3"\n{extra}')


@pytest.fixture(scope="module")
def boxed():
    return z.design(_spec())


def _spectrum(edges, n=5):
    lap = np.zeros((n, n))
    for i, j, w in edges:
        lap[i - 1, j - 1] -= w
        lap[j - 1, i - 1] -= w
        lap[i - 1, i - 1] += w
        lap[j - 1, j - 1] += w
    ev = np.linalg.eigvalsh(lap)
    return ev[1], ev[-1], lap.diagonal().max()


def test_box_design_certifies_every_graph_in_the_box(boxed):
    assert boxed.certified and boxed.spectrum.method == "box"
    assert any("spectral box" in n for n in boxed.certificate.notes)
    p = boxed.parameters
    assert p.eps0 is None and "eps0" not in boxed.synthesized
    pairs = list(itertools.combinations(range(1, 6), 2))
    inside = outside = 0
    for r in range(4, len(pairs) + 1):
        for sub in itertools.combinations(pairs, r):
            edges = [(i, j, 1.0) for i, j in sub]
            l2, ln, ds = _spectrum(edges)
            if l2 < 1e-9:
                continue  # disconnected
            if l2 >= 0.38 and ln <= 5.0 and ds <= 4.0:
                inside += 1
                cert = certify(p, Graph.from_edges(edges, n=5).spectrum(), theorem="3",
                               margin=1e-3)
                assert cert.certified, (sub, [c.equation for c in cert.failed])
            else:
                outside += 1
    assert (inside, outside) == (668, 60)  # of the 728 connected labelled graphs
    rng = np.random.default_rng(14)
    for _ in range(200):
        sub = [pairs[t] for t in rng.permutation(len(pairs))[: rng.integers(4, 11)]]
        edges = [(i, j, float(w)) for (i, j), w in zip(sub, rng.uniform(0.2, 1.5, len(sub)),
                                                       strict=True)]
        l2, ln, ds = _spectrum(edges)
        if l2 >= 0.38 and ln <= 5.0 and ds <= 4.0:
            inside += 1
            cert = certify(p, Graph.from_edges(edges, n=5).spectrum(), theorem="3", margin=1e-3)
            assert cert.certified
    assert inside > 668  # and some of the random weighted ones


def test_box_round_trips_and_is_checked_against_the_spec(boxed, tmp_path):
    path = tmp_path / "design.json"
    boxed.to_json(path)
    raw = json.loads(path.read_text())
    assert raw["graph"]["method"] == "box"
    assert raw["graph"]["lambda2_bounds"] == [0.38, 5.0]
    back = z.Design.from_json(path, spec=_spec())
    assert back.trust.status == "verified" and back.trust.spectrum_checked and back.certified
    other = z.Design.from_json(path, spec=_spec(BOX.replace("0.38", "0.5")))
    assert other.trust.forged  # a different box than the one certified
    assert "tolerate_link_failures" not in back.spec_toml()
    assert z.load_spec(back.spec_toml()).graph.spectral_box.lambda2_min == 0.38


def test_what_needs_a_graph_refuses(boxed):
    for call in (
        lambda: z.simulate(_spec(), design=boxed),
        lambda: z.design(_spec(), verify=True),
        lambda: z.build_problem(_spec()).graph.laplacian,
    ):
        with pytest.raises(SpecError, match="spectral_box stands for every graph") as e:
            call()
        assert e.value.field == "graph.spectral_box"
    with pytest.raises(SpecError, match="no edges to fail"):
        z.design(_spec(), tolerate_link_failures=1)


@pytest.mark.parametrize(
    "box, message",
    [
        ("spectral_box = {N = 5, lambda2_min = 0.38, lambda_max_max = 5.0}",
         "graph.spectral_box.max_degree_max: required key is missing"),
        ("spectral_box = {N = 1, lambda2_min = 0.38, lambda_max_max = 5.0, max_degree_max = 4.0}",
         "graph.spectral_box.N: N must be an integer >= 2"),
        ("spectral_box = {N = 5, lambda2_min = 6.0, lambda_max_max = 5.0, max_degree_max = 4.0}",
         "lambda2_min = 6.0 exceeds lambda_max_max"),
        ("spectral_box = {N = 5, lambda2_min = 0.38, lambda_max_max = 5.0, max_degree_max = 4.0, "
         "d = 1}", "unknown key 'd'"),
        (BOX + "\nedges = [[1, 2]]", "exactly one of edges, adjacency, family or spectral_box"),
    ],
)
def test_bad_boxes(box, message):
    with pytest.raises(SpecError, match=message.replace("(", r"\(")):
        z.design(_spec(box))


def _run(capsys, *args):
    with pytest.raises(SystemExit) as e:
        main([*map(str, args)])
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def test_cli(tmp_path, capsys):
    spec = tmp_path / "box.toml"
    spec.write_text(_spec())
    code, out, err = _run(capsys, "design", spec)
    assert code == 0, err
    assert "(box)" in out and "spectral box: certified for every graph of N = 5" in out
    code, out, err = _run(capsys, "simulate", spec, "-o", tmp_path / "sim")
    assert code == 2 and err.strip().count("\n") == 0 and "graph.spectral_box" in err
    # a box design has no graph to export agents for
    code, out, err = _run(capsys, "design", spec, "-o", tmp_path / "out", "--quiet")
    assert code == 0
    code, out, err = _run(capsys, "export", tmp_path / "out" / "design.json", "-o",
                          tmp_path / "c")
    assert code == 2 and err.strip().count("\n") == 0 and "C exports" in err

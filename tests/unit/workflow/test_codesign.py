"""Weight co-design end to end: re-certified weights, the gain over uniform weights,
uniform reported optimal where symmetry says so, design.json round trips, CLI."""

import json
import math
import warnings

import networkx as nx
import numpy as np
import pytest
import tomllib
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.cli import app
from zihdesign.errors import SpecError
from zihdesign.theorems import certify

runner = CliRunner()


def spec_of(edges, **design):
    return {
        "graph": {"edges": [list(e) for e in edges]},
        "network": {"T": 1.0, "K": 1},
        "plant": {"type": "linear", "A": [[1, 1], [0, 1]], "B": [0, 1]},
        "initial": {"C_h": 10.0},
        "design": {"k": [-0.5], **design},
    }


def nx_edges(g):
    return sorted(nx.convert_node_labels_to_integers(g, first_label=1).edges())


BARBELL = nx_edges(nx.barbell_graph(5, 2))
RING8 = [(i, i % 8 + 1) for i in range(1, 9)]
COMPLETE5 = [(i, j) for i in range(1, 6) for j in range(i + 1, 6)]


def rgg():
    g = nx.random_geometric_graph(30, 0.35, seed=0)
    assert nx.is_connected(g)
    return nx_edges(g)


def ratio_from_numpy(edges, n):
    L = np.zeros((n, n))
    for e in edges:
        i, j, w = e[0] - 1, e[1] - 1, (e[2] if len(e) == 3 else 1.0)
        L[i, i] += w
        L[j, j] += w
        L[i, j] -= w
        L[j, i] -= w
    ev = np.linalg.eigvalsh(L)
    return ev[1] / ev[-1], L.diagonal().max() / ev[-1]


@pytest.mark.parametrize(
    "edges, n, q_closed",
    [
        (RING8, 8, (1 - math.cos(2 * math.pi / 8)) / 2),  # lambda2 = 2 - 2cos(2pi/N), lambda_N = 4
        (COMPLETE5, 5, 1.0),
        ([(i, i + 1) for i in range(1, 8)], 8, math.tan(math.pi / 16) ** 2),  # path: tan^2(pi/2N)
    ],
)
def test_uniform_reported_optimal_by_symmetry_and_on_a_path(edges, n, q_closed):
    r = z.codesign(spec_of(edges))
    assert r.uniform_optimal
    assert r.search["upper_bound_q"] == pytest.approx(q_closed, rel=1e-6)
    assert r.chosen["one_minus_gamma1"] == r.uniform["one_minus_gamma1"]
    assert all(w == 1.0 for *_, w in r.edges)
    assert any("already optimal" in line for line in r.lines())


@pytest.mark.parametrize("name", ["barbell", "rgg"])
def test_beats_uniform_and_recertifies(name):
    edges = BARBELL if name == "barbell" else rgg()
    n = max(max(e) for e in edges)
    r = z.codesign(spec_of(edges))
    assert not r.uniform_optimal and r.design.certified
    g = r.gain()
    assert g["one_minus_gamma1_ratio"] > 1.5  # measured 1.86 (barbell), 2.74 (rgg)
    assert r.chosen["transmissions_to_precision"] < r.uniform["transmissions_to_precision"]
    # the reported figures are those of the chosen weights, recomputed here with numpy
    q, delta = ratio_from_numpy(r.edges, n)
    assert r.chosen["q"] == pytest.approx(q, rel=1e-9)
    assert r.chosen["delta"] == pytest.approx(delta, rel=1e-9)
    q_u, _ = ratio_from_numpy(edges, n)
    assert r.uniform["q"] == pytest.approx(q_u, rel=1e-9)
    # the certificate, re-derived independently on a spectrum recomputed from the edges
    spectrum = z.Graph.from_edges(r.edges).spectrum()
    cert = certify(r.design.parameters, spectrum, theorem="3")
    assert cert.certified
    # no edge was added
    assert {(i, j) for i, j, _ in r.edges} <= set(map(tuple, edges))


def test_bits_objective_saves_levels():
    r = z.codesign(spec_of(BARBELL, objective="bits", gamma1_max=0.99985) | {
        "network": {"T": 1.0}})
    assert r.uniform["levels"] == 7 and r.chosen["levels"] == 5
    assert r.gain()["levels_saved"] == 2
    assert r.design.parameters.levels == 5


def test_scaling_the_weights_keeps_the_certified_frontier():
    """The certified gamma1 of the chosen weights x 10 is the same; c scales by 1/10."""
    r = z.codesign(spec_of(BARBELL))
    scaled = [[i, j, 10 * w] for i, j, w in r.edges]
    d1 = z.design(spec_of(r.edges))
    d10 = z.design(spec_of(scaled))
    assert d10.parameters.one_minus_gamma1 == pytest.approx(d1.parameters.one_minus_gamma1,
                                                            rel=1e-5)
    assert d10.parameters.c == pytest.approx(d1.parameters.c / 10, rel=1e-5)


def test_design_json_round_trip_and_recheck(tmp_path):
    r = z.codesign(spec_of(BARBELL))
    text = json.dumps(r.to_dict())
    again = z.Codesign.from_dict(json.loads(text))
    assert again.design.trust.status == "verified" and again.design.trust.spectrum_checked
    assert again.edges == r.edges and again.chosen == r.chosen and again.uniform == r.uniform
    assert again.uniform_optimal == r.uniform_optimal
    assert json.loads(json.dumps(again.to_dict()))["graph"]["edges"] == r.edges
    assert "Codesign(objective='rate'" in repr(again)
    # the graph block holds the weighted edges; a changed weight is caught on load
    d = json.loads(text)
    assert d["graph"]["edges"] == r.edges
    d["graph"]["edges"] = [[i, j, 3 * w] for i, j, w in d["graph"]["edges"]]
    assert z.Design.from_dict(d).trust.forged
    with pytest.raises(SpecError, match="codesign"):
        z.Codesign.from_dict(z.design(spec_of(BARBELL)).to_dict())


def test_spec_keys_and_errors():
    with pytest.raises(SpecError, match=r"design\.c"):
        z.codesign(spec_of(BARBELL, c=0.01))
    with pytest.raises(SpecError, match='goes with weights = "optimize"'):
        z.design(spec_of(BARBELL, max_degree=3.0))
    with pytest.raises(SpecError, match="weight_bounds"):
        z.design(spec_of(BARBELL, weights="optimize", weight_bounds=[2.0, 1.0]))
    # [design] weights = "optimize" routes z.design through the co-design
    d = z.design(spec_of(BARBELL, weights="optimize", weight_bounds=[1.0, 2.0]))
    ws = [w for *_, w in d.other["codesign"]["edges"]]
    assert min(ws) >= 1.0 and max(ws) <= 2.0 and not d.other["codesign"]["uniform_optimal"]
    # the recorded spec is the weighted graph, given: it remakes the same design
    remade = z.design(d.spec_toml())
    assert remade.parameters == d.parameters


def _write(tmp_path, edges):
    lines = ",\n  ".join(f"[{i}, {j}]" for i, j in edges)
    text = f"""
[graph]
edges = [
  {lines}]

[network]
T = 1.0
K = 1

[plant]
type = "linear"
A = [[1, 1], [0, 1]]
B = [0, 1]

[initial]
C_h = 10.0

[design]
k = [-0.5]
"""
    p = tmp_path / "spec.toml"
    p.write_text(text)
    return p


def test_cli_optimize_weights_then_check_and_report(tmp_path):
    spec = _write(tmp_path, BARBELL)
    out = tmp_path / "out"
    res = runner.invoke(app, ["design", str(spec), "--optimize-weights", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "weights: co-designed" in res.output and "1 - gamma1 x" in res.output
    d = json.loads((out / "design.json").read_text())
    assert len(d["graph"]["edges"]) == len(BARBELL) and all(len(e) == 3 for e in d["graph"]["edges"])
    # `zihdesign check` accepts the recorded (weighted) spec with the design's parameters
    loaded = z.Design.from_json(out / "design.json")
    table = tomllib.loads(loaded.spec_toml())
    p = loaded.parameters
    table["design"].update(c=p.c, one_minus_gamma1=p.one_minus_gamma1, beta0=p.beta0)
    checked = tmp_path / "check.toml"
    checked.write_text(z.spec.dump_spec_toml(z.load_spec(table)))
    res = runner.invoke(app, ["check", str(checked)])
    assert res.exit_code == 0, res.output
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = runner.invoke(app, ["report", str(out / "design.json"), "-o", str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output


def test_cli_error_is_one_line_exit_2(tmp_path):
    spec = _write(tmp_path, BARBELL)
    text = spec.read_text().replace("k = [-0.5]", "k = [-0.5]\nc = 0.01")
    spec.write_text(text)
    res = runner.invoke(app, ["design", str(spec), "--optimize-weights"])
    assert res.exit_code == 2, res.output
    err = res.stderr if hasattr(res, "stderr") else res.output
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert "design.c" in err and "Traceback" not in res.output


@pytest.mark.parametrize("call", ["check", "simulate"])
def test_other_paths_refuse_weights_optimize(call):
    """check / simulate without a design would otherwise use the weights as given."""
    spec = spec_of(BARBELL, weights="optimize")
    with pytest.raises(SpecError, match=r"design\.weights"):
        if call == "check":
            z.check(spec | {"design": {"k": [-0.5], "weights": "optimize", "c": 0.001,
                                       "gamma1": 0.9999, "beta0": 7.0}})
        else:
            z.simulate(spec | {"initial": {"box": [[-5, 5], [-5, 5]]}}, steps=10)


def test_sdp_over_budget_is_refused_before_work():
    """A 100,000-agent ring is refused from its size alone (no spectrum is computed)."""
    import time

    spec = spec_of([(1, 2)], weights="optimize") | {"graph": {"family": "ring", "n": 100_000}}
    t0 = time.perf_counter()
    with pytest.raises(SpecError, match=r"design\.weights: agents of the weight SDP"):
        z.design(spec)
    with pytest.raises(SpecError, match=r"design\.weights"):
        z.codesign(spec)
    assert time.perf_counter() - t0 < 5.0


def test_cli_solver_failure_is_one_line_status_unknown(tmp_path, monkeypatch):
    import cvxpy as cp

    def boom(self, *a, **k):
        raise cp.SolverError("forced")

    monkeypatch.setattr(cp.Problem, "solve", boom)
    spec = _write(tmp_path, BARBELL)
    res = runner.invoke(app, ["design", str(spec), "--optimize-weights", "-o", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    err = res.stderr if hasattr(res, "stderr") else res.output
    assert len(err.strip().splitlines()) == 1 and "status unknown (not infeasible)" in err
    assert not (tmp_path / "o" / "design.json").exists()  # no uniform design in its place


def test_report_key_table_names_the_weights(tmp_path):
    from zihdesign.report import build_report

    r = z.codesign(spec_of(BARBELL))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rep = build_report(r.design, **z.workflow.report_inputs(r.design, problem=r.design.problem))
    for text in (rep.html, rep.markdown):
        assert "link weights" in text and "1.856" in text


def test_not_combined_with_link_failures_or_a_box():
    with pytest.raises(SpecError, match=r"design\.tolerate_link_failures"):
        z.design(spec_of(RING8), optimize_weights=True, tolerate_link_failures=1)
    with pytest.raises(SpecError, match=r"design\.tolerate_link_failures"):
        z.codesign(spec_of(RING8, tolerate_link_failures=1))
    box = spec_of(BARBELL, weights="optimize") | {"graph": {"spectral_box": {
        "N": 5, "lambda2_min": 1.0, "lambda_max_max": 5.0, "max_degree_max": 4.0}}}
    with pytest.raises(SpecError, match=r"graph\.spectral_box"):
        z.design(box)

"""Native inputs (issue 11, item 1): networkx / numpy / scipy graphs, python-control plants,
numpy numbers and arrays in a spec dict or as keywords, and the TOML spec they record."""

from __future__ import annotations

import json
import warnings

import control
import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
import tomllib
from paper_data import A_AUV, A_AUV_COEF, B_AUV, EXAMPLES, K_AUV_GAINS, X0_AUV
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.cli import app
from zihdesign.errors import SpecError
from zihdesign.graph import Graph
from zihdesign.spec import load_spec

AUV = EXAMPLES / "auv_k1.toml"
DOS = {"model": "sustained", "attack": [0, 95], "free": [0, 5], "seed": 1}


def _auv_ss(dt=1.0, **kw):
    C = kw.pop("C", np.eye(3))
    D = kw.pop("D", np.zeros((C.shape[0], 1)))
    return control.ss(A_AUV, B_AUV.reshape(3, 1), C, D, dt=dt)


def _keywords(**over):
    kw = dict(
        graph=nx.star_graph(4), plant=_auv_ss(), T=1.0, K=1, initial=X0_AUV,
        design={"theorem": "3", "k": list(K_AUV_GAINS)}, dos=DOS,
    )
    kw.update(over)
    return kw


def _spec(**over) -> z.Spec:
    return z.build_problem(**_keywords(**over)).spec


# ============================================================================ graphs


def test_networkx_nodes_become_agents_in_insertion_order():
    g = nx.Graph()
    g.add_edge("b", "a", weight=2.5)
    g.add_edge("a", "c")  # no weight: 1
    g.add_edge("c", ("tuple", 1), weight=np.float64(0.5))
    spec = _spec(graph=g, plant=None, initial={"C_h": 1.0}, T=1.0)
    # G.nodes is b, a, c, ("tuple", 1): agents 1, 2, 3, 4
    assert spec.graph.edges == [[1, 2, 2.5], [2, 3, 1.0], [3, 4, 0.5]]


def test_native_graphs_give_the_example_star():
    want = z.build_problem(AUV).graph.laplacian.toarray()
    adj = nx.to_numpy_array(nx.star_graph(4))
    for native in (
        nx.star_graph(4),
        adj,
        adj.astype(np.int64),
        sp.csr_array(adj),
        sp.coo_matrix(adj),
        Graph.from_networkx(nx.star_graph(4)),
        {"adjacency": sp.csr_array(adj)},
        {"adjacency": adj},
    ):
        problem = z.build_problem(**_keywords(graph=native))
        np.testing.assert_array_equal(problem.graph.laplacian.toarray(), want)


def test_weighted_networkx_graph_laplacian_by_hand():
    g = nx.path_graph(3)
    g[0][1]["weight"] = 2.0
    g[1][2]["weight"] = 3
    L = z.build_problem(graph=g, T=1.0, initial={"C_h": 1.0}, design={"k": [0.5]}).graph.laplacian
    np.testing.assert_array_equal(L.toarray(), [[2, -2, 0], [-2, 5, -3], [0, -3, 3]])


@pytest.mark.parametrize(
    "graph, words",
    [
        (nx.DiGraph([(0, 1), (1, 0)]), "directed"),
        (nx.MultiGraph([(0, 1), (0, 1)]), "multigraph"),
        (nx.Graph([(0, 1), (1, 1)]), "self-loop at node 1"),
        (nx.Graph([(0, 1, {"weight": -1})]), "finite and > 0"),
        (nx.Graph([(0, 1, {"weight": float("inf")})]), "finite and > 0"),
        (nx.Graph([(0, 1, {"weight": "2"})]), "real numbers"),
        (nx.Graph([(0, 1), (2, 3)]), "disconnected"),
        (nx.empty_graph(3), "no edges"),
        (np.array([[0, 1], [2, 0]]), "not symmetric"),
        (np.array([[0, -1], [-1, 0]]), "negative weight"),
        (np.array([[1, 1], [1, 0]]), "self-loop"),
        (np.ones((2, 3)), "square"),
        (np.array([[0, 1j], [1j, 0]]), "real numbers"),
        (["a", "b"], "networkx.Graph"),
        (object(), "got object"),
    ],
)
def test_bad_graphs_are_spec_errors_naming_graph(graph, words):
    with pytest.raises(SpecError, match=words) as err:
        z.build_problem(**_keywords(graph=graph))
    assert err.value.field.startswith("graph")


# ============================================================================ plants


def test_statespace_gives_its_A_and_B():
    spec = _spec()
    assert spec.plant == {"type": "linear", "A": A_AUV.tolist(), "B": B_AUV.tolist()}


def test_outputs_do_not_matter():
    # any C (and as many outputs as wanted, D = 0) gives the same plant table
    one = _spec(plant=_auv_ss(C=np.array([[1.0, 0.0, 0.0]])))
    many = _spec(plant=_auv_ss(C=np.arange(12.0).reshape(4, 3)))
    assert one.plant == many.plant == _spec().plant


def test_transfer_function_is_realized_in_the_canonical_form_99():
    # den = 2 (z^3 - 2.286 z^2 + 1.502 z - 0.216): a = (-0.216, 1.502, -2.286) after
    # making it monic, so A is the AUV's companion matrix and B = e_3
    den = 2 * np.array([1.0, A_AUV_COEF[2], A_AUV_COEF[1], A_AUV_COEF[0]])
    spec = _spec(plant=control.tf([3.0, 1.0], den, dt=1.0))
    np.testing.assert_allclose(spec.plant["A"], A_AUV, rtol=0, atol=1e-15)
    assert spec.plant["B"] == [0.0, 0.0, 1.0]
    problem = z.build_problem(**_keywords(plant=control.tf([1.0], den, dt=1.0)))
    assert problem.canonical.is_identity  # the states are those of (99)


def test_dt_true_and_dt_as_T():
    assert _spec(plant=_auv_ss(dt=True)).plant == _spec().plant
    # T may be left out: the plant's dt is the sampling period
    kw = _keywords(plant=_auv_ss(dt=0.5))
    del kw["T"]
    assert z.build_problem(**kw).spec.network.T == 0.5


@pytest.mark.parametrize(
    "plant, field, words",
    [
        (_auv_ss(dt=0), "plant.dt", "continuous-time"),
        (_auv_ss(dt=None), "plant.dt", "no timebase"),
        (_auv_ss(dt=2.0), "plant.dt", "differs from network.T"),
        (_auv_ss(D=np.ones((3, 1))), "plant.D", "direct feedthrough"),
        (control.ss(A_AUV, np.eye(3)[:, :2], np.eye(3), 0, dt=1.0), "plant.B", "2 inputs"),
        (control.ss(np.eye(3), B_AUV.reshape(3, 1), np.eye(3), 0, dt=1.0), "plant",
         "not controllable"),
        (control.ss([[1.0]], [[1.0]], [[1.0]], 0, dt=1.0), "plant.A", "r = 1"),
        (control.tf([1, 0, 0], [1, 2, 3], dt=1.0), "plant", "direct feedthrough"),
        (control.tf([1, 0, 0, 0], [1, 2, 3], dt=1.0), "plant", "improper"),
        (control.tf([[[1], [1]]], [[[1, 2, 3], [1, 2, 3]]], dt=1.0), "plant", "2 inputs"),
        (control.tf([1], [1, 2, 3]), "plant.dt", "continuous-time"),
        (control.nlsys(lambda t, x, u, p: x, None, inputs=1, states=2, dt=1.0), "plant",
         "StateSpace or control.TransferFunction"),
        ("linear", "plant", "got str"),
    ],
)
def test_bad_plants_are_spec_errors_naming_the_field(plant, field, words):
    with pytest.raises(SpecError, match=words) as err:
        z.build_problem(**_keywords(plant=plant))
    assert err.value.field == field


# ============================================================================ initial, numbers


def test_initial_array_means_states():
    assert _spec().initial.states == X0_AUV.tolist()
    assert _spec(initial=X0_AUV.tolist()).initial.states == X0_AUV.tolist()


def test_numpy_numbers_anywhere():
    spec = _spec(T=np.float64(1.0), K=np.int64(1),
                 design={"theorem": "3", "k": np.array([-0.25, 0.0])},
                 dos={**DOS, "attack": np.array([0, 95]), "seed": np.int32(1)})
    assert spec == _spec()


# ============================================================================ keyword form


def test_keyword_form_designs_as_the_example_does():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from_toml = z.design(AUV)
        native = z.design(**_keywords())
    assert native.parameters.to_dict() == from_toml.parameters.to_dict()
    assert native.certificate.to_dict() == from_toml.certificate.to_dict()
    assert native.certified


def test_keyword_form_everywhere():
    problem = z.build_problem(**_keywords())
    d = z.check(**_keywords(design={"theorem": "3", "k": list(K_AUV_GAINS), "c": 0.0159,
                                    "gamma1": 0.992, "beta0": 130.0}))
    assert d.certified
    table = z.pareto(**_keywords(), K_max=2)
    assert [row.K for row in table.rows] == [1, 2]
    kw = _keywords()
    del kw["design"]  # simulate's design= is a Design or the [design] table
    v = z.simulate(**kw, steps=20, design={"theorem": "3", "k": list(K_AUV_GAINS)})
    assert v.steps == 20
    same = z.simulate(problem, steps=20)
    np.testing.assert_array_equal(v.result.x, same.result.x)
    nf = z.normal_form(
        graph=nx.path_graph(2), T=0.1,
        plant={"type": "strict-feedback", "states": ["x1", "x2"], "input": "u",
               "equations": {"x1": "x2", "x2": "u"}},
    )
    assert nf["rho"] == ["x1", "x2"]


def test_spec_and_keywords_together_or_neither_are_errors():
    with pytest.raises(SpecError, match="not both") as err:
        z.design(AUV, K=2)
    assert "K=" in str(err.value)
    with pytest.raises(SpecError, match="needs a spec"):
        z.check()
    with pytest.raises(SpecError, match="given both as a keyword and in network="):
        z.build_problem(**_keywords(network={"T": 1.0}))
    with pytest.raises(SpecError, match="a spec is a path"):
        z.build_problem(42)


def test_old_positional_calls_still_work():
    assert z.build_problem(str(AUV)).graph.n == 5
    assert z.build_problem(tomllib.loads(AUV.read_text())).spec == load_spec(AUV)


# ============================================================================ spec_toml


def test_spec_toml_round_trip_and_same_design(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = z.design(**_keywords())
        text = d.spec_toml()
        assert load_spec(text) == d.problem.spec
        again = z.design(text)
    assert again.parameters.to_dict() == d.parameters.to_dict()
    assert again.certificate.to_dict() == d.certificate.to_dict()
    # design.json records it, so the design can be made again from the CLI
    d.to_json(tmp_path / "design.json")
    raw = json.loads((tmp_path / "design.json").read_text())
    assert raw["reproducibility"]["spec_toml"] == text
    loaded = z.Design.from_json(tmp_path / "design.json")
    assert loaded.spec_toml() == text and loaded.problem is None
    (tmp_path / "spec.toml").write_text(text)
    res = CliRunner().invoke(app, ["design", str(tmp_path / "spec.toml"), "-o",
                                   str(tmp_path / "cli")])
    assert res.exit_code == 0, res.output
    cli = json.loads((tmp_path / "cli" / "design.json").read_text())
    assert cli["parameters"] == raw["parameters"]
    assert cli["reproducibility"]["spec_sha256"] == raw["reproducibility"]["spec_sha256"]


def test_report_of_a_python_made_design_json_draws_its_graph(tmp_path):
    # no spec file exists: `zihdesign report design.json` takes the graph from the spec
    # TOML recorded in design.json (its SHA-256 checked), and refuses a tampered one
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = z.design(**_keywords())
    d.to_json(tmp_path / "design.json")
    res = CliRunner().invoke(app, ["report", str(tmp_path / "design.json"), "--format", "html"])
    assert res.exit_code == 0, res.output
    html = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert 'id="fig-graph"' in html and "the spec recorded in design.json" in html
    raw = json.loads((tmp_path / "design.json").read_text())
    raw["reproducibility"]["spec_toml"] = raw["reproducibility"]["spec_toml"].replace(
        "[1, 2, 1.0]", "[1, 2, 2.0]")  # another graph: the hash no longer matches
    assert raw["reproducibility"]["spec_toml"] != d.spec_toml()
    from zihdesign.workflow import report_inputs

    forged = z.Design.from_dict(raw)
    assert report_inputs(forged, pareto=object())["graph"] is None


def test_old_design_json_loads_and_says_it_has_no_spec_text():
    old = json.loads(
        (EXAMPLES.parent / "tests/unit/workflow/data/design-0.1.0-auv_k1-verified.json").read_text()
    )
    assert "spec_toml" not in old["reproducibility"]
    d = z.Design.from_dict(old)
    assert d.provenance.spec_toml is None
    assert "spec_toml" not in d.to_dict()["reproducibility"]  # written back unchanged
    with pytest.raises(SpecError, match="records no spec text"):
        d.spec_toml()


def test_spec_text_longer_than_a_spec_file_is_not_recorded():
    from zihdesign.spec import MAX_SPEC_BYTES
    from zihdesign.workflow import Provenance

    assert Provenance.here("h", [], spec_toml="a" * MAX_SPEC_BYTES).spec_toml is not None
    assert Provenance.here("h", [], spec_toml="a" * (MAX_SPEC_BYTES + 1)).spec_toml is None
    # the bound is on UTF-8 bytes, as for a spec file: fewer characters than the bound
    assert Provenance.here("h", [], spec_toml="é" * (MAX_SPEC_BYTES // 2 + 1)).spec_toml is None
    p = Provenance.here("h", ["x"], spec_toml="version = 1\n")
    assert Provenance.from_dict(p.to_dict()) == p
    with pytest.raises(SpecError, match="spec_toml must be a string"):
        Provenance.from_dict({**p.to_dict(), "spec_toml": 3})


def test_numpy_matrices_in_a_plant_table_design_like_lists():
    # before issue 11 this raised a raw PydanticSerializationError (the spec's hash)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        arrays = z.design(**_keywords(plant={"type": "linear", "A": A_AUV, "B": B_AUV}))
        lists = z.design(**_keywords(plant={"type": "linear", "A": A_AUV.tolist(),
                                            "B": B_AUV.tolist()}))
    assert arrays.provenance.spec_sha256 == lists.provenance.spec_sha256
    assert arrays.parameters.to_dict() == lists.parameters.to_dict()


def test_subclasses_of_networkx_graphs_are_graphs():
    class Network(nx.Graph):
        pass

    g = Network(nx.star_graph(4))
    assert _spec(graph=g).graph == _spec().graph


@pytest.mark.parametrize("size", [{"K": 1}, {"levels": 3}, {"bits": 2}])
def test_quantizer_size_keywords_are_network_keys(size):
    spec = _spec(**{"K": None, "name": "AUV", **size})
    assert spec.network.quantizer_K == 1
    assert spec.name == "AUV"
    assert {k: getattr(spec.network, k) for k in size} == size


def test_a_misspelled_spec_keyword_is_not_swallowed_by_the_simulation_options():
    with pytest.raises(TypeError, match="'doss'"):
        z.design(**_keywords(), doss=DOS)

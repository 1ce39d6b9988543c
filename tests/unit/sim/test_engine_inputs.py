"""The engines' inputs: the one Laplacian validation and the frozen options."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import GraphError, SimulationError
from zihdesign.graph import Graph, validate_laplacian
from zihdesign.sim import (
    DIVERGENCE_THRESHOLD,
    NonlinearSimOptions,
    SimOptions,
    simulate_zih_canonical,
)

STAR = np.array(
    [[4.0, -1, -1, -1, -1], [-1, 1, 0, 0, 0], [-1, 0, 1, 0, 0], [-1, 0, 0, 1, 0], [-1, 0, 0, 0, 1]]
)
DIRECTED = np.array([[1.0, -1, 0], [0, 1, -1], [-1, 0, 1]])  # a directed 3-cycle: rows sum to 0


# ------------------------------------------------------------------------ Laplacian
def test_a_graph_is_taken_as_built_without_a_second_check():
    g = Graph.from_edges([(i, i % 300 + 1) for i in range(1, 301)])
    lap = validate_laplacian(g)
    assert lap.matrix is g.laplacian  # not copied, not re-validated
    assert (lap.n, lap.directed_links) == (300, 600)
    assert sp.issparse(lap.operator(256)) and lap.operator(1000).shape == (300, 300)
    assert not sp.issparse(lap.operator(1000))


@pytest.mark.parametrize("form", ["dense", "sparse", "graph-like"])
def test_forms_of_the_same_laplacian_agree(form):
    value = {
        "dense": STAR,
        "sparse": sp.csr_array(STAR),
        "graph-like": type("G", (), {"laplacian": STAR})(),
    }[form]
    lap = validate_laplacian(value)
    assert (lap.n, lap.directed_links) == (5, 8)
    np.testing.assert_array_equal(lap.dense(), STAR)


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.ones((3, 2)), "square"),
        (np.array([[0.0]]), "at least 2"),
        (np.array([[1.0, np.nan], [-1.0, 1.0]]), "nan"),
        (-STAR, "off-diagonal"),
        (STAR + np.eye(5), "sum to 0"),
        (np.triu(STAR), "symmetric"),
        ("ring", "real numbers"),
    ],
)
def test_a_bad_laplacian_names_the_field(bad, words):
    with pytest.raises(GraphError, match=words) as err:
        validate_laplacian(bad, field="my.laplacian")
    assert err.value.field == "my.laplacian"
    with pytest.raises(SimulationError) as err:
        validate_laplacian(bad, field="simulate.laplacian", error=SimulationError)
    assert err.value.field == "simulate.laplacian"


def test_asymmetry_is_an_error_or_on_request_a_warning():
    with pytest.raises(GraphError, match="symmetric"):
        validate_laplacian(DIRECTED)
    with pytest.warns(ZihWarning, match="directed"):
        lap = validate_laplacian(DIRECTED, symmetry="warn")
    assert lap.n == 3
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validate_laplacian(STAR, symmetry="warn")  # symmetric: silent


# ------------------------------------------------------------------------ options
def test_sim_options_are_frozen_and_checked():
    opt = SimOptions()
    assert (opt.record, opt.ideal, opt.divergence_threshold) == ("full", False, DIVERGENCE_THRESHOLD)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opt.record = "summary"
    assert SimOptions(record=np.int64(3)).record == 3
    assert SimOptions(ideal=np.bool_(True)).ideal is True


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"record": "some"}, "simulate.record"),
        ({"record": 0}, "simulate.record"),
        ({"record": True}, "simulate.record"),
        ({"ideal": "yes"}, "simulate.ideal"),
        ({"consensus_tolerance": 0.0}, "simulate.consensus_tolerance"),
        ({"consensus_tolerance": np.inf}, "simulate.consensus_tolerance"),
        ({"divergence_threshold": 1e301}, "simulate.divergence_threshold"),
        ({"divergence_threshold": -1.0}, "simulate.divergence_threshold"),
    ],
)
def test_bad_sim_options_name_the_field(kw, field):
    with pytest.raises(SimulationError) as err:
        SimOptions(**kw)
    assert err.value.field == field


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"method": "euler"}, "method"),
        ({"backend": "gpu"}, "backend"),
        ({"substeps": (1, 2, 3)}, "substeps"),
        ({"substeps": 0}, "substeps"),
        ({"decimate": 0}, "decimate"),
        ({"divergence_threshold": 0.0}, "divergence_threshold"),
        ({"record": ["y", "velocity"]}, "record"),
    ],
)
def test_bad_nonlinear_options_name_the_field(kw, field):
    with pytest.raises(SimulationError) as err:
        NonlinearSimOptions(**kw)
    assert err.value.field == field


def test_nonlinear_options_normalise():
    opt = NonlinearSimOptions(substeps=4, record=["h", "chi", "h"], cache_dir="/tmp/x", chunk=0)
    assert opt.substeps == (4, 4) and opt.record == ("chi", "h") and opt.chunk == 1
    assert str(opt.cache_dir) == "/tmp/x"


def test_the_public_entry_point_passes_its_options_through():
    succ = np.ones(21, bool)
    x0 = np.arange(15.0).reshape(5, 3)
    kw = dict(T=0.1, c=0.2, gamma1=0.9, beta0=100.0, K=50, success=succ, x0=x0)
    res = simulate_zih_canonical([-1.0, 1.8, -0.9], [0.1, 0.5], STAR, record=5, **kw)
    assert res.record_steps.tolist() == [0, 5, 10, 15, 20]
    with pytest.raises(SimulationError) as err:
        simulate_zih_canonical([-1.0, 1.8, -0.9], [0.1, 0.5], STAR, record="some", **kw)
    assert err.value.field == "simulate.record"

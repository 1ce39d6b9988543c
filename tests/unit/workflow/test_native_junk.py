"""Junk objects where a spec takes native objects: always a SpecError naming the field,
never a pydantic, numpy, networkx or python-control exception (issue 11, item 1)."""

from __future__ import annotations

import warnings

import networkx as nx
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from paper_data import A_AUV, X0_AUV

import zihdesign as z
from zihdesign.errors import SpecError

_WEIRD = [
    object(),
    {1, 2},
    b"bytes",
    lambda: 0,
    Ellipsis,
    type,
    np.datetime64("2020-01-01"),
    np.array(["a", "b"]),
    np.array([[1, 2], [3]], dtype=object),
    np.array([1 + 1j, 2]),
    np.complex128(1j),
    nx.DiGraph([(0, 1)]),
    "text",
]

JUNK = st.one_of(
    st.lists(st.text(max_size=3), min_size=1, max_size=4),  # lists of strings
    # ragged nested lists of numbers
    st.lists(st.lists(st.floats(), min_size=1, max_size=3), min_size=2, max_size=4).filter(
        lambda rows: len({len(r) for r in rows}) > 1
    ),
    st.sampled_from([float("nan"), np.nan, np.float64("nan"), float("inf")]),
    st.complex_numbers(allow_nan=True).filter(lambda c: c.imag != 0),
    st.sampled_from(_WEIRD),
)


def _base() -> dict:
    return {
        "graph": nx.star_graph(4),
        "network": {"T": 1.0, "K": 1},
        "plant": {"type": "linear", "A": A_AUV, "B": np.array([0.0, 0.0, 1.0])},
        "initial": X0_AUV,
        "design": {"theorem": "3", "k": [-0.25, 0.0]},
    }


def _put(spec: dict, slot: str, value) -> None:
    head, _, key = slot.partition(".")
    if key:
        spec[head] = {**spec[head], key: value}
    else:
        spec[head] = value


SLOTS = ["graph", "plant", "initial", "network.T", "network.K", "design.k", "plant.A", "plant.B",
         "initial.states"]


def test_the_base_spec_is_valid():
    # every failure below comes from the junk, not from the rest of the spec
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert z.build_problem(_base()).graph.n == 5


@pytest.mark.parametrize("slot", SLOTS)
@given(junk=JUNK)
def test_junk_is_a_spec_error_naming_its_field(slot, junk):
    spec = _base()
    if slot == "initial.states":
        spec["initial"] = {"states": None}
    _put(spec, slot, junk)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(SpecError) as err:
            z.build_problem(spec)
    assert err.value.field is not None
    assert err.value.field.startswith(slot), (slot, err.value.field, str(err.value))


@given(junk=JUNK)
def test_junk_keywords_are_spec_errors(junk):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(SpecError) as err:
            z.design(graph=nx.star_graph(4), T=1.0, K=junk, initial=X0_AUV,
                     plant={"type": "linear", "A": A_AUV.tolist(), "B": [0, 0, 1]})
    assert err.value.field.startswith("network.K")

"""dump_spec_toml: every spec written back as TOML reads back as the same Spec (issue 11)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import tomllib
from hypothesis import given
from hypothesis import strategies as st
from paper_data import EXAMPLES

from zihdesign.errors import SpecError
from zihdesign.spec import Spec, dump_spec_toml, load_spec, spec_hash

SHIPPED = sorted(Path(EXAMPLES).glob("*.toml"))

SMALL = {
    "graph": {"edges": [[1, 2], [2, 3]]},
    "network": {"T": 0.5, "K": 2},
    "initial": {"C_h": 10.0},
    "design": {"k": [0.5]},
}


def test_every_example_is_shipped():
    assert len(SHIPPED) >= 10  # the round trip below covers all of them


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_spec_round_trips(path):
    spec = load_spec(path)
    text = dump_spec_toml(spec)
    again = load_spec(text)
    assert again == spec
    # the SHA-256 hashes the canonical JSON, in which key order counts: the same hash
    assert spec_hash(again) == spec_hash(spec)
    # and the text is TOML that tomllib reads on its own, giving the file's tables
    data = tomllib.loads(text)
    original = tomllib.loads(path.read_text())
    for table in ("graph", "network", "plant", "dos", "baseline"):
        assert data.get(table) == original.get(table), table
    # written once more, the text is the same (nothing drifts between round trips)
    assert dump_spec_toml(again) == text


def test_defaults_are_left_out_and_given_keys_kept():
    text = dump_spec_toml(load_spec({**SMALL, "simulate": {"seed": 0, "runs": 3}}))
    data = tomllib.loads(text)
    assert data["version"] == 1
    assert "tuning" not in data  # all defaults
    # seed = 0 is the default but was given: kept (it documents the run)
    assert data["simulate"] == {"seed": 0, "runs": 3}
    assert data["design"] == {"k": [0.5]}


@given(st.text(max_size=40))
def test_strings_are_escaped_for_toml(name):
    # control characters, quotes, backslashes, DEL and non-ASCII all come back unchanged
    spec = load_spec({**SMALL, "name": name})
    text = dump_spec_toml(spec)
    assert tomllib.loads(text)["name"] == name
    assert load_spec(text) == spec


@given(st.floats(allow_nan=False, allow_infinity=True, width=64))
def test_floats_round_trip_exactly(x):
    spec = load_spec({**SMALL, "dos": {"model": "none", "p": x, "ps": [x, -x]}})
    data = tomllib.loads(dump_spec_toml(spec))
    assert data["dos"]["p"] == x and math.copysign(1, data["dos"]["p"]) == math.copysign(1, x)
    assert data["dos"]["ps"] == [x, -x]


def test_nan_and_ints_and_bools():
    spec = load_spec({**SMALL, "dos": {"model": "none", "a": float("nan"), "b": 2**40,
                                       "c": True, "d": -3, "e": 2.0}})
    dos = tomllib.loads(dump_spec_toml(spec))["dos"]
    assert math.isnan(dos["a"])
    assert dos["b"] == 2**40 and isinstance(dos["b"], int)
    assert dos["c"] is True
    assert dos["e"] == 2.0 and isinstance(dos["e"], float)  # 2.0 stays a float


def test_nested_tables_keep_their_order():
    # a table followed by plain keys is written inline, so the key order (and the
    # SHA-256, which hashes the JSON) is kept; trailing tables become [plant.x] headers
    plant = {
        "type": "strict-feedback",
        "equations": {"x1": "x2", "x2": "u"},
        "states": ["x1", "x2"],
        "input": "u",
        "parameters": {"p": "1 + i", "weird key": "2"},
    }
    spec = Spec.model_validate({**SMALL, "plant": plant})
    text = dump_spec_toml(spec)
    assert 'equations = {x1 = "x2", x2 = "u"}' in text
    assert "[plant.parameters]" in text and '"weird key" = "2"' in text
    again = load_spec(text)
    assert list(again.plant) == list(plant)
    assert spec_hash(again) == spec_hash(spec)


def test_inline_tables_inside_arrays():
    spec = load_spec({**SMALL, "dos": {"model": "x", "events": [{"at": 1, "len": 2.5}, {}]}})
    assert tomllib.loads(dump_spec_toml(spec))["dos"]["events"] == [{"at": 1, "len": 2.5}, {}]


def test_long_matrices_are_written_one_row_per_line():
    rows = [[float(i + j) / 7 for j in range(6)] for i in range(6)]
    spec = load_spec({**SMALL, "plant": {"type": "linear", "A": rows, "B": [0.0] * 6}})
    text = dump_spec_toml(spec)
    block = text[text.index("A = [") :].split("\n]")[0]
    assert block.count("\n") == 6  # the opening line and 6 rows
    assert load_spec(text).plant["A"] == rows


def test_values_toml_cannot_hold_are_refused_with_the_field():
    spec = Spec.model_validate({**SMALL, "dos": {"model": "x", "f": {1, 2}}})
    with pytest.raises(SpecError, match="cannot be written as TOML") as err:
        dump_spec_toml(spec)
    assert err.value.field == "dos.f"
    with pytest.raises(SpecError, match="expected a Spec"):
        dump_spec_toml({"graph": {}})


def test_numpy_numbers_in_a_dict_are_read_as_python_numbers():
    spec = load_spec({
        "graph": {"edges": np.array([[1, 2], [2, 3]])},
        "network": {"T": np.float64(0.5), "K": np.int64(2)},
        "initial": {"C_h": np.float32(10.0)},
        "design": {"k": np.array([0.5])},
        "dos": {"model": "none", "flag": np.bool_(True)},
    })
    assert spec == load_spec(SMALL | {"dos": {"model": "none", "flag": True}})
    assert type(spec.network.K) is int and type(spec.network.T) is float
    assert spec.dos["flag"] is True
    spec_hash(spec)  # serializable (numpy objects would raise a pydantic error here)


@pytest.mark.parametrize(
    "value, what",
    [
        (np.array([1j, 2]), "complex"),
        (np.array(["a"]), "text"),
        (np.array([[1, 2], [3]], dtype=object), "object"),
        (np.datetime64("2020-01-01"), "datetime"),
    ],
)
def test_numpy_values_that_are_not_real_numbers_are_spec_errors(value, what):
    with pytest.raises(SpecError, match=what) as err:
        load_spec({**SMALL, "design": {"k": value}})
    assert err.value.field == "design.k"


def test_non_finite_gains_are_refused_by_the_schema():
    with pytest.raises(SpecError, match="k must hold finite numbers") as err:
        load_spec({**SMALL, "design": {"k": [float("nan")]}})
    assert err.value.field == "design.k"


def test_ragged_initial_rows_are_spec_errors():
    # found by the junk test: numpy raised a raw ValueError on ragged rows
    for key in ("states", "box"):
        with pytest.raises(SpecError, match="same length") as err:
            load_spec({**SMALL, "initial": {key: [[0.0], [0.0, 1.0]]}})
        assert err.value.field == f"initial.{key}"


def test_plain_data_names_the_path_and_does_not_copy_plain_lists():
    from zihdesign.spec._load import plain_data

    edges = [[i, i + 1] for i in range(1, 1000)]
    out = plain_data({"graph": {"edges": edges}, "k": (np.float32(0.5), 1)}, "")
    assert out["graph"]["edges"] is edges  # walked, not rebuilt (10^6-edge dicts)
    assert out["k"] == [0.5, 1] and type(out["k"][0]) is float
    with pytest.raises(SpecError) as err:
        plain_data({"plant": {"A": [[1.0, 2.0], np.array([1j, 0])]}}, "")
    assert err.value.field == "plant.A[1]"
    deep: list = [1.0]
    for _ in range(100):
        deep = [deep]
    with pytest.raises(SpecError, match="nested deeper"):
        plain_data({"k": deep}, "")


_LEAF = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=False),
    st.text(max_size=8),
)
_VALUE = st.recursive(
    _LEAF,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                 max_size=3),
    max_leaves=12,
)


@given(st.dictionaries(st.text(max_size=6), _VALUE, max_size=5))
def test_any_free_form_table_round_trips_with_its_hash(table):
    # [dos] and [plant] are free-form: nested tables, arrays of tables, odd keys
    spec = load_spec({**SMALL, "dos": {"model": "none", **table}})
    text = dump_spec_toml(spec)
    again = load_spec(text)
    assert again == spec
    assert spec_hash(again) == spec_hash(spec)

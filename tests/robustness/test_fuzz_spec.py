"""Fuzzing specs: generated dicts and TOML text succeed or fail with a typed error.

In-process, ``zihdesign.check`` / ``zihdesign.design`` on a generated spec must return a
design or raise a :class:`zihdesign.errors.ZihError` subclass, never another exception.
A small seeded sample also runs through the CLI, which must exit 0, 2 or 3 with one
line on stderr for an error and no traceback.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import zihdesign as z

ROOT = Path(__file__).resolve().parents[2]
#: Wall-clock cap of one generated case (the brief's 60 s budget, with room).
CASE_CAP = 60.0

_weird_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e-300, 1e300, 0.5, 1.0, 2.0, 1e-17]),
)
_small_pos = st.floats(min_value=1e-3, max_value=10, allow_nan=False)
_number = st.one_of(st.integers(-5, 50), _weird_floats, _small_pos)
_anything = st.one_of(_number, st.text(max_size=5), st.booleans(), st.lists(_number, max_size=3))


@st.composite
def _graph(draw):
    kind = draw(st.sampled_from(["edges", "family", "adjacency", "bad"]))
    if kind == "edges":
        n = draw(st.integers(2, 8))
        pairs = draw(
            st.lists(
                st.tuples(st.integers(0, n + 1), st.integers(0, n + 1)), min_size=1, max_size=12
            )
        )
        edges = [list(p) for p in pairs]
        if draw(st.booleans()):
            edges = [[*e, draw(_number)] for e in edges]
        return {"edges": edges}
    if kind == "family":
        fam = draw(
            st.sampled_from(
                ["ring", "path", "star", "complete", "grid", "petersen", "random-geometric", "zzz"]
            )
        )
        n = draw(
            st.one_of(
                st.integers(-3, 40), st.lists(st.integers(0, 6), max_size=3), st.just(100_000)
            )
        )
        out = {"family": fam, "n": n}
        if fam == "random-geometric":
            out["seed"] = draw(st.integers(-2, 5))
            if draw(st.booleans()):
                out["radius"] = draw(_number)
        return out
    if kind == "adjacency":
        n = draw(st.integers(1, 5))
        return {
            "adjacency": [
                [draw(st.sampled_from([0, 1, 0.5, -1])) for _ in range(n)] for _ in range(n)
            ]
        }
    return {draw(st.text(min_size=1, max_size=4)): draw(_anything)}


@st.composite
def _valid(draw):
    """A spec that is well-formed (certified or not): the base the mutations damage."""
    spec: dict = {
        "graph": draw(
            st.sampled_from(
                [
                    {"edges": [[1, 2], [1, 3], [1, 4], [1, 5]]},
                    {"family": "ring", "n": draw(st.integers(3, 30))},
                    {"family": "complete", "n": draw(st.integers(2, 12))},
                    {"family": "grid", "n": [draw(st.integers(1, 5)), draw(st.integers(2, 5))]},
                    {"family": "petersen"},
                    {"family": "random-geometric", "n": 20, "seed": draw(st.integers(0, 3))},
                ]
            )
        ),
        "network": {"T": draw(st.sampled_from([0.05, 0.1, 1.0])), "K": draw(st.integers(1, 2000))},
        "initial": {"C_h": draw(st.floats(0.1, 200))},
        "design": {"theorem": draw(st.sampled_from(["1", "2"]))},
    }
    d = spec["design"]
    if draw(st.booleans()):  # fixed parameters (certify needs them all)
        d["c"] = draw(st.floats(1e-4, 0.5))
        d["gamma1"] = draw(st.floats(0.5, 0.99999))
        d["beta0"] = draw(st.floats(1.0, 5000.0))
        if d["theorem"] == "2":
            d["eps0"] = draw(st.floats(0.05, 0.95))
    return spec


#: Where a mutation may hit, and what it may put there.
_TARGETS = [
    ("graph", "edges"),
    ("graph", "n"),
    ("graph", "family"),
    ("graph", "seed"),
    ("graph", "radius"),
    ("graph", "adjacency"),
    ("network", "T"),
    ("network", "K"),
    ("network", "bits"),
    ("network", "levels"),
    ("design", "c"),
    ("design", "gamma1"),
    ("design", "beta0"),
    ("design", "eps0"),
    ("design", "theorem"),
    ("design", "rtol"),
    ("design", "K_max"),
    ("design", "k"),
    ("design", "beta0_margin"),
    ("initial", "C_h"),
    ("initial", "states"),
    ("tuning", "horizon"),
    ("tuning", "runs"),
    ("tuning", "eps_grid"),
    ("simulate", "steps"),
    ("dos", "model"),
    ("plant", "type"),
    ("version", None),
]


@st.composite
def spec_dicts(draw):
    spec = draw(_valid())
    for _ in range(draw(st.integers(0, 3))):
        table, key = draw(st.sampled_from(_TARGETS))
        value = draw(st.one_of(_anything, _graph(), st.integers(-10, 10**13)))
        if key is None:
            spec[table] = value
            continue
        if not isinstance(spec.get(table), dict):
            spec[table] = {}
        spec[table][key] = value
    if draw(st.integers(0, 9)) == 0:
        spec[draw(st.text(min_size=1, max_size=5))] = draw(_anything)
    return spec


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_value(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)  # pragma: no cover


def to_toml(spec: dict) -> str:
    """A tiny TOML writer for the generated dicts (tables one level deep)."""
    top = [
        f"{_toml_value(k)} = {_toml_value(v)}" for k, v in spec.items() if not isinstance(v, dict)
    ]
    tables = []
    for k, v in spec.items():
        if isinstance(v, dict):
            tables.append(f"[{_toml_value(k)}]")
            tables += [f"{_toml_value(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(top + tables) + "\n"


def _run(fn, spec):
    t0 = time.perf_counter()
    try:
        fn(spec)
    except z.ZihError:
        pass
    # anything else propagates and fails the test with its traceback
    assert time.perf_counter() - t0 < CASE_CAP


@settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(spec_dicts())
def test_check_dicts_typed_errors_only(spec):
    _run(z.check, spec)


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(spec_dicts())
def test_design_dicts_typed_errors_only(spec):
    _run(z.design, spec)


@settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(spec_dicts(), st.data())
def test_toml_text_typed_errors_only(spec, data):
    text = to_toml(spec)
    # damage the text: cut it, or splice random characters in
    how = data.draw(st.sampled_from(["keep", "cut", "splice"]))
    if how == "cut":
        text = text[: data.draw(st.integers(0, len(text)))]
    elif how == "splice":
        at = data.draw(st.integers(0, len(text)))
        text = text[:at] + data.draw(st.text(max_size=6)) + text[at:]
    _run(z.check, text)


def _cli(path: Path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "zihdesign", "certify", str(path)],
        capture_output=True,
        text=True,
        timeout=CASE_CAP,
        env=env,
    )


@pytest.mark.slow
@settings(
    max_examples=20,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.function_scoped_fixture,
    ],
)
@given(spec_dicts())
def test_cli_exit_codes_and_one_line(tmp_path, spec):
    p = tmp_path / "spec.toml"
    p.write_text(to_toml(spec), encoding="utf-8")
    r = _cli(p)
    assert r.returncode in (0, 2, 3), r.stderr[-2000:]
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    if r.returncode == 2:
        assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert all(ln.startswith(("error: ", "warning: ")) for ln in lines), r.stderr

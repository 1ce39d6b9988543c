"""One home each: the initial-state draw, the spec -> DoS model, the ESO settings (issue 10)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import tomllib

import zihdesign as z
import zihdesign.workflow._problem as problem_module
import zihdesign.workflow._tuning as tuning_module
from zihdesign.dos import NoDos
from zihdesign.eso import EsoSettings
from zihdesign.plant import InitialSet
from zihdesign.workflow._nonlinear import eso_settings
from zihdesign.workflow._problem import dos_model

DATA = Path(__file__).with_name("data")
SMALL_SF = DATA / "small_strict_feedback.toml"
ROOT = Path(__file__).resolve().parents[3]


def _small_sf(**design) -> dict:
    spec = tomllib.loads(SMALL_SF.read_text())
    spec["design"].update(design)
    return {**spec, "design": {k: v for k, v in spec["design"].items() if v is not None}}


# ---------------------------------------------------------------- the initial-state draw
def test_draw_uses_the_box_for_several_runs_and_the_states_for_one():
    states = np.array([[0.0, 1.0], [2.0, 3.0]])
    box = np.array([[-1.0, 1.0], [5.0, 6.0]])
    both = InitialSet(states, box)
    one = both.draw(2, 1, np.random.default_rng(0))
    np.testing.assert_array_equal(one, states[None])
    many = both.draw(2, 50, np.random.default_rng(0))
    assert many.shape == (50, 2, 2)
    assert np.all(many >= box[:, 0]) and np.all(many <= box[:, 1])
    assert np.unique(many[:, 0, 0]).size == 50  # drawn, not repeated
    only_states = InitialSet(states).draw(2, 3, np.random.default_rng(0))
    np.testing.assert_array_equal(only_states, np.broadcast_to(states, (3, 2, 2)))
    only_box = InitialSet(None, box).draw(4, 1, np.random.default_rng(1))
    assert only_box.shape == (1, 4, 2)
    with pytest.raises(z.SpecError, match="states or box"):
        InitialSet().draw(2, 1, np.random.default_rng(0))


def test_linear_and_nonlinear_simulations_draw_through_initial_set(monkeypatch):
    calls = []
    draw = InitialSet.draw

    def spy(self, n_agents, runs, rng):
        calls.append((n_agents, runs))
        return draw(self, n_agents, runs, rng)

    monkeypatch.setattr(InitialSet, "draw", spy)
    z.simulate(ROOT / "examples" / "paper_vb_k1600.toml", runs=3)
    assert calls == [(5, 3)]
    calls.clear()
    z.simulate(_small_sf(), runs=2, steps=20)
    assert calls == [(3, 2)]


# ---------------------------------------------------------------- spec -> DoS model
def test_the_problem_builds_its_attack_once(monkeypatch):
    problem = z.build_problem(ROOT / "examples" / "paper_vb_k1600.toml")
    assert problem.dos_table["model"] == "instants"
    made = []
    monkeypatch.setattr(problem_module, "make_dos_model", lambda *a, **k: made.append(a))
    v = z.simulate(problem)
    assert made == []  # simulate samples the problem's model
    expected = problem.dos.sample_batch(1, 201, T=1.0, rng=np.random.default_rng([0, 0]))
    np.testing.assert_array_equal(v.result.success, expected)
    assert v.dos["model"] == "instants" and v.dos["steps"] == 200


def test_no_dos_table_is_no_attack():
    model, table = dos_model(None)
    assert isinstance(model, NoDos) and table == {"model": "none"}
    with pytest.raises(z.ZihError, match="unknown DoS model") as info:
        dos_model({"model": "nonsense"})
    assert info.value.field == "dos.model"


# ---------------------------------------------------------------- ESO settings
def test_a_simulation_never_tunes_eps(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("a simulation started an eps tuning run")

    monkeypatch.setattr(tuning_module, "tune_eps", refuse)
    with_eps = z.design(_small_sf())  # eps given: nothing tuned
    problem = z.build_problem(_small_sf(eps=None))
    # the design's frozen settings are used even though the spec has no eps
    s = eso_settings(problem, with_eps)
    assert s == with_eps.eso.settings and s.source == "design.extras.eso"
    v = z.simulate(problem, design=with_eps, steps=20)
    assert v.summary()["eso"]["eps"] == with_eps.eso.eps
    # a design without ESO settings and a spec without eps: a clear error, no tuning
    bare = dataclasses.replace(with_eps, eso=None)
    with pytest.raises(z.SpecError, match="eps") as info:
        z.simulate(problem, design=bare, steps=20)
    assert info.value.field == "design.eps"


def test_simulate_eps_overrides_and_spec_settings_are_frozen():
    problem = z.build_problem(_small_sf())
    s = eso_settings(problem)
    assert isinstance(s, EsoSettings) and s.source == "spec" and s.eps == 0.01
    assert s.l == (3.0, 3.0, 1.0)  # (s + 1)^3, the default bandwidth
    spec = _small_sf()
    spec["simulate"] = {**spec["simulate"], "eps": 0.005}
    s2 = eso_settings(z.build_problem(spec))
    assert s2.eps == 0.005 and "[simulate] eps" in s2.source and s2.M == s.M
    with pytest.raises(z.SpecError) as info:
        s.check(3)
    assert info.value.field == "design.l"
    with pytest.raises(z.SpecError):
        EsoSettings(0.0, (3.0, 3.0, 1.0), (1.0, 1.0, 1.0))

"""``[dos] per_link`` and ``[graph] switching`` in zihdesign.simulate, campaigns and the CLI
(docs/beyond.md): the 'not covered by Theorems 1-3' flag in every output, seeded streams,
typed errors naming the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tomllib
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.cli import app
from zihdesign.errors import SimulationError, SpecError
from zihdesign.spec import dump_spec_toml, load_spec, spec_hash
from zihdesign.workflow._campaign import simulate_runs
from zihdesign.workflow._problem import as_problem

runner = CliRunner()

BASE = """
name = "AUV beyond"
[graph]
edges = [[1, 2], [1, 3], [1, 4], [1, 5]]
{switching}
[network]
T = 1.0
K = 1
[plant]
type = "linear"
A = [[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]]
B = [0, 0, 1]
[initial]
box = [[0, 200], [0, 200], [0, 200]]
[design]
theorem = "3"
k = [-0.25, 0.0]
[dos]
model = "bernoulli"
p = 0.3
{per_link}
[simulate]
steps = 60
seed = 4
"""
SWITCH = ('switching = {graphs = [[[1, 2], [1, 3], [1, 4], [1, 5]], '
          '[[1, 2], [2, 3], [3, 4], [4, 5]]], mode = "random", seed = 3}')


def _spec(per_link=True, switching=""):
    return BASE.format(per_link="per_link = true" if per_link else "", switching=switching)


def test_simulate_per_link_shows_the_flag_in_summary_and_files(tmp_path):
    v = z.simulate(_spec(), runs=3)
    s = v.summary()
    assert s["covered_by_theorems"] is False and s["variant"] == "per-link"
    assert s["dos"]["per_link"] is True and s["dos"]["beyond"]["links"] == 4
    assert str(s).splitlines()[1].startswith("NOT covered by Theorems 1-3 (per-link)")
    assert len(s["link_success_fraction"]) == 3
    paths = v.save(tmp_path / "out")
    doc = json.loads(paths["json"].read_text())
    assert doc["covered_by_theorems"] is False
    assert "one network-wide set" in doc["not_covered_reason"]
    saved = z.Verification.load(tmp_path / "out")
    assert saved.summary["covered_by_theorems"] is False


def test_simulate_is_seeded_and_links_have_their_own_streams():
    a = z.simulate(_spec(), runs=2)
    b = z.simulate(_spec(), runs=2)
    assert np.array_equal(a.result.final_state, b.result.final_state)
    c = z.simulate(_spec(), runs=2, seed=99)
    assert not np.array_equal(a.result.final_state, c.result.final_state)
    # four links, four different patterns from one model: not one shared pattern
    frac = a.result.link_success_fraction
    assert 0.5 < frac.mean() < 0.9
    assert a.result.success[:, 1:].mean() > frac.mean()  # "some link delivered" is likelier


def test_switching_simulate_and_the_same_network_pattern():
    v = z.simulate(_spec(per_link=False, switching=SWITCH), runs=2)
    assert v.summary()["variant"] == "switching"
    plain = z.simulate(_spec(per_link=False), runs=2)
    # the network-wide pattern comes from the same stream with or without switching
    assert np.array_equal(v.result.success, plain.result.success)
    assert not np.array_equal(v.result.final_state, plain.result.final_state)


def test_campaign_rows_points_json_and_summary_carry_the_flag(tmp_path):
    c = z.campaign(_spec(switching=SWITCH), out=tmp_path / "c", runs=4, workers=1)
    rows = c.runs_table()
    assert (~rows["covered_by_theorems"]).all()
    assert set(rows["variant"]) == {"per-link+switching"}
    assert "link_success_fraction" in rows
    doc = json.loads((tmp_path / "c" / "campaign.json").read_text())
    assert doc["points"][0]["covered_by_theorems"] is False
    assert "fixed graph" in doc["points"][0]["not_covered_reason"]
    assert str(c.summary()).splitlines()[1].startswith("NOT covered by Theorems 1-3")


def test_campaign_rows_do_not_depend_on_the_batch():
    problem = as_problem(_spec(switching=SWITCH))
    d = z.design(problem)
    all3 = simulate_runs(problem, d.parameters, seed=5, runs=[0, 1, 2], steps=40)
    one = simulate_runs(problem, d.parameters, seed=5, runs=[1], steps=40)
    keep = [k for k in one[0] if k != "wall_time"]
    assert {k: all3[1][k] for k in keep} == {k: one[0][k] for k in keep}


def test_the_spec_round_trips_with_switching():
    spec = load_spec(tomllib.loads(_spec(switching=SWITCH)))
    back = load_spec(tomllib.loads(dump_spec_toml(spec)))
    assert back == spec and spec_hash(back) == spec_hash(spec)


def test_certificate_is_the_given_graphs():
    # the extension does not change what is certified: the design of [graph] alone
    with_ext = z.design(_spec(switching=SWITCH)).parameters
    without = z.design(_spec(per_link=False)).parameters
    assert with_ext == without
    text = str(z.design(_spec(switching=SWITCH)).summary())
    assert "per-link DoS and switching topology is not covered by Theorems 1-3" in text
    assert "NOT covered" not in str(z.design(_spec(per_link=False)).summary())


@pytest.mark.parametrize(("switching", "per_link", "field"), [
    ('switching = {graphs = [[[1, 2], [3, 4]]]}', "", "graph.switching.graphs[0]"),
    ('switching = {graphs = [[[1, 2], [1, 3], [1, 4], [1, 5]]], mode = "often"}', "",
     "graph.switching.mode"),
    ('switching = {graphs = [[[1, 2], [1, 3], [1, 4], [1, 5]]], every = 2}', "",
     "graph.switching.every"),
    ('switching = {graphs = []}', "", "graph.switching.graphs"),
    ('switching = {graphs = [[[1, 2], [1, 3], [1, 4], [1, 5]]], seed = -1}', "",
     "graph.switching.seed"),
    ("", 'per_link = "yes"', "dos.per_link"),
])
def test_bad_extension_keys_are_spec_errors_naming_the_field(switching, per_link, field,
                                                             tmp_path):
    text = BASE.format(per_link=per_link, switching=switching)
    with pytest.raises(SpecError) as e:
        z.simulate(text)
    assert e.value.field == field
    p = tmp_path / "bad.toml"
    p.write_text(text)
    res = runner.invoke(app, ["simulate", str(p), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and field in lines[0]


def test_per_link_patterns_over_the_budget_are_refused_before_drawing():
    # 4 links x 3 bytes + 8 per run and attempt: 20 x 1,000,001 x 1000 runs = 20 GB
    with pytest.raises(SimulationError, match="per-link patterns of 4 links") as e:
        z.simulate(_spec(), runs=1000, steps=1_000_000, record="final", max_memory="8GiB")
    assert e.value.field == "simulate.steps"


def test_baseline_is_refused_beside_an_extension():
    with pytest.raises(SpecError) as e:
        z.simulate(_spec() + BASELINE, baseline="feng-ishii")
    assert e.value.field == "baseline"


BASELINE = """
[baseline]
scheme = "feng-ishii"
Kc = [0.0720, -0.4426, 0.4029]
gamma1 = 0.9
gamma2 = 4.8
beta0 = 100.0
K = 1600
"""


def test_cli_simulate_and_campaign_print_the_flag(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(_spec())
    res = runner.invoke(app, ["simulate", str(p), "-o", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    assert "NOT covered by Theorems 1-3 (per-link)" in res.output
    res = runner.invoke(app, ["simulate", str(p), "-o", str(tmp_path / "o"), "--json"])
    assert json.loads(res.output)["simulation"]["covered_by_theorems"] is False
    res = runner.invoke(app, ["campaign", str(p), "-o", str(tmp_path / "c"), "--runs", "2",
                              "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "NOT covered by Theorems 1-3 (per-link)" in res.output
    res = runner.invoke(app, ["campaign", str(p), "-o", str(tmp_path / "c2"), "--runs", "2",
                              "--workers", "1", "--json"])
    doc = json.loads(res.output)
    assert doc["campaign"]["points"][0]["covered_by_theorems"] is False


def test_a_dos_level_sweep_of_a_per_link_spec_stays_per_link(tmp_path):
    c = z.campaign(_spec(), out=tmp_path / "c", runs=3, workers=1, steps=400,
                   sweep={"dos_level": [0.0, 0.6]})
    rows = c.runs_table()
    assert set(rows["variant"]) == {"per-link"}
    frac = rows.groupby("point_id")["link_success_fraction"].mean()
    assert frac[0] == 1.0 and 0.3 < frac[1] < 0.5  # each link loses 60 % of its attempts
    assert all(p["covered_by_theorems"] is False for p in c.points)

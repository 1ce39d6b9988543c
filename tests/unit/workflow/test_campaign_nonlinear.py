"""Campaigns of strict-feedback agents: an eps sweep, each row a literal run from its own
streams, and the time to consensus read from the run's outputs at every attempt."""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomllib

import zihdesign as z
from zihdesign.errors import SpecError
from zihdesign.workflow._nonlinear import initial_states, nonlinear_model
from zihdesign.workflow._problem import as_problem

SPEC = "examples/design_va_nonlinear_k1.toml"
STEPS = 120
#: loose enough that runs of 6 s reach it: both branches of the time to consensus occur
SIGMA = 3.0


def spec_dict() -> dict:
    with open(SPEC, "rb") as f:
        d = tomllib.load(f)
    d["dos"] = {"model": "bernoulli", "p": 0.3}
    return d


@pytest.fixture(scope="module")
def camp(tmp_path_factory):
    out = tmp_path_factory.mktemp("nl") / "out"
    # eps given per point: no line search; 0.0003 is the example's tuned value
    return z.campaign(spec_dict(), out=out, runs=3, steps=STEPS, chunk=2, workers=1, seed=4,
                      sweep={"eps": [0.0003, 0.01]}, tolerance=SIGMA)


def test_every_row_is_a_literal_run_with_its_own_streams(camp):
    from zihdesign.sim._nonlinear import simulate_zih_nonlinear

    rows = camp.runs_table().set_index("run")
    assert sorted(rows.index) == list(range(6)) and len(camp.files()) == 4
    problem = as_problem(spec_dict())
    for pt in camp.points:
        p = pt["parameters"]
        eso = pt["eso"]
        assert eso["eps"] == pt["values"]["eps"]
        for i in (0, 2):
            run_id = pt["point_id"] * 3 + i
            dos_rng = np.random.default_rng(np.random.SeedSequence(4, spawn_key=(i, 0)))
            x_rng = np.random.default_rng(np.random.SeedSequence(4, spawn_key=(i, 1)))
            success = dos_rng.random(STEPS + 1) >= 0.3  # Bernoulli(p): failure iff u < p
            success[0] = True
            x0, z0 = initial_states(problem, 1, x_rng)
            res = simulate_zih_nonlinear(
                nonlinear_model(problem.plant), problem.graph.laplacian, x0=x0[0], z0=z0[0],
                success=success, T=p["T"], c=p["c"], gamma1=p["gamma1"], beta0=p["beta0"],
                K=p["K"], eps=eso["eps"], k=p["k"], l=eso["l"], M=eso["M"], sigma=SIGMA,
                tau0=2.0, decimate=1)
            row = rows.loc[run_id]
            assert row["success_fraction"] == pytest.approx(np.mean(success[1:]), rel=1e-14)
            y = np.asarray(res.y)
            # exactly: one compiled call per run, whatever the chunk (2 runs here)
            assert row["final_consensus_error"] == float(y[-1].max() - y[-1].min())
            # time to consensus: the last attempt with max |y_i - y_j| > sigma, plus one
            spread = y.max(axis=1) - y.min(axis=1)
            if row["consensus_reached"]:
                above = [k for k in range(len(spread)) if spread[k] > SIGMA]
                want = (above[-1] + 1) if above else 0
                assert row["attempts_to_consensus"] == want
                assert row["time_to_consensus"] == pytest.approx(want * p["T"])
            else:
                assert row["attempts_to_consensus"] == -1
                assert math.isnan(row["time_to_consensus"])


def test_both_outcomes_occur(camp):
    rows = camp.runs_table()
    assert rows["consensus_reached"].any() and not rows["consensus_reached"].all()
    assert (rows.loc[rows["consensus_reached"], "attempts_to_consensus"] > 0).any()


def test_summary_and_json(camp):
    doc = camp.summary_dict()
    assert [e["values"] for e in doc["points"]] == [{"eps": 0.0003}, {"eps": 0.01}]
    for e in doc["points"]:
        assert e["runs"] == 3 and e["baseline"] is None
    assert "eps = 0.0003" in str(camp.summary())


def test_the_baseline_is_refused_for_strict_feedback_agents(tmp_path):
    with pytest.raises(SpecError, match="linear agents") as err:
        z.campaign(SPEC, out=tmp_path / "o", runs=1, steps=10, workers=1,
                   baseline="feng-ishii", sweep={"eps": [0.001]})
    assert err.value.field == "baseline"
    assert not (tmp_path / "o").exists()

"""The simulation set on disk: trajectories.npz holds every recorded run (time last),
simulation.json has one shape whatever the number of runs, sets written before format 2
still load, and ``record`` bounds the memory before anything is simulated."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
import zihdesign.workflow._simulate as simulate_module
from zihdesign.errors import SimulationError
from zihdesign.sim._interface import summary_lines, upgrade_summary

DATA = Path(__file__).parent / "data"
AUV = EXAMPLES / "auv_k1.toml"
VB = EXAMPLES / "paper_vb_k1600.toml"
SMALL_SF = DATA / "small_strict_feedback.toml"
OLD_LINEAR = DATA / "simulation-format1-linear-one-run"  # 0.1.0, --baseline, --record 20
OLD_SF = DATA / "simulation-format1-strict-feedback-one-run"  # 0.1.0, small_strict_feedback


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    v = z.simulate(VB, runs=3, seed=5, baseline="feng-ishii", record=4)
    out = tmp_path_factory.mktemp("three")
    v.save(out)
    return v, out


def _shape(s: dict) -> dict:
    """Each key's kind: a per-run list, a block, or a run-independent value."""
    return {k: ("list" if isinstance(v, list) else "block" if isinstance(v, dict) else "value")
            for k, v in s.items()}


def test_trajectories_hold_every_run_as_in_memory(three):
    v, out = three
    with np.load(out / "trajectories.npz", allow_pickle=False) as f:
        a = {k: f[k] for k in f.files}
    assert int(a["format_version"]) == 2 and float(a["T"]) == v.dt
    assert a["states"].shape == (3, 5, 3, v.time.size)
    np.testing.assert_array_equal(a["states"], v.result.states)
    np.testing.assert_array_equal(a["outputs"], v.result.outputs)
    np.testing.assert_array_equal(a["beta"], v.result.beta)
    np.testing.assert_array_equal(a["success"], v.result.success)
    np.testing.assert_array_equal(a["time"], v.time)
    np.testing.assert_array_equal(a["attempt"], v.recorded_attempts)
    for i in range(3):  # against the engine's own time-first fields, run by run
        np.testing.assert_array_equal(a["states"][i], np.moveaxis(v.result.x[:, i], 0, -1))
        np.testing.assert_array_equal(a["baseline_states"][i],
                                      np.moveaxis(v.baseline.x[:, i], 0, -1))
    meta = json.loads(str(a["meta"]))
    assert meta["summary"]["runs"] == 3 and meta["attrs"]["K"] == v.design.parameters.K
    saved = z.Verification.load(out)
    np.testing.assert_array_equal(saved.states, v.states)
    np.testing.assert_array_equal(saved.signal("beta", 2), v.signal("beta", 2))
    assert saved.runs == 3 and saved.dt == v.dt
    np.testing.assert_array_equal(saved.to_xarray()["states"].values, v.to_xarray()["states"].values)
    one = saved.run(2)
    assert one.runs == 1 and one.summary["runs"] == 1
    np.testing.assert_array_equal(one.states[0], v.states[2])
    np.testing.assert_array_equal(one.arrays["baseline_states"][0], v.baseline.states[2])
    assert one.summary["final_consensus_error"] == [s3 := float(v.final_consensus_error[2])]
    assert one.summary["aggregate"]["worst_final_consensus_error"] == s3
    assert one.summary["baseline"]["final_consensus_error"] == [
        float(v.baseline.final_consensus_error[2])]
    assert one.summary["dos"] == saved.summary["dos"]


def test_writing_r_runs_never_builds_the_whole_batch_disagreement_per_run(tmp_path,
                                                                         monkeypatch):
    # delta() of the whole batch once per run made `simulate --runs 200` take 2 min and
    # 19 GB (O(R^2)); each run's disagreement is its own x minus its own agent mean
    from zihdesign.sim import LinearSimulation

    v = z.simulate(AUV, runs=4, seed=3, steps=300)
    expected = [v.result.x[:, i] - v.result.x[:, i].mean(axis=1, keepdims=True)
                for i in range(4)]

    def whole_batch(self):  # pragma: no cover - the test fails if it is called
        raise AssertionError("the whole batch's disagreement was built")

    monkeypatch.setattr(LinearSimulation, "delta", whole_batch)
    v.save(tmp_path)
    with np.load(tmp_path / "trajectories.npz", allow_pickle=False) as f:
        got = f["disagreement"]
    for i in range(4):
        np.testing.assert_array_equal(got[i], np.moveaxis(expected[i], 0, -1))


def test_nonlinear_trajectories_hold_every_run(tmp_path):
    v = z.simulate(SMALL_SF, runs=3, seed=2)
    v.save(tmp_path)
    with np.load(tmp_path / "trajectories.npz", allow_pickle=False) as f:
        states, eso = f["states"], f["eso_error"]
    assert states.shape[0] == 3
    for i, one in enumerate(v.result.results):
        np.testing.assert_array_equal(states[i], np.moveaxis(one.x, 0, -1))
        np.testing.assert_array_equal(eso[i], np.moveaxis(one.eso_error, 0, -1))


def test_simulation_json_has_one_shape_for_one_and_three_runs(tmp_path, three):
    v3, out3 = three
    v1 = z.simulate(VB, runs=1, seed=5, baseline="feng-ishii", record=4)
    v1.save(tmp_path)
    s1 = json.loads((tmp_path / "simulation.json").read_text())
    s3 = json.loads((out3 / "simulation.json").read_text())
    assert _shape(s1) == _shape(s3)
    assert _shape(s1["baseline"]) == _shape(s3["baseline"])
    assert set(s1["aggregate"]) == set(s3["aggregate"])
    assert s1["runs"] == 1 and s3["runs"] == 3 and s1["format_version"] == 2
    for key, kind in _shape(s3).items():
        if kind == "list" and key != "predicted_consensus_state":
            assert len(s3[key]) == 3 and len(s1[key]) == 1, key
    np.testing.assert_allclose(s3["final_consensus_error"], v3.final_consensus_error)
    assert s3["aggregate"]["consensus_rate"] == pytest.approx(np.mean(v3.consensus_reached))
    assert s3["aggregate"]["worst_final_consensus_error"] == max(s3["final_consensus_error"])
    # a one-run set prints its own figures, a batch the aggregate line
    assert str(v1.summary()).splitlines()[1].startswith("attempts 200, successful ")
    assert str(v3.summary()).splitlines()[1].startswith("runs: 3, consensus rate ")


def test_nonlinear_simulation_json_has_one_shape():
    s1 = z.simulate(SMALL_SF, runs=1).to_dict()
    s2 = z.simulate(SMALL_SF, runs=2).to_dict()
    assert _shape(s1) == _shape(s2)
    assert s1["runs"] == 1 and len(s1["final_consensus_error"]) == 1
    assert isinstance(s1["horizon"], float) and isinstance(s1["attempts"], list)


@pytest.mark.parametrize("folder", [OLD_LINEAR, OLD_SF], ids=["linear", "strict-feedback"])
def test_a_format_1_set_still_loads(folder):
    raw = json.loads((folder / "simulation.json").read_text())
    assert "runs" not in raw and not isinstance(raw["final_consensus_error"], list)
    saved = z.Verification.load(folder)
    s = saved.summary
    assert s["runs"] == 1 and s["format_version"] == 1
    assert s["final_consensus_error"] == [raw["final_consensus_error"]]
    assert s["consensus_reached"] == [raw["consensus_reached"]]
    assert s["consensus_tolerance"] == raw["consensus_tolerance"]  # run-independent
    assert s["aggregate"]["consensus_rate"] == float(raw["consensus_reached"])
    assert s["aggregate"]["worst_final_consensus_error"] == raw["final_consensus_error"]
    with np.load(folder / "trajectories.npz", allow_pickle=False) as f:
        old = {k: f[k] for k in f.files}
    if "record_steps" in old:  # linear: (n_rec, runs, N, r), run 0 only
        T = json.loads(str(old["meta"]))["params"]["T"]
        np.testing.assert_array_equal(saved.recorded_attempts, old["record_steps"])
        np.testing.assert_allclose(saved.time, old["record_steps"] * T)
        assert saved.states.shape == (1, 5, 3, old["record_steps"].size)
        for j in range(old["record_steps"].size):
            np.testing.assert_array_equal(saved.states[0, ..., j], old["x"][j, 0])
            assert saved.beta[0, j] == old["beta"][j, 0]
        b = s["baseline"]
        assert b["runs"] == 1 and b["scheme"] == "feng-ishii"
        assert b["final_consensus_error"] == [raw["baseline"]["final_consensus_error"]]
        assert saved.arrays["baseline_states"].shape == saved.states.shape
    else:  # nonlinear: (n, N, r), no run axis
        np.testing.assert_array_equal(saved.time, old["t"])
        for j in range(old["k"].size):
            np.testing.assert_array_equal(saved.states[0, ..., j], old["x"][j])
            np.testing.assert_array_equal(saved.outputs[0, :, j], old["y"][j])
        assert s["eso"] == raw["eso"] and s["horizon"] == raw["horizon"]
    np.testing.assert_array_equal(saved.success[0], np.atleast_2d(old["success"])[0])
    ds = saved.to_xarray()
    assert ds["states"].dims == ("run", "agent", "state", "time") and ds.sizes["run"] == 1
    # what `zihdesign simulate` printed for the old set is printed for the upgraded one
    T = float(saved.dt)
    assert summary_lines(s, T=T, steps=None) == summary_lines(raw, T=T, steps=None)


def test_upgrade_leaves_a_current_summary_alone(three):
    v, _ = three
    s = v.summary().to_dict()
    assert upgrade_summary(s) == s


def test_record_full_over_budget_is_refused_before_work():
    with pytest.raises(SimulationError, match=r"needs ~.* > budget 1 MiB") as info:
        z.simulate(AUV, steps=20_000, runs=4, record="full", max_memory="1MiB")
    assert info.value.field == "simulate.steps"
    # the same request decimated fits
    v = z.simulate(AUV, steps=2_000, runs=4, record="final", max_memory="1MiB")
    assert v.recorded_attempts.tolist() == [0, 2000] and v.states.shape == (4, 5, 3, 2)
    with pytest.raises(SimulationError, match="must be a positive integer N"):
        z.simulate(AUV, steps=20, record="half")


def test_auto_record_decimates_to_fit(monkeypatch):
    full = z.simulate(AUV, steps=300, runs=2, seed=1)
    assert full.recorded_attempts.tolist() == list(range(301))  # fits: every attempt
    limit = 2 * 5 * (8 * 3 + 28) * 40  # room for 40 instants of 2 runs x 5 agents
    monkeypatch.setattr(simulate_module, "AUTO_RECORD_BYTES", limit)
    dec = z.simulate(AUV, steps=300, runs=2, seed=1)
    n = dec.time.size
    assert 2 < n <= 40 and dec.recorded_attempts[-1] == 300
    assert 2 * 5 * (8 * 3 + 28) * n <= limit
    assert dec.states.nbytes == 2 * 5 * 3 * 8 * n
    np.testing.assert_array_equal(dec.states, full.states[..., dec.recorded_attempts])
    # decimating what is kept does not change what is simulated
    assert dec.to_dict()["final_consensus_error"] == full.to_dict()["final_consensus_error"]


def test_cli_record_option_and_every_run_on_disk(tmp_path):
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "zihdesign", "simulate", str(AUV), "--steps", "60",
           "--runs", "3", "--record", "full", "-o", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "runs: 3, consensus rate" in r.stdout
    with np.load(out / "trajectories.npz", allow_pickle=False) as f:
        assert f["states"].shape == (3, 5, 3, 61) and f["success"].shape == (3, 61)
    r = subprocess.run([*cmd[:-4], "--record", "0", "-o", str(out)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 2 and "must be a positive integer N" in r.stderr


def _run(k, N=2, r=2, steps=10, seed=0):
    """A synthetic one-run nonlinear result recorded at the attempts ``k``."""
    from zihdesign.sim import NonlinearSimulationResult

    rng = np.random.default_rng(seed)
    k = np.asarray(k)
    x = rng.normal(size=(k.size, N, r))
    arrays = {"t": 0.5 * k, "k": k, "y": x[..., 0], "beta": np.exp(-0.1 * k),
              "dos": np.zeros(k.size, bool), "x": x}
    return NonlinearSimulationResult.from_arrays(
        arrays=arrays, success=np.ones(steps + 1, bool), stats={}, params={"T": 0.5},
        status="ok", diverged_at=None, metadata={})


def test_nonlinear_runs_on_different_instants_are_nan_where_not_recorded():
    from zihdesign.workflow._results import NonlinearRuns

    ok, stopped = _run([0, 2, 4, 6, 8, 10]), _run([0, 2, 4, 5], seed=1)  # diverged after 5
    runs = NonlinearRuns((ok, stopped), True)
    assert runs.recorded_attempts.tolist() == [0, 2, 4, 5, 6, 8, 10]
    np.testing.assert_allclose(runs.time, 0.5 * runs.recorded_attempts)
    st = runs.states
    assert st.shape == (2, 2, 2, 7)
    grid = runs.recorded_attempts.tolist()
    for j, k in enumerate(grid):  # literal loop: each run's value where it recorded k
        for i, res in enumerate((ok, stopped)):
            ks = res.k.tolist()
            if k in ks:
                np.testing.assert_array_equal(st[i, ..., j], res.x[ks.index(k)])
            else:
                assert np.all(np.isnan(st[i, ..., j]))
    assert np.isnan(runs.beta[0, grid.index(5)]) and runs.beta[1, grid.index(5)] == np.exp(-0.5)


def test_a_foreign_simulation_json_is_a_typed_error(tmp_path):
    import shutil

    from zihdesign._core.io import file_digest
    from zihdesign.errors import OutputError

    folder = tmp_path / "set"
    shutil.copytree(OLD_LINEAR, folder)
    raw = json.loads((folder / "simulation.json").read_text())
    del raw["final_consensus_error"]  # an old one-run file missing a figure
    raw["outputs"] = {n: file_digest(folder / n) for n in ("trajectories.npz", "consensus.png")}
    (folder / "simulation.json").write_text(json.dumps(raw))
    with pytest.raises(OutputError, match="not a simulation set zihdesign can read"):
        z.Verification.load(folder)

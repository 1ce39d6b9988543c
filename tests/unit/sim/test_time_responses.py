"""Time responses of every simulation result: ``.time``, ``.states`` / ``.outputs`` /
``.beta`` with time last, ``.success``, ``run(i)`` and the xarray, pandas and MATLAB
exports, checked against the time-first arrays the engines fill and against runs
simulated on their own."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.io
from paper_data import A_AUV_COEF as A_COEF
from paper_data import EXAMPLES, X0_AUV, ZIH_AUV
from paper_data import K_AUV_GAINS as K_AUV

import zihdesign as z
from zihdesign.errors import SimulationError
from zihdesign.sim import LinearSimulation, NonlinearSimulationResult, simulate_zih_canonical
from zihdesign.sim._interface import netcdf_attrs
from zihdesign.workflow._simulate import recorded_instants

SMALL_SF = EXAMPLES.parent / "tests" / "unit" / "workflow" / "data" / "small_strict_feedback.toml"


def _star(n: int = 5) -> np.ndarray:
    lap = np.zeros((n, n))
    lap[0, 1:] = lap[1:, 0] = -1.0
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return lap


@pytest.fixture(scope="module")
def batch():
    """Three AUV runs on different attacks and initial states, every 3rd attempt."""
    rng = np.random.default_rng(7)
    succ = rng.random((3, 91)) > 0.3
    succ[:, 0] = True
    x0 = X0_AUV[None] + rng.normal(0.0, 10.0, size=(3, 5, 3))
    res = simulate_zih_canonical(A_COEF, K_AUV, _star(), success=succ, x0=x0, record=3,
                                 **ZIH_AUV)
    return res, succ, x0


@pytest.fixture(scope="module")
def verification():
    return z.simulate(EXAMPLES / "auv_k1.toml", steps=120, runs=3, seed=4, record=5)


@pytest.fixture(scope="module")
def nonlinear():
    return z.simulate(SMALL_SF, runs=2, seed=3)


def test_linear_states_are_the_time_first_record_transposed(batch):
    res, succ, _ = batch
    n = res.recorded_attempts.size
    assert res.recorded_attempts.tolist() == list(range(0, 91, 3))
    assert res.states.shape == (3, 5, 3, n)
    assert res.outputs.shape == (3, 5, n) and res.beta.shape == (3, n)
    np.testing.assert_allclose(res.time, res.recorded_attempts * ZIH_AUV["T"])
    for run in range(3):
        for j, k in enumerate(res.recorded_attempts):
            np.testing.assert_array_equal(res.states[run, ..., j], res.signal("state", run)[j])
            np.testing.assert_array_equal(res.outputs[run, :, j], res.x[j, run, :, 0])
            assert res.beta[run, j] == res.beta_record[j, run] == res.signal("beta", run)[j]
            assert k == res.recorded_attempts[j]
    np.testing.assert_array_equal(res.success, succ)


def test_run_i_equals_the_run_simulated_alone(batch):
    res, succ, x0 = batch
    for i in range(3):
        alone = simulate_zih_canonical(A_COEF, K_AUV, _star(), success=succ[i], x0=x0[i],
                                       record=3, **ZIH_AUV)
        one = res.run(i)
        assert isinstance(one, LinearSimulation) and one.runs == 1 and not one.batched
        np.testing.assert_allclose(one.states, alone.states, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(one.success, alone.success)
        assert one.final_consensus_error[0] == pytest.approx(alone.final_consensus_error[0],
                                                             rel=1e-9, abs=1e-12)
        assert one.summary()["successful_transmissions"] == int(succ[i, 1:].sum())
    with pytest.raises(SimulationError, match=r"run must be in 0\.\.2"):
        res.run(3)


def test_nonlinear_states_are_the_time_first_record_transposed(nonlinear):
    runs = nonlinear.result
    for i, one in enumerate(runs.results):
        assert isinstance(one, NonlinearSimulationResult)
        n = one.k.size
        assert one.states.shape == (3, 2, n) and one.outputs.shape == (3, n)
        for j in range(n):
            np.testing.assert_array_equal(one.states[..., j], one.signal("state")[j])
            np.testing.assert_array_equal(one.outputs[:, j], one.y[j])
        np.testing.assert_array_equal(one.beta, one.signal("beta"))
        # the batch stacks the runs on the union of their instants
        np.testing.assert_array_equal(runs.states[i], one.states)
        np.testing.assert_array_equal(runs.outputs[i], one.outputs)
        np.testing.assert_array_equal(runs.beta[i], one.beta)
        np.testing.assert_array_equal(runs.success[i], one.success)
        assert runs.run(i).results == (one,)
    np.testing.assert_allclose(runs.time, runs.recorded_attempts * runs.dt)
    assert nonlinear.states is not None and nonlinear.states.shape[0] == 2


def test_verification_time_responses_are_its_result(verification):
    v = verification
    assert v.runs == 3 and v.states.shape == (3, 5, 3, v.time.size)
    ks = v.recorded_attempts
    assert ks[0] == 0 and ks[-1] == 120 and np.all(np.diff(ks)[:-1] == 5)
    for i in range(3):
        for j in range(ks.size):
            np.testing.assert_array_equal(v.states[i, ..., j], v.signal("state", i)[j])
        one = v.run(i)
        assert one.runs == 1 and one.result.runs == 1
        np.testing.assert_array_equal(one.states[0], v.states[i])
        np.testing.assert_array_equal(one.success[0], v.success[i])
        assert one.summary()["final_consensus_error"] == [float(v.final_consensus_error[i])]
    # the runs differ: each has its own attack and its own trajectory
    assert not np.array_equal(v.success[0], v.success[1])
    np.testing.assert_array_equal(v.trace.states[0], v.states[0])


def _check_dataset(ds, res, *, runs: int):
    states = res.states if res.states.ndim == 4 else res.states[None]
    R, N, r, n = states.shape
    assert R == runs
    assert dict(ds.sizes) == {"run": R, "agent": N, "state": r, "time": n, "k": res.steps + 1}
    assert ds["states"].dims == ("run", "agent", "state", "time")
    np.testing.assert_array_equal(ds["states"].values, states)
    np.testing.assert_array_equal(ds["time"].values, res.time)
    np.testing.assert_array_equal(ds["attempt"].values, res.recorded_attempts)
    assert ds["attempt"].dims == ("time",)
    np.testing.assert_array_equal(ds["agent"].values, np.arange(1, N + 1))
    np.testing.assert_array_equal(ds["success"].values,
                                  np.asarray(res.success).reshape(R, -1))
    beta = np.asarray(res.beta).reshape(R, n)
    np.testing.assert_array_equal(ds["beta"].values, beta)
    mean = states.mean(axis=1, keepdims=True)
    np.testing.assert_allclose(ds["disagreement"].values, states - mean,
                               atol=1e-9 * max(1.0, float(np.abs(states).max())))
    for key, val in ds.attrs.items():  # netCDF attributes: numbers and text only
        assert isinstance(val, (str, int, float)) and not isinstance(val, bool), (key, val)
    assert ds.attrs["T"] == res.dt and ds.attrs["scheme"] == res.scheme


def test_to_xarray_dims_coords_attrs_and_dict_round_trip(verification, nonlinear):
    import xarray as xr

    v = verification
    ds = v.to_xarray()
    _check_dataset(ds, v, runs=3)
    p = v.design.parameters
    assert ds.attrs["K"] == p.K and ds.attrs["c"] == float(p.c)
    assert ds.attrs["gamma1"] == float(p.gamma1) and ds.attrs["beta0"] == float(p.beta0)
    assert ds.attrs["certified"] == int(v.design.certified)
    assert ds.attrs["spec_sha256"] == v.design.provenance.spec_sha256
    back = xr.Dataset.from_dict(ds.to_dict())
    xr.testing.assert_identical(back, ds)
    one = nonlinear.result.results[1]
    _check_dataset(one.to_xarray(), one, runs=1)
    _check_dataset(nonlinear.to_xarray(), nonlinear, runs=2)


def test_netcdf_attrs_convert_what_netcdf_cannot_hold():
    out = netcdf_attrs({"a": True, "b": np.int64(3), "c": np.float32(0.5), "d": None,
                        "e": [1.0, 2.0], "f": "x", "g": {"h": 1}})
    assert out == {"a": 1, "b": 3, "c": 0.5, "e": "[1.0, 2.0]", "f": "x", "g": '{"h": 1}'}
    assert type(out["b"]) is int and type(out["c"]) is float


def test_to_pandas_has_one_row_per_value(verification, batch):
    for res in (verification, batch[0], batch[0].run(2)):
        df = res.to_pandas()
        R, N, r, n = res.states.shape
        assert len(df) == R * N * r * n
        assert list(df.columns) == ["run", "agent", "state", "time", "attempt", "value",
                                    "disagreement", "beta", "success"]
        states, beta, success = res.states, res.beta, res.success
        ks = res.recorded_attempts
        # every row against the arrays, by a literal loop over its labels
        for row in df.itertuples(index=False):
            j = int(np.searchsorted(ks, row.attempt))
            assert ks[j] == row.attempt and row.time == res.time[j]
            assert row.value == states[row.run, row.agent - 1, row.state - 1, j]
            assert row.beta == beta[row.run, j]
            assert row.success == success[row.run, row.attempt]


def test_to_mat_reads_back(tmp_path, verification, nonlinear):
    path = verification.to_mat(tmp_path / "v.mat")
    m = scipy.io.loadmat(path)
    assert m["time"].shape == (1, verification.time.size)
    np.testing.assert_array_equal(m["time"][0], verification.time)
    np.testing.assert_array_equal(m["attempt"][0], verification.recorded_attempts)
    np.testing.assert_array_equal(m["x"], verification.states)
    np.testing.assert_array_equal(m["y"], verification.outputs)
    np.testing.assert_array_equal(m["beta"], verification.beta)
    np.testing.assert_array_equal(m["success"].astype(bool), verification.success)
    assert float(m["T"][0, 0]) == verification.dt and str(m["scheme"][0]) == "zih"
    assert int(m["K"][0, 0]) == verification.design.parameters.K
    assert not [p for p in tmp_path.iterdir() if p.name != "v.mat"]  # no temporary left
    one = nonlinear.result.results[0]
    m = scipy.io.loadmat(one.to_mat(tmp_path / "nl.mat"))
    np.testing.assert_array_equal(m["x"], one.states[None])


def test_exports_refuse_a_result_with_nothing_recorded(batch):
    _, succ, x0 = batch
    bare = simulate_zih_canonical(A_COEF, K_AUV, _star(), success=succ, x0=x0,
                                  record="summary", **ZIH_AUV)
    assert bare.states is None and bare.beta is None
    with pytest.raises(SimulationError, match=r"no recorded states"):
        bare.to_xarray()


def test_pandas_and_xarray_stay_unloaded_until_asked():
    import subprocess
    import sys

    code = ("import sys, zihdesign as z\n"
            "v = z.simulate('" + str(EXAMPLES / "auv_k1.toml") + "', steps=20)\n"
            "v.states; v.outputs; v.beta; v.success\n"
            "assert 'pandas' not in sys.modules and 'xarray' not in sys.modules\n"
            "v.to_pandas(); assert 'pandas' in sys.modules\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]


def test_memory_of_a_record_is_documented_product(verification):
    # bytes = runs x agents x states x recorded instants x 8 (the states' share)
    v = verification
    assert v.states.nbytes == 3 * 5 * 3 * v.time.size * 8
    assert v.time.size == recorded_instants(120, 5) == len(range(0, 121, 5))
    assert recorded_instants(121, 5) == len(range(0, 122, 5)) + 1  # the last one kept
    assert recorded_instants(10, 10) == 2 == math.ceil(11 / 10)  # record="final"


def test_to_xarray_writes_netcdf_with_scipy(tmp_path, verification):
    """The attributes are netCDF-safe: scipy's netCDF-3 writer takes the dataset and the
    file reads back equal (values and attributes)."""
    import xarray as xr

    ds = verification.to_xarray()
    ds.to_netcdf(tmp_path / "v.nc", engine="scipy")
    with xr.open_dataset(tmp_path / "v.nc", engine="scipy") as back:
        back = back.load()
    np.testing.assert_array_equal(back["states"].values, verification.states)
    np.testing.assert_array_equal(back["success"].values, verification.success)
    assert back.attrs == ds.attrs

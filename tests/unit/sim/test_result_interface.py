"""Every simulation result satisfies the one interface (zihdesign.sim.SimulationResult),
and each member behaves as documented on a small real run of every kind."""

from __future__ import annotations

import json

import matplotlib
import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign._core.fmt import Summary
from zihdesign._core.io import to_jsonable
from zihdesign.errors import SimulationError
from zihdesign.sim import SIGNALS, LinearSimulation, NonlinearSimulationResult, SimulationResult

matplotlib.use("Agg")

STEPS = 200


@pytest.fixture(scope="module")
def linear():
    """One linear run with the Feng-Ishii baseline on the same attack."""
    return z.simulate(EXAMPLES / "paper_vb_k1600.toml", steps=STEPS, baseline="feng-ishii")


@pytest.fixture(scope="module")
def linear_batch():
    return z.simulate(EXAMPLES / "paper_vb_k1600.toml", steps=STEPS, runs=3)


@pytest.fixture(scope="module")
def nonlinear():
    """Two strict-feedback runs (Section V-A agents, the paper's parameters: no eps tuning)."""
    return z.simulate(EXAMPLES / "paper_va_nonlinear_k10.toml", steps=STEPS, runs=2)


def _results(linear, linear_batch, nonlinear):
    return {
        "zih": linear.result,
        "feng-ishii": linear.baseline,
        "zih batch": linear_batch.result,
        "nonlinear run": nonlinear.result.results[0],
        "nonlinear runs": nonlinear.result,
        "verification (linear)": linear,
        "verification (batch)": linear_batch,
        "verification (nonlinear)": nonlinear,
    }


NAMES = ["zih", "feng-ishii", "zih batch", "nonlinear run", "nonlinear runs",
         "verification (linear)", "verification (batch)", "verification (nonlinear)"]


@pytest.fixture(params=NAMES)
def result(request, linear, linear_batch, nonlinear):
    return _results(linear, linear_batch, nonlinear)[request.param]


def _success(res) -> np.ndarray:
    """Run 0's DoS pattern, read from the engine's own fields."""
    if isinstance(res, z.Verification):
        res = res.result
    if isinstance(res, LinearSimulation):
        return res.success[0]
    if isinstance(res, NonlinearSimulationResult):
        return res.success
    return res.results[0].success


def test_every_result_type_is_a_simulation_result(linear, linear_batch, nonlinear):
    for name, res in _results(linear, linear_batch, nonlinear).items():
        assert isinstance(res, SimulationResult), name
    assert not isinstance(linear.design, SimulationResult)  # the check can fail


def test_scalars_and_time(result):
    assert result.scheme in ("zih", "zih-ideal", "feng-ishii")
    assert result.steps == STEPS
    assert result.n_agents == 5
    assert result.runs == _expected_runs(result)
    assert result.dt > 0
    k = result.recorded_attempts
    assert k.ndim == 1 and k.size >= 2 and k[0] == 0 and k[-1] <= STEPS
    assert np.all(np.diff(k) > 0)
    np.testing.assert_allclose(result.time, k * result.dt)


def test_failure_spans_cover_exactly_the_failed_attempts(result):
    success = _success(result)
    stop = result.stopped_at(0)
    last = len(success) - 1 if stop is None else stop
    failed = set()
    for start, width in result.failure_spans(0):
        a, n = round(start / result.dt), round(width / result.dt)
        assert np.isclose(a * result.dt, start) and n >= 1
        failed |= set(range(a, a + n))
    expected = {k for k in range(last + 1) if not success[k]}
    assert expected, "the test attack jams some attempts"
    assert failed == expected


def test_signals_have_time_first_and_the_documented_shapes(result):
    n, N = result.time.size, result.n_agents
    beta = result.signal("beta")
    assert beta.shape == (n,) and np.all(beta > 0)
    state = result.signal("state")
    assert state.shape[:2] == (n, N) and state.ndim == 3
    np.testing.assert_allclose(result.signal("output"), state[:, :, 0])
    dis = result.signal("disagreement")
    scale = max(1.0, float(np.abs(state).max()))
    # the baseline's disagreement is computed without its growing common mode
    if result.scheme != "feng-ishii":
        np.testing.assert_allclose(dis, state - state.mean(axis=1, keepdims=True),
                                   atol=1e-9 * scale)
    np.testing.assert_allclose(dis.mean(axis=1), 0.0, atol=1e-9 * scale)
    q = result.signal("quantizer_argument")
    assert q.shape[:2] == (n, N)
    success = _success(result)
    undelivered = ~success[result.recorded_attempts] | (result.recorded_attempts == 0)
    assert np.all(np.isnan(q[undelivered]))
    assert np.all(np.isfinite(q[~undelivered]))
    eso = result.signal("eso_error")
    if isinstance(_success_owner(result), LinearSimulation):
        assert eso is None
    else:
        assert eso.shape == (n, N, state.shape[2] + 1)


def _expected_runs(res) -> int:
    res = _success_owner(res)
    if isinstance(res, LinearSimulation):
        return res.success.shape[0]
    if isinstance(res, NonlinearSimulationResult):
        return 1
    return len(res.results)


def _success_owner(res):
    return res.result if isinstance(res, z.Verification) else res


def test_signal_rejects_unknown_names_and_runs(result):
    assert "beta" in SIGNALS
    with pytest.raises(SimulationError, match="unknown signal 'x'"):
        result.signal("x")
    with pytest.raises(SimulationError, match="run must be in"):
        result.signal("beta", result.runs)
    with pytest.raises(SimulationError, match="run must be in"):
        result.failure_spans(-1)


def test_per_run_figures_and_summary(result):
    err, ok = result.final_consensus_error, result.consensus_reached
    assert err.shape == ok.shape == (result.runs,) and ok.dtype == bool
    s = result.summary()
    assert isinstance(s, Summary)
    if result.runs == 1 and "aggregate" not in s:
        assert s["consensus_reached"] == bool(ok[0])
        assert s["final_consensus_error"] == pytest.approx(float(err[0]))
    else:
        assert s["aggregate"]["consensus_rate"] == pytest.approx(float(np.mean(ok)))
    assert str(s).strip() and len(s.lines) >= 1
    json.dumps(s.to_dict(), allow_nan=True)
    json.dumps(to_jsonable(result.to_dict(), nan="keep"), allow_nan=True)


def test_plot_draws_a_figure(result):
    fig = result.plot()
    try:
        assert fig.axes.size and any(ax.has_data() for ax in fig.axes.flat)
    finally:
        fig.close()


def test_verification_summary_prints_what_the_cli_prints(linear, nonlinear):
    s = linear.summary()
    assert s.lines[0] == f"design: {linear.design!r}"
    assert s.lines[1].startswith("attempts 200, successful ")
    # the baseline's line, then its check against the paper's conditions (issue 16)
    at = next(i for i, line in enumerate(s.lines) if line.startswith("baseline feng-ishii: "))
    assert s.lines[at].startswith("baseline feng-ishii: final consensus error ")
    assert all(line.startswith(("baseline check", "  * ")) for line in s.lines[at + 1:])
    assert s["baseline_check"] == linear.baseline_check.to_dict()
    assert s["baseline"]["scheme"] == "feng-ishii" and s["dos"]["steps"] == STEPS
    assert str(nonlinear.summary()).splitlines()[1].startswith("runs: 2, consensus rate ")


def test_batch_signal_of_another_run(linear_batch):
    v = linear_batch
    # every run of a small batch is recorded on the trace's instants
    np.testing.assert_array_equal(v.signal("beta", 2), v.result.beta_record[:, 2])
    assert v.signal("beta", 0).shape == v.time.shape


def test_verification_plot_kinds(linear, nonlinear):
    # a nonlinear verification draws its outputs or one agent's ESO
    outputs = nonlinear.plot()
    y0 = nonlinear.signal("output", 0)
    for i, line in enumerate(outputs.lines[0, 0]):
        np.testing.assert_allclose(line.get_ydata(), y0[:, i])
    eso = nonlinear.plot("eso", agent=2)
    assert eso.axes.shape == (4, 1)  # rho_1..rho_3 and F
    # only the trace (run 0) is recorded finely enough to draw: a typed error, not IndexError
    with pytest.raises(SimulationError) as err:
        nonlinear.plot(run=1)
    assert "run must be in 0..0" in str(err.value)
    # a linear verification has one kind of figure
    with pytest.raises(SimulationError) as err:
        linear.plot("eso")
    assert err.value.field == "plot.kind"
    outputs.close()
    eso.close()


def test_time_last_members_are_the_time_first_signals(result):
    """``states`` / ``outputs`` / ``beta`` (time last) hold at index j what ``signal``
    (time first) holds at instant j, run by run; ``success`` is the engine's pattern."""
    one = isinstance(result, NonlinearSimulationResult)
    lift = (lambda a: a[None]) if one else (lambda a: a)
    states, outputs, beta = lift(result.states), lift(result.outputs), lift(result.beta)
    n, R = result.time.size, result.runs
    assert states.shape == (R, result.n_agents, states.shape[2], n)
    assert outputs.shape == (R, result.n_agents, n) and beta.shape == (R, n)
    success = lift(result.success)
    assert success.shape == (R, result.steps + 1) and success.dtype == bool
    np.testing.assert_array_equal(success[0], _success(result))
    for run in range(R):
        sig, b = result.signal("state", run), result.signal("beta", run)
        for j in range(n):
            np.testing.assert_array_equal(states[run, ..., j], sig[j])
            np.testing.assert_array_equal(outputs[run, :, j], sig[j][:, 0])
            assert beta[run, j] == b[j]
    last = result.run(R - 1)
    assert last.runs == 1
    np.testing.assert_array_equal(lift(last.states)[0], states[R - 1])
    with pytest.raises(SimulationError, match="run must be in"):
        result.run(R)
    for name in ("to_xarray", "to_pandas", "to_mat"):
        assert callable(getattr(result, name))

"""eps tuning (Remark 3) and the DoS-level sweep on the campaign engine: the same numbers
in this process, on a two-worker LocalCluster and as computed before they ran on it.

The stored numbers below were printed by the serial implementation (commit c7ecb63, before
the engine) for the same calls and seeds; they are typed in, not recomputed.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
from test_eso_tuning import TUNE_SPEC

import zihdesign as z
from zihdesign.workflow._problem import build_problem
from zihdesign.workflow._tuning import ProblemRef, tune_eps

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"
VB = EXAMPLES / "paper_vb_k1600.toml"
LEVELS = [0.0, 0.05, 0.1, 0.3]
GRID = [0.3, 0.03, 0.01]

# (level, mean DoS fraction, zih rate, zih saturation rate, baseline rate, baseline
# saturation rate, baseline median relative error) of dos_level_sweep(VB, LEVELS, runs=4,
# steps=200, seed=5) before the engine
STORED_SWEEP = [
    (0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 7.754332804818877e-17),
    (0.05, 0.04375000000000001, 1.0, 0.0, 1.0, 0.0, 4.215445773133053e-11),
    (0.1, 0.09874999999999998, 1.0, 0.0, 0.0, 0.0, 0.0042915651768940235),
    (0.3, 0.31, 1.0, 0.0, 0.0, 0.0, 1.7636971223580964),
]
# The last column after helper K's "CSR everywhere" change of the simulators (merged
# here after the engine): the baseline's Laplacian product sums in another order, and
# its diverging states (A is unstable) amplify that rounding. The engine itself changes
# nothing: the first six columns are still the stored ones, exactly.
STORED_BASELINE_MEDIAN_CSR = [1.5252428692054965e-16, 2.3069672050650833e-11,
                              0.004291565212629055, 1.76369712235809]
# (eps, successes, failures, worst residual, max quantizer argument) of
# tune_eps(TUNE_SPEC problem, grid=GRID, seed=2) before the engine; chosen 0.01
STORED_TRIALS = [
    (0.3, 1, {"diverged": 0, "quantizer_saturation": 0, "eso_saturation": 1, "no_consensus": 1},
     0.10520669604451341, 1.4976486962180067),
    (0.03, 0, {"diverged": 1, "quantizer_saturation": 0, "eso_saturation": 0, "no_consensus": 2},
     None, 1.9594428493441998),
    (0.01, 3, {"diverged": 0, "quantizer_saturation": 0, "eso_saturation": 0, "no_consensus": 0},
     0.011552203864202193, 1.5774709522601138),
]
STORED_M = [3.0, 1.2, 11.609999980032924]
STORED_ENVELOPE = [1.9667532800891916, 0.5236894344436845, 5.918520028743214]


def _trials(tu):
    out = []
    for t in tu.to_dict()["trials"]:
        t.pop("seconds")  # wall time: the one figure that may differ
        out.append(t)
    return out


@pytest.fixture(scope="module")
def tuning_inputs():
    design = z.design(dict(TUNE_SPEC, design={**TUNE_SPEC["design"], "eps": 0.01}))
    return build_problem(TUNE_SPEC), design.parameters


@pytest.fixture(scope="module")
def serial_tuning(tuning_inputs):
    problem, params = tuning_inputs
    return tune_eps(problem, params, grid=GRID, seed=2, workers=1)


def test_serial_sweep_equals_the_stored_numbers():
    sweep = z.dos_level_sweep(VB, LEVELS, runs=4, steps=200, seed=5, workers=1)
    got = [tuple(vars(r).values()) for r in sweep.rows]
    assert len(got) == len(STORED_SWEEP)
    for row, want, med in zip(got, STORED_SWEEP, STORED_BASELINE_MEDIAN_CSR, strict=True):
        assert row[:6] == want[:6]
        assert row[6] == pytest.approx(med, rel=1e-12, abs=1e-300)


def test_serial_tuning_equals_the_stored_numbers(serial_tuning):
    tu = serial_tuning
    assert tu.chosen == 0.01
    got = [(t.eps, t.successes, t.failures,
            None if t.worst_residual_consensus_error == float("inf")
            else t.worst_residual_consensus_error, t.max_quantizer_argument)
           for t in tu.trials]
    assert [g[:3] for g in got] == [s[:3] for s in STORED_TRIALS]
    for g, s in zip(got, STORED_TRIALS, strict=True):
        assert g[3] == (None if s[3] is None else pytest.approx(s[3], rel=1e-12))
        assert g[4] == pytest.approx(s[4], rel=1e-12)
    assert list(tu.M) == pytest.approx(STORED_M, rel=1e-12)
    assert list(tu.envelope) == pytest.approx(STORED_ENVELOPE, rel=1e-12)


def test_a_task_pickles_small_and_rebuilds_the_problem(tuning_inputs):
    problem, _params = tuning_inputs
    with pytest.raises((TypeError, pickle.PicklingError)):  # why ProblemRef exists
        pickle.dumps(problem)
    ref = ProblemRef(problem)
    blob = pickle.dumps(ref)
    assert len(blob) < 10_000
    back = pickle.loads(blob).get()
    assert back is not problem
    assert back.spec == problem.spec and back.k == problem.k
    assert ref.get() is problem  # in-process: nothing rebuilt


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  silence_logs=40) as lc:
        yield lc.scheduler_address


def test_sweep_on_two_workers_equals_serial(cluster):
    serial = z.dos_level_sweep(VB, LEVELS, runs=4, steps=200, seed=5, workers=1)
    par = z.dos_level_sweep(VB, LEVELS, runs=4, steps=200, seed=5, scheduler=cluster)
    assert par.to_dict() == serial.to_dict()


def test_tuning_on_two_workers_equals_serial(cluster, tuning_inputs, serial_tuning):
    problem, params = tuning_inputs
    par = tune_eps(problem, params, grid=GRID, seed=2, scheduler=cluster)
    assert _trials(par) == _trials(serial_tuning)
    assert par.chosen == serial_tuning.chosen and par.M == serial_tuning.M
    assert par.envelope == serial_tuning.envelope and par.reason == serial_tuning.reason

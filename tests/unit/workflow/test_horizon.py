"""The horizon prediction: the bound's count, checked against simulations of the examples."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import tomllib

import zihdesign as z
from zihdesign.errors import SimulationError
from zihdesign.workflow._horizon import AUTO_SAFETY, alpha_bar

ROOT = Path(__file__).resolve().parents[3]
EXAMPLES = ROOT / "examples"


def _consensus_error(x: np.ndarray) -> np.ndarray:
    """max_{i,j} ||x_i - x_j||_inf per recorded instant, x of shape (time, N, r)."""
    n = x.shape[1]
    out = np.zeros(x.shape[0])
    for i in range(n):
        for j in range(n):
            out = np.maximum(out, np.abs(x[:, i] - x[:, j]).max(axis=-1))
    return out


def _successes_to_tolerance(v) -> tuple[int, float]:
    """Successful transmissions (k >= 1) after which the error stays within tolerance."""
    tr = v.trace
    e = _consensus_error(tr.x[:, 0])
    tol = float(tr.consensus_tolerance)
    above = np.flatnonzero(e > tol)
    assert above.size < e.size, "the simulation never reached the tolerance"
    k = int(above[-1]) + 1 if above.size else 0
    successes = int(np.count_nonzero(tr.success[0, 1 : k + 1]))
    return successes, tol


@pytest.mark.parametrize("example, steps", [("auv_k1", 60_000), ("design_vb_k1600", 2_000)])
def test_simulated_transmissions_to_tolerance_are_within_the_prediction(example, steps):
    d = z.design(EXAMPLES / f"{example}.toml")
    h = d.horizon()
    v = z.simulate(EXAMPLES / f"{example}.toml", design=d, steps=steps, record=1)
    needed, tol = _successes_to_tolerance(v)
    assert h.tolerance <= tol  # the prediction aims at the simulator's tolerance or lower
    assert 0 < needed <= h.successes
    # conservative, but not by orders of magnitude (beta shrinks by gamma1 per success)
    assert h.successes < 3 * needed


def test_the_count_is_a_literal_loop_on_beta():
    d = z.design(EXAMPLES / "auv_k1.toml")
    h = d.horizon()
    p = d.parameters
    beta, s = p.beta0, 0
    while h.constant * beta > h.tolerance / 2:
        beta *= p.gamma1
        s += 1
    assert h.successes == s


def test_alpha_bar_is_the_papers_81_with_the_first_interval_bound():
    d = z.design(EXAMPLES / "auv_k1.toml")
    p, sp = d.parameters, d.spectrum
    n, x = sp.n, p.c * p.T
    rho_h = max(abs(1 - x * sp.lambda2), abs(1 - x * sp.lambda_max))
    a2 = x * math.sqrt(n) * sp.lambda_max / (2 * p.gamma1 * (p.gamma1 - rho_h))
    first = math.sqrt(n) * p.C_h / p.beta0
    assert alpha_bar(p, sp) == pytest.approx(max(2 * first, first / p.gamma1, a2), rel=1e-9)


def test_expected_attempts_divide_by_the_success_fraction():
    d = z.design(EXAMPLES / "auv_k1.toml")
    h = d.horizon()
    assert h.dos == "sustained" and h.success_fraction == pytest.approx(0.05)
    assert h.expected_attempts == pytest.approx(h.successes / 0.05)
    hb = d.horizon({"model": "bernoulli", "p": 0.75})
    assert hb.expected_attempts == pytest.approx(h.successes / 0.25)
    assert d.horizon({"model": "persis-tesi", "eta": 2, "tau_D": 5, "kappa": 2, "T_D": 2}
                     ).expected_attempts is None


def test_horizon_is_in_design_json_and_in_the_summary():
    d = z.design(EXAMPLES / "auv_k1.toml")
    stored = json.loads(d.to_json())["horizon"]
    loaded = z.Design.from_json(d.to_json())
    assert loaded.problem is None
    assert loaded.horizon().successes == stored["successes"] == d.horizon().successes
    assert f"{int(stored['successes']):,} successful transmissions" in d.summary().text
    old = {k: v for k, v in json.loads(d.to_json()).items() if k != "horizon"}
    assert z.Design.from_dict(old).horizon() is None  # a design.json from before


def test_steps_auto_reaches_the_tolerance():
    spec = EXAMPLES / "auv_k1.toml"
    d = z.design(spec)
    v = z.simulate(spec, design=d, steps="auto")
    assert v.steps == math.ceil(AUTO_SAFETY * d.horizon().expected_attempts)
    assert bool(np.all(v.result.consensus_reached))


def test_a_short_horizon_warns_once_at_the_callers_line():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        z.simulate(EXAMPLES / "auv_k1.toml", steps=2000)
    ours = [w for w in caught if "expected successes" in str(w.message)]
    assert len(ours) == 1
    w = ours[0]
    assert w.filename == __file__
    assert "\n" not in str(w.message)
    assert "steps = 2,000 gives ~100 expected successes; the design needs ~2,161" in str(w.message)
    assert "--steps auto" in str(w.message)


def test_a_long_enough_horizon_does_not_warn():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        z.simulate(EXAMPLES / "design_vb_k1600.toml", steps=400)
    assert not [w for w in caught if "expected successes" in str(w.message)]


def test_steps_auto_errors():
    with pytest.raises(SimulationError, match="positive integer or 'auto'") as e:
        z.simulate(EXAMPLES / "auv_k1.toml", steps="soon")
    assert e.value.field == "simulate.steps"
    spec = tomllib.loads((EXAMPLES / "auv_k1.toml").read_text())
    spec["dos"] = {"model": "persis-tesi", "eta": 2, "tau_D": 5, "kappa": 2, "T_D": 2}
    with pytest.raises(SimulationError, match="no closed-form success fraction"):
        z.simulate(spec, steps="auto")
    with pytest.raises(SimulationError, match="steps 'auto' chose") as e:
        z.simulate(EXAMPLES / "auv_k1.toml", steps="auto", max_memory="200KB")
    assert e.value.field == "simulate.steps"


def test_an_unreachable_bound_is_said_and_round_trips_as_strict_json():
    # strict-feedback: beta stops at sqrt(eps), and C sqrt(eps) exceeds [tuning] sigma
    d = z.check(EXAMPLES / "paper_va_nonlinear_k1.toml")
    h = d.horizon()
    assert not h.reachable and h.auto_steps() is None
    assert "no prediction" in h.line() and "the disagreement of h" in h.basis
    eps = d.eso.to_dict()["eps"]
    assert h.constant * math.sqrt(eps) > h.tolerance / 2  # why: the floor of beta
    text = json.dumps(h.to_dict(), allow_nan=False)
    assert z.Horizon.from_dict(json.loads(text)) == h


NOTEBOOK_01 = {
    "name": "12-agent ring, 2 bits",
    "graph": {"family": "ring", "n": 12},
    "network": {"T": 0.5, "bits": 2},
    "plant": {"type": "linear", "A": [[1.0, 0.5], [0.0, 1.0]], "B": [0.125, 0.5]},
    "initial": {"box": [[-10, 10], [-2, 2]]},
    "design": {"theorem": "3"},
    "dos": {"model": "bounded", "max_consecutive": 20, "mode": "random", "p": 0.9, "seed": 7},
    "simulate": {"steps": 6000, "seed": 0},
}


@pytest.mark.slow
def test_notebook_01s_case_reaches_the_tolerance_within_the_prediction():
    d = z.design(NOTEBOOK_01)
    h = d.horizon()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        z.simulate(NOTEBOOK_01, design=d)  # the notebook's 6000 attempts: far too short
    assert any("steps = 6,000 gives ~673 expected" in str(w.message) for w in caught)
    v = z.simulate(NOTEBOOK_01, design=d, steps="auto", record=1)
    needed, _ = _successes_to_tolerance(v)
    assert needed <= h.successes
    assert bool(np.all(v.result.consensus_reached))


@pytest.mark.parametrize("example", ["auv_k1", "design_vb_k1600"])
def test_the_bound_holds_at_every_attempt_of_a_simulation(example):
    # consensus error <= C beta(t) + ||P_inv|| (1 + |k|_1) ||A~^t|| d0, attempt by attempt
    d = z.design(EXAMPLES / f"{example}.toml")
    h, can, p = d.horizon(), d.problem.canonical, d.parameters
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        v = z.simulate(EXAMPLES / f"{example}.toml", design=d, steps=30_000, record=1)
    tr = v.trace
    e = _consensus_error(tr.x[:, 0])
    beta = tr.beta[0]  # time last: (runs, n_time)
    k = np.asarray(p.k)
    r1 = k.size
    At = np.diag(np.ones(r1 - 1), 1)
    At[-1, :] = -k  # A~ of (128): last row -k
    x0 = d.problem.initial.states
    d0 = np.max((np.abs(can.P) @ (x0.max(axis=0) - x0.min(axis=0)))[:r1])
    c0 = np.abs(can.P_inv).sum(axis=1).max() * (1 + np.abs(k).sum()) * d0
    M = np.eye(r1)
    for t in range(e.size):
        assert e[t] <= h.constant * beta[t] + c0 * np.abs(M).sum(axis=1).max() + 1e-9, t
        M = At @ M

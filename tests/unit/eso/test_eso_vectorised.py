"""The ESO bounds evaluate w and F with vectorised numpy: the same values as a literal loop
over the same samples of the CasADi functions (the model the simulator integrates).

Tolerance: 1e-12 relative (numpy and CasADi call the same libm functions; only the order
of floating-point operations may differ). sup |F| is never below the largest ``|F|`` of the
literal loop over the samples sup_abs_F draws.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomllib
from paper_data import EXAMPLES

from zihdesign.eso import operating_set, sup_abs_F
from zihdesign.plant import InitialSet, StrictFeedbackPlant

RTOL = 1e-12


def _paper_plant() -> StrictFeedbackPlant:
    with open(EXAMPLES / "paper_va_nonlinear_k1.toml", "rb") as fh:
        table = tomllib.load(fh)["plant"]
    table = {k: v for k, v in table.items() if k != "type"}
    return StrictFeedbackPlant.from_table(table, n_agents=5)


def _random_plant(seed: int) -> StrictFeedbackPlant:
    """A random strict-feedback model (r = 2, one zero state, two disturbances)."""
    rng = np.random.default_rng(seed)
    a, b, c, d, e, f = (float(v) for v in np.round(rng.uniform(0.2, 2.0, 6), 3))
    table = {
        "states": ["x1", "x2"],
        "zero_states": ["z"],
        "disturbances": ["w", "v"],
        "equations": {
            "x1": f"x2 + {a}*x1^2",
            "x2": f"u + p*sin({b}*x1) - {c}*x2^3 + z*w + v",
            "z": f"-{d}*z + {e}*tanh(x1)",
        },
        "parameters": {"p": f"{f} + 0.1*i"},
        "signals": {"w": f"cos({b}*i*t)/(1 + i) + exp(-t/{a})", "v": f"{c}*sin(t + i)^2 - p"},
    }
    return StrictFeedbackPlant.from_table(table, n_agents=4)


PLANTS = [_paper_plant, *(lambda s=s: _random_plant(s) for s in (1, 2, 3))]


def _literal_w(plant, horizon, T):
    """Per agent and disturbance, min and max of w over the documented grid, one CasADi
    call per sample."""
    fn = plant.casadi_functions()["w"]
    n_t = max(2001, math.ceil(8 * horizon / T) + 1)
    t = np.linspace(0.0, horizon, n_t)
    P = np.asarray(plant.parameter_values, dtype=float).reshape(plant.n_agents, -1)
    nw = len(plant.disturbances)
    out = np.zeros((plant.n_agents, nw, 2))
    for i in range(plant.n_agents):
        vals = np.array([np.asarray(fn(tk, i + 1.0, P[i])).ravel() for tk in t]).reshape(-1, nw)
        out[i, :, 0] = vals.min(axis=0)
        out[i, :, 1] = vals.max(axis=0)
    return out


@pytest.mark.parametrize("make", PLANTS)
def test_w_ranges_equal_a_literal_loop(make):
    plant = make()
    r = plant.relative_degree
    init = InitialSet(box=np.array([[0.0, 1.0]] * (r + 1)), coordinates="normal-form")
    T, horizon = 0.05, 13.0
    ops = operating_set(plant, init, (2.0,) * (r - 1), T=T, horizon=horizon)
    np.testing.assert_allclose(ops.w, _literal_w(plant, horizon, T), rtol=RTOL, atol=1e-15)


def _sample_points(box, seed, samples):
    # the points sup_abs_F draws (module docstring): centre, seeded samples, vertices
    lo, hi = box[:, 0], box[:, 1]
    n = box.shape[0]
    rng = np.random.default_rng(seed)
    corners = np.array(np.meshgrid(*[box[j] for j in range(n)], indexing="ij"))
    return np.vstack([0.5 * (lo + hi)[None, :], lo + (hi - lo) * rng.random((samples, n)),
                      corners.reshape(n, -1).T])


@pytest.mark.parametrize("make", PLANTS)
def test_sup_F_never_below_the_literal_samples(make):
    plant = make()
    r, nz = plant.relative_degree, len(plant.zero_states)
    Fn = plant.casadi_functions()["F_rho"]
    P = np.asarray(plant.parameter_values, dtype=float).reshape(plant.n_agents, -1)
    rng = np.random.default_rng(7)
    for i in (0, plant.n_agents - 1):
        rho = np.sort(rng.uniform(-2, 3, (r, 2)), axis=1)
        z = np.sort(rng.uniform(-1, 2, (nz, 2)), axis=1)
        w = np.sort(rng.uniform(-1, 1, (len(plant.disturbances), 2)), axis=1)
        box = np.vstack([rho, z, w])
        got = sup_abs_F(plant, rho, z, w, P[i], seed=3, samples=300, interval=False)
        X = _sample_points(box, 3, 300)
        lit = [abs(float(Fn(x[:r], x[r : r + nz], x[r + nz :], P[i]))) for x in X]
        assert got["sup"] >= max(lit) * (1 - RTOL)
        # the reported value is attained at the reported point (checked with CasADi)
        a = np.asarray(got["argmax"])
        at = abs(float(Fn(a[:r], a[r : r + nz], a[r + nz :], P[i])))
        assert at == pytest.approx(got["sup"], rel=RTOL)
        assert np.all(a >= box[:, 0]) and np.all(a <= box[:, 1])


@pytest.mark.parametrize("make", PLANTS[:3])
def test_batched_branch_and_bound_equals_one_problem_at_a_time(make):
    """bound_over_boxes runs each agent's branch and bound exactly as bound_over_box
    would alone (same upper, lower, argmax, box count), and eso_bounds's figures equal
    the per-agent sup_abs_F with its own interval bound."""
    from zihdesign.eso import eso_bounds
    from zihdesign.plant._bounds import bound_over_box, bound_over_boxes

    plant = make()
    syms = plant.symbols
    r = plant.relative_degree
    variables = [syms[f"rho{j + 1}"] for j in range(r)]
    variables += [syms[s] for s in (*plant.zero_states, *plant.disturbances)]
    P = np.asarray(plant.parameter_values, dtype=float).reshape(plant.n_agents, -1)
    rng = np.random.default_rng(5)
    boxes = [np.sort(rng.uniform(-2, 2, (len(variables), 2)), axis=1) for _ in P]
    fixed = [{syms[s]: float(v) for s, v in zip(plant.parameter_names, row, strict=True)}
             for row in P]
    together = bound_over_boxes(plant.F, variables, boxes, fixed, rtol=1e-3, max_boxes=5000)
    alone = [bound_over_box(plant.F, variables, b, f, rtol=1e-3, max_boxes=5000)
             for b, f in zip(boxes, fixed, strict=True)]
    assert together == alone
    # and through eso_bounds (the operating set's interval upper bound)
    init = InitialSet(box=np.array([[0.0, 1.0]] * (r + len(plant.zero_states))),
                      coordinates="normal-form")
    k = (2.0,) * (r - 1)
    eb = eso_bounds(plant, init, k, T=0.05, horizon=3.0, warn=False)
    ops = eb.operating_set
    per = [sup_abs_F(plant, ops.rho, ops.z, ops.w[i], P[i]) for i in range(plant.n_agents)]
    assert eb.operating_sup[-1] == max(p["sup"] for p in per)
    assert eb.operating_upper[-1] == max(p["upper"] for p in per)
    assert [list(a) for a in eb.argmax_F] == [p["argmax"] for p in per]

"""C_h by interval branch and bound, the ESO saturation bounds M and the eps line search.

Budget: about 15 s (one compilation of a small r = 2 model, cached on disk afterwards).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import sympy
from hypothesis import given, settings
from hypothesis import strategies as st
from paper_data import EXAMPLES as _EXAMPLES

import zihdesign as z
from zihdesign import build_problem
from zihdesign._core.warnings import ZihWarning
from zihdesign.plant import StrictFeedbackPlant
from zihdesign.plant._bounds import IntervalProgram, bound_over_box, sup_abs_h_box
from zihdesign.workflow._problem import eso_bounds_of
from zihdesign.workflow._tuning import eso_design, tune_eps

EXAMPLES = str(_EXAMPLES)


# ------------------------------------------------------------------------------ C_h
def _nonlinear_change_plant(n=3):
    # rho2 = x1^2 + x2, rho3 = 2 x1^3 + x1 x2 + x3: nonlinear in x
    return StrictFeedbackPlant.from_table(
        {
            "states": ["x1", "x2", "x3"],
            "equations": {"x1": "x1^2 + x2", "x2": "x3 - x1*x2", "x3": "cos(x1) + u"},
        },
        n_agents=n,
    )


def _grid(box, m):
    axes = [np.linspace(lo, hi, m) for lo, hi in box]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(box))


def test_interval_bound_brackets_the_sampled_max_nonlinear_change():
    plant = _nonlinear_change_plant()
    assert plant.rho_matrix() is None  # the coordinate change is nonlinear
    box = np.array([[-1.0, 1.5], [-2.0, 1.0], [0.0, 2.0]])
    k = [2.0, 3.0]
    upper, lower = sup_abs_h_box(plant, k, box)
    sampled = float(np.max(np.abs(plant.h_from_x(k, _grid(box, 41)))))
    assert upper >= sampled
    assert lower <= upper
    assert upper <= 1.001 * sampled


def test_interval_bound_interior_maximum_trig_change():
    # rho2 = sin(x1) + x2, rho3 = cos(x1)(sin(x1) + x2) + x3: extremes inside the box
    plant = StrictFeedbackPlant.from_table(
        {"states": ["x1", "x2", "x3"], "equations": {"x1": "sin(x1) + x2", "x2": "x3", "x3": "u"}},
        n_agents=2,
    )
    box = np.array([[-3.0, 3.0], [-0.5, 0.5], [-0.2, 0.2]])
    k = [1.0, 2.0]
    upper, lower = sup_abs_h_box(plant, k, box)
    pts = _grid(box, 61)
    sampled = float(np.max(np.abs(plant.h_from_x(k, pts))))
    assert upper >= sampled
    assert upper <= 1.001 * max(sampled, lower)


def test_sup_abs_h_box_over_agents_parameters():
    plant = StrictFeedbackPlant.from_table(
        {
            "states": ["x1", "x2"],
            "parameters": {"a": "0.5*i"},
            "equations": {"x1": "a*x1^2 + x2", "x2": "u"},
        },
        n_agents=4,
    )
    box = np.array([[0.0, 2.0], [-1.0, 1.0]])
    upper, _lower = sup_abs_h_box(plant, [1.5], box)
    pts = _grid(box, 51)
    P = plant.parameter_values
    sampled = max(float(np.max(np.abs(plant.h_from_x([1.5], pts, P[i])))) for i in range(4))
    assert sampled <= upper <= 1.001 * sampled
    # agent 4 (a = 2) is the worst: h = 1.5 x1 + a x1^2 + x2 at (2, 1)
    assert upper >= 1.5 * 2 + 2.0 * 4 + 1


_FUNCS = {
    "sin": np.sin,
    "cos": np.cos,
    "exp": np.exp,
    "tanh": np.tanh,
    "atan": np.arctan,
    "sq": lambda v: v**2,
    "cube": lambda v: v**3,
    "abs": np.abs,
    "recip": lambda v: 1 / (v + 5),
}


@settings(max_examples=40, deadline=None)
@given(
    name=st.sampled_from(sorted(_FUNCS)),
    a=st.floats(-6, 6),
    w=st.floats(0, 7),
    s=st.floats(0, 1),
)
def test_interval_enclosure_contains_point_values(name, a, w, s):
    x = sympy.Symbol("x", real=True)
    expr = {
        "sin": sympy.sin(3 * x),
        "cos": sympy.cos(x) * x,
        "exp": sympy.exp(x) - x,
        "tanh": sympy.tanh(x) * x**2,
        "atan": sympy.atan(x),
        "sq": (x - 1) ** 2,
        "cube": x**3 - 2 * x,
        "abs": sympy.Abs(x - 0.3),
        "recip": 1 / (x + 5),
    }[name]
    prog = IntervalProgram([expr], [x])
    lo, hi = prog(np.array([[a]]), np.array([[a + w]]))[0]
    pt = a + s * w
    val = float(sympy.N(expr.subs(x, pt)))
    assert lo[0] <= val <= hi[0]


@settings(max_examples=15, deadline=None)
@given(
    lo=st.lists(st.floats(-2, 1), min_size=3, max_size=3),
    width=st.lists(st.floats(0.05, 2), min_size=3, max_size=3),
    k1=st.floats(0.5, 4),
    k2=st.floats(0.5, 4),
)
def test_sup_abs_h_box_is_an_upper_bound(lo, width, k1, k2):
    plant = _PLANT
    box = np.column_stack([lo, np.add(lo, width)])
    upper, lower = sup_abs_h_box(plant, [k1, k2], box, rtol=1e-2)
    rng = np.random.default_rng(0)
    pts = box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random((4000, 3))
    sampled = float(np.max(np.abs(plant.h_from_x([k1, k2], pts))))
    assert lower <= upper
    assert sampled <= upper * (1 + 1e-12)


_PLANT = _nonlinear_change_plant()


def test_bound_over_box_modes():
    x, y = sympy.symbols("x y", real=True)
    f = x * y - sympy.sin(x)
    box = [[-1, 2], [0.5, 1.5]]
    up = bound_over_box(f, [x, y], box, mode="max")
    dn = bound_over_box(f, [x, y], box, mode="min")
    pts = _grid(np.array(box, float), 301)
    vals = pts[:, 0] * pts[:, 1] - np.sin(pts[:, 0])
    assert vals.max() <= up.upper <= vals.max() * (1 + 1e-3) + 1e-9
    assert -vals.min() <= dn.upper <= -vals.min() * (1 + 1e-3) + 1e-9
    assert up.converged and dn.converged


# ------------------------------------------------------------------------------ M
def test_M_from_nlp_is_at_least_the_sampled_sup():
    problem = build_problem(os.path.join(EXAMPLES, "paper_va_nonlinear_k10.toml"))
    with pytest.warns(ZihWarning):
        b = eso_bounds_of(problem)
    ops = b.operating_set
    plant = problem.plant
    F = plant.casadi_functions()["F_rho"]
    rng = np.random.default_rng(7)
    P = plant.parameter_values
    sampled = 0.0
    for i in range(plant.n_agents):
        box = np.vstack([ops.rho, ops.z, ops.w[i]])
        pts = box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random((3000, box.shape[0]))
        m = pts.shape[0]
        vals = np.asarray(
            F.map(m)(
                pts[:, :3].T, pts[:, 3:4].T, pts[:, 4:5].T, np.repeat(P[i][:, None], m, axis=1)
            )
        )
        sampled = max(sampled, float(np.max(np.abs(vals))))
    j = b.names.index("F")
    assert b.operating_sup[j] >= sampled
    assert b.operating_upper[j] >= b.operating_sup[j]
    assert b.operating_upper[j] <= 1.01 * b.operating_sup[j]
    # rho bounds over a box are its endpoints; the operating set contains the initial set
    assert all(o >= i for o, i in zip(b.operating_sup, b.initial_sup, strict=True))
    # a given M above every bound is not flagged
    generous = eso_bounds_of(problem, given=[1e9] * 4, warn=False)
    assert generous.below == (False,) * 4 and generous.messages() == []


def test_M_without_given_is_margin_times_sup():
    problem = build_problem(os.path.join(EXAMPLES, "design_va_nonlinear_k10.toml"))
    b = eso_bounds_of(problem, warn=False)
    assert b.given is None and b.below is None
    for m, s in zip(b.M, b.operating_sup, strict=True):
        assert m == pytest.approx(b.margin * s)
    env = [2 * v for v in b.operating_sup]
    refined = b.with_envelope(env)
    assert all(m == pytest.approx(b.margin * e) for m, e in zip(refined.M, env, strict=True))
    d = refined.to_dict()
    assert [row["chosen"] for row in d["per_state"]] == list(refined.M)


def test_paper_M_check_against_its_own_initial_set():
    """The paper's M = (10, 10, 10, 100) against rho(0), z(0) in [0, 5]^4."""
    problem = build_problem(os.path.join(EXAMPLES, "paper_va_nonlinear_k10.toml"))
    with pytest.warns(ZihWarning, match="M_4 = 100"):
        b = eso_bounds_of(problem)
    # independent figure: at rho = (5, 0, 5), z = 5, w = max w_i, F is
    # rho3 - p3 rho3 + p1 rho1... = 5 - 5 p3 + 5 p1 + 125 p2 + 5 + w, largest for agent 5
    P = problem.plant.parameter_values
    corner = max(
        5 - 5 * p3 + 5 * p1 + 125 * p2 + 5 + 1 / (2 * (i + 1)) for i, (p1, p2, p3) in enumerate(P)
    )
    j = b.names.index("F")
    assert b.initial_sup[j] >= corner * (1 - 1e-6)
    assert b.given[j] < b.initial_sup[j]
    assert b.below_initial[j] and b.below[j]
    # at consensus rho1 = h*/4 with h* up to 45: M_1 = 10 < 45/4
    assert b.operating_sup[0] == pytest.approx(45 / 4)
    assert b.below[0] and not b.below_initial[0]
    assert not any(b.below[1:3])
    d = b.to_dict()
    assert d["per_state"][j]["below"] is True
    assert any("M_4 = 100" in m for m in d["messages"])


# ------------------------------------------------------------------------------ eps
TUNE_SPEC = {
    "name": "r = 2 tuning test",
    "graph": {"edges": [[1, 2], [2, 3]]},
    "network": {"T": 0.05, "K": 5},
    "plant": {
        "type": "strict-feedback",
        "states": ["x1", "x2"],
        "disturbances": ["w"],
        "equations": {"x1": "x2", "x2": "a*x1^2 + w + u"},
        "parameters": {"a": "0.5*i"},
        "signals": {"w": "0.3*sin(t)"},
    },
    "initial": {"coordinates": "normal-form", "box": [[0, 2], [0, 1]]},
    "design": {"theorem": "1", "k": [2.0]},
    "dos": {"model": "bernoulli", "p": 0.3, "seed": 3},
    # horizon 6 s: the r = 2 loop reaches sigma = 0.05 in about 4 s at eps = 0.01
    "tuning": {
        "runs": 3,
        "horizon": 6.0,
        "transient": 1.0,
        "sigma": 0.05,
        "eps_grid": [0.001, 0.3, 0.1, 0.03, 0.01],
    },
}


@pytest.fixture(scope="module")
def tuned():
    # design() would tune eps itself (extras["eso"]); fix eps there and tune here
    design = z.design(dict(TUNE_SPEC, design={**TUNE_SPEC["design"], "eps": 0.01}))
    problem = build_problem(TUNE_SPEC)
    return problem, design, tune_eps(problem, design.parameters)


def test_tune_eps_picks_the_largest_successful_grid_eps(tuned):
    _problem, _design, tu = tuned
    grid = sorted(TUNE_SPEC["tuning"]["eps_grid"], reverse=True)
    assert tu.success
    assert tu.chosen in grid
    tried = [t.eps for t in tu.trials]
    assert tried[0] == grid[0]  # from the largest down
    assert tried == sorted(tried, reverse=True)
    for t in tu.trials:
        if t.eps > tu.chosen:
            assert t.successes < t.runs  # every larger eps failed at least one run
            assert sum(t.failures.values()) == t.runs - t.successes
    last = [t for t in tu.trials if t.eps == tu.chosen][-1]
    assert last.successes == last.runs == TUNE_SPEC["tuning"]["runs"]
    assert min(tried) == tu.chosen  # stopped at the first success
    assert tuple(last.M) == tu.M
    d = tu.to_dict()
    assert d["chosen"] == tu.chosen and len(d["trials"]) == len(tu.trials)
    assert "failed" in tu.reason or tu.chosen == grid[0]


def test_tuned_eps_properties(tuned):
    problem, _design, tu = tuned
    last = [t for t in tu.trials if t.eps == tu.chosen][-1]
    assert last.worst_residual_consensus_error <= TUNE_SPEC["tuning"]["sigma"]
    # Theorem 1, first bullet: after the transient the states rho_1..rho_r are estimated
    # within sigma (the extended state F is the hardest one and is not asserted)
    assert max(last.worst_eso_error_after_transient[:-1]) <= TUNE_SPEC["tuning"]["sigma"]
    # the envelope refinement never lowers M below the operating-set bound
    b = eso_bounds_of(problem, warn=False)
    assert all(m >= bm - 1e-12 for m, bm in zip(tu.M, b.M, strict=True))
    # the success rate plot
    import matplotlib

    matplotlib.use("Agg")
    fig = tu.plot()
    assert fig.axes[0, 0].get_xscale() == "log"
    fig.close()


def test_eso_design_uses_given_values(tuned):
    _problem, design, _ = tuned
    spec = dict(TUNE_SPEC, design={**TUNE_SPEC["design"], "eps": 0.02, "M": [5, 5, 50]})
    p2 = build_problem(spec)
    out = eso_design(p2, design.parameters)
    assert out["eps"] == 0.02 and out["M"] == [5.0, 5.0, 50.0]
    assert out["tuning"] is None
    assert set(out["given"]) == {"eps", "M"}
    assert out["l"] == [3.0, 3.0, 1.0]  # (s + 1)^3


def test_simulate_glue_batch_summary(tuned):
    _problem, design, tu = tuned
    from zihdesign import simulate

    spec = dict(
        TUNE_SPEC,
        design={**TUNE_SPEC["design"], "eps": tu.chosen, "M": list(tu.M)},
        simulate={"steps": 80, "runs": 2, "seed": 1},
    )
    v = simulate(spec, design=design)
    s = v.summary()
    assert s["runs"] == 2 and len(s["final_consensus_error"]) == 2
    agg = s["aggregate"]
    assert {
        "consensus_rate",
        "diverged_runs",
        "runs_with_saturation",
        "worst_eso_error_after_transient",
    } <= set(agg)
    assert s["eso"]["eps"] == tu.chosen
    assert s["predicted_consensus_state"] is None
    assert math.isclose(s["horizon"], 80 * 0.05)


def test_operating_set_of_an_original_coordinates_box_encloses_rho():
    spec = {
        "graph": {"edges": [[1, 2], [2, 3]]},
        "network": {"T": 0.05, "K": 3},
        "plant": {
            "type": "strict-feedback",
            "states": ["x1", "x2", "x3"],
            "equations": {"x1": "x1^2 + x2", "x2": "x3 - x1*x2", "x3": "cos(x1) + u"},
        },
        "initial": {"states": [[0, 0, 0], [1, 0, 1], [0.5, 0.5, 0.5]]},
        "design": {"theorem": "1", "k": [2.0, 3.0]},
    }
    # (build_problem refuses an original-coordinates box of a nonlinear rho(x) until it
    # calls sup_abs_h_box for C_h; the operating set only needs problem.initial)
    from dataclasses import replace

    from zihdesign.plant import InitialSet

    box = np.array([[-1, 1.5], [-2, 1], [0, 2]], float)
    problem = replace(build_problem(spec), initial=InitialSet(None, box, "original"))
    spec["initial"] = {"box": box.tolist()}
    b = eso_bounds_of(problem, warn=False)
    ops = b.operating_set
    plant = problem.plant
    pts = _grid(np.asarray(spec["initial"]["box"], float), 21)
    rho = plant.to_rho(pts)
    assert np.all(rho.min(axis=0) >= ops.rho_initial[:, 0] - 1e-12)
    assert np.all(rho.max(axis=0) <= ops.rho_initial[:, 1] + 1e-12)
    h = plant.h_from_x([2.0, 3.0], pts)
    assert ops.h_range[0] <= h.min() and h.max() <= ops.h_range[1]
    # the consensus set rho_1 = h*/k_1 is inside the operating box
    assert ops.rho[0, 1] >= ops.h_range[1] / 2.0 - 1e-12
    assert b.operating_upper[-1] >= b.operating_sup[-1] > 0


def test_glue_takes_eso_settings_from_the_design_then_simulate_eps(tuned):
    import dataclasses

    from zihdesign import simulate

    _problem, design, tu = tuned
    eso = {"eps": tu.chosen, "l": [3.0, 3.0, 1.0], "M": list(tu.M)}
    d = dataclasses.replace(design, extras={**design.extras, "eso": eso})
    spec = dict(TUNE_SPEC, simulate={"steps": 40, "runs": 1, "seed": 2})
    s = simulate(spec, design=d).summary()
    assert s["eso"]["source"] == "design.extras.eso" and s["eso"]["eps"] == tu.chosen
    # simulation.json has one shape: a single run is a batch of one
    assert s["runs"] == 1 and len(s["final_consensus_error"]) == 1
    spec2 = dict(spec, simulate={**spec["simulate"], "eps": 0.005})
    s2 = simulate(spec2, design=d).summary()
    assert s2["eso"]["eps"] == 0.005 and "[simulate] eps" in s2["eso"]["source"]

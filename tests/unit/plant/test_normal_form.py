"""Strict-feedback plants (1): structure check, normal form (32), and numerics."""

from __future__ import annotations

import copy
import json
import warnings

import casadi
import numpy as np
import pytest
import sympy

from zihdesign._core.warnings import ZihWarning
from zihdesign.errors import EquationError, GainError, PlantError
from zihdesign.plant import StrictFeedbackPlant, h_from_rho, parse_expression

# Section V-A, eq. (18), with the paper's parameters and disturbance.
PAPER = {
    "type": "strict-feedback",
    "states": ["x1", "x2", "x3"],
    "zero_states": ["z"],
    "disturbances": ["w"],
    "input": "u",
    "equations": {
        "x1": "x1 + x2",
        "x2": "x3",
        "x3": "-p3*x3 - p1*x2 - p2*x2^3 + u + z + w",
        "z": "-(x3^2 + w^2)*z",
    },
    "parameters": {"p1": "-1.1 - 0.2*i", "p2": "1 + 0.2*i", "p3": "0.4 + 0.1*i"},
    "signals": {"w": "sin(i*t)/(2*i)"},
}

PENDULUM = {
    "states": ["x1", "x2"],
    "disturbances": ["w"],
    "equations": {"x1": "x2", "x2": "-sin(x1) + u + w"},
    "signals": {"w": "0.1*cos(t)"},
}

# A chain whose coordinate change is nonlinear in every entry.
CURVED = {
    "states": ["x1", "x2", "x3"],
    "equations": {"x1": "x1^2 + x2", "x2": "x3 - x1*x2", "x3": "cos(x1) + u"},
}


def plant(table=PAPER, n=5, **changes):
    t = copy.deepcopy(table)
    for key, value in changes.items():
        if value is None:
            t.pop(key, None)
        else:
            t[key] = value
    return StrictFeedbackPlant.from_table(t, n_agents=n)


def equations(table=PAPER, **eqs):
    e = dict(table["equations"])
    e.update(eqs)
    return e


def zero(e) -> bool:
    return sympy.simplify(e) == 0


@pytest.fixture(scope="module")
def paper():
    return plant()


@pytest.fixture(scope="module")
def curved():
    return plant(CURVED, n=2)


# ------------------------------------------------------------------- the paper, (26)
def test_paper_normal_form_matches_eq26(paper):
    s = paper.symbols
    x1, x2, x3 = s["x1"], s["x2"], s["x3"]
    r1, r2, r3 = s["rho1"], s["rho2"], s["rho3"]
    z, w, p1, p2, p3 = s["z"], s["w"], s["p1"], s["p2"], s["p3"]
    # Section V-A: rho_1 = x1, rho_2 = x1 + x2, rho_3 = x1 + x2 + x3.
    assert [zero(a - b) for a, b in zip(paper.rho, (x1, x1 + x2, x1 + x2 + x3), strict=True)] == [
        True
    ] * 3
    # (26): rho3' = F + u and z' = F0 in the new coordinates.
    F26 = r3 - p3 * (r3 - r2) - p1 * (r2 - r1) - p2 * (r2 - r1) ** 3 + z + w
    F0_26 = -((r3 - r2) ** 2 + w**2) * z
    assert zero(paper.F - F26)
    assert len(paper.F0) == 1 and zero(paper.F0[0] - F0_26)
    assert [zero(a - b) for a, b in zip(paper.inverse, (r1, r2 - r1, r3 - r2), strict=True)] == [
        True
    ] * 3
    assert paper.relative_degree == 3


def test_paper_normal_form_dict(paper):
    d = paper.normal_form_dict()
    assert set(d) == {"rho", "F", "F0", "inverse"}
    assert d["rho"] == ["x1", "x1 + x2", "x1 + x2 + x3"]
    assert d["inverse"] == {"x1": "rho1", "x2": "-rho1 + rho2", "x3": "-rho2 + rho3"}
    json.dumps(d)
    # Every string reads back with the safe parser to the same expression.
    names = dict(paper.symbols)
    back_F = parse_expression(d["F"], names=names, field="F")
    assert back_F == paper.F
    assert parse_expression(d["F0"][0], names=names, field="F0") == paper.F0[0]
    for text, e in zip(d["rho"], paper.rho, strict=True):
        assert parse_expression(text, names=names, field="rho") == e


def test_paper_parameters_and_signal(paper):
    i = np.arange(1, 6)
    expected = np.column_stack([-1.1 - 0.2 * i, 1 + 0.2 * i, 0.4 + 0.1 * i])
    np.testing.assert_allclose(paper.parameter_values, expected, rtol=0, atol=1e-15)
    assert paper.parameter_names == ("p1", "p2", "p3")
    assert not paper.parameter_values.flags.writeable
    w = paper.casadi_functions()["w"]
    for agent in range(1, 6):
        for tt in (0.0, 0.3, 2.0):
            got = float(w(tt, agent, paper.parameter_values[agent - 1]))
            assert got == pytest.approx(np.sin(agent * tt) / (2 * agent), rel=1e-14, abs=1e-15)


# ---------------------------------------------------------------------- other plants
def test_pendulum_r2():
    p = plant(PENDULUM, n=3)
    s = p.symbols
    assert p.relative_degree == 2
    assert p.rho == (s["x1"], s["x2"])
    assert zero(p.F - (-sympy.sin(s["rho1"]) + s["w"]))
    assert p.F0 == ()
    assert p.parameter_values.shape == (3, 0)
    assert p.normal_form_dict() == {
        "rho": ["x1", "x2"],
        "F": "w - sin(rho1)",
        "F0": [],
        "inverse": {"x1": "rho1", "x2": "rho2"},
    }


def test_relative_degree_one():
    p = plant(
        {"states": ["y"], "zero_states": ["z"], "equations": {"y": "-y + z + u", "z": "-z + y"}},
        n=2,
    )
    s = p.symbols
    assert p.rho == (s["y"],)
    assert p.F == -s["rho1"] + s["z"]
    assert p.F0 == (-s["z"] + s["rho1"],)


def test_nonlinear_coordinate_change(curved):
    s = curved.symbols
    x1, x2, x3 = s["x1"], s["x2"], s["x3"]
    r = (s["rho1"], s["rho2"], s["rho3"])
    rho2 = x1**2 + x2
    rho3 = 2 * x1 * (x1**2 + x2) + (x3 - x1 * x2)  # d rho2/dt along the drift
    assert zero(curved.rho[1] - rho2)
    assert zero(curved.rho[2] - rho3)
    assert curved.rho[2].has(x1) and sympy.degree(sympy.expand(curved.rho[2]), x1) == 3
    # F = d rho3/dt with u removed.
    drift = (x1**2 + x2, x3 - x1 * x2, sympy.cos(x1))
    F_x = sum(sympy.diff(rho3, v) * f for v, f in zip((x1, x2, x3), drift, strict=True))
    assert zero(curved.F_x - F_x)
    inv = dict(zip((x1, x2, x3), curved.inverse, strict=True))
    assert zero(curved.F - F_x.xreplace(inv))
    # The inverse composes to the identity both ways, symbolically.
    fwd = dict(zip(r, curved.rho, strict=True))
    for xj, e in zip((x1, x2, x3), curved.inverse, strict=True):
        assert zero(e.xreplace(fwd) - xj)
    for rj, e in zip(r, curved.rho, strict=True):
        assert zero(e.xreplace(inv) - rj)


def test_inverse_is_identity_numerically(curved, paper):
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(200, 3))
    np.testing.assert_allclose(curved.from_rho(curved.to_rho(x)), x, rtol=1e-12, atol=1e-12)
    rho = rng.uniform(-2, 2, size=(200, 3))
    np.testing.assert_allclose(curved.to_rho(curved.from_rho(rho)), rho, rtol=1e-12, atol=1e-12)
    # Per-agent conversion: one row of parameters per point.
    pts = rng.uniform(0, 5, size=(5, 3))
    back = paper.from_rho(paper.to_rho(pts, paper.parameter_values), paper.parameter_values)
    np.testing.assert_allclose(back, pts, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(
        paper.to_rho(pts[0], paper.parameter_values[0]), np.cumsum(pts[0]), rtol=1e-14
    )
    # The initial box of Section V-A in rho coordinates maps to x = (r1, r2-r1, r3-r2).
    corners = np.array(np.meshgrid([0, 5], [0, 5], [0, 5])).reshape(3, -1).T
    xs = paper.from_rho(corners, paper.parameter_values[0])
    np.testing.assert_allclose(xs[:, 1], corners[:, 1] - corners[:, 0])
    with pytest.raises(PlantError, match="last axis of length 3"):
        curved.to_rho(np.zeros((4, 2)))
    with pytest.raises(PlantError, match="parameter values are required"):
        paper.to_rho(pts)


def test_rho_matrix(paper, curved):
    M = paper.rho_matrix(paper.parameter_values[2])
    np.testing.assert_array_equal(M, np.tril(np.ones((3, 3))))
    assert curved.rho_matrix() is None
    p = plant(
        {
            "states": ["x1", "x2"],
            "equations": {"x1": "a*x1 + x2", "x2": "u"},
            "parameters": {"a": "i"},
        },
        n=3,
    )
    np.testing.assert_array_equal(p.rho_matrix(p.parameter_values[2]), [[1, 0], [3, 1]])
    assert plant(PENDULUM, n=2).rho_matrix() is not None


def test_h_from_rho(paper):
    rho = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(h_from_rho([4, 4], rho), [4 + 8 + 3, 1])
    np.testing.assert_allclose(h_from_rho([4, 4, 1], rho), [15, 1])  # explicit k_r = 1
    x = np.array([1.0, 1.0, 1.0])
    assert paper.h_from_x([4, 4], x, paper.parameter_values[0]) == pytest.approx(4 + 8 + 3)
    with pytest.raises(GainError, match="r-1 = 2 entries"):
        h_from_rho([1.0], rho)
    with pytest.raises(GainError, match="non-finite"):
        h_from_rho([1.0, np.nan], rho)


# ---------------------------------------------------------------- CasADi against sympy
def _sympy_value(expr, values):
    return float(expr.xreplace({k: sympy.Float(v, 30) for k, v in values.items()}).evalf(30))


def _close(got, want):
    assert abs(got - want) <= 1e-12 * max(1.0, abs(want)), (got, want)


@pytest.mark.parametrize("name", ["paper", "pendulum", "curved"])
def test_casadi_matches_sympy(name, paper, curved):
    p = {"paper": paper, "pendulum": plant(PENDULUM, n=3), "curved": curved}[name]
    fns = p.casadi_functions()
    assert set(fns) == {"f", "rho", "from_rho", "F_rho", "F0_rho", "F_x", "w"}
    assert all(isinstance(f, casadi.Function) for f in fns.values())
    s = p.symbols
    xs = [s[n] for n in p.states]
    zs = [s[n] for n in p.zero_states]
    ws = [s[n] for n in p.disturbances]
    ps = [s[n] for n in p.parameter_names]
    rs = [s[f"rho{j + 1}"] for j in range(p.relative_degree)]
    u = s[p.input]
    rng = np.random.default_rng(1)
    for _ in range(25):
        agent = int(rng.integers(1, p.n_agents + 1))
        x = rng.uniform(-1.5, 1.5, len(xs))
        zv = rng.uniform(-1, 1, len(zs))
        wv = rng.uniform(-1, 1, len(ws))
        uv = float(rng.uniform(-1, 1))
        pv = p.parameter_values[agent - 1]
        rho = rng.uniform(-1.5, 1.5, len(rs))
        vals = dict(zip(xs, x, strict=True)) | dict(zip(zs, zv, strict=True))
        vals |= dict(zip(ws, wv, strict=True)) | dict(zip(ps, pv, strict=True)) | {u: uv}
        rvals = dict(zip(rs, rho, strict=True)) | dict(zip(zs, zv, strict=True))
        rvals |= dict(zip(ws, wv, strict=True)) | dict(zip(ps, pv, strict=True))

        xdot, zdot = fns["f"](x, zv, wv, uv, pv)
        for k, n in enumerate(p.states):
            _close(float(xdot[k]), _sympy_value(p.rhs[n], vals))
        for k, n in enumerate(p.zero_states):
            _close(float(zdot[k]), _sympy_value(p.rhs[n], vals))
        got = np.array(fns["rho"](x, pv)).ravel()
        for k, e in enumerate(p.rho):
            _close(got[k], _sympy_value(e, vals))
        got = np.array(fns["from_rho"](rho, pv)).ravel()
        for k, e in enumerate(p.inverse):
            _close(got[k], _sympy_value(e, rvals))
        _close(float(fns["F_rho"](rho, zv, wv, pv)), _sympy_value(p.F, rvals))
        _close(float(fns["F_x"](x, zv, wv, pv)), _sympy_value(p.F_x, vals))
        got = np.array(fns["F0_rho"](rho, zv, wv, pv)).ravel()
        for k, e in enumerate(p.F0):
            _close(got[k], _sympy_value(e, rvals))
        tt = float(rng.uniform(0, 10))
        got = np.array(fns["w"](tt, agent, pv)).ravel()
        for k, e in enumerate(p.signal_expressions):
            _close(
                got[k],
                _sympy_value(e, {s["t"]: tt, s["i"]: agent} | dict(zip(ps, pv, strict=True))),
            )
        # The numpy conversions agree with CasADi.
        np.testing.assert_allclose(
            p.to_rho(x, pv), np.array(fns["rho"](x, pv)).ravel(), rtol=1e-13, atol=1e-13
        )


def test_casadi_extended_state_consistency(paper):
    """F_x(x) equals F_rho(rho(x)): the extended state is the same in both coordinates."""
    fns = paper.casadi_functions()
    rng = np.random.default_rng(2)
    for _ in range(20):
        pv = paper.parameter_values[int(rng.integers(0, 5))]
        x, zv, wv = rng.uniform(-2, 2, 3), rng.uniform(-1, 1, 1), rng.uniform(-1, 1, 1)
        rho = fns["rho"](x, pv)
        _close(float(fns["F_x"](x, zv, wv, pv)), float(fns["F_rho"](rho, zv, wv, pv)))


def test_casadi_all_functions_translate():
    eqs = {
        "x1": "x2 + sin(x1) + cos(x1) + tan(x1/4) + exp(-x1^2) + log(2 + x1^2) + sqrt(1 + x1^2)"
        " + tanh(x1) + sinh(x1) + cosh(x1) + atan(x1) + a*x1^a",
        "x2": "u + abs(x2) + sign(x1) + sat(x2) + min(x1, x2, w) + max(x1, x2) + x2^-1",
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ZihWarning)
        p = plant(
            {
                "states": ["x1", "x2"],
                "disturbances": ["w"],
                "equations": eqs,
                "parameters": {"a": [2.0, 3.0]},
                "signals": {"w": "sat(t - 1)*sqrt(i)"},
            },
            n=2,
        )
    fns = p.casadi_functions()
    s = p.symbols
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform(0.1, 1.5, 2) * rng.choice([-1, 1], 2)
        wv, pv = rng.uniform(-1, 1, 1), p.parameter_values[int(rng.integers(0, 2))]
        vals = {s["x1"]: x[0], s["x2"]: x[1], s["w"]: wv[0], s["a"]: pv[0], s["u"]: 0.5}
        xdot, _ = fns["f"](np.abs(x), [], wv, 0.5, pv)
        vals[s["x1"]], vals[s["x2"]] = abs(x[0]), abs(x[1])
        _close(float(xdot[0]), _sympy_value(p.rhs["x1"], vals))
        _close(float(xdot[1]), _sympy_value(p.rhs["x2"], vals))
        rho = np.array(fns["rho"](np.abs(x), pv)).ravel()
        _close(float(fns["F_rho"](rho, [], wv, pv)), _sympy_value(p.F_x, vals))


# ----------------------------------------------------------------- heterogeneous params
def test_parameters_as_lists_numbers_and_laws():
    p = plant(parameters={"p1": [-1.3, -1.5, -1.7, -1.9, -2.1], "p2": 1.5, "p3": "0.4 + 0.1*i"})
    np.testing.assert_allclose(p.parameter_values[:, 0], [-1.3, -1.5, -1.7, -1.9, -2.1])
    np.testing.assert_allclose(p.parameter_values[:, 1], 1.5)
    np.testing.assert_allclose(p.parameter_values[:, 2], 0.4 + 0.1 * np.arange(1, 6))
    assert p.parameter_expression("p1") is None
    assert p.parameter_expression("p3") == sympy.Rational(2, 5) + p.symbols["i"] / 10
    assert p.to_dict()["parameters"]["p1"] == [-1.3, -1.5, -1.7, -1.9, -2.1]
    with pytest.raises(PlantError, match="unknown parameter"):
        p.parameter_expression("q")


@pytest.mark.parametrize(
    ("params", "exc", "needle"),
    [
        (
            {"p1": [1.0, 2.0]},
            PlantError,
            "plant.parameters.p1: a list of values needs one per agent: N = 5, got 2",
        ),
        (
            {"p1": [1, 2, 3, 4, "5"]},
            PlantError,
            "plant.parameters.p1[4]: agent 5: expected a number",
        ),
        ({"p1": [1, 2, 3, 4, True]}, PlantError, "expected a number, got bool"),
        ({"p1": [1, 2, 3, 4, float("inf")]}, PlantError, "is not finite"),
        ({"p1": "log(i - 1)"}, PlantError, "value for agent 1 is not finite"),
        ({"p1": "sin(t)"}, EquationError, "parameters are constant in time"),
        ({"p1": "p2 + i"}, EquationError, "a parameter may depend only on the agent index i"),
        ({"p1": "x1*i"}, EquationError, "a parameter may depend only on the agent index i"),
        ({"p1": "open('x')"}, EquationError, "call to 'open' is not allowed"),
    ],
)
def test_parameter_errors(params, exc, needle):
    full = {"p1": "1", "p2": "1", "p3": "1"} | params
    with pytest.raises(exc) as info:
        plant(parameters=full)
    assert needle in str(info.value)


# ------------------------------------------------------------------- structure of (1)
@pytest.mark.parametrize(
    ("eqs", "needle"),
    [
        ({"x2": "x3 + z"}, "plant.equations.x2: x2' must be f_2(x1, x2) + x3, but it depends on z"),
        ({"x2": "x3 + w"}, "x2' must be f_2(x1, x2) + x3, but it depends on w"),
        ({"x1": "x1 + x2 + u"}, "x1' must be f_1(x1) + x2, but it depends on u"),
        ({"x1": "x1 + x2 + x3"}, "x1' must be f_1(x1) + x2, but it depends on x3"),
        (
            {"x1": "x1 + 2*x1*x2"},
            "x1' must be f_1(x1) + x2, but the coefficient of x2 is 2*x1, not 1",
        ),
        ({"x1": "x1 + 2*x2"}, "the coefficient of x2 is 2, not 1"),
        ({"x1": "x1 + p1*x2"}, "the coefficient of x2 is p1, not 1"),
        ({"x1": "x1 + x2^2"}, "x1' must be f_1(x1) + x2, but x2 enters nonlinearly"),
        ({"x1": "x1"}, "x1' must be f_1(x1) + x2, but x2 does not appear"),
        (
            {"x3": "-p3*x3 + x1*u + z + w"},
            "plant.equations.x3: x3' must be f_3(x1, x2, x3, z, w) + u, but the coefficient of u "
            "is x1, not 1",
        ),
        ({"x3": "-p3*x3 + z + w"}, "x3' must be f_3(x1, x2, x3, z, w) + u, but u does not appear"),
        ({"x3": "sin(u) + z"}, "but u enters nonlinearly"),
        (
            {"z": "-z + u"},
            "plant.equations.z: z' must be f_0(x1, x2, x3, z, w), but it depends on u",
        ),
        (
            {"x1": "abs(x1) + x2"},
            "f_1 is differentiated 2 times to build the normal form, so "
            "it must be smooth (C^3); abs, sign, sat, min and max of states are not allowed in "
            "x1' (found abs(x1))",
        ),
        ({"x2": "sat(x1) + x3"}, "f_2 is differentiated 1 time"),
        ({"x3": "x3 + u + t"}, "the dynamics are time-invariant"),
        ({"x3": "x3 + u + i"}, "agent-dependent coefficients are declared in 'parameters'"),
        (
            {"x3": "x3 + u + q"},
            "unknown name 'q' (column 10); declared: x1, x2, x3, z, u, w, p1, p2, p3",
        ),
    ],
)
def test_broken_structure(eqs, needle):
    with pytest.raises(EquationError) as info:
        plant(equations=equations(**eqs))
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_structure_accepts_equivalent_forms():
    # Parameters may appear anywhere, also multiplying the lower states.
    p = plant(equations=equations(x1="p1*x1 + x2", x2="x3 + p2*sin(x1*x2)"))
    assert p.relative_degree == 3
    # The coefficient is 1 only after simplification.
    p = plant(equations=equations(x1="x1 + x2*(sin(x1)^2 + cos(x1)^2)"))
    assert sympy.simplify(p.rho[1] - (p.symbols["x1"] + p.symbols["x2"])) == 0
    # Non-smooth functions of parameters only are fine, and so is abs in the last equation.
    plant(equations=equations(x1="abs(p1)*x1 + x2", x3="-abs(x3) + u + z + w"))


def test_structure_check_is_fast_and_never_guesses():
    import time

    start = time.perf_counter()
    # A high power that is clearly not 1: decided numerically, no symbolic expansion.
    with pytest.raises(EquationError, match=r"coefficient of x2 is \(x1\*\*2 \+ x1"):
        plant(equations=equations(x1="x2*(x1 + x1^2 + sin(x1))^64 + (x1 + 2)^64"))
    # Numerically 1 but too big to prove cheaply: rejected, not silently accepted.
    with pytest.raises(EquationError, match="could not be proven to equal 1"):
        plant(equations=equations(x1="x2*(sin(x1)^2 + cos(x1)^2)^64"))
    with pytest.raises(EquationError, match="could not be proven to equal 1"):
        plant(equations=equations(x1="x2*(1 + 1e-13*x1)"))
    # Large but legal dynamics still give a normal form quickly.
    p = plant(equations=equations(x1="(x1 + x1^3 + sin(x1)*exp(x1))^64 + x2", x2="(x1*x2)^64 + x3"))
    assert p.relative_degree == 3
    assert time.perf_counter() - start < 10


def test_normal_form_size_is_bounded(monkeypatch):
    from zihdesign.plant import _normal_form

    # A small limit keeps the test fast; the growth per Lie derivative is the same.
    monkeypatch.setattr(_normal_form, "MAX_NORMAL_FORM_NODES", 500)
    states = [f"x{k}" for k in range(1, 7)]
    eqs = {states[k]: f"tanh(x{k + 1}*x1)*sin(x{k + 1}) + x{k + 2}" for k in range(5)}
    eqs["x6"] = "u"
    with pytest.raises(PlantError, match=r"the normal form is too large: rho_5 has \d+ nodes"):
        plant({"states": states, "equations": eqs}, n=2)


def test_sign_in_last_equation_warns():
    with pytest.warns(ZihWarning, match="discontinuous"):
        plant(equations=equations(x3="-sign(x3) + u + z + w"))


# ------------------------------------------------------------------------ table errors
@pytest.mark.parametrize(
    ("changes", "exc", "needle"),
    [
        (
            {"output": "x1"},
            PlantError,
            "plant.output: unknown key 'output'; valid keys: "
            "disturbances, equations, input, parameters, signals, states, type, zero_states",
        ),
        ({"type": "linear"}, PlantError, "plant.type: type must be 'strict-feedback'"),
        ({"states": None}, PlantError, "missing key 'states'"),
        ({"states": []}, PlantError, "at least one state"),
        ({"states": 3}, PlantError, "expected a list of names"),
        ({"equations": "x1 + x2"}, PlantError, "plant.equations: expected a table"),
        (
            {"equations": equations(x4="x1")},
            EquationError,
            "plant.equations.x4: equation for 'x4', which is not declared",
        ),
        ({"equations": equations(u="x1")}, EquationError, "which is the input"),
        ({"equations": equations(w="x1")}, EquationError, "which is a disturbance"),
        (
            {"equations": {"x1": "x1 + x2", "x2": "x3", "z": "-z"}},
            EquationError,
            "plant.equations: missing equation for 'x3'",
        ),
        ({"signals": {}}, EquationError, "plant.signals: missing signal for disturbance 'w'"),
        (
            {"signals": {"w": "0", "v": "1"}},
            EquationError,
            "plant.signals.v: signal for 'v', which is not a declared disturbance",
        ),
        ({"signals": {"w": "x1*t"}}, EquationError, "may depend only on t, i and parameters"),
        ({"signals": {"w": "__import__('os')"}}, EquationError, "call to '__import__'"),
        (
            {"zero_states": ["x1"]},
            EquationError,
            "plant.zero_states[0]: name 'x1' is declared twice (also in states)",
        ),
        ({"input": "t"}, EquationError, "plant.input: invalid name 't': 't' is reserved for time"),
        ({"disturbances": ["i"]}, EquationError, "reserved for the agent index"),
        ({"zero_states": ["rho1"]}, EquationError, "reserved for the normal-form coordinates"),
        ({"states": ["x1", "lambda"]}, EquationError, "plant.states[1]: invalid name 'lambda'"),
        ({"states": ["x1", "sin"]}, EquationError, "name of a function"),
        ({"parameters": {"2p": "1"}}, EquationError, "plant.parameters.2p: invalid name"),
    ],
)
def test_table_errors(changes, exc, needle):
    with pytest.raises(exc) as info:
        plant(**changes)
    assert needle in str(info.value)


def test_n_agents_validation():
    for bad in (0, -1, 2.5, True, "5"):
        with pytest.raises(PlantError, match="n_agents must be a positive integer"):
            plant(n=bad)


def test_table_defaults_and_round_trip(paper):
    p = plant(PENDULUM, n=2)
    assert p.input == "u" and p.zero_states == ()
    d = paper.to_dict()
    assert d["n_agents"] == 5 and d["type"] == "strict-feedback"
    json.dumps(d)
    again = StrictFeedbackPlant.from_dict(d)
    assert again.to_dict() == d
    assert again.normal_form_dict() == paper.normal_form_dict()
    np.testing.assert_array_equal(again.parameter_values, paper.parameter_values)
    with pytest.raises(PlantError, match="n_agents"):
        StrictFeedbackPlant.from_dict({k: v for k, v in d.items() if k != "n_agents"})
    assert repr(paper) == (
        "StrictFeedbackPlant(r=3, states=('x1', 'x2', 'x3'), zero_states=('z',), "
        "disturbances=('w',), input='u', parameters=('p1', 'p2', 'p3'), N=5)"
    )
    with pytest.raises(AttributeError):
        paper.n_agents = 3  # frozen


def test_custom_where_prefix():
    t = copy.deepcopy(PAPER)
    t["equations"]["x2"] = "x3 + z"
    with pytest.raises(EquationError, match=r"^agents\.plant\.equations\.x2: "):
        StrictFeedbackPlant.from_table(t, n_agents=5, where="agents.plant")


def test_normal_form_is_derived_once_per_plant(monkeypatch):
    # The plant derives (32) when it is built and every later use reads the result: a
    # method that re-derived (or re-lowered to CasADi) would raise the counts below.
    from zihdesign.plant import _normal_form
    from zihdesign.plant import _strict_feedback as sf

    calls = {"derive": 0, "lower": 0}
    derive, lower = sf.derive_normal_form, sf.casadi_agent_functions

    def counting_derive(*args, **kwargs):
        calls["derive"] += 1
        return derive(*args, **kwargs)

    def counting_lower(*args, **kwargs):
        calls["lower"] += 1
        return lower(*args, **kwargs)

    monkeypatch.setattr(sf, "derive_normal_form", counting_derive)
    monkeypatch.setattr(_normal_form, "derive_normal_form", counting_derive)
    monkeypatch.setattr(sf, "casadi_agent_functions", counting_lower)
    p = plant(PAPER, n=4)
    assert calls == {"derive": 1, "lower": 0}
    nf = p.normal_form
    assert isinstance(nf, _normal_form.NormalForm)
    assert p.normal_form is nf
    assert p.normal_form_dict() == p.normal_form_dict() == nf.to_dict()
    assert (p.rho, p.F, p.F0, p.inverse, p.F_x) == (nf.rho, nf.F, nf.F0, nf.inverse, nf.F_x)
    x = np.array([[0.3, -0.2, 0.1]])
    np.testing.assert_allclose(p.from_rho(p.to_rho(x, p.parameter_values[0]),
                                          p.parameter_values[0]), x)
    p.rho_matrix(p.parameter_values[0])
    first = p.casadi_functions()
    second = p.casadi_functions()
    assert first.keys() == second.keys() and first["F_rho"] is second["F_rho"]
    assert calls == {"derive": 1, "lower": 1}
    plant(PAPER, n=4)  # another plant derives its own
    assert calls["derive"] == 2

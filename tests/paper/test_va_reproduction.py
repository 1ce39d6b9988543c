"""Section V-A reproduced: the paper's nonlinear example beside zihdesign's own design.

Each test prints one report line per configuration (run ``pytest -s`` to see them):
consensus reached, residual consensus error (max |y_i - y_j| over the last 10 % of the
horizon), ESO error after the transient, quantizer saturations, diverged runs and the
Monte-Carlo success rate. The measured figures are in docs/paper-va.md; the tests assert
properties (bounds, orderings), not those numbers.

Every horizon is stated with its reason. The fast tests take about 30 s; the two
``slow`` tests (about 2 minutes each) run the full Remark-3 tuning of the shipped design
specs and a fresh Monte-Carlo comparison.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign import build_problem
from zihdesign._core.warnings import ZihWarning
from zihdesign.parameters import ProtocolParameters
from zihdesign.workflow._nonlinear import (
    initial_states,
    residual_consensus_error,
    simulate_runs,
)
from zihdesign.workflow._problem import eso_bounds_of
from zihdesign.workflow._tuning import classify_runs

EX = str(EXAMPLES)
PAPER_K10 = os.path.join(EX, "paper_va_nonlinear_k10.toml")
PAPER_K1 = os.path.join(EX, "paper_va_nonlinear_k1.toml")
DESIGN_K10 = os.path.join(EX, "design_va_nonlinear_k10.toml")
DESIGN_K1 = os.path.join(EX, "design_va_nonlinear_k1.toml")
PAPER_M = [10.0, 10.0, 10.0, 100.0]
L_PAPER = [4.0, 6.0, 4.0, 1.0]
SIGMA = 0.05
TRANSIENT = 2.0


def _mc(spec, params, eps, M, horizon, runs=4, seed=0, label=""):
    """Monte-Carlo runs of one configuration: initial states uniform in the paper's
    initial set, DoS patterns from the spec's [dos] model (common random numbers)."""
    problem = build_problem(spec)
    T = float(params.T)
    steps = math.ceil(horizon / T - 1e-9)
    success = problem.dos.sample_batch(runs, steps + 1, T=T, rng=np.random.default_rng([seed, 10]))
    x0, z0 = initial_states(problem, runs, np.random.default_rng([seed, 11]))
    res = simulate_runs(
        problem,
        params,
        eps=eps,
        l=L_PAPER,
        M=M,
        x0=x0,
        z0=z0,
        success=success,
        sigma=SIGMA,
        tau0=TRANSIENT,
        record=("h_bar", "q_arg"),
        divergence_threshold=1e3 * max(M[:-1]),
    )
    why = classify_runs(res, SIGMA)
    resid = [residual_consensus_error(r) for r in res]
    eso = np.max([r.stats["eso_error_after_transient_by_state"] for r in res], axis=0)
    qsat = [int(r.stats["quantizer_saturations"]) for r in res]
    print(
        f"\n[V-A] {label}: eps = {eps:g}, M = {[round(m, 4) for m in M]}, horizon {horizon:g} s: "
        f"success {sum(not w for w in why)}/{runs}, consensus reached "
        f"{sum(x <= SIGMA for x in resid)}/{runs}, residual consensus error "
        f"{[f'{x:.3g}' for x in resid]}, ESO error after transient "
        f"{[f'{v:.2g}' for v in eso]}, quantizer saturations {qsat}, diverged "
        f"{sum(r.status != 'ok' for r in res)}/{runs}"
    )
    return res, why, resid, eso


def _untuned(path, eps=1e-4):
    """A shipped design spec's design without its eps line search: ``design()`` tunes eps
    when the spec leaves it free (about 90 s here), so the fast tests fix it."""
    import tomllib

    with open(path, "rb") as fh:
        table = tomllib.load(fh)
    table["design"]["eps"] = eps
    return table, z.design(table)


def _paper(K):
    if K == 10:
        return ProtocolParameters(
            T=0.05, K=10, c=1.0, one_minus_gamma1=0.04, beta0=10.0, C_h=45.0, k=(4.0, 4.0)
        )
    return ProtocolParameters(
        T=0.05, K=1, c=0.5, one_minus_gamma1=0.0025, beta0=35.0, C_h=45.0, k=(4.0, 4.0), eps0=0.9
    )


def test_shipped_specs_certify_and_describe_the_paper():
    for path in (PAPER_K10, PAPER_K1):
        d = z.check(path)
        assert d.certified  # Theorems 1/2 hold for the paper's c, gamma1, beta0 ...
        problem = build_problem(path)
        assert problem.spec.design.M == PAPER_M
        assert problem.spec.dos["model"] == "sustained"
    for path in (DESIGN_K10, DESIGN_K1):
        _, d = _untuned(path)
        assert d.certified
        assert {"c", "gamma1", "beta0"} <= set(d.synthesized)
        # the first quantized sample h_bar(v_1 T) / beta0 is covered: (K + 1/2) beta0 > C_h
        assert (d.parameters.K + 0.5) * d.parameters.beta0 > 45.0
        assert d.extras["eso"]["tuning"] is None  # eps fixed here: nothing simulated
    # ... but the paper's M_4 = 100 is below sup |F| over the paper's own initial set
    with pytest.warns(ZihWarning):
        b = eso_bounds_of(build_problem(PAPER_K10))
    assert b.below_initial[-1]


@pytest.mark.parametrize("eps", [0.01, 0.001])
def test_paper_k10_with_paper_M_does_not_reach_consensus(eps):
    # Horizon 8 s: with M_4 = 100 below |F| near the consensus value, the estimate of F is
    # saturated after the transient (t >= 2 s) and F - M_4 is left uncompensated; that
    # shows in the first seconds (it needs no communication, so the DoS pattern does not
    # delay it). The runs diverge at ~14 s (docs/paper-va.md), which a fast test skips.
    res, why, _resid, eso = _mc(
        PAPER_K10, _paper(10), eps, PAPER_M, 8.0, label="paper K=10, paper M"
    )
    assert all(why)  # no run succeeds
    for r in res:
        assert r.stats["eso_saturation_count_after_transient"] > 0  # the mechanism
    # the observer itself is fine for the chain states while it is not saturated:
    # its error on rho_1 is O(eps^(r+1)) small, the failure is the saturation of F
    assert eso[0] < SIGMA


def test_paper_k1_with_paper_M_does_not_reach_consensus():
    # Horizon 8 s: the same saturation of the F estimate as for K = 10 (it happens during
    # DoS too, since the compensation -rho_bar_4 acts locally).
    res, why, _resid, _eso = _mc(
        PAPER_K1, _paper(1), 0.01, PAPER_M, 8.0, label="paper K=1, paper M"
    )
    assert all(why)
    assert all(r.stats["eso_saturation_count_after_transient"] > 0 for r in res)


@pytest.fixture(scope="module")
def design_k10():
    table, d = _untuned(DESIGN_K10)
    return build_problem(table), d


def test_smaller_eps_gives_smaller_errors(design_k10):
    # Horizon 150 s: under ~90 % DoS about 300 of the 3000 attempts succeed; with
    # gamma1 = 0.923 the scaling function reaches its floor sqrt(eps) after ~100
    # successful attempts, and the residual error settles well before 150 s.
    # The paper: "smaller eps leads to smaller residual consensus error"; Proposition 1:
    # the ESO error after the transient is O(eps^(r+2-j)). Both are checked on the same
    # runs (same initial states and DoS patterns).
    problem, design = design_k10
    M = list(eso_bounds_of(problem, warn=False).M)
    out = {}
    for eps in (3e-4, 1e-4):
        out[eps] = _mc(DESIGN_K10, design.parameters, eps, M, 150.0, label="toolbox K=10 design")
    (_, _, r_big, e_big), (res, why, r_small, e_small) = out[3e-4], out[1e-4]
    assert all(math.isfinite(v) for v in r_big + r_small)
    assert max(r_small) < max(r_big)
    assert np.median(r_small) < np.median(r_big)
    assert np.all(e_small < e_big)
    # eps = 1e-4, the eps the shipped spec's tuning chooses (the slow test re-runs it):
    # practical consensus, no quantizer saturation, the chain states estimated within sigma
    assert not any(why)
    assert max(r_small) <= SIGMA
    assert max(e_small[:-1]) <= SIGMA
    assert all(r.stats["quantizer_saturations"] == 0 for r in res)


def test_toolbox_k1_design_no_quantizer_saturation_early():
    # Horizon 20 s: the quantizer's critical attempts are the first successful ones
    # (argument h_bar_i(v_1 T) / beta0); consensus itself takes ~600 s at ~95 % DoS
    # (see the slow test), so only the early properties are checked here.
    table, design = _untuned(DESIGN_K1, 3e-4)
    problem = build_problem(table)
    M = list(eso_bounds_of(problem, warn=False).M)
    res, _why, _resid, eso = _mc(
        table, design.parameters, 3e-4, M, 20.0, runs=3, label="toolbox K=1 design (early)"
    )
    for r in res:
        assert r.status == "ok"
        assert r.stats["quantizer_saturations"] == 0
        assert r.stats["eso_saturation_count_after_transient"] == 0
    assert max(eso[:-1]) <= SIGMA


def test_beta0_from_28_alone_saturates_the_2bit_quantizer_at_the_corner():
    """(28) alone gives beta0 = 1.01 x 17.255 for the K = 1 design's c and gamma1, but the first
    quantized argument is h_bar_i(v_1 T) / beta0 with h_bar ~ h after the ESO transient,
    and h_i(0) reaches C_h = 45 > 1.5 beta0 at the corner rho(0) = (5, 5, 5) of the
    initial set. zihdesign's certificate and synthesis add beta0 (K + 1/2) > C_h."""
    from dataclasses import replace

    from zihdesign.theorems import certify

    table, d = _untuned(DESIGN_K1)
    shipped = d.parameters
    c, g, K, T = shipped.c, shipped.gamma1, shipped.K, shipped.T
    lam2, lamN, C_h = d.spectrum.lambda2, d.spectrum.lambda_max, 45.0
    rho_h = 1 - c * T * lam2  # Lemma 2, c < 2 / (T (lambda2 + lambda_N))
    beta28 = 1.01 * max(
        2 * c * T * lamN * C_h / (g * (K + 0.5)), 4 * C_h * g * (g - rho_h) / (c * T * lamN)
    )
    only28 = replace(shipped, beta0=beta28)
    assert (K + 0.5) * only28.beta0 < C_h  # (28) does not cover attempt 1
    assert not certify(only28, d.spectrum, theorem="2").certified
    assert (K + 0.5) * shipped.beta0 > C_h
    rng = np.random.default_rng(3)
    states = rng.uniform(0, 5, (5, 4))
    states[0] = 5.0  # agent 1 at the corner: h_1(0) = 4*5 + 4*5 + 5 = 45
    table["initial"] = {"coordinates": "normal-form", "states": states.tolist()}
    problem = build_problem(table)
    M = list(eso_bounds_of(problem, warn=False).M)
    # Horizon 2 s: only the first successful attempts matter here.
    for p, label in ((only28, "beta0 from (28) only"), (shipped, "synthesized beta0")):
        (r,), _, _, _ = _mc(table, p, 1e-4, M, 2.0, runs=1, label=f"K=1 corner, {label}")
        first = int(np.flatnonzero(r.success[1:])[0]) + 1  # first successful attempt
        k = int(np.flatnonzero(r.k == first)[0])
        arg = float(np.max(np.abs(r.h_bar[k]))) / p.beta0  # chi(0) = 0
        if p is only28:
            assert arg > p.K + 0.5
            assert r.stats["quantizer_saturations"] >= 1
        else:
            assert arg <= p.K + 0.5
            assert r.stats["quantizer_saturations"] == 0


# ------------------------------------------------------------------------------ slow
def _rate(why):
    return sum(not w for w in why) / len(why)


@pytest.mark.slow
def test_va_k10_monte_carlo_paper_versus_tuned_design():
    # design() runs the full Remark-3 tuning of the shipped spec (8 runs, 150 s); then a
    # fresh Monte-Carlo (seed 5, 8 runs, 150 s) of the tuned design beside the paper's M
    # and eps. Horizon 150 s as in test_smaller_eps_gives_smaller_errors.
    problem = build_problem(DESIGN_K10)
    design = z.design(DESIGN_K10)
    eso = design.extras["eso"]
    tu = eso["tuning"]
    trials = [(t["eps"], t["successes"], t["runs"]) for t in tu["trials"]]
    print("\n[V-A] K=10 tuning:", trials, "chosen", tu["chosen"], "M", eso["M"])
    assert tu["chosen"] is not None
    grid = sorted(problem.spec.tuning.eps_grid, reverse=True)
    assert tu["chosen"] in grid
    assert all(t["successes"] < t["runs"] for t in tu["trials"] if t["eps"] > tu["chosen"])
    _, why_t, _, _ = _mc(
        DESIGN_K10,
        design.parameters,
        eso["eps"],
        eso["M"],
        150.0,
        runs=8,
        seed=5,
        label="toolbox K=10 (fresh runs)",
    )
    rates = {"toolbox": _rate(why_t)}
    for eps in (0.01, 0.001):
        _, why_p, _, _ = _mc(
            PAPER_K10,
            _paper(10),
            eps,
            PAPER_M,
            150.0,
            runs=8,
            seed=5,
            label="paper K=10 (fresh runs)",
        )
        rates[eps] = _rate(why_p)
    print("\n[V-A] K=10 Monte-Carlo success rates:", rates)
    assert rates["toolbox"] > max(rates[0.01], rates[0.001])
    assert rates["toolbox"] >= 0.75


@pytest.mark.slow
def test_va_k1_monte_carlo_paper_versus_tuned_design():
    # Horizon 3000 s: with gamma1 = 0.99175 and ~5 % successful attempts the scaling
    # function needs several hundred seconds to reach sqrt(eps); the paper's
    # gamma1 = 0.9975 needs about twice as long.
    design = z.design(DESIGN_K1)  # tunes eps
    eso = design.extras["eso"]
    trials = [(t["eps"], t["successes"], t["runs"]) for t in eso["tuning"]["trials"]]
    print("\n[V-A] K=1 tuning:", trials, "M", eso["M"])
    assert eso["tuning"]["chosen"] is not None
    _, why_t, _, _ = _mc(
        DESIGN_K1,
        design.parameters,
        eso["eps"],
        eso["M"],
        3000.0,
        runs=8,
        seed=5,
        label="toolbox K=1 (fresh runs)",
    )
    _, why_p, _, _ = _mc(
        PAPER_K1, _paper(1), 0.01, PAPER_M, 3000.0, runs=8, seed=5, label="paper K=1 (fresh runs)"
    )
    print("\n[V-A] K=1 Monte-Carlo success rates: toolbox", _rate(why_t), "paper", _rate(why_p))
    assert _rate(why_t) > _rate(why_p)
    assert _rate(why_t) >= 0.75

"""Section V-B reproduced end to end (the AUVs of (131), Figs. 5 and 6), and the verification CLI."""

import json
import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

import zihdesign as z
from zihdesign.cli import app

runner = CliRunner()
# (127) with k = (-0.25, 0): x* = (4/3) h*, h* = mean_i(-0.25 x_i1 + x_i3) = 100.05 (Sec. V-B)
PAPER_FINAL = 133.40


def ex(examples_dir, name):
    return os.path.join(examples_dir, name)


def test_vb_k1600_ten_failures_reaches_eq127(examples_dir):
    v = z.simulate(ex(examples_dir, "paper_vb_k1600.toml"))
    s = z.sim.run_figures(v.summary())  # run 0 of simulation.json's per-run lists
    assert s["dos_fraction"] == pytest.approx(10 / 200)
    assert np.allclose(s["final_mean_state"], PAPER_FINAL, atol=5e-3)
    assert np.allclose(s["predicted_consensus_state"], PAPER_FINAL, atol=5e-3)
    assert s["consensus_reached"] and s["quantizer_saturations"] == 0


def test_vb_k1600_under_95_percent_dos(examples_dir):
    spec = z.load_spec(ex(examples_dir, "paper_vb_k1600.toml"))
    spec = spec.model_copy(
        update={"dos": {"model": "sustained", "attack": [0, 95], "free": [0, 5], "seed": 2}}
    )
    v = z.simulate(spec, steps=4000)
    s = z.sim.run_figures(v.summary())  # run 0 of simulation.json's per-run lists
    assert s["dos_fraction"] > 0.9
    assert np.allclose(s["final_mean_state"], PAPER_FINAL, atol=5e-3)
    assert s["consensus_reached"]


def test_vb_k1_certified_design_under_95_percent_dos_never_saturates(examples_dir):
    v = z.simulate(ex(examples_dir, "auv_k1.toml"), steps=40_000)
    s = z.sim.run_figures(v.summary())  # run 0 of simulation.json's per-run lists
    assert v.design.certified
    assert s["dos_fraction"] > 0.9
    assert s["quantizer_saturations"] == 0
    assert s["max_quantizer_argument"] <= 1.5
    assert np.allclose(s["final_mean_state"], PAPER_FINAL, atol=5e-3)
    assert s["consensus_reached"]


def test_vb_k1_paper_design_not_certified_and_saturates_at_once(examples_dir):
    d = z.check(ex(examples_dir, "paper_vb_k1.toml"))
    assert not d.certified
    v = z.simulate(ex(examples_dir, "paper_vb_k1.toml"), steps=400)
    r = v.result
    # |h_3(0)| / beta0 = 190.97 / 60 > K + 1/2 = 1.5: the first delivered sample saturates
    assert r.quantizer_saturations[0] > 0
    assert r.first_saturation[0] == 1
    assert r.max_quantizer_argument[0] == pytest.approx(190.97 / 60, rel=1e-9)


def test_baseline_diverges_and_does_worse_on_the_same_attack(examples_dir):
    v = z.simulate(ex(examples_dir, "paper_vb_k1600.toml"), baseline="feng-ishii")
    ours, theirs = v.result, v.baseline
    np.testing.assert_array_equal(ours.success, theirs.success)  # exactly the same pattern
    assert np.max(np.abs(theirs.final_state)) > 1e6  # A is unstable: the states grow
    assert theirs.final_consensus_error[0] > 1e3 * ours.final_consensus_error[0]
    assert (
        v.summary()["baseline"]["bits_per_link_per_attempt"] == 3 * 12
    )  # r * ceil(log2 3201) = 3 * 12


def test_baseline_breakdown_level_near_papers_007(examples_dir):
    from zihdesign import dos_level_sweep

    sweep = dos_level_sweep(
        ex(examples_dir, "paper_vb_k1600.toml"), [0.0, 0.04, 0.1, 0.2], runs=20, steps=200
    )
    # Remark 8: -ln(0.9) / (ln 4.8 - ln 0.9) = 0.0629
    assert sweep.theoretical_baseline_level == pytest.approx(0.0629, abs=1e-4)
    rates = {r.level: r for r in sweep.rows}
    assert rates[0.0].baseline_consensus_rate == 1.0 and rates[0.04].baseline_consensus_rate == 1.0
    assert rates[0.2].baseline_consensus_rate == 0.0
    assert all(r.zih_consensus_rate == 1.0 for r in sweep.rows)
    assert 0.04 < sweep.breakdown("baseline") <= 0.2


def test_cli_simulate_outputs(tmp_path, examples_dir):
    out = tmp_path / "sim"
    res = runner.invoke(
        app,
        [
            "simulate",
            ex(examples_dir, "paper_vb_k1600.toml"),
            "-o",
            str(out),
            "--baseline",
            "feng-ishii",
        ],
    )
    assert res.exit_code == 0, res.output
    s = json.loads((out / "simulation.json").read_text())
    for key in (
        "attempts",
        "successful_transmissions",
        "dos_fraction",
        "max_consecutive_losses",
        "quantizer_saturations",
        "max_quantizer_argument",
        "final_consensus_error",
        "final_mean_state",
        "predicted_consensus_state",
        "bits_per_link_per_attempt",
        "consensus_reached",
        "consensus_tolerance",
    ):
        assert key in s and key in s["baseline"], key
    assert (out / "trajectories.npz").stat().st_size > 0
    assert (out / "consensus.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_monte_carlo_from_box(tmp_path, examples_dir):
    text = open(ex(examples_dir, "auv_k1.toml")).read()
    text = text.replace(
        "[initial]\nstates", "[initial]\nbox = [[0, 200], [0, 200], [0, 200]]\n#states"
    )
    text = text.replace("          [71.21", "#          [71.21")
    spec = tmp_path / "mc.toml"
    spec.write_text(text)
    res = runner.invoke(
        app,
        [
            "simulate",
            str(spec),
            "-o",
            str(tmp_path / "mc"),
            "--runs",
            "20",
            "--seed",
            "3",
            "--steps",
            "2000",
        ],
    )
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "mc" / "simulation.json").read_text())
    assert s["runs"] == 20 and len(s["final_consensus_error"]) == 20
    assert s["aggregate"]["runs_with_saturation"] == 0  # certified for the box's exact C_h


def test_design_verify_puts_summary_in_design_json(tmp_path, examples_dir):
    res = runner.invoke(
        app, ["design", ex(examples_dir, "design_vb_k1600.toml"), "-o", str(tmp_path), "--verify"]
    )
    assert res.exit_code == 0, res.output
    d = json.loads((tmp_path / "design.json").read_text())
    assert d["verification"]["runs"] == 1  # simulation.json's one shape: lists of one run
    assert d["verification"]["consensus_reached"] == [True]
    assert d["verification"]["quantizer_saturations"] == [0]


BAD = [
    ('[dos]\nmodel = "laser"\n', "dos.model"),
    ('[plant]\ntype = "linear"\nA = [[1, 0], [0, 1]]\nB = [1, 0]\n', "rank"),
    ('[plant]\ntype = "linear"\nA = [[0, 1], [1, 0]]\nB = [[1, 0], [0, 1]]\n', "multi-input"),
    ('[plant]\ntype = "linear"\nA = [[0, 1, 0], [1, 0, 0]]\nB = [0, 1]\n', "plant.A"),
    ('[plant]\ntype = "quantum"\n', "plant.type"),
]


@pytest.mark.parametrize("extra, message", BAD)
def test_bad_linear_input_through_cli(tmp_path, extra, message):
    base = (
        "[graph]\nedges = [[1, 2], [2, 3]]\n[network]\nT = 1.0\nK = 1\n"
        "[initial]\nC_h = 10\n[design]\n"
    )
    if extra.startswith("[plant]"):
        base = base.replace("[design]\n", extra + "[design]\n")
    else:
        base = base + "k = [0.1]\n" + extra
    p = tmp_path / "s.toml"
    p.write_text(base)
    res = runner.invoke(app, ["simulate", str(p), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output


def test_invalid_k_lists_eigenvalues(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(
        '[graph]\nedges = [[1, 2]]\n[network]\nT = 1.0\nK = 1\n[plant]\ntype = "linear"\n'
        "A = [[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]]\nB = [0, 0, 1]\n"
        "[initial]\nC_h = 10\n[design]\nk = [1.0, 0.0]\n"
    )
    res = runner.invoke(app, ["design", str(p)])
    assert res.exit_code == 2 and "design.k" in res.output and "eigenvalues" in res.output


@given(st.integers(2, 40), st.integers(0, 2**31 - 1), st.integers(1, 4))
def test_certified_design_never_saturates_under_bounded_losses(omega, seed, K):
    """Theorem 3 on many seeded patterns with at most Omega consecutive losses."""
    from zihdesign.dos import BoundedLosses
    from zihdesign.sim import simulate_zih_linear

    rng = np.random.default_rng(seed)
    spec = {
        "graph": {"family": "ring", "n": 6},
        "network": {"T": 1.0, "K": K},
        "plant": {
            "type": "linear",
            "A": [[0, 1, 0], [0, 0, 1], [0.216, -1.502, 2.286]],
            "B": [0, 0, 1],
        },
        "initial": {"box": [[-50, 50], [-50, 50], [-50, 50]]},
        "design": {"theorem": "3"},
    }
    d = z.design(spec)
    assert d.certified
    problem = z.build_problem(spec)
    x0 = problem.initial.draw(6, 8, rng)
    success = BoundedLosses(omega, mode="random", p=0.9).sample_batch(8, 600, T=1.0, rng=rng)
    p = d.parameters
    r = simulate_zih_linear(
        problem.canonical,
        p.k,
        problem.graph.laplacian,
        x0_user=x0,
        success=success,
        T=p.T,
        c=p.c,
        gamma1=p.gamma1,
        one_minus_gamma1=p.one_minus_gamma1,
        beta0=p.beta0,
        K=p.K,
        record="summary",
    )
    assert np.all(r.quantizer_saturations == 0)


def test_empirical_margins_k1_beta0_is_tight(examples_dir):
    """K = 1: (134)'s C_h/(K + 1/2) is exact, so any smaller beta0 saturates at once."""
    from zihdesign import empirical_margins

    m = empirical_margins(ex(examples_dir, "auv_k1.toml"), beta0_factors=(1.0, 0.99),
                          rate_factors=(1.0,), runs=2, steps=300)
    rows = {(r.knob, r.factor): r for r in m.rows}
    assert rows[("beta0", 1.0)].certified and rows[("beta0", 1.0)].saturation_rate == 0.0
    assert not rows[("beta0", 0.99)].certified and rows[("beta0", 0.99)].saturation_rate == 1.0
    assert m.to_dict()["rows"][0]["knob"] == "beta0"

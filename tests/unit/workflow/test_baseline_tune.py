"""Issue 16 items 2-4: a tuned Feng-Ishii baseline, equal bits, the three-way sweep.

Independent checks: the equal-bits K by a literal search over K with the bit count
written out as an integer (``(2K).bit_length()`` is ``ceil(log2(2K + 1))``); the tuned
point's final error by a literal re-run of simulate_feng_ishii with the chosen
parameters on the burst pattern written out by hand; the placed gain by the
characteristic polynomial of A - lambda B Kc against the requested poles.
"""

from __future__ import annotations

import json
from html import unescape
from pathlib import Path

import numpy as np
import pytest
from paper_data import A_AUV, B_AUV, KC_AUV, X0_AUV

import zihdesign as z
from zihdesign.errors import SimulationError, SpecError
from zihdesign.sim import simulate_feng_ishii
from zihdesign.workflow import (
    BaselinePoint,
    BaselineTuning,
    DosSweep,
    dos_level_sweep,
    equal_bits_K,
    place_baseline_gain,
)

EX = Path(__file__).resolve().parents[3] / "examples"
BURSTS = EX / "auv_bursts.toml"


def star(n: int = 5) -> np.ndarray:
    lap = np.zeros((n, n))
    lap[0, 1:] = lap[1:, 0] = -1.0
    np.fill_diagonal(lap, -lap.sum(axis=1))
    return lap


def burst_pattern(steps: int) -> np.ndarray:
    """Attempts 25 j .. 25 j + 3 lost, attempt 0 delivered: written out, not the model."""
    s = np.ones(steps + 1, dtype=bool)
    for k in range(1, steps + 1):
        if k % 25 < 4:
            s[k] = False
    return s


def small_grid(**tune) -> dict:
    t = z.load_spec(BURSTS).model_dump(exclude_none=True)
    t["baseline"]["tune"] = {"gamma2": [1.2, 4.8], "K": [50, 1600], "runs": 1, **tune}
    return t


# ---------------------------------------------------------------------- equal bits
def test_equal_bits_K_against_a_literal_search():
    for r in (1, 2, 3, 4):
        for bits in range(2 * r, 40):
            want = max(K for K in range(1, 2**13) if r * (2 * K).bit_length() <= bits) \
                if bits // r <= 13 else None
            if want is not None:
                assert equal_bits_K(bits, r) == want, (bits, r)
    assert equal_bits_K(12, 3) == 7  # 3 x 4 bits; K = 8 needs 5 bits per component
    with pytest.raises(SimulationError) as e:
        equal_bits_K(2, 3)  # zihdesign's K = 1: 2 bits, the baseline needs 6
    assert e.value.field == "equal_bits" and "6 in all" in str(e.value)


def test_simulate_at_equal_bits_reports_both_schemes_bits(tmp_path):
    v = z.simulate(EX / "design_vb_k1600.toml", baseline="feng-ishii", equal_bits=True)
    s = v.summary().to_dict()
    # zihdesign K = 1600: ceil(log2(3201)) = 12 bits; the baseline 3 x ceil(log2(15))
    assert s["bits"] == {"equal_bits": True, "zih": 12, "baseline": 12, "baseline_K": 7}
    assert s["bits_per_link_per_attempt"] == [12] or s["bits_per_link_per_attempt"] == 12
    assert s["baseline"]["bits_per_link_per_attempt"] in ([12], 12)
    assert v.baseline.params["K"] == 7
    assert any("bits per link per attempt (equal bits): zihdesign 12, baseline 12 (K = 7)"
               in line for line in v.summary().lines)
    with pytest.raises(SimulationError) as e:  # K = 1: nothing fits
        z.simulate(EX / "auv_k1.toml", equal_bits=True, steps=50)
    assert e.value.field == "equal_bits"


# ---------------------------------------------------------------------- the spec table
@pytest.mark.parametrize(("tune", "field"), [
    ({"gamma2": [1.5, 1.0]}, "baseline.tune.gamma2"),
    ({"K": [0]}, "baseline.tune.K"),
    ({"Kc_poles": [[0.2, 0.2, 0.3]]}, "baseline.tune.Kc_poles[0]"),
    ({"Kc_poles": [[0.1, 0.2, 0.3], [0.2, 1.5, 0.3]]}, "baseline.tune.Kc_poles[1]"),
    ({"runs": 0}, "baseline.tune.runs"),
    ({"min_rate": 0.0}, "baseline.tune.min_rate"),
    ({"gamma2": [1.01 + i / 100 for i in range(200)], "K": list(range(1, 9))},
     "baseline.tune.gamma2"),
    ({"bogus": 1}, "baseline.tune.bogus"),
])
def test_bad_tune_tables_are_refused_naming_the_field(tune, field):
    t = small_grid()
    t["baseline"]["tune"] = tune
    with pytest.raises(SpecError) as e:
        z.tune_baseline(t)
    assert e.value.field == field


def test_the_work_bound_is_checked_before_anything_runs():
    t = small_grid(runs=1000, steps=2_000_000)
    with pytest.raises(SimulationError) as e:
        z.tune_baseline(t)
    assert e.value.field == "baseline.tune.runs" and "agent-attempts" in str(e.value)


def test_a_pole_set_of_the_wrong_length_is_refused():
    t = small_grid(Kc_poles=[[0.1, 0.2]])
    with pytest.raises(SpecError) as e:
        z.tune_baseline(t)
    assert e.value.field == "baseline.tune.Kc_poles"


# ---------------------------------------------------------------------- the search
def test_tuning_finds_what_the_paper_values_miss_and_a_rerun_agrees():
    t = z.tune_baseline(small_grid())
    assert isinstance(t, BaselineTuning) and len(t.points) == 4
    by = {(p.gamma2, p.K): p for p in t.points}
    assert not by[(4.8, 1600)].counts  # the paper's values: no consensus under bursts
    best = t.best_point
    # every point re-run literally on the hand pattern; counted and ranked by hand
    # (no consensus, saturation or divergence -> does not count; then smallest error,
    # fewer bits, smaller gamma2), independently of the search's own ranking
    errs, cnt = {}, {}
    for (g2, K), pt in by.items():
        r = simulate_feng_ishii(A_AUV, B_AUV, star(), Kc=KC_AUV, gamma1=0.9, gamma2=g2,
                                beta0=100.0, K=K, success=burst_pattern(t.steps), x0=X0_AUV,
                                record="summary", consensus_tolerance=t.consensus_tolerance)
        errs[g2, K] = float(r.final_consensus_error[0])
        cnt[g2, K] = bool(r.consensus_reached[0]) and int(r.quantizer_saturations[0]) == 0 \
            and int(r.diverged_at[0]) < 0
        assert pt.median_final_consensus_error == pytest.approx(errs[g2, K], rel=1e-12)
        assert pt.counts == cnt[g2, K], (g2, K)
    ranked = sorted((k for k in by if cnt[k]),
                    key=lambda k: (errs[k], 3 * (2 * k[1]).bit_length(), k[0]))
    assert (best.gamma2, best.K) == ranked[0] == (1.2, 1600)
    ru = t.points[t.runner_up] if t.runner_up is not None else None
    assert (ranked[1] if len(ranked) > 1 else None) == (ru and (ru.gamma2, ru.K))
    # a literal re-run of the baseline with the chosen parameters, on the hand pattern
    res = simulate_feng_ishii(A_AUV, B_AUV, star(), Kc=KC_AUV, gamma1=0.9, gamma2=1.2,
                              beta0=100.0, K=1600, success=burst_pattern(t.steps), x0=X0_AUV,
                              record="summary")
    assert best.median_final_consensus_error == pytest.approx(
        float(res.final_consensus_error[0]), rel=1e-12)
    assert best.median_final_consensus_error < t.consensus_tolerance
    assert best.bits_per_link_per_attempt == 3 * (2 * 1600).bit_length() == 36
    paper = simulate_feng_ishii(A_AUV, B_AUV, star(), Kc=KC_AUV, gamma1=0.9, gamma2=4.8,
                                beta0=100.0, K=1600, success=burst_pattern(t.steps),
                                x0=X0_AUV, record="summary")
    assert by[(4.8, 1600)].median_final_consensus_error == pytest.approx(
        float(paper.final_consensus_error[0]), rel=1e-12)
    assert float(paper.final_consensus_error[0]) > 1.0
    # JSON round trip, repr, lines, the [baseline] table of the best point
    back = BaselineTuning.from_dict(json.loads(json.dumps(t.to_dict())))
    assert back == t
    assert BaselinePoint.from_dict(best.to_dict()) == best
    assert "best: gamma2=1.2, K=1600" in repr(t)
    assert t.lines()[1].startswith("  best:      gamma2 = 1.2, K = 1600 (36 bits)")
    assert t.baseline_table() == {"scheme": "feng-ishii", "Kc": list(KC_AUV), "gamma1": 0.9,
                                  "gamma2": 1.2, "beta0": 100.0, "K": 1600}


def test_the_default_gamma2_axis_starts_just_above_rho_of_A():
    t = small_grid()
    del t["baseline"]["tune"]["gamma2"]
    tun = z.tune_baseline(t)
    rho = max(abs(np.roots([1.0, -2.286, 1.502, -0.216])))  # A is a companion matrix
    g2 = sorted({p.gamma2 for p in tun.points})
    assert tun.spectral_radius == pytest.approx(rho, rel=1e-12)
    assert rho < g2[0] < 1.05 * rho and len(g2) == 8


def test_no_counting_point_is_reported_and_refused_as_a_table():
    t = z.tune_baseline(small_grid(gamma2=[4.8], K=[50]))
    assert t.best is None and t.runner_up is None and "  best:      none" in t.lines()
    with pytest.raises(SimulationError) as e:
        t.baseline_table()
    assert e.value.field == "baseline.tune"


def test_a_placed_gain_has_the_requested_poles():
    poles = [0.3, 0.4, 0.5]
    kc, worst, lam = place_baseline_gain(A_AUV, B_AUV, [1.0, 5.0], poles)
    assert lam in (1.0, 3.0, 5.0)  # lambda2, lambda_N or their midpoint
    # companion form: the last row of A - lam B Kc is [0.216, -1.502, 2.286] - lam Kc
    row = np.array([0.216, -1.502, 2.286]) - lam * kc
    got = np.sort(np.roots([1.0, -row[2], -row[1], -row[0]]).real)
    assert np.allclose(got, poles, atol=1e-9)
    radii = [max(abs(np.linalg.eigvals(A_AUV - m * np.outer(B_AUV, kc)))) for m in (1.0, 5.0)]
    assert worst == pytest.approx(max(radii), rel=1e-12)


def test_parallel_points_match_in_process(tmp_path):
    pytest.importorskip("distributed")
    a = z.tune_baseline(small_grid())
    b = z.tune_baseline(small_grid(), workers=2)
    assert a == b


def test_the_plot_marks_the_best_point():
    import matplotlib

    matplotlib.use("Agg")
    t = z.tune_baseline(small_grid())
    p = t.plot()
    labels = [h.get_label() for h in p.axes[0, 0].get_legend().legend_handles]
    assert any(lab.startswith("best: gamma2 = 1.2, K = 1600") for lab in labels)
    p.close()


# ---------------------------------------------------------------------- done when
def test_done_when_cli_tunes_a_baseline_that_survives_the_bursts(tmp_path, capsys):
    """Issue 16: bursts of 4 losses every 25 attempts; the paper's parameters fail, the
    tuned baseline reaches consensus; simulation.json holds both blocks."""
    from zihdesign.cli._app import main

    with pytest.raises(SystemExit) as e:
        main(["simulate", str(BURSTS), "--baseline", "feng-ishii", "--tune-baseline",
              "-o", str(tmp_path / "o")])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "tuned baseline feng-ishii: final consensus error" in out
    s = json.loads((tmp_path / "o" / "simulation.json").read_text())
    assert s["baseline"]["consensus_reached"] == [False]
    tb = s["baseline_tuned"]
    assert tb["consensus_reached"] == [True] and tb["quantizer_saturations"] == [0]
    assert set(s["baseline"]) <= set(tb)  # the same summary keys, plus the choice
    p = tb["parameters"]
    assert p["gamma2"] < 4.8 and p["gamma1"] == 0.9
    res = simulate_feng_ishii(A_AUV, B_AUV, star(), Kc=p["Kc"], gamma1=p["gamma1"],
                              gamma2=p["gamma2"], beta0=p["beta0"], K=p["K"],
                              success=burst_pattern(400), x0=X0_AUV, record="summary")
    assert tb["final_consensus_error"][0] == pytest.approx(
        float(res.final_consensus_error[0]), rel=1e-12)
    tuning = BaselineTuning.from_dict(tb["tuning"])
    assert tuning.best_point.table(tuning.gamma1, tuning.beta0) == p
    assert s["bits"]["baseline"] == 36 and s["bits"]["baseline_tuned"] == 3 * (
        2 * p["K"]).bit_length()
    # the saved set loads back with both blocks
    saved = z.Verification.load(tmp_path / "o")
    assert saved.summary["baseline_tuned"]["parameters"] == p


# ---------------------------------------------------------------------- the sweep
def test_the_sweep_runs_the_tuned_baseline_side_by_side():
    levels = [0.0, 0.1]
    same = dos_level_sweep(EX / "paper_vb_k1600.toml", levels, runs=3, steps=120,
                           tuned={"gamma2": 4.8, "K": 1600, "Kc": list(KC_AUV)})
    for r in same.rows:  # the table's own parameters as "tuned": the same figures
        assert r.tuned_consensus_rate is not None
        assert r.tuned_consensus_rate == r.baseline_consensus_rate
        assert r.tuned_median_relative_error == r.baseline_median_relative_error
    assert (same.zih_bits, same.baseline_bits, same.tuned_bits) == (12, 36, 36)
    eq = dos_level_sweep(EX / "paper_vb_k1600.toml", levels, runs=3, steps=120,
                         tuned={"gamma2": 1.2}, equal_bits=True)
    assert eq.equal_bits and (eq.zih_bits, eq.baseline_bits, eq.tuned_bits) == (12, 12, 12)
    assert eq.tuned["K"] == 7 and eq.tuned["gamma2"] == 1.2
    assert all(r.tuned_consensus_rate is not None for r in eq.rows)
    back = DosSweep.from_dict(json.loads(json.dumps(eq.to_dict())))
    assert back == eq
    old = {k: v for k, v in same.to_dict().items()
           if k not in ("zih_bits", "baseline_bits", "tuned_bits", "equal_bits", "tuned",
                        "theoretical_tuned_level", "tuned_breakdown")}
    old["rows"] = [{k: v for k, v in r.items() if not k.startswith("tuned")}
                   for r in old["rows"]]
    assert DosSweep.from_dict(old).rows[0].tuned_consensus_rate is None
    with pytest.raises(SimulationError) as e:
        dos_level_sweep(EX / "paper_vb_k1600.toml", levels, runs=1, steps=10,
                        tuned={"gamma2": 0.5})
    assert e.value.field == "tuned"


# ---------------------------------------------------------------------- the report
def test_the_report_compares_with_the_tuned_baseline_and_says_so():
    from zihdesign.report import build_report

    spec = small_grid()
    v = z.simulate(spec, tune_baseline=True)
    assert v.baseline_tuned is not None and v.baseline_tuning.best_point.gamma2 == 1.2
    one = z.sim.run_figures(v.summary())  # run 0 of the tuned block too
    assert one["baseline_tuned"]["final_consensus_error"] == pytest.approx(
        float(v.baseline_tuned.final_consensus_error[0]))
    html = unescape(build_report(v.design, verification=v).html)
    assert "tuned under this attack (γ₂ = 1.2, K = 1600" in html
    assert "Bits per link and attempt: ours 12, the baseline's 36" in html
    plain = unescape(build_report(v.design,
                                  verification=z.simulate(spec, baseline="feng-ishii")).html)
    assert "the [baseline] table's parameters" in plain and "tuned under" not in plain


# ---------------------------------------------------------------------- random attacks
def test_a_random_attack_is_a_campaign_of_seeded_runs_per_point():
    t = small_grid(gamma2=[1.2, 2.0, 4.8], K=[1600], runs=6, min_rate=0.8, steps=300)
    t["dos"] = {"model": "bernoulli", "p": 0.05, "seed": 11}
    tun = z.tune_baseline(t)
    assert tun.runs == 6 and tun.dos_seed == 11
    # the same patterns, drawn here from the documented stream, run one by one
    S = z.dos.Bernoulli(0.05).sample_batch(6, 301, T=1.0, rng=np.random.default_rng([11, 0]))
    for p in tun.points:
        ok = []
        for run in range(6):
            res = simulate_feng_ishii(A_AUV, B_AUV, star(), Kc=KC_AUV, gamma1=0.9,
                                      gamma2=p.gamma2, beta0=100.0, K=1600, success=S[run],
                                      x0=X0_AUV, record="summary",
                                      consensus_tolerance=tun.consensus_tolerance)
            ok.append(bool(res.consensus_reached[0]) and res.quantizer_saturations[0] == 0
                      and res.diverged_at[0] < 0)
        assert p.consensus_rate == pytest.approx(np.mean(ok))
        assert p.counts == (np.mean(ok) >= 0.8)
    # a stated fraction, not all runs: 5 of 6 runs count at min_rate 0.8
    assert any(0 < p.consensus_rate < 1 and p.counts for p in tun.points)
    assert not all(p.counts for p in tun.points)
    # seeded: the same search again gives the same grid, on either engine
    assert z.tune_baseline(t) == tun
    assert z.tune_baseline(t, backend="numpy") == tun


def test_tuning_needs_a_linear_plant_and_a_baseline_table():
    t = small_grid()
    del t["baseline"]
    with pytest.raises(SpecError) as e:
        z.simulate(t, tune_baseline=True, steps=20)
    assert e.value.field == "baseline"


def test_the_sweep_plot_labels_bits_and_marks_both_bounds():
    import matplotlib

    matplotlib.use("Agg")
    s = dos_level_sweep(EX / "paper_vb_k1600.toml", [0.0, 0.1], runs=2, steps=60,
                        tuned={"gamma2": 1.2}, equal_bits=True)
    p = s.plot()
    labels = [h.get_label() for h in p.axes[0, 0].get_legend().legend_handles]
    assert "zooming-in and holding (12 bits)" in labels
    assert "Feng-Ishii baseline, [baseline] table (12 bits)" in labels
    assert "Feng-Ishii baseline, tuned (gamma2 = 1.2) (12 bits)" in labels
    # Remark 8 in closed form: -ln gamma1 / (ln gamma2 - ln gamma1)
    r8 = -np.log(0.9) / (np.log(1.2) - np.log(0.9))
    assert f"Remark 8 bound, tuned ({r8:.3g})" in labels
    assert "paper's observed breakdown (~0.07)" in labels
    p.close()

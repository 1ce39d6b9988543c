"""campaign_summary: Wilson intervals against closed forms and scipy, counts and quantiles
against literal loops over seeded rows, the printed lines and the figure's data."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from campaign_data import auv_campaign_spec

from zihdesign.errors import SimulationError, SpecError
from zihdesign.workflow._campaign_summary import (
    PAPER_BASELINE_BREAKDOWN,
    WILSON_Z,
    campaign_summary,
    plot_summary,
    summary_lines,
    wilson_interval,
)


def _literal_wilson(k, n, z=WILSON_Z):
    # the score interval solved as the roots of (p - phat)^2 = z^2 p (1 - p) / n
    phat = k / n
    a = 1 + z * z / n
    b = -(2 * phat + z * z / n)
    c = phat * phat
    disc = math.sqrt(b * b - 4 * a * c)
    return (-b - disc) / (2 * a), (-b + disc) / (2 * a)


def test_z_is_the_normal_975_quantile():
    assert 0.5 * math.erfc(-WILSON_Z / math.sqrt(2)) == pytest.approx(0.975, abs=1e-15)


@pytest.mark.parametrize(("k", "n"), [(0, 1), (0, 10), (3, 10), (7, 10), (10, 10), (512, 1000),
                                      (1, 10000)])
def test_wilson_equals_the_quadratic_roots_and_scipy(k, n):
    lo, hi = wilson_interval(k, n)
    want = _literal_wilson(k, n)
    assert (lo, hi) == pytest.approx(want, abs=1e-14)
    stats = pytest.importorskip("scipy.stats")
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert (lo, hi) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_wilson_closed_forms_at_the_ends():
    z2 = WILSON_Z ** 2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)), abs=1e-15)
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0), abs=1e-15)
    # 0 of 1,000 runs: the docstring's [0, 0.0038]
    assert wilson_interval(0, 1000)[1] == pytest.approx(0.00383, abs=1e-5)
    with pytest.raises(SimulationError):
        wilson_interval(3, 2)
    with pytest.raises(SimulationError):
        wilson_interval(0, 0)


def _pts(values):
    return [{"point_id": i, "values": v, "certified": True} for i, v in enumerate(values)]


def _rows(seed=4, points=3, runs=50, baseline=True, attempts=True):
    rng = np.random.default_rng(seed)
    n = points * runs
    d = {
        "run": np.arange(n),
        "point_id": np.repeat(np.arange(points), runs),
        "consensus_reached": rng.random(n) < 0.8,
        "saturations": rng.integers(0, 3, n) * (rng.random(n) < 0.3),
        "final_consensus_error": rng.exponential(1e-3, n),
    }
    d["final_consensus_error"][::17] = np.inf  # diverged runs
    if attempts:
        d["attempts_to_consensus"] = np.where(d["consensus_reached"], rng.integers(10, 500, n), -1)
        d["time_to_consensus"] = np.where(d["consensus_reached"],
                                          0.5 * d["attempts_to_consensus"], np.nan)
    if baseline:
        d["baseline_consensus_reached"] = rng.random(n) < 0.4
        d["baseline_saturations"] = rng.integers(0, 2, n)
        d["baseline_final_consensus_error"] = rng.exponential(1.0, n)
    return pd.DataFrame(d)


def test_counts_rates_and_quantiles_equal_a_literal_loop():
    rows = _rows()
    points = _pts([{"dos_level": v} for v in (0.0, 0.05, 0.1)])
    s = campaign_summary(rows, points)
    assert s["runs"] == len(rows)
    assert s["parameters"] == ["dos_level"]
    for i, e in enumerate(s["points"]):
        k = n = sat = 0
        errs, att = [], []
        for _, r in rows.iterrows():
            if r["point_id"] != i:
                continue
            n += 1
            k += bool(r["consensus_reached"])
            sat += r["saturations"] >= 1
            if math.isfinite(r["final_consensus_error"]):
                errs.append(r["final_consensus_error"])
            if r["consensus_reached"]:
                att.append(r["attempts_to_consensus"])
        z = e["zihdesign"]
        assert e["values"] == points[i]["values"] and e["runs"] == n == z["runs"]
        assert e["consensus_rate"] == z["consensus_rate"]  # the point's own is zihdesign's
        assert z["consensus"] == k and z["consensus_rate"] == k / n
        assert z["consensus_interval"] == pytest.approx(list(_literal_wilson(k, n)), abs=1e-14)
        assert z["saturation_rate"] == sat / n
        assert z["non_finite_final_errors"] == n - len(errs)
        errs.sort()
        # linear interpolation at q (n - 1), written out
        for key, q in (("q05", 0.05), ("q50", 0.5), ("q95", 0.95)):
            h = q * (len(errs) - 1)
            lo = math.floor(h)
            want = errs[lo] + (h - lo) * (errs[min(lo + 1, len(errs) - 1)] - errs[lo])
            assert z["final_consensus_error"][key] == pytest.approx(want, rel=1e-12)
        assert z["attempts_to_consensus"]["q50"] == pytest.approx(float(np.median(att)))
        att.sort()
        h = 0.95 * (len(att) - 1)
        lo = math.floor(h)
        q95 = att[lo] + (h - lo) * (att[min(lo + 1, len(att) - 1)] - att[lo])
        assert z["time_to_consensus"]["q95"] == pytest.approx(0.5 * q95, rel=1e-12)
        b = e["baseline"]
        kb = int(rows[rows.point_id == i].baseline_consensus_reached.sum())
        assert b["consensus"] == kb and b["attempts_to_consensus"] is None


def test_without_baseline_or_attempts_and_json_round_trip():
    rows = _rows(baseline=False, attempts=False)
    s = campaign_summary(rows, _pts([{"K": 1}, {"K": 2}, {"K": 3}]))
    assert all(e["baseline"] is None for e in s["points"])
    assert all(e["zihdesign"]["attempts_to_consensus"] is None for e in s["points"])
    assert json.loads(json.dumps(s)) == s
    text = str(summary_lines(s))
    assert "K = 2: 50 runs; zihdesign consensus" in text and "Wilson" in text
    assert "baseline" not in text


def test_rows_beyond_the_points_are_an_error():
    with pytest.raises(SimulationError, match="sweep points"):
        campaign_summary(_rows(points=3), _pts([{"K": 1}, {"K": 2}]))


def test_a_point_without_rows_has_no_rates():
    rows = _rows(points=1, runs=5)
    pts = _pts([{"beta0": 1e-3}, {"beta0": 5e3}])
    pts[1]["certified"] = False
    s = campaign_summary(rows, pts)
    e = s["points"][1]
    assert e["runs"] == 0 and e["consensus_rate"] is None and e["zihdesign"] is None
    assert "beta0 = 5000: not certified" in str(summary_lines(s))


def test_curve_draws_rates_and_marks_the_dos_bounds():
    import matplotlib

    matplotlib.use("Agg")
    rows = _rows()
    s = campaign_summary(rows, _pts([{"dos_level": v} for v in (0.0, 0.05, 0.1)]))
    p = plot_summary(s, baseline_bound=0.052)
    ax = p.axes[0, 0]
    zih, base = (c.lines[0] for c in ax.containers)  # errorbar containers: the data lines
    assert list(zih.get_ydata()) == [e["zihdesign"]["consensus_rate"] for e in s["points"]]
    assert list(base.get_ydata()) == [e["baseline"]["consensus_rate"] for e in s["points"]]
    vlines = [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_label().startswith(("paper", "Remark"))]
    assert PAPER_BASELINE_BREAKDOWN in vlines and 0.052 in vlines
    p.close()


def test_two_parameters_draw_one_heat_map_per_scheme():
    import matplotlib

    matplotlib.use("Agg")
    pts = [{"K": k, "T": t} for k in (1, 2) for t in (0.1, 0.2, 0.3)]
    rows = _rows(points=6, runs=10)
    s = campaign_summary(rows, _pts(pts))
    p = plot_summary(s)
    assert p.axes.shape == (1, 2)
    Z = p.axes[0, 0].get_images()[0].get_array()
    for e in s["points"]:
        r = [0.1, 0.2, 0.3].index(e["values"]["T"])
        c = [1, 2].index(e["values"]["K"])
        assert Z[r, c] == e["zihdesign"]["consensus_rate"]
    p.close()


# ---------------------------------------------------------------- on a real campaign
CAMPAIGN_SPEC = auv_campaign_spec("AUV campaign summary test", steps=150, runs=8, seed=3,
                                  chunk=4, baseline=True, sweep="{dos_level = [0.0, 0.3]}")


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    import zihdesign as z

    folder = tmp_path_factory.mktemp("campaign")
    spec = folder / "spec.toml"
    spec.write_text(CAMPAIGN_SPEC)
    out = folder / "out"
    return z.campaign(spec, out=out, workers=1, baseline="feng-ishii"), spec, out


def test_campaign_json_holds_the_summary_of_the_rows(ran):
    from zihdesign.workflow._sweep import feng_ishii_level_bound

    c, _spec, out = ran
    doc = json.loads((out / "campaign.json").read_text())
    rows = c.runs_table()
    assert doc["summary"] == json.loads(json.dumps(campaign_summary(rows, c.points)))
    assert doc["baseline_bound"] == feng_ishii_level_bound(0.9, 4.8)
    for e in doc["summary"]["points"]:
        sel = rows[rows["point_id"] == e["point_id"]]
        k = int(sel["consensus_reached"].sum())
        assert e["zihdesign"]["consensus"] == k and e["runs"] == len(sel) == 8
        assert e["zihdesign"]["consensus_interval"] == pytest.approx(
            list(_literal_wilson(k, 8)), abs=1e-14)
        assert e["baseline"]["consensus"] == int(sel["baseline_consensus_reached"].sum())
    # to_dict / from_dict / load round trip, the summary lines print the rates
    import zihdesign as z

    again = z.Campaign.from_dict(json.loads(json.dumps(c.to_dict())))
    assert again == c and z.Campaign.load(out) == c
    s = c.summary()
    assert s["points"][0]["consensus_rate"] == doc["summary"]["points"][0]["consensus_rate"]
    assert "dos_level = 0.3: 8 runs; zihdesign consensus" in str(s)


def test_campaign_plot_and_the_report_section(ran, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import zihdesign as z

    c, spec, out = ran
    p = c.plot()
    ax = p.axes[0, 0]
    zih, base = (cont.lines[0] for cont in ax.containers)
    pts = c.summary_dict()["points"]
    assert list(zih.get_xdata()) == [0.0, 0.3]
    assert list(base.get_ydata()) == [e["baseline"]["consensus_rate"] for e in pts]
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert any(lb.startswith("Remark 8") for lb in labels)
    p.close()

    d = z.design(spec)
    paths = d.report(tmp_path / "rep", campaign=c, formats=("html", "md"))
    md = paths["md"].read_text()
    assert "Verification campaign" in md and "figure:campaign" in paths
    k = pts[1]["zihdesign"]["consensus"]
    assert f"{k}/8 = " in md
    html = paths["html"].read_text()
    assert 'id="campaign"' in html
    with pytest.raises(SpecError, match=r"zihdesign\.Campaign"):
        d.report(tmp_path / "bad", campaign=str(out), formats=("md",))


def test_the_report_tabulates_the_time_to_consensus_when_the_rows_have_it(ran, tmp_path):
    import zihdesign as z
    from zihdesign.report import build_report

    _c, spec, _out = ran
    summary = campaign_summary(_rows(baseline=False), _pts([{"K": 1}, {"K": 2}, {"K": 3}]))
    rep = build_report(z.design(spec), campaign={"summary": summary, "figure": None,
                                                 "source": "synthetic rows"})
    md = rep.markdown
    assert "time to consensus, s (median" in md
    q = summary["points"][1]["zihdesign"]["time_to_consensus"]
    assert f"| {q['q50']:.4g} \\[{q['q05']:.4g}, {q['q95']:.4g}\\] |" in md
    plain = campaign_summary(_rows(baseline=False, attempts=False),
                             _pts([{"K": 1}, {"K": 2}, {"K": 3}]))
    rep = build_report(z.design(spec), campaign={"summary": plain, "figure": None})
    assert "time to consensus" not in rep.markdown


def test_cli_report_with_a_campaign(ran, tmp_path):
    from typer.testing import CliRunner

    from zihdesign.cli import app

    _c, spec, out = ran
    r = CliRunner().invoke(app, ["design", str(spec), "-o", str(tmp_path / "d"), "--quiet"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["report", str(tmp_path / "d" / "design.json"), "--campaign",
                                 str(out), "--format", "md", "--quiet"])
    assert r.exit_code == 0, r.output
    md = (tmp_path / "d" / "report.md").read_text()
    assert "Verification campaign" in md and "Wilson" in md
    r = CliRunner().invoke(app, ["report", str(tmp_path / "d" / "design.json"), "--campaign",
                                 str(tmp_path), "--format", "md", "--quiet"])
    assert r.exit_code != 0 and "no campaign" in r.output

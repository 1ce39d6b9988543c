"""Figures that show: every plot() returns a ResultPlot on a pyplot figure, in seconds.

Checked against independent computations: the x range against ``steps * T`` computed
from the spec, the drawn extremes against a literal numpy max of the full signal, the
envelope against a plain Python loop over the bins, the figure registry against
``plt.get_fignums()``.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # the test process draws to files only

import matplotlib.pyplot as plt
import numpy as np
import pytest
from paper_data import EXAMPLES

import zihdesign as z
from zihdesign._core.plot import DOS_LABEL, ENVELOPE_BINS, envelope
from zihdesign.errors import SimulationError
from zihdesign.report import plot_beta, plot_design, plot_monte_carlo, plot_quantizer

T = 0.5
STEPS = 400
SPEC = {
    "name": "12-agent ring, 2 bits",
    "graph": {"family": "ring", "n": 12},
    "network": {"T": T, "bits": 2},
    "plant": {"type": "linear", "A": [[1.0, 0.5], [0.0, 1.0]], "B": [0.125, 0.5]},
    "initial": {"box": [[-10, 10], [-2, 2]]},
    "design": {"theorem": "3"},
    "dos": {"model": "bounded", "max_consecutive": 20, "mode": "random", "p": 0.9, "seed": 7},
    "simulate": {"steps": STEPS, "seed": 0},
}


@pytest.fixture(autouse=True)
def _no_figures_left():
    plt.close("all")
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def ring():
    return z.simulate(SPEC)


@pytest.fixture(scope="module")
def auv_long():
    """Fig. 6b of the paper over its full horizon: 40,000 attempts under ~95% DoS."""
    return z.simulate(EXAMPLES / "auv_k1.toml", steps=40_000)


def _legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [] if leg is None else [t.get_text() for t in leg.get_texts()]


# ----------------------------------------------------------------------- ResultPlot
def test_plot_returns_a_pyplot_result_plot_in_seconds(ring, tmp_path):
    before = set(plt.get_fignums())
    p = ring.plot()
    assert isinstance(p, z.ResultPlot)
    # managed by pyplot: Jupyter's inline backend shows it with no extra code
    assert set(plt.get_fignums()) - before == {p.figure.number}
    assert p.axes.shape == (1, 1) and p.lines.shape == (1, 1)
    ax = p.axes[0, 0]
    assert p.lines[0, 0] == ax.get_lines() and len(p.lines[0, 0]) == 12  # one per agent
    assert ax.get_xlim() == (0.0, STEPS * T)
    assert "(s)" in ax.get_xlabel()
    # the attempt index k = t / T on the top axis
    (sec,) = ax.child_axes
    assert sec.get_xlabel() == "attempt k"
    p.figure.draw_without_rendering()  # the secondary axis follows the primary on drawing
    assert sec.get_xlim() == pytest.approx((0.0, STEPS))
    # the recorded instants are drawn at t = k T
    np.testing.assert_allclose(p.lines[0, 0][0].get_xdata(), ring.recorded_attempts * T)
    # 12 agents draw no per-agent legend; the DoS shading is the one entry
    assert _legend_texts(ax) == [DOS_LABEL]
    assert p.legend is ax.get_legend()
    # backward compatible: fig = v.plot(); fig.savefig(path)
    fig = p
    fig.savefig(tmp_path / "consensus.png", dpi=50)
    assert (tmp_path / "consensus.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig.get_figwidth() == p.figure.get_figwidth()  # other names are the figure's
    p.set_plot_title("ring")
    assert p.figure.get_suptitle() == "ring"
    assert "1x1 axes, 12 lines" in repr(p)
    p.close()
    assert p.figure.number not in plt.get_fignums()


def test_the_dos_shading_is_one_legend_entry_per_panel():
    v = z.simulate(EXAMPLES / "paper_vb_k1600.toml", baseline="feng-ishii")
    p = v.plot()
    assert p.axes.shape == (1, 2)
    for ax in p.axes.flat:
        texts = _legend_texts(ax)
        assert texts.count(DOS_LABEL) == 1
        assert texts[1:] == [f"i = {i}" for i in range(1, 6)]
        # one collection for all failed spans (the 10 failures of Fig. 5), not one each
        (coll,) = [c for c in ax.collections if c.get_label() == DOS_LABEL]
        assert len(coll.get_paths()) == len(v.trace.failure_spans()) == 10
        assert ax.get_xlim() == (0.0, 200 * v.dt)
    assert p.legend.shape == (1, 2)


def test_ax_draws_on_the_given_axes_and_makes_no_figure(ring):
    fig, axes = plt.subplots(1, 2)
    before = plt.get_fignums()
    p = ring.plot(ax=axes[1])
    assert plt.get_fignums() == before
    assert p.figure is fig and p.axes[0, 0] is axes[1]
    assert axes[1].get_lines() and not axes[0].get_lines()
    with pytest.raises(SimulationError) as err:
        ring.plot(ax=list(axes))  # one panel, two axes
    assert err.value.field == "plot.axes"


# ----------------------------------------------------------------------- decimation
def test_a_40000_attempt_run_is_drawn_through_its_envelope_and_keeps_its_peaks(auv_long):
    p = auv_long.plot()
    delta = auv_long.signal("disagreement")[:, :, 0]
    assert delta.shape[0] == 40_001
    for i, line in enumerate(p.lines[0, 0]):
        y = np.asarray(line.get_ydata(), dtype=float)
        assert y.size <= 2 * ENVELOPE_BINS + 2  # decimated ...
        # ... without losing the peaks: literal numpy extremes of the full signal
        assert np.max(np.abs(y)) == np.max(np.abs(delta[:, i]))
        assert y.max() == delta[:, i].max() and y.min() == delta[:, i].min()
    assert p.axes[0, 0].get_xlim() == (0.0, 40_000 * auv_long.dt)


def test_envelope_keeps_each_bins_extremes_like_a_literal_loop():
    rng = np.random.default_rng(3)
    n, bins = 10_007, 50
    x = np.arange(n) * 0.25
    y = rng.standard_normal(n).cumsum()
    y[4321] = 1e3  # a one-sample spike
    y[777] = np.nan
    xd, yd = envelope(x, y, bins=bins)
    m = -(-n // bins)
    expected = {0, n - 1}
    for start in range(0, n, m):
        seg = y[start:start + m]
        expected.add(start + int(np.nanargmax(seg)))
        expected.add(start + int(np.nanargmin(seg)))
    keep = np.array(sorted(expected))
    np.testing.assert_array_equal(xd, x[keep])
    np.testing.assert_array_equal(yd, y[keep])
    assert yd.max() == 1e3
    # short signals are drawn as they are
    xs, ys = envelope(x[:100], y[:100], bins=bins)
    np.testing.assert_array_equal(xs, x[:100])
    np.testing.assert_array_equal(ys, y[:100])
    with pytest.raises(SimulationError):
        envelope(x, y[:-1])


# ----------------------------------------------------------------------- every plot()
def test_every_plot_returns_a_pyplot_result_plot(ring):
    d = ring.design
    made = {
        "design": d.plot(),
        "graph": z.family("ring", 6).plot(),
        "pareto": z.pareto(SPEC, K_max=3).plot(),
        "beta": plot_beta(ring),
        "quantizer": plot_quantizer(ring, d.parameters.K),
        "montecarlo": plot_monte_carlo([1e-3, 2e-3, 5e-4], 1e-2),
        "design_fn": plot_design(d),
    }
    for name, p in made.items():
        assert isinstance(p, z.ResultPlot), name
        assert p.figure.number in plt.get_fignums(), name
        assert p.axes.ndim == 2 and p.lines.shape == p.axes.shape, name
    assert made["pareto"].axes.shape == (1, 2)
    for name in ("beta", "quantizer"):
        ax = made[name].axes[0, 0]
        assert ax.get_xlim() == (0.0, STEPS * T), name
        assert _legend_texts(ax).count(DOS_LABEL) == 1, name


def test_report_plots_draw_on_given_axes(ring):
    fig, axes = plt.subplots(2, 2)
    before = plt.get_fignums()
    assert plot_beta(ring, ax=axes[0, 0]).figure is fig
    assert plot_quantizer(ring, 1, ax=axes[0, 1]).axes[0, 0] is axes[0, 1]
    assert z.family("ring", 6).plot(ax=axes[1, 0]).figure is fig
    assert ring.design.plot(ax=axes[1, 1]).figure is fig
    assert plt.get_fignums() == before


# ----------------------------------------------------------------------- no leak
def test_files_written_by_the_library_leave_no_pyplot_figure(ring, tmp_path):
    before = plt.get_fignums()
    ring.save(tmp_path / "sim")
    assert (tmp_path / "sim" / "consensus.png").stat().st_size > 0
    ring.design.report(tmp_path / "rep", verification=ring, spec=SPEC, formats=("html", "md"))
    assert (tmp_path / "rep" / "report.html").stat().st_size > 0
    assert plt.get_fignums() == before


def test_the_cli_leaves_no_pyplot_figure(tmp_path):
    from typer.testing import CliRunner

    from zihdesign.cli import app

    before = plt.get_fignums()
    spec = EXAMPLES / "paper_vb_k1600.toml"
    res = CliRunner().invoke(app, ["simulate", str(spec), "-o", str(tmp_path / "s"),
                                   "--steps", "200"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "s" / "consensus.png").stat().st_size > 0
    res = CliRunner().invoke(app, ["design", str(spec), "-o", str(tmp_path / "d"), "--report"])
    assert res.exit_code in (0, 3), res.output  # the paper's K = 1600 set is not certified
    assert (tmp_path / "d" / "report.html").stat().st_size > 0
    assert plt.get_fignums() == before


def test_the_baseline_panel_is_drawn_in_the_seconds_of_the_result_beside_it():
    # the Feng-Ishii engine counts attempts (dt = 1); with T = 0.5 both panels are seconds
    spec = z.load_spec(EXAMPLES / "paper_vb_k1600.toml")
    spec = spec.model_copy(update={"network": spec.network.model_copy(update={"T": 0.5})})
    v = z.simulate(spec, baseline="feng-ishii", steps=200)
    assert v.baseline_trace.dt == 1.0 and v.dt == 0.5
    p = v.plot()
    left, right = p.axes[0]
    assert left.get_xlim() == right.get_xlim() == (0.0, 100.0)
    np.testing.assert_allclose(p.lines[0, 0][0].get_xdata(), v.baseline_trace.recorded_attempts * 0.5)

    def spans(ax):
        (coll,) = [c for c in ax.collections if c.get_label() == DOS_LABEL]
        return sorted((float(q.vertices[:, 0].min()), float(q.vertices[:, 0].max()))
                      for q in coll.get_paths())

    ours = [(a, a + w) for a, w in v.trace.failure_spans()]
    assert spans(left) == spans(right) == sorted(ours)


def test_result_plot_copies_pickles_and_refuses_a_bad_title_frame():
    import copy
    import pickle

    fig, ax = plt.subplots()
    ax.plot([0, 1], [2, 3], label="a")
    ax.legend()
    p = z.ResultPlot.of(fig, ax)
    assert p.legend is ax.get_legend() and p.lines[0, 0][0].get_label() == "a"
    assert copy.copy(p).figure is fig
    assert pickle.loads(pickle.dumps(p)).axes.shape == (1, 1)
    # a half-built object (as copy and pickle make) raises AttributeError, not recursion
    with pytest.raises(AttributeError):
        z.ResultPlot.__new__(z.ResultPlot).figure  # noqa: B018
    with pytest.raises(SimulationError) as err:
        p.set_plot_title("x", frame="page")
    assert err.value.field == "plot.frame"
    p.set_plot_title("x", frame="figure")
    assert fig.get_suptitle() == "x"


def test_the_studies_plot_on_pyplot_figures_or_given_axes():
    spec = EXAMPLES / "paper_vb_k1600.toml"
    sweep = z.dos_level_sweep(spec, [0.0, 0.1], runs=2, steps=200)
    p = sweep.plot()
    assert isinstance(p, z.ResultPlot) and p.figure.number in plt.get_fignums()
    (zih, baseline) = p.lines[0, 0][:2]
    assert list(zih.get_ydata()) == [r.zih_consensus_rate for r in sweep.rows]
    assert list(baseline.get_ydata()) == [r.baseline_consensus_rate for r in sweep.rows]
    study = z.empirical_margins(spec, beta0_factors=(1.0, 0.5), rate_factors=(1.0, 2.0),
                                runs=2, steps=200)
    fig, axes = plt.subplots(1, 2)
    before = plt.get_fignums()
    m = study.plot(ax=axes)
    assert plt.get_fignums() == before and m.figure is fig and m.axes.shape == (1, 2)
    rates = [r.consensus_rate for r in study.rows if r.knob == "beta0"]
    assert list(m.lines[0, 0][0].get_ydata()) == rates

"""A consensus panel of many agents draws a bounded number of curves (issue 15)."""

from __future__ import annotations

import numpy as np

from zihdesign.graph import family
from zihdesign.sim import simulate_zih_canonical
from zihdesign.sim._plot import MAX_AGENT_CURVES, plot_consensus


def test_many_agents_draw_the_extremes_and_a_few_curves():
    n = 400
    g = family("ring", n)
    x0 = np.random.default_rng(0).uniform(-1, 1, (n, 1))
    success = np.random.default_rng(1).random(60) < 0.7
    success[0] = True
    # a scalar integrator (a = [0]: x+ = x + u), no h-gains
    res = simulate_zih_canonical(
        [0.0], [], g, x0=x0, c=0.2, gamma1=0.95, K=5, beta0=2.0, T=1.0,
        success=success, record="full",
    )
    p = plot_consensus(res)
    ax = p.axes[0, 0]
    lines = ax.get_lines()
    assert len(lines) == 2 + 8 and MAX_AGENT_CURVES < n
    delta = res.signal("disagreement", 0)[:, :, 0]
    # the two grey curves carry the extremes over all agents at every recorded attempt
    # 61 recorded instants: below the envelope's bins, so the curves are the data itself
    np.testing.assert_array_equal(lines[0].get_ydata(), delta.min(axis=1))
    np.testing.assert_array_equal(lines[1].get_ydata(), delta.max(axis=1))
    assert any("over 400 agents" in str(t.get_text()) for t in ax.get_legend().get_texts())
